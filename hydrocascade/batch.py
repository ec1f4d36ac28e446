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

Every process pool of the package (``run_many``, ``hydrocascade sweep``, the packaged
experiments ``paper``, ``friction-map`` and ``friction-dynamic``) comes from
:func:`process_pool`: the kernels are compiled (or loaded from numba's cache) once in
this process while the workers start, and the workers wait for that before their first
run, so that a first run on a fresh install compiles once, not once per worker; and
every worker simulates on one thread. With the ``fork`` start method (the default of
:func:`default_context` on Linux when the calling process runs no other thread) the
workers are copies of this process made after it has loaded the kernels: they start
with the package imported and the kernels in memory, and load nothing themselves.
"""

from __future__ import annotations

import contextlib
import multiprocessing as mp
import os
import signal
import sys
import threading
from collections.abc import Callable, Iterable, Sequence
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

from .config import Config, to_toml

__all__ = ["run_many", "run_one", "process_pool", "default_context", "start_beside",
           "compiling_beside", "Beside", "call_forked"]

#: how long a worker waits for the kernels before it goes on and compiles them itself (s)
WARM_UP_TIMEOUT = 600.0


def default_context(start_method: str | None = None):
    """The multiprocessing context of the package's pools: ``start_method``, else
    ``fork`` on Linux when this process runs no thread besides its main thread
    (:func:`process_pool` then loads the kernels before it forks: the workers start at
    once, with nothing to import or load), else forkserver where available, else spawn.

    ``fork`` is taken only where it is safe: on Linux (not on macOS, where system
    libraries do not survive it) and with no other Python thread that could hold a lock
    at the moment of the fork; a process with threads (a notebook, a Ray driver, a
    program of its own) gets forkserver, whose workers start as fresh processes.
    """
    if start_method is None:
        if _fork_is_safe():
            start_method = "fork"
        elif "forkserver" in mp.get_all_start_methods():
            start_method = "forkserver"
        else:
            start_method = "spawn"
    return mp.get_context(start_method)


def _fork_is_safe() -> bool:
    return (sys.platform.startswith("linux") and "fork" in mp.get_all_start_methods()
            and threading.active_count() == 1)


def _worker_init() -> None:
    # one simulation thread per worker: the cores run the other workers
    os.environ["HYDROCASCADE_PIPELINE"] = "0"
    # a worker runs simulations only: MuJoCo's profiling timers off unless the user chose
    # (hydrocascade._mjc); a forked worker has the module imported already
    os.environ.setdefault("HYDROCASCADE_MUJOCO_TIMERS", "0")
    mjc = sys.modules.get("hydrocascade._mjc")
    if mjc is not None:
        mjc.apply_timer_setting()
    # a forked worker starts with its parent's handlers: those of a fresh process instead
    signal.signal(signal.SIGTERM, signal.SIG_DFL)
    signal.signal(signal.SIGINT, signal.default_int_handler)


def _gated_init(ready, initializer, initargs) -> None:
    """Worker start: the package imported, then wait until the parent has the kernels."""
    _worker_init()
    try:
        from . import sim  # noqa: F401 - the imports overlap the parent's warm-up

        if ready is not None:
            ready.wait(WARM_UP_TIMEOUT)
    except KeyboardInterrupt:  # Ctrl-C before the first task: nothing started, nothing to close
        os._exit(130)
    if initializer is not None:
        initializer(*initargs)


class Beside:
    """A process beside this one (``proc``; None when there is none): the compile helper of
    :func:`start_beside` or a call of :func:`call_forked`. :meth:`wait` waits for it,
    :meth:`stop` ends it."""

    def __init__(self, proc=None):
        self.proc = proc

    def wait(self) -> bool:
        """Wait for it; whether it returned (False: it raised, was ended, or there is none)."""
        if self.proc is None:
            return False
        self.proc.join()
        return self.proc.exitcode == 0

    def stop(self) -> None:
        """End it if it still runs (again: nothing). The compile helper is ended once this
        process's compile is done: by then this process has the kernels it was compiling.
        numba writes each cache file under a temporary name and renames it, so a helper
        ended in the middle of one leaves nothing that a later load would read (at most
        that temporary file)."""
        proc, self.proc = self.proc, None
        if proc is None:
            return
        proc.join(timeout=0)
        if proc.is_alive():
            proc.terminate()
        proc.join()


def start_beside(configs, logs: bool = True, mp_context=None) -> Beside:
    """On a cold cache with two cores or more: a process that compiles the kernels of the
    runs of ``configs`` that do not depend on their controller, while this one compiles the
    controller's kernels and the loop (or anything else). First the loop's plant side
    (:func:`hydrocascade._jit.warm_up_plant`: the plant's step, the sensors, the log row),
    then, with ``logs``, the log side (:func:`hydrocascade._jit.warm_up_logs`: the envelope
    checks and the MCAP encoder). Whatever it has compiled, this process loads from the
    cache instead of compiling it. When it starts one, this process says the compile
    notice at once (:func:`hydrocascade._jit.say_compile_notice`; the helper says nothing).
    A warm cache, one core, or kernels as plain Python: no process (an idle
    :class:`Beside`). ``mp_context``: default :func:`default_context`; call it while this
    process runs no other thread if that is ``fork``."""
    from ._jit import cold, say_compile_notice

    todo = cold(configs, logs=logs) if (os.cpu_count() or 1) >= 2 else []
    if not todo:
        return Beside()
    ctx = mp_context or default_context()
    p = ctx.Process(target=_warm_beside, args=(todo, logs), name="hydrocascade-warm-beside",
                    daemon=True)
    p.start()
    say_compile_notice()  # the compile starts now, with the controller's kernels
    return Beside(p)


@contextlib.contextmanager
def compiling_beside(configs, logs: bool = True, mp_context=None):
    """:func:`start_beside` for the block: yields its :class:`Beside`, ended at the
    block's end (or sooner, by its ``stop``)."""
    beside = start_beside(configs, logs, mp_context)
    try:
        yield beside
    finally:
        beside.stop()


def call_forked(fn: Callable, *args) -> Beside | None:
    """``fn(*args)`` beside this process, in a forked copy of it, where that is safe (Linux,
    no other thread in this process: :func:`default_context`) and there is a second core;
    None elsewhere (call it here then). The copy starts with this process's memory as it
    is (nothing is pickled, nothing imported again); what ``fn`` returns is lost, so it
    works by the files it writes. Its error, if any, goes to stderr and
    :meth:`Beside.wait` says False."""
    if (os.cpu_count() or 1) < 2 or not _fork_is_safe():
        return None
    p = mp.get_context("fork").Process(target=fn, args=args, name="hydrocascade-forked",
                                       daemon=True)
    p.start()
    return Beside(p)


def _warm_beside(todo: list, logs: bool) -> None:
    # a forked helper starts with its parent's handlers: ended by SIGTERM (Beside.stop) at
    # once, Ctrl-C left to the parent (it reaches the whole process group)
    signal.signal(signal.SIGTERM, signal.SIG_DFL)
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    from ._jit import silence_compile_notice, warm_up_logs, warm_up_plant
    from .recorders.process import release_inherited

    release_inherited()
    silence_compile_notice()  # the process it compiles beside says it
    warm_up_plant(todo)
    if logs:
        warm_up_logs(todo)


def process_pool(workers: int, warm: Config | Iterable[Config] | None = None, *,
                 mp_context=None, initializer: Callable | None = None,
                 initargs: tuple = (), logs: bool = True,
                 beside: Beside | None = None) -> ProcessPoolExecutor:
    """A ProcessPoolExecutor of ``workers`` processes whose workers find the kernels compiled.

    ``warm``: the configuration(s) the pool will run (:func:`hydrocascade._jit.warm_up`
    makes a few milliseconds of each distinct kind of run not warmed up before). With two
    workers or more and something to warm up, the warm-up runs in a thread of this process
    while the workers start (importing the package); each worker waits for it before its
    ``initializer`` and first task, then loads the kernels from numba's cache. Every worker
    simulates on one thread (``HYDROCASCADE_PIPELINE=0``: the pipelined loop of
    :meth:`hydrocascade.sim.Simulation.run` is off, the other cores run the others). On a
    cold cache, with two cores or more, a second process compiles meanwhile what does not
    depend on the controller: the loop's plant side, and with ``logs`` the log side
    (:func:`start_beside`); ``beside``: that process already started by the caller
    (:func:`compiling_beside`, to cover what it compiles before the pool), ended here once
    the warm-up is done. With a warm cache the workers start at once. With the ``fork``
    start method the kernels of every kind of run in ``warm`` are compiled or loaded here
    first, with no thread running, and the workers are forked at once (before this returns)
    from this process with the kernels in memory (``logs`` false: runs that write no logs,
    for which the log encoder's kernels are left out). ``mp_context``: default
    :func:`default_context`.
    """
    from ._jit import cold, warm_up

    ctx = mp_context or default_context()
    ready = None
    fork = ctx.get_start_method() == "fork"
    if fork:
        from . import sim  # noqa: F401 - imported once here, not in every worker

        if warm is not None:
            if beside is None:
                beside = start_beside(warm if workers >= 2 else [], logs, ctx)
            try:
                warm_up(warm, load=True, logs=logs)
            finally:
                beside.stop()
    todo = cold(warm, logs=logs) if warm is not None and workers >= 2 and not fork else []
    if todo:
        ready = ctx.Event()
        if beside is None:
            beside = start_beside(todo, logs, ctx)

        def run() -> None:
            try:
                warm_up(todo)
            finally:
                beside.stop()
                ready.set()

        threading.Thread(target=run, name="hydrocascade-warm-up", daemon=True).start()
    ex = ProcessPoolExecutor(workers, mp_context=ctx, initializer=_gated_init,
                             initargs=(ready, initializer, initargs))
    if fork:
        # fork every worker now, from this state (the output buffers flushed, so that no
        # worker writes out a copy of what is pending)
        for stream in (sys.stdout, sys.stderr):
            try:
                stream.flush()
            except (AttributeError, OSError, ValueError):
                pass
        ex.submit(os.getpid).result()
    return ex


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
    with process_pool(jobs, configs, mp_context=mp.get_context(start_method)) as ex:
        futures = [ex.submit(fn, t, d, logs, force) for t, d in zip(texts, dirs, strict=True)]
        try:
            return [f.result() for f in futures]
        except BaseException:
            for f in futures:
                f.cancel()
            raise
