#!/usr/bin/env python
"""What the logs of a run cost, part by part: CPU per simulated second of each thread and
process that writes them, and of the MCAP writer's steps.

The run is ``run_to_directory`` as ``hydrocascade simulate`` runs it (both logs in the
background: run.mcap on a thread, run.rrd by the log-writing process), in this process,
for a short and a long duration in alternating repeats; each figure is the marginal cost,
(X(long) - X(short)) / (long - short), so that start-up and file set-up drop out. CPU
times are per thread (Linux: the log writer's from /proc, the simulating thread's wait
for a CPU from its schedstat), because on a shared machine the wall time mostly measures
the other jobs.

    python scripts/log_cost.py                      # both logs, 5 repeats of 24 s and 96 s
    python scripts/log_cost.py --logs none          # the same loop without logs
    python scripts/log_cost.py --parts              # and the MCAP writer's steps (6 s run)
    python scripts/log_cost.py --set simulation.timestep=5e-4 --repeats 3
"""

from __future__ import annotations

import argparse
import os
import shutil
import statistics
import sys
import tempfile
import threading
import time
from pathlib import Path


def _proc_cpu(pid: int) -> float:
    """utime + stime of a process, s (Linux)."""
    with open(f"/proc/{pid}/stat") as f:
        fields = f.read().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


def _runqueue_wait() -> float:
    """Time this thread has waited for a CPU while runnable, s (Linux schedstat)."""
    with open(f"/proc/self/task/{threading.get_native_id()}/schedstat") as f:
        return int(f.read().split()[1]) * 1e-9


def _instrument(acc: dict) -> None:
    """Per-thread CPU of the background writers and of the hand-offs, into ``acc``."""
    from hydrocascade.recorders import background, process

    def at_exit(cls, name, key):
        fn = getattr(cls, name)

        def wrapped(self, *a, **k):
            try:
                return fn(self, *a, **k)
            finally:
                acc[key] = acc.get(key, 0.0) + time.thread_time()
        setattr(cls, name, wrapped)

    def timed(cls, name, key):
        fn = getattr(cls, name)

        def wrapped(self, *a, **k):
            c0 = time.thread_time()
            try:
                return fn(self, *a, **k)
            finally:
                acc[key] = acc.get(key, 0.0) + time.thread_time() - c0
        setattr(cls, name, wrapped)

    at_exit(background.ThreadedRecorder, "_run", "MCAP writer thread")
    at_exit(process._Child, "_send_loop", "pipe sender thread")
    timed(background.ThreadedRecorder, "write", "hand-off to the MCAP thread")
    timed(process.ProcessRecorder, "write", "hand-off to the log writer")


def whole(overrides: list[str], logs: str, repeats: int, short: float, long: float) -> dict:
    from hydrocascade.config import load_config
    from hydrocascade.recorders import process
    from hydrocascade.runner import run_to_directory

    acc: dict = {}
    _instrument(acc)
    mcap, rerun = logs in ("both", "mcap"), logs in ("both", "rerun")
    tmp = Path(tempfile.mkdtemp(prefix="hc-logcost-"))

    def one(duration: float) -> dict:
        cfg = load_config(None, [*overrides, f"simulation.duration={duration}"])
        acc.clear()
        child = None
        if rerun:
            process.prestart("rerun")
            child = next(c for c in process._idle if c.kind == "rerun" and c.alive())
        k0 = _proc_cpu(child.proc.pid) if child else 0.0
        q0, c0, w0 = _runqueue_wait(), time.thread_time(), time.perf_counter()
        run_to_directory(cfg, tmp / "run", mcap=mcap, rerun=rerun, handle_signals=False,
                         force=True)
        out = {"wall": time.perf_counter() - w0, "simulating thread": time.thread_time() - c0,
               "its wait for a CPU": _runqueue_wait() - q0}
        if child:
            out["log-writing process"] = _proc_cpu(child.proc.pid) - k0
        out.update(acc)
        return out

    try:
        one(0.2)  # warm: the numba cache, the log writer's imports
        load0 = os.getloadavg()
        runs: dict = {short: [], long: []}
        for _ in range(repeats):
            for d in (short, long):
                runs[d].append(one(d))
        load1 = os.getloadavg()
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    out = {"load": (load0[0], load1[0]), "parts": {}}
    for key in runs[short][0]:
        marg = [(lo[key] - sh[key]) / (long - short) for sh, lo in
                zip(runs[short], runs[long], strict=True)]
        out["parts"][key] = (statistics.median(marg), min(marg), max(marg))
    return out


