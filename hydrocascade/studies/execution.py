"""Running a study: the samples on local worker processes or a Ray cluster, the journal
that makes a stopped study resumable, the progress line, ``hydrocascade sweep``.

Output directory (``--out``, default ``runs/sweeps/<name>``)::

    study.toml        the spec as given; base.toml: the resolved base configuration
    study.json        name, seed, sample count, parameters, fingerprint (resume check)
    rows.jsonl        the journal: one result row per finished sample, appended as they come
    results.parquet   the table, one row per sample sorted by sample index (+ results.csv)
    runs/NNNNN/       each sample's run directory (--logs summary: config.toml and
                      summary.json; mcap: also run.mcap; full: also run.mcap and run.rrd;
                      none: no run directory)
    plots/            the figures of the spec's [[plot]] tables

Started again with the same ``--out`` (after Ctrl-C, say), a sweep skips the samples
whose rows are in the journal with the same configuration (checked by the SHA-256 of
each sample's resolved configuration). Results do not depend on the backend, the
number of workers or the order of completion: only ``wall_time`` is wall-clock.
"""

from __future__ import annotations

import functools
import hashlib
import itertools
import json
import math
import os
import shutil
import signal
import sys
import threading
import time
from dataclasses import dataclass
from pathlib import Path

from ..config import ConfigError, to_toml
from .plot import plot_from_spec
from .results import read_results, run_columns, write_table
from .spec import Sample, Study, load_study

__all__ = ["run_study", "run_sample", "SweepResult", "Progress", "sweep_main", "LOGS",
           "BACKENDS", "code_digest"]

LOGS = ("none", "summary", "mcap", "full")
BACKENDS = ("local", "ray")


@functools.lru_cache(maxsize=1)
def code_digest() -> str:
    """SHA-256 (12 hex digits) of the package's sources and bundled models, as imported.

    Each row carries the digest its worker computed when it ran, so a study whose rows
    come from different versions of hydrocascade (edited between a stop and a resume, or
    under a running study) shows it, and the sweep warns.
    """
    root = Path(__file__).resolve().parent.parent  # the hydrocascade package
    h = hashlib.sha256()
    files = sorted(p for p in root.rglob("*") if p.suffix in (".py", ".xml")
                   and "__pycache__" not in p.parts)
    models = root.parent / "models"
    if models.is_dir():  # an editable install: the MJCF lives beside the package
        files += sorted(models.glob("*.xml"))
    for f in files:
        h.update(f.name.encode())
        try:
            h.update(f.read_bytes())
        except OSError:
            h.update(b"<unreadable>")
    return h.hexdigest()[:12]


#: the reference motion of the gain conditions in this worker process, by
#: :func:`hydrocascade.gains.kinematics_key` (at most this many kept)
_KINEMATICS: dict = {}
KINEMATICS_CACHE_SIZE = 32


def _kinematics(cfg):
    """:func:`hydrocascade.gains.reference_motion` of ``cfg``, computed once per distinct
    rig and reference in this process (a gain study's samples share it; it is not
    changed by :func:`hydrocascade.gains.evaluate`)."""
    from ..gains import kinematics_key, reference_motion

    key = kinematics_key(cfg)
    if key not in _KINEMATICS:
        if len(_KINEMATICS) >= KINEMATICS_CACHE_SIZE:
            _KINEMATICS.clear()
        _KINEMATICS[key] = reference_motion(cfg)
    return _KINEMATICS[key]


#: whether the reference stays inside the stroke (None, or the ConfigError's message),
#: by :func:`_stroke_key` (at most this many kept)
_STROKE_CHECKS: dict = {}
STROKE_CACHE_SIZE = 32


def _stroke_key(cfg) -> tuple:
    """What :func:`hydrocascade.model.check_reference_in_stroke` reads: the rig, the
    reference and the run's length (:func:`hydrocascade.gains.kinematics_key`) and whether
    the controller follows a reference."""
    from ..gains import kinematics_key

    return kinematics_key(cfg), cfg.controller.kind


