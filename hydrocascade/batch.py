"""Many independent runs in parallel processes (gain sweeps, Monte Carlo, identification).

    from hydrocascade.batch import run_many
    from hydrocascade.config import load_config

    cfgs = [load_config(None, [f"controller.gains.K_D={k}"]) for k in (150, 200, 250, 300)]
    summaries = run_many(cfgs, [f"runs/kd-{k}" for k in (150, 200, 250, 300)], jobs=2)
    for s in summaries:
        print(s["status"], s["metrics"]["joints"]["shoulder"]["rms_error"])

Each run is a pure function of its configuration: the worker receives the configuration
as its resolved TOML text (exactly what ``config.toml`` holds), rebuilds it and runs it,
so a run gives bit for bit the result it gives alone (``hydrocascade simulate
DIR/config.toml``), whatever the number of workers or the order in which they finish.
Workers are fresh processes (``spawn`` by default; ``forkserver`` on request), nothing is
shared between runs, and each worker simulates on one thread (the pipelined loop of
:meth:`hydrocascade.sim.Simulation.run` is switched off there: the other cores are busy
with the other runs).

With ``out_dirs`` every run writes its run directory as ``hydrocascade simulate`` does
(``config.toml``, ``run.mcap``, ``run.rrd`` with ``logs=True``, ``summary.json``);
without, nothing is written and only the summaries come back. The summaries are the
dicts of ``summary.json``, in the order of ``configs``. A run that cannot start (bad
input) or fails raises in the caller (``errors="raise"``, the default) or comes back as
``{"status": "error", "reason": ...}`` (``errors="return"``), leaving the other runs be.
Ctrl-C ends every run with its logs closed (status "interrupted").
"""

from __future__ import annotations

import multiprocessing as mp
import os
from collections.abc import Sequence
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

from .config import Config, to_toml

__all__ = ["run_many", "run_one"]


def _worker_init() -> None:
    # one simulation thread per worker: the cores run the other workers
    os.environ["HYDROCASCADE_PIPELINE"] = "0"


def run_one(config_toml: str, out_dir: str | None, logs: bool = True,
            force: bool = False) -> dict:
    """One run from its resolved configuration text; its summary (``summary.json``)."""
    from .config import load_config_text
    from .runner import run_to_directory, summary_dict
    from .sim import Simulation

    cfg = load_config_text(config_toml, source="run_many")
    if out_dir is None:
        return summary_dict(cfg, Simulation(cfg).run())
    outcome = run_to_directory(cfg, Path(out_dir), mcap=logs, rerun=logs, force=force)
    return summary_dict(cfg, outcome.result)


def _guarded(config_toml: str, out_dir: str | None, logs: bool, force: bool) -> dict:
    try:
        return run_one(config_toml, out_dir, logs, force)
    except Exception as e:  # noqa: BLE001 - reported to the caller, the other runs go on
        return {"status": "error", "reason": f"{type(e).__name__}: {e}", "out_dir": out_dir}


def run_many(configs: Sequence[Config], out_dirs: Sequence[str | os.PathLike] | None = None,
             jobs: int | None = None, logs: bool = True, *, force: bool = False,
             errors: str = "raise", start_method: str = "spawn") -> list[dict]:
    """Run ``configs`` in ``jobs`` worker processes (default: one per core).

    ``out_dirs``: one run directory per configuration, or None (summaries only). ``logs``:
    write ``run.mcap`` and ``run.rrd`` (with ``out_dirs``). Returns the summaries in the
    order of ``configs``.
    """
    if errors not in ("raise", "return"):
        raise ValueError(f"errors = {errors!r}: allowed 'raise' or 'return'")
    configs = list(configs)
    if out_dirs is not None:
        out_dirs = [str(d) for d in out_dirs]
        if len(out_dirs) != len(configs):
            raise ValueError(f"{len(configs)} configurations but {len(out_dirs)} out_dirs")
        if len(set(map(os.path.abspath, out_dirs))) != len(out_dirs):
            raise ValueError("out_dirs must be distinct (each run writes its own directory)")
    dirs = out_dirs if out_dirs is not None else [None] * len(configs)
    texts = [to_toml(c) for c in configs]
    if not configs:
        return []
    jobs = max(1, min(jobs or os.cpu_count() or 1, len(configs)))
    fn = run_one if errors == "raise" else _guarded
    ctx = mp.get_context(start_method)
    with ProcessPoolExecutor(jobs, mp_context=ctx, initializer=_worker_init) as ex:
        futures = [ex.submit(fn, t, d, logs, force) for t, d in zip(texts, dirs, strict=True)]
        try:
            return [f.result() for f in futures]
        except BaseException:
            for f in futures:
                f.cancel()
            raise
