"""What the loop costs per log block, in Python, beside its per-step kernels.

The compiled loop returns to Python once per block of log rows (0.1 s simulated by
default): the envelope checks, the metrics and the event counts of the block run there,
and the loop is called again. This measures, for the paper experiment without logs:

* the loop with blocks of 100 rows (the default at 1 kHz) and with the whole run as one
  block: their difference is the Python per block, spread over the steps;
* the metrics of one block (``MetricsAccumulator.update`` on the blocks of a 6 s run);
* one call of the compiled loop that returns at once, through numba's dispatcher and
  through the entry point of its compilation for the run's argument types;
* a run's set-up: ``Simulation(cfg)``, and the numba types of the loop's arguments as
  numba finds them and as the run finds them (remembered, ``hydrocascade._jit.argument_type``).

Medians and minima over interleaved repeats (the machine's other jobs move single runs by
tens of percent). Another checkout: run it with that checkout first on PYTHONPATH::

    python scripts/block_cost.py --repeats 9
    PYTHONPATH=../before python scripts/block_cost.py --repeats 9
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import time


def _loop_per_step(repeats: int) -> dict:
    from hydrocascade.config import load_config
    from hydrocascade.sim import Simulation

    cfg = load_config(None, [])
    Simulation(load_config(None, ["simulation.duration=0.05"])).run(pipeline=False)
    runs: dict[str, list[float]] = {"blocks_of_100": [], "one_block": []}
    for _ in range(repeats):
        for name, size in (("blocks_of_100", 100), ("one_block", None)):
            sim = Simulation(cfg)
            w0 = time.perf_counter()
            sim.run(block_size=size or int(sim.n_steps), pipeline=False)
            runs[name].append(1e6 * (time.perf_counter() - w0) / sim.n_steps)
    out = {k: {"median_us_per_step": statistics.median(v), "min_us_per_step": min(v)}
           for k, v in runs.items()}
    out["python_per_block_us_per_step"] = (out["blocks_of_100"]["median_us_per_step"]
                                           - out["one_block"]["median_us_per_step"])
    return out


def _metrics_per_block(repeats: int) -> float:
    from hydrocascade.analysis import MetricsAccumulator
    from hydrocascade.config import load_config
    from hydrocascade.recorders.base import BlockList
    from hydrocascade.sim import Simulation

    cfg = load_config(None, ["simulation.duration=6"])
    sim = Simulation(cfg)
    keep = BlockList()
    sim.run([keep], pipeline=False)
    best = []
    for _ in range(repeats):
        acc = MetricsAccumulator(sim.trajectory.phases(), list(sim.arm.joint_names),
                                 list(sim.arm.cylinder_names), cfg.valve.command_limit)
        w0 = time.perf_counter()
        for b in keep.blocks:
            acc.update(b)
        best.append((time.perf_counter() - w0) / len(keep.blocks))
    return 1e6 * min(best)


def _loop_and_arguments():
    """The compiled loop of a short paper run and the arguments of its last call."""
    import hydrocascade.sim as sim_mod
    from hydrocascade.config import load_config

    seen: dict = {}
    original = sim_mod.loop_for

    def capturing(update):
        fn = original(update)

        def call(*args):
            seen["fn"], seen["args"] = fn, args
            return fn(*args)
        return call

    sim_mod.loop_for = capturing
    try:
        sim_mod.Simulation(load_config(None, ["simulation.duration=0.2"])).run(pipeline=False)
    finally:
        sim_mod.loop_for = original
    return seen["fn"], seen["args"]


def _loop_call(calls: int) -> dict:
    """One call of the compiled loop that returns at once (its clock at the end)."""
    from hydrocascade._loop import PH_STEP1

    fn, args = _loop_and_arguments()
    args = list(args)
    args[1] = PH_STEP1
    args[4] = args[4]._replace(n_steps=0)  # the run is over: the loop returns DONE at once

    def timed(f) -> float:
        ts = []
        for _ in range(calls):
            w0 = time.perf_counter()
            f(*args)
            ts.append(time.perf_counter() - w0)
        return 1e6 * statistics.median(ts)

    out = {"dispatcher_us": timed(fn)}
    if hasattr(fn, "compile"):
        entry = fn.compile(tuple(fn.typeof_pyval(a) for a in args))
        out["entry_point_us"] = timed(entry)
    return out


def _setup(repeats: int) -> dict:
    """CPU time of ``Simulation(cfg)`` and of the numba types of one run's loop arguments."""
    import hydrocascade._jit as jit
    import hydrocascade.sim as sim_mod
    from hydrocascade.config import load_config

    argument_type = getattr(jit, "argument_type", None)  # None: a checkout from before it

    cfg = load_config(None, [])
    sim_mod.Simulation(cfg)
    build = []
    for _ in range(repeats):
        c0 = time.thread_time()
        sim_mod.Simulation(cfg)
        build.append(time.thread_time() - c0)
    fn, args = _loop_and_arguments()
    out = {"simulation_ms": 1e3 * statistics.median(build)}
    if hasattr(fn, "typeof_pyval"):
        ways = [("loop_argument_types_numba_ms", fn.typeof_pyval)]
        if argument_type is not None:
            ways.append(("loop_argument_types_remembered_ms", lambda a: argument_type(fn, a)))
        for name, typ in ways:
            ts = []
            for _ in range(repeats):
                c0 = time.thread_time()
                tuple(typ(a) for a in args)
                ts.append(time.thread_time() - c0)
            out[name] = 1e3 * statistics.median(ts)
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--repeats", type=int, default=9)
    ap.add_argument("--out", help="write the figures as JSON here")
    a = ap.parse_args(argv)
    from hydrocascade._mjc import timers_off_unless_set
    timers_off_unless_set()  # MuJoCo's profiling timers as the hydrocascade command has them
    import hydrocascade

    res = {"package": os.path.dirname(hydrocascade.__file__),
           "load_average": os.getloadavg()[0],
           "loop": _loop_per_step(a.repeats),
           "metrics_us_per_block": _metrics_per_block(a.repeats),
           "loop_call": _loop_call(300),
           "setup": _setup(a.repeats)}
    res["load_average_after"] = os.getloadavg()[0]
    text = json.dumps(res, indent=2)
    print(text)
    if a.out:
        with open(a.out, "w", encoding="utf-8") as f:
            f.write(text + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