def _check_stroke(sim, cfg) -> None:
    """:func:`hydrocascade.model.check_reference_in_stroke` of the run, decided once per
    distinct rig and reference in this process (it raises the same ConfigError)."""
    from ..model import check_reference_in_stroke

    key = _stroke_key(cfg)
    if key not in _STROKE_CHECKS:
        if len(_STROKE_CHECKS) >= STROKE_CACHE_SIZE:
            _STROKE_CHECKS.clear()
        try:
            check_reference_in_stroke(sim.arm, cfg, sim.trajectory)
        except ConfigError as e:
            _STROKE_CHECKS[key] = str(e)
        else:
            _STROKE_CHECKS[key] = None
    if _STROKE_CHECKS[key] is not None:
        raise ConfigError(_STROKE_CHECKS[key])


def run_sample(task: dict) -> dict:
    """Run one sample (a worker: local process or Ray task); its result row.

    ``task``: index, config_toml, logs ("none" | "summary" | "mcap" | "full"), run_dir (written
    in place) or return_files (the run directory's files come back as bytes, for
    cluster nodes that do not share the driver's disk), gain_conditions, and optionally
    mujoco_timers: ``HYDROCASCADE_MUJOCO_TIMERS`` for a worker whose own environment
    does not set it (a Ray worker, which need not inherit the driver's; default 0, as
    the local pool's workers have it: :mod:`hydrocascade._mjc`).

    The row is a function of the configuration alone: what a worker remembers between
    samples (the reference kinematics of the gain conditions and whether the reference
    stays inside the cylinders' strokes, each by everything it depends on) gives what
    computing it anew gives. Without logs only the fields that the row's statistics read
    are kept of the run's history (:class:`hydrocascade.analysis.HistoryRecorder`).
    """
    os.environ["HYDROCASCADE_PIPELINE"] = "0"  # one thread per worker: the cores run others
    from .. import _mjc

    # a worker runs simulations only: MuJoCo's profiling timers off unless chosen
    os.environ.setdefault(_mjc.TIMERS_ENV, task.get("mujoco_timers", "0"))
    _mjc.apply_timer_setting()
    from ..analysis import HistoryRecorder
    from ..config import load_config_text
    from ..runner import run_to_directory
    from ..sim import Simulation

    t0 = time.perf_counter()
    row: dict = {"sample": task["index"], "status": "error", "reason": None,
                 "code": code_digest()}
    files: dict[str, bytes] = {}
    try:
        cfg = load_config_text(task["config_toml"], source=f"sample {task['index']}")
        logs = task.get("logs", "none")
        run_dir = task.get("run_dir")
        tmp = None
        if logs != "none" and run_dir is None:
            import tempfile

            tmp = tempfile.mkdtemp(prefix="hydrocascade-sweep-")
            run_dir = os.path.join(tmp, "run")
        history = None
        try:
            if logs == "none":
                sim = Simulation(cfg)
                _check_stroke(sim, cfg)
                kept = HistoryRecorder()
                res = sim.run(recorders=[kept])
                history = kept.history()
            else:
                outcome = run_to_directory(cfg, Path(run_dir), mcap=logs in ("mcap", "full"),
                                           rerun=logs == "full",
                                           handle_signals=False, force=True,
                                           keep_history=True)
                res = outcome.result
                if tmp is not None:
                    for f in sorted(os.listdir(run_dir)):
                        with open(os.path.join(run_dir, f), "rb") as fh:
                            files[f] = fh.read()
        finally:
            if tmp is not None:
                shutil.rmtree(tmp, ignore_errors=True)
        row.update(run_columns(cfg, res, history, task.get("gain_conditions", True),
                               _kinematics))
    except ConfigError as e:
        row["reason"] = f"bad input: {e}"
    except Exception as e:  # noqa: BLE001 - one failing sample is a row, the study goes on
        row["reason"] = f"{type(e).__name__}: {e}"
    row["wall_time"] = time.perf_counter() - t0
    if files:
        row["__files__"] = files
    return row


def _pool_init() -> None:
    # Ctrl-C reaches the whole process group: the driver handles it and ends the workers
    signal.signal(signal.SIGINT, signal.SIG_IGN)


