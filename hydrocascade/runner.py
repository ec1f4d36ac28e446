"""One run into a run directory: config.toml, run.mcap, run.rrd, summary.json.

``run_to_directory`` is what ``hydrocascade simulate`` does, as a library call.
Signals: SIGINT and SIGTERM set a flag that the loop polls once per log block
(:func:`hydrocascade.sim.check_block_rows`: 0.1 s simulated), so the run ends within a fraction of a
second with its logs closed and status "interrupted"; the previous handlers are
restored on return (nothing stays installed in the process).

Order, so that bad input leaves nothing behind: the output directory is checked,
then the model, the initial pose and the reference (``Simulation(cfg)``,
:func:`hydrocascade.model.check_reference_in_stroke`); only then is the directory
created, ``config.toml`` written (whole, through a temporary file) and the logs
opened (if one cannot be opened, what this call created is removed again). The
logs are closed with the run's status on every path, ``summary.json`` is written
last (whole). MuJoCo's warnings during the run are counted in the run's own MjData
(nothing is printed, no ``MUJOCO_LOG.TXT`` appears in the working directory, no
process-wide callback is installed) and the first one's text is added to the reason
of a diverged run. ``summary.json`` lists the run's physical findings under
``warnings`` (:func:`hydrocascade.analysis.run_warnings`) and the units of what it
reports under ``units``.
"""

from __future__ import annotations

import json
import math
import signal
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from .analysis import SUMMARY_UNITS, run_warnings
from .config import Config, ConfigError, to_toml
from .recorders.process import background_logs_default

if TYPE_CHECKING:
    from .sim import RunResult

#: what this module takes from :mod:`hydrocascade.sim`: imported by the first run that
#: needs it (numba and MuJoCo take 0.5-1 s to import), readable as attributes of this
#: module (and replaceable there, as tests do)
_FROM_SIM = ("Simulation", "RunResult", "mujoco_warning_texts")