def mcap_steps(overrides: list[str], repeats: int, duration: float = 6.0) -> dict:
    """CPU of the MCAP writer's steps on the blocks of a run (calling thread, least of the
    repeats), per simulated second."""
    from hydrocascade.config import load_config
    from hydrocascade.recorders import foxglove_scene as fs
    from hydrocascade.recorders import mcap_log as ml
    from hydrocascade.recorders.base import BlockList
    from hydrocascade.sim import Simulation

    sim = Simulation(load_config(None, [*overrides, f"simulation.duration={duration}"]))
    keep = BlockList()
    res = sim.run([keep])
    info = sim.run_info()
    acc: dict = {}

    def wrap(obj, name, key):
        fn = getattr(obj, name)

        def wrapped(*a, **k):
            c0 = time.thread_time()
            try:
                return fn(*a, **k)
            finally:
                acc[key] = acc.get(key, 0.0) + time.thread_time() - c0
        setattr(obj, name, wrapped)

    wrap(ml, "_encode_rows", "message layout (compiled)")
    wrap(ml.orjson, "dumps", "orjson of the rows")
    wrap(fs.FoxgloveScene, "samples", "scene messages")
    wrap(ml.McapRecorder, "write", "total")

    class Timed:
        def __init__(self, z):
            self.z = z

        def compress(self, data):
            c0 = time.thread_time()
            out = self.z.compress(data)
            acc["zstd"] = acc.get("zstd", 0.0) + time.thread_time() - c0
            acc["bytes in"] = acc.get("bytes in", 0) + len(data)
            acc["bytes out"] = acc.get("bytes out", 0) + len(out)
            return out

    best: dict | None = None
    for _ in range(repeats):
        acc.clear()
        tmp = Path(tempfile.mkdtemp(prefix="hc-logcost-"))
        try:
            rec = ml.McapRecorder(tmp / "run.mcap")
            rec.open(info)
            rec._zstd = Timed(rec._zstd)
            for b in keep.blocks:
                rec.write(b)
            rec.close("ok")
        finally:
            shutil.rmtree(tmp, ignore_errors=True)
        if best is None or acc["total"] < best["total"]:
            best = dict(acc)
    return {"sim_s": res.t_end, **best}


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--logs", choices=("both", "mcap", "rerun", "none"), default="both")
    p.add_argument("--repeats", type=int, default=5)
    p.add_argument("--short", type=float, default=24.0, help="simulated s (default 24)")
    p.add_argument("--long", type=float, default=96.0, help="simulated s (default 96)")
    p.add_argument("--parts", action="store_true", help="also the MCAP writer's steps")
    p.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE")
    a = p.parse_args(argv)
    from hydrocascade._mjc import timers_off_unless_set
    timers_off_unless_set()  # MuJoCo's profiling timers as the hydrocascade command has them
    if not sys.platform.startswith("linux"):
        print("log_cost.py reads per-thread CPU from /proc: Linux only", file=sys.stderr)
        return 2
    r = whole(a.overrides, a.logs, a.repeats, a.short, a.long)
    print(f"logs: {a.logs}; marginal cost of a simulated second, (X({a.long:g} s) - "
          f"X({a.short:g} s)) / {a.long - a.short:g}, median [min-max] of {a.repeats} "
          f"repeats; load average {r['load'][0]:.2f} before, {r['load'][1]:.2f} after")
    print("| part | ms per simulated s |\n|---|---:|")
    for key, (med, lo, hi) in r["parts"].items():
        label = "wall time" if key == "wall" else key + (" (CPU)" if "wait" not in key else "")
        print(f"| {label} | {1e3 * med:.2f} [{1e3 * lo:.2f}-{1e3 * hi:.2f}] |")
    if a.parts:
        s = mcap_steps(a.overrides, a.repeats)
        per = 1e3 / s["sim_s"]
        print(f"\nMCAP writer's steps, calling thread, least of {a.repeats} repeats "
              f"({s['sim_s']:g} s run):\n| step | ms per simulated s |\n|---|---:|")
        for key in ("total", "zstd", "message layout (compiled)", "orjson of the rows",
                    "scene messages"):
            print(f"| {key} | {s.get(key, 0.0) * per:.2f} |")
        print(f"| chunks: {s['bytes in'] / s['sim_s'] / 1e3:.0f} kB per simulated s, "
              f"zstd to {s['bytes out'] / s['sim_s'] / 1e3:.0f} kB | |")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