# ---------------------------------------------------------------------------- progress
class Progress:
    """``sweep NAME [####      ] 12/48 (3 skipped) 10.5 runs/min, 3m20s left`` on stderr.

    Hand-written (no dependency): on a terminal one line redrawn at most 5 times a
    second; otherwise (CI, a pipe) a plain line at most every 10 s and at the end.
    """

    def __init__(self, label: str, total: int, skipped: int, stream=None):
        self.label, self.total, self.skipped = label, total, skipped
        self.stream = stream or sys.stderr
        self.tty = hasattr(self.stream, "isatty") and self.stream.isatty()
        self.done = skipped
        self.failed = 0
        self.t0 = time.perf_counter()
        self.last = -math.inf
        self.min_interval = 0.2 if self.tty else 10.0

    def update(self, ok: bool, force: bool = False) -> None:
        self.done += 1
        self.failed += 0 if ok else 1
        self.draw(force)

    def line(self) -> str:
        n_new = self.done - self.skipped
        el = time.perf_counter() - self.t0
        rate = n_new / el * 60.0 if el > 0 and n_new else 0.0
        left = self.total - self.done
        eta = left / (rate / 60.0) if rate > 0 else math.nan
        frac = self.done / self.total if self.total else 1.0
        bar = "#" * int(round(25 * frac))
        extra = f" ({self.skipped} skipped)" if self.skipped else ""
        fails = f", {self.failed} not ok" if self.failed else ""
        eta_s = _dur(eta) if math.isfinite(eta) else "?"
        return (f"sweep {self.label} [{bar:<25}] {self.done}/{self.total}{extra} "
                f"{rate:.1f} runs/min, {eta_s} left, {_dur(el)} elapsed{fails}")

    def draw(self, force: bool = False) -> None:
        now = time.perf_counter()
        if not force and now - self.last < self.min_interval and self.done < self.total:
            return
        self.last = now
        if self.tty:
            self.stream.write("\r\x1b[2K" + self.line())
        else:
            self.stream.write(self.line() + "\n")
        self.stream.flush()

    def close(self) -> None:
        if self.last < 0 or self.done < self.total or self.tty:
            self.draw(force=True)
        if self.tty:
            self.stream.write("\n")
            self.stream.flush()


def _dur(s: float) -> str:
    s = max(0.0, s)
    if s < 60:
        return f"{s:.0f}s"
    if s < 3600:
        return f"{int(s // 60)}m{int(s % 60):02d}s"
    return f"{int(s // 3600)}h{int(s % 3600 // 60):02d}m"


# ---------------------------------------------------------------------------- journal
def _journal_rows(path: Path) -> list[dict]:
    """The rows of ``rows.jsonl`` (a line cut short by a kill is ignored)."""
    rows = []
    if not path.is_file():
        return rows
    with open(path, encoding="utf-8") as f:
        for line in f:
            line = line.strip()
            if not line:
                continue
            try:
                rows.append(json.loads(line))
            except json.JSONDecodeError:
                continue
    return rows


# ----------------------------------------------------------------------------- running
@dataclass
class SweepResult:
    out: Path
    total: int
    skipped: int
    ran: int
    interrupted: bool
    rows: list[dict]
    wall_time: float
    status_counts: dict
    signal: int | None = None

    @property
    def exit_code(self) -> int:
        if not self.interrupted:
            return 0
        return 143 if self.signal == signal.SIGTERM else 130


def _prepare_out(out: Path, study: Study, fingerprint: str, force: bool) -> dict[int, dict]:
    """Check ``out`` (nothing is written here); the rows already done, by sample index."""
    if out.exists() and not out.is_dir():
        raise ConfigError(f"--out {out}: exists and is not a directory")
    if not out.is_dir():
        return {}
    sj = out / "study.json"
    entries = [e for e in out.iterdir() if not e.name.startswith(".")]
    if not sj.is_file():
        if entries and not force:
            raise ConfigError(f"--out {out}: not empty and not a sweep directory (no "
                              "study.json); choose another --out")
        return {}
    try:
        prev = json.loads(sj.read_text())
    except (OSError, json.JSONDecodeError) as e:
        raise ConfigError(f"--out {out}: unreadable study.json ({e})") from None
    if prev.get("fingerprint") != fingerprint:
        if force:
            return {}
        raise ConfigError(
            f"--out {out}: holds the results of a different study ({prev.get('name')!r}, "
            f"{prev.get('samples')} samples, other configurations); use another --out, or "
            "--force to discard them")
    if force:
        return {}
    done = {}
    for r in _journal_rows(out / "rows.jsonl"):
        i = r.get("sample")
        if isinstance(i, int) and 0 <= i < len(study):
            done[i] = r
    return done


