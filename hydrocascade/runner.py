"""One run into a run directory: config.toml, run.mcap, run.rrd, summary.json.

``run_to_directory`` is what ``hydrocascade simulate`` does, as a library call.
Signals: SIGINT and SIGTERM set a flag that the loop polls once per log block
(about every 0.1 s simulated), so the run ends within a fraction of a second with
its logs closed and status "interrupted"; the previous handlers are restored on
return (nothing stays installed in the process).
"""

from __future__ import annotations

import json
import math
import signal
import threading
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

from .config import Config, ConfigError, to_toml
from .sim import RunResult, Simulation

EXIT_OK, EXIT_BAD_INPUT, EXIT_DIVERGED, EXIT_INTERRUPTED, EXIT_TERMINATED = 0, 2, 3, 130, 143


@dataclass
class RunOutcome:
    result: RunResult
    directory: Path
    signal: int | None  # the signal that stopped the run, if any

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
    return {"status": res.status, "reason": res.reason, "scenario": cfg.scenario,
            "t_end": res.t_end, "wall_time": res.wall_time,
            "joint_names": list(res.joint_names), "cylinder_names": list(res.cylinder_names),
            "metrics": _finite(res.metrics), "events": res.events}


def _finite(x):
    """JSON has no NaN/inf: write them as null."""
    if isinstance(x, dict):
        return {k: _finite(v) for k, v in x.items()}
    if isinstance(x, list):
        return [_finite(v) for v in x]
    if isinstance(x, float) and not math.isfinite(x):
        return None
    return x


def run_to_directory(cfg: Config, out: Path, *, mcap: bool = True, rerun: bool = True,
                     progress: Callable[[float, float], None] | None = None,
                     handle_signals: bool = True, force: bool = False,
                     keep_history: bool = False) -> RunOutcome:
    """Simulate ``cfg`` and write its run directory. Bad input raises ConfigError first."""
    out = Path(out)
    check_out_dir(out, force)
    sim = Simulation(cfg)  # all validation (model, initial pose) before anything is written
    out.mkdir(parents=True, exist_ok=True)
    (out / "config.toml").write_text(to_toml(cfg), encoding="utf-8")
    info = sim.run_info()
    recorders = []
    try:
        if mcap and cfg.logging.mcap:
            from .recorders.mcap_log import McapRecorder
            recorders.append(McapRecorder(out / "run.mcap"))
        if rerun and cfg.logging.rerun:
            from .recorders.rerun_log import RerunRecorder
            recorders.append(RerunRecorder(out / "run.rrd"))
        for r in recorders:
            r.open(info)
    except BaseException:
        for r in recorders:
            r.close("diverged", "a log could not be opened")
        raise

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
        res = sim.run(recorders, keep_history=keep_history, should_stop=stop.is_set,
                      progress=progress)
    except BaseException as e:
        for r in recorders:
            r.close("diverged", f"internal error: {type(e).__name__}: {e}")
        raise
    finally:
        for s, h in previous.items():
            signal.signal(s, h)
    for r in recorders:
        r.close(res.status, res.reason)
    (out / "summary.json").write_text(json.dumps(summary_dict(cfg, res), indent=2) + "\n",
                                      encoding="utf-8")
    return RunOutcome(res, out, got[0] if got else None)