def __getattr__(name: str):
    if name in _FROM_SIM:
        from . import sim

        return getattr(sim, name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


def _sim(name: str):
    """``name`` of :mod:`hydrocascade.sim`, or what replaced it in this module."""
    return globals()[name] if name in globals() else __getattr__(name)

EXIT_OK, EXIT_BAD_INPUT, EXIT_DIVERGED, EXIT_INTERRUPTED, EXIT_TERMINATED = 0, 2, 3, 130, 143


@dataclass
class RunOutcome:
    result: RunResult
    directory: Path
    signal: int | None  # the signal that stopped the run, if any
    warnings: list[dict] = field(default_factory=list)  # as in summary.json

    @property
    def exit_code(self) -> int:
        if self.result.status == "diverged":
            return EXIT_DIVERGED
        if self.result.status == "interrupted":
            return EXIT_TERMINATED if self.signal == signal.SIGTERM else EXIT_INTERRUPTED
        return EXIT_OK


RUN_FILES = ("config.toml", "run.mcap", "run.rrd", "summary.json")


def check_out_dir(out: Path, force: bool = False) -> None:
    """Refuse an output directory that already holds a run (unless ``force``)."""
    if out.exists() and not out.is_dir():
        raise ConfigError(f"--out {out}: exists and is not a directory")
    if not force and out.is_dir() and any((out / f).exists() for f in RUN_FILES):
        raise ConfigError(f"--out {out}: already holds a run (use --force to overwrite)")


def summary_dict(cfg: Config, res: RunResult) -> dict:
    """The content of ``summary.json``: status, metrics, events, the physical findings
    (``warnings``, :func:`hydrocascade.analysis.run_warnings`) and ``units`` (the unit of
    each metric and event, by its name)."""
    return {"status": res.status, "reason": res.reason, "scenario": cfg.scenario,
            "t_end": res.t_end, "wall_time": res.wall_time,
            "joint_names": list(res.joint_names), "cylinder_names": list(res.cylinder_names),
            "metrics": json_safe(res.metrics), "events": res.events,
            "warnings": json_safe(findings(cfg, res)), "units": dict(SUMMARY_UNITS)}


def findings(cfg: Config, res: RunResult) -> list[dict]:
    """The run's physical findings (:func:`hydrocascade.analysis.run_warnings`)."""
    return run_warnings(res.metrics, res.events, command_limit=cfg.valve.command_limit,
                        closed_loop=cfg.controller.kind != "open_loop")


def json_safe(x):
    """A copy of nested dicts/lists/tuples with NaN and inf as None (JSON has neither) and
    numpy scalars as Python numbers."""
    if isinstance(x, dict):
        return {k: json_safe(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [json_safe(v) for v in x]
    if isinstance(x, np.floating):
        x = float(x)
    elif isinstance(x, np.integer):
        return int(x)
    if isinstance(x, float) and not math.isfinite(x):
        return None
    return x


def _write_atomic(path: Path, text: str) -> None:
    """Write ``text`` to ``path`` through a temporary file: never a half-written file."""
    tmp = path.with_name(f".{path.name}.tmp")
    tmp.write_text(text, encoding="utf-8")
    tmp.replace(path)


def run_to_directory(cfg: Config, out: Path, *, mcap: bool = True, rerun: bool = True,
                     progress: Callable[[float, float], None] | None = None,
                     handle_signals: bool = True, force: bool = False,
                     keep_history: bool = False,
                     background_logs: bool | None = None,
                     on_start: Callable[[], None] | None = None) -> RunOutcome:
    """Simulate ``cfg`` and write its run directory.

    Bad input raises ConfigError before anything is written: the output directory,
    the model, the initial pose and the reference are all checked first. The files
    of the run appear as follows: ``config.toml`` (written whole), ``run.mcap`` and
    ``run.rrd`` (streamed, closed with the run's status on every path), and
    ``summary.json`` (written whole) last. If a log cannot be opened, the files this
    call created are removed again.

    ``background_logs`` (default :func:`background_logs_default`): ``run.rrd`` is written
    by a log-writing process (rerun is imported there, while this process sets the run
    up) and ``run.mcap`` on a thread, one block behind the simulation; the files are the
    same. The result's ``wall_time`` runs until the logs are closed.

    ``on_start``: called once the logs are open, right before the simulation starts.
    """
    out = Path(out)
    check_out_dir(out, force)
    background = background_logs_default() if background_logs is None else background_logs
    use_process = background and rerun and cfg.logging.rerun
    if use_process:
        from .recorders.process import prestart
        prestart("rerun")  # its imports run while this process sets the run up
    from .model import check_reference_in_stroke

    Simulation, mujoco_warning_texts = _sim("Simulation"), _sim("mujoco_warning_texts")
    sim = Simulation(cfg)  # all validation (model, initial pose) before anything is written
    check_reference_in_stroke(sim.arm, cfg, sim.trajectory)
    info = sim.run_info()

    stop = threading.Event()
    got: list[int] = []

    def handler(signum, frame):
        got.append(signum)
        stop.set()

    previous = {}
    if handle_signals and threading.current_thread() is threading.main_thread():
        for s in (signal.SIGINT, signal.SIGTERM):
            previous[s] = signal.signal(s, handler)
    try:
        new_dirs = []  # the directories this call creates, innermost first
        d = out.absolute()
        while not d.exists() and d != d.parent:
            new_dirs.append(d)
            d = d.parent
        try:
            out.mkdir(parents=True, exist_ok=True)
        except OSError as e:
            raise ConfigError(f"--out {out}: cannot create the run directory ({e})") from None
        created: list[Path] = []
        recorders = []
        try:
            for f in RUN_FILES:  # --force: no file of the previous run survives
                if (out / f).is_file():
                    (out / f).unlink()
            created.append(out / "config.toml")
            _write_atomic(out / "config.toml", to_toml(cfg))
            if use_process:  # the log writer opens run.rrd while run.mcap is set up
                from .recorders.process import ProcessRecorder
                created.append(out / "run.rrd")
                recorders.append(ProcessRecorder("rerun", out / "run.rrd"))
                recorders[-1].request_open(info)
            if mcap and cfg.logging.mcap:
                from .recorders.mcap_log import McapRecorder
                created.append(out / "run.mcap")
                rec = McapRecorder(out / "run.mcap")
                if background:
                    from .recorders.background import ThreadedRecorder
                    rec = ThreadedRecorder(rec, name="hydrocascade-mcap")
                recorders.insert(0, rec)  # run.mcap first, as in line
            if rerun and cfg.logging.rerun and not use_process:
                from .recorders.rerun_log import RerunRecorder
                created.append(out / "run.rrd")
                recorders.append(RerunRecorder(out / "run.rrd"))
            for r in recorders:
                r.open(info)
        except BaseException as e:
            for r in recorders:
                try:
                    r.close("diverged", "a log could not be opened")
                except Exception:  # noqa: BLE001 - cleaning up after the first error
                    pass
            for f in created:
                f.unlink(missing_ok=True)
            for d in new_dirs:
                try:
                    d.rmdir()
                except OSError:
                    break
            if isinstance(e, OSError):
                raise ConfigError(f"--out {out}: cannot write the run ({e})") from None
            raise

        # the run counts MuJoCo's warnings from at least 1 (nothing printed or logged)
        warnings_before = np.maximum(sim.d.warning.number, 1)
        try:
            if on_start is not None:
                on_start()
            res = sim.run(recorders, keep_history=keep_history, should_stop=stop.is_set,
                          progress=progress)
        except BaseException as e:
            for r in recorders:
                r.close("diverged", f"internal error: {type(e).__name__}: {e}")
            raise
        mj_texts = mujoco_warning_texts(sim.d, warnings_before)
        if res.status == "diverged" and mj_texts and res.reason:
            res.reason += f" (MuJoCo: {mj_texts[0]})"
        w0 = time.perf_counter()
        for r in recorders:
            r.close(res.status, res.reason)
        res.wall_time += time.perf_counter() - w0  # the run ends when its logs are written
        summary = summary_dict(cfg, res)
        _write_atomic(out / "summary.json", json.dumps(summary, indent=2) + "\n")
    finally:
        for s, h in previous.items():
            signal.signal(s, h)
    return RunOutcome(res, out, got[0] if got else None, summary["warnings"])