def run_study(study: Study, out: str | Path, *, backend: str = "local", jobs: int | None = None,
              address: str | None = None, logs: str = "none", force: bool = False,
              progress: bool = True, start_method: str | None = None) -> SweepResult:
    """Run every sample of ``study`` not already in ``out``; write the results table."""
    if backend not in BACKENDS:
        raise ConfigError(f"--backend {backend!r}: one of {', '.join(BACKENDS)}")
    if logs not in LOGS:
        raise ConfigError(f"--logs {logs!r}: one of {', '.join(LOGS)}")
    if jobs is not None and jobs < 1:
        raise ConfigError(f"--jobs {jobs}: must be >= 1")
    if address is not None and backend != "ray":
        raise ConfigError("--address: only with --backend ray")
    if backend == "ray":
        try:
            import ray  # noqa: F401
        except ImportError:
            raise ConfigError("--backend ray: ray is not installed (pip install "
                              "'hydrocascade[ray]')") from None
    out = Path(out)
    samples = study.samples()  # every configuration validated before anything is written
    fp = study.fingerprint(samples)
    done = _prepare_out(out, study, fp, force)
    shas = {s.index: s.config_sha for s in samples}
    done = {i: r for i, r in done.items() if r.get("config_sha") == shas[i]}
    ray_started = False
    if backend == "ray" and len(done) < len(samples):
        # connect (or start the local cluster) before anything is written: a wrong
        # --address is bad input
        ray_started = _ray_connect(jobs or os.cpu_count() or 1, address)
    try:
        return _run_study(study, out, samples, fp, done, backend, jobs, address, logs, force,
                          progress, start_method)
    finally:
        if ray_started:
            import ray

            ray.shutdown()


def _run_study(study, out, samples, fp, done, backend, jobs, address, logs, force, progress,
               start_method) -> SweepResult:
    if force and out.is_dir():
        for name in ("rows.jsonl", "results.parquet", "results.csv"):
            (out / name).unlink(missing_ok=True)
        shutil.rmtree(out / "runs", ignore_errors=True)
        shutil.rmtree(out / "plots", ignore_errors=True)
    out.mkdir(parents=True, exist_ok=True)
    meta = study.describe() | {"fingerprint": fp, "columns": [p.name for p in study.parameters]}
    _write_atomic(out / "study.json", json.dumps(meta, indent=2) + "\n")
    _write_atomic(out / "study.toml", study.spec_text)
    _write_atomic(out / "base.toml", to_toml(study.base))
    todo = [s for s in samples if s.index not in done]
    rows = dict(done)
    prog = Progress(study.name, len(samples), len(done)) if progress else None
    if prog:
        prog.draw(force=True)
    # the journal anew with the rows kept (a line torn by a kill is dropped), then appended
    _write_atomic(out / "rows.jsonl", "".join(json.dumps(rows[i]) + "\n" for i in sorted(rows)))
    journal = open(out / "rows.jsonl", "a", encoding="utf-8")  # noqa: SIM115
    t0 = time.perf_counter()
    interrupted = False
    got_signal: list[int] = []

    def on_term(signum, frame):
        got_signal.append(signum)
        raise KeyboardInterrupt

    previous = None
    if threading.current_thread() is threading.main_thread():
        previous = signal.signal(signal.SIGTERM, on_term)

    def task(s: Sample) -> dict:
        rd = None
        if logs != "none" and not (backend == "ray" and address):
            rd = str((out / "runs" / f"{s.index:05d}").absolute())
        t = {"index": s.index, "config_toml": s.config_toml, "logs": logs, "run_dir": rd,
             "gain_conditions": study.gain_conditions}
        if backend == "ray":  # its workers need not have this process's environment
            from .._mjc import TIMERS_ENV

            t["mujoco_timers"] = os.environ.get(TIMERS_ENV) or "0"
        return t

    def accept(row: dict) -> None:
        s = samples[row["sample"]]
        files = row.pop("__files__", None)
        if files:
            d = out / "runs" / f"{s.index:05d}"
            d.mkdir(parents=True, exist_ok=True)
            for name, data in files.items():
                (d / name).write_bytes(data)
        full = {"sample": s.index, "grid_point": s.grid_point, "draw": s.draw, "seed": s.seed,
                **s.values, **row, "config_sha": s.config_sha}
        journal.write(json.dumps(full) + "\n")
        journal.flush()
        os.fsync(journal.fileno())
        rows[s.index] = full
        if prog:
            prog.update(full["status"] == "ok")

    try:
        if todo:
            if logs != "none":
                (out / "runs").mkdir(exist_ok=True)
            n_jobs = max(1, min(jobs or os.cpu_count() or 1, len(todo)))
            if backend == "local":
                _run_local([task(s) for s in todo], n_jobs, accept, start_method)
            else:
                _run_ray([task(s) for s in todo], accept)
    except KeyboardInterrupt:
        interrupted = True
    finally:
        if previous is not None:
            signal.signal(signal.SIGTERM, previous)
        journal.close()
        if prog:
            prog.close()
    if interrupted:
        # the journal is what a resumed study trusts: the table shows exactly its rows (a
        # Ctrl-C between a row's journal line and its entry in ``rows`` loses neither)
        rows = {r["sample"]: r for r in _journal_rows(out / "rows.jsonl")}
    all_rows = [rows[i] for i in sorted(rows)]
    write_table(all_rows, out, [p.name for p in study.parameters], meta)
    if not interrupted and study.plots:
        cols, _ = read_results(out)
        for i, spec in enumerate(study.plots):
            try:
                plot_from_spec(cols, meta, spec, out / "plots", study.base)
            except ConfigError as e:
                print(f"warning: plot {i + 1}: {e}", file=sys.stderr)
    codes = sorted({r.get("code") for r in all_rows if r.get("code")})
    if len(codes) > 1:
        print(f"warning: the rows of this study come from {len(codes)} versions of "
              f"hydrocascade (column 'code': {', '.join(codes)}); rerun with --force for "
              "results of one version", file=sys.stderr)
    counts: dict[str, int] = {}
    for r in all_rows:
        counts[r["status"]] = counts.get(r["status"], 0) + 1
    return SweepResult(out, len(samples), len(done), len(all_rows) - len(done), interrupted,
                       all_rows, time.perf_counter() - t0, counts,
                       got_signal[0] if got_signal else None)


def _write_atomic(path: Path, text: str) -> None:
    tmp = path.with_name(f".{path.name}.tmp")
    tmp.write_text(text, encoding="utf-8")
    tmp.replace(path)


def _first_configs(tasks: list[dict], limit: int = 8) -> list[tuple[dict, object]]:
    """The first ``limit`` tasks with their configurations, read once (what the pool warms
    up with and the parent preloads); a sample whose configuration does not load is left
    out (its row says why)."""
    from ..config import load_config_text

    out = []
    for t in tasks[:limit]:
        try:
            out.append((t, load_config_text(t["config_toml"], source=f"sample {t['index']}")))
        except ConfigError:
            continue
    return out


def _preload(first: list[tuple[dict, object]]) -> None:
    """What each worker would do first, done once in the parent of forked workers (they
    start with it): the code digest, the reference kinematics of the gain conditions
    and the stroke checks of the first samples' rigs and references (``first``, from
    :func:`_first_configs`), and the compiled valve flows of the row's statistics loaded."""
    import numpy as np

    from .._blockstats import supply_flows
    from ..gains import evaluate  # noqa: F401 - imported here, not in every worker
    from ..sim import Simulation

    code_digest()
    z = np.zeros(1)
    supply_flows(z, z, z, 1.0, 1.0, 1.0, 1.0, np.zeros(1))
    seen = set()
    for t, cfg in first:
        try:
            key = _stroke_key(cfg)
            if key in seen:
                continue
            seen.add(key)
            if t.get("gain_conditions", True) and cfg.controller.kind == "cascade":
                _kinematics(cfg)
            if t.get("logs", "none") == "none":
                _check_stroke(Simulation(cfg), cfg)
        except Exception:  # noqa: BLE001 - that sample's own run says why
            continue


def _run_local(tasks: list[dict], jobs: int, accept, start_method: str | None) -> None:
    from concurrent.futures import FIRST_COMPLETED, wait

    from ..batch import default_context, process_pool

    ctx = default_context(start_method)
    first = _first_configs(tasks)
    if ctx.get_start_method() == "fork":
        _preload(first)
    ex = process_pool(jobs, [c for _, c in first], mp_context=ctx, initializer=_pool_init,
                      logs=any(t.get("logs", "none") != "none" for t in tasks))
    pending = set()
    try:
        # keep a bounded number of tasks in flight (memory flat in the study's size)
        it = iter(tasks)
        for t in itertools.islice(it, 4 * jobs):
            pending.add(ex.submit(run_sample, t))
        while pending:
            finished, pending = wait(pending, return_when=FIRST_COMPLETED)
            for f in sorted(finished, key=lambda f: f.result()["sample"]):
                accept(f.result())
            for t in itertools.islice(it, len(finished)):
                pending.add(ex.submit(run_sample, t))
    except BaseException:
        for f in pending:
            f.cancel()
        procs = list(getattr(ex, "_processes", {}).values())
        ex.shutdown(wait=False, cancel_futures=True)
        for p in procs:  # the runs in progress are lost (resumed next time)
            try:
                p.terminate()
            except Exception:  # noqa: BLE001
                pass
        for p in procs:
            p.join(timeout=5)
        raise
    ex.shutdown(wait=True)


def _ray_connect(jobs: int, address: str | None) -> bool:
    """Join the cluster at ``address``, or start a local one; True if this call did."""
    import logging

    import ray

    if ray.is_initialized():
        return False
    kw = {"include_dashboard": False, "log_to_driver": False, "logging_level": logging.WARNING}
    try:
        if address:
            ray.init(address=address, **kw)
        else:  # a new local cluster, never one that ``ray start`` left on this machine
            ray.init(address="local", num_cpus=jobs, _node_ip_address="127.0.0.1", **kw)
    except Exception as e:  # noqa: BLE001 - ray raises ConnectionError, RuntimeError, ...
        where = f"--address {address}" if address else "--backend ray"
        raise ConfigError(f"{where}: cannot connect to a Ray cluster ({type(e).__name__}: "
                          f"{e})") from None
    return True


def _run_ray(tasks: list[dict], accept) -> None:
    import ray

    remote = ray.remote(num_cpus=1, max_retries=0)(run_sample)
    refs = []
    try:
        refs = [remote.remote(t) for t in tasks]
        while refs:
            ready, refs = ray.wait(refs, num_returns=1)
            for r in ready:
                accept(ray.get(r))
    except BaseException:
        for r in refs:
            try:
                ray.cancel(r, force=True)
            except Exception:  # noqa: BLE001
                pass
        raise


# -------------------------------------------------------------------------- the command
def sweep_main(args, overrides: list[str] | None = None) -> int:
    """``hydrocascade sweep`` (the parsed command line; ``overrides``: --rig and --set)."""
    study = load_study(args.spec, overrides)
    out = Path(args.out) if args.out else Path("runs") / "sweeps" / study.name
    res = run_study(study, out, backend=args.backend, jobs=args.jobs, address=args.address,
                    logs=args.logs, force=args.force, progress=not args.quiet)
    counts = ", ".join(f"{n} {k}" for k, n in sorted(res.status_counts.items()))
    if res.interrupted:
        print(f"interrupted: {len(res.rows)} of {res.total} samples done ({counts}); the same "
              f"command resumes -> {out}", file=sys.stderr)
        return res.exit_code
    rate = res.ran / res.wall_time * 60.0 if res.wall_time > 0 and res.ran else 0.0
    print(f"{study.name}: {res.total} samples ({counts}); {res.ran} run in "
          f"{res.wall_time:.1f} s ({rate:.1f} runs/min), {res.skipped} already done "
          f"-> {out / 'results.parquet'}")
    return 0
