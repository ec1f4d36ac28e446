#!/usr/bin/env python
"""The cost of a controller in the loop: the compiled form against the Python form.

For the paper's experiment on the default rig (no logs, one thread), interleaved repeats
in one process, CPU time per physics step of the whole loop with:

* ``cascade``: the paper's controller (built in, compiled: its kernel inline);
* ``pd compiled``: the PD law on the cylinder lengths of examples/pd_cylinder.py as a
  compiled kernel (a user controller in a file, run inline by the same loop);
* ``pd python``: the same law in Python, called at every sample (a return to Python);
* ``pid``: the industrial baseline (built in, compiled).

Also the kernels alone (a compiled loop calling each one at the run's state) and the
Python form's cost per sample, (pd python - pd compiled) per sample. Prints a table and,
with --out, writes JSON.

    python scripts/benchmark_controllers.py --repeats 7 --duration 6 --out bench.json
"""

from __future__ import annotations

import argparse
import json
import platform
import statistics
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
EXAMPLE = ROOT / "examples" / "pd_cylinder.py"
CASES = {
    "cascade": ["controller.kind='cascade'"],
    "pd compiled": [f"controller.kind='{EXAMPLE}:CylinderPDCompiled'"],
    "pd python": [f"controller.kind='{EXAMPLE}:CylinderPD'"],
    "pid": ["controller.kind='pid'"],
}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=7)
    ap.add_argument("--duration", type=float, default=6.0, help="simulated s per run")
    ap.add_argument("--out", help="write the results as JSON")
    args = ap.parse_args(argv)
    from hydrocascade.config import load_config
    from hydrocascade.sim import Simulation

    cfgs = {k: load_config(overrides=v + [f"simulation.duration={args.duration}"])
            for k, v in CASES.items()}
    for v in CASES.values():  # compile (or read the cache) first
        Simulation(load_config(overrides=v + ["simulation.duration=0.05"])).run(pipeline=False)
    times: dict[str, list[float]] = {k: [] for k in CASES}
    n_steps = n_samples = 0
    for _ in range(args.repeats):
        for k, cfg in cfgs.items():
            sim = Simulation(cfg)
            n_steps = sim.n_steps
            n_samples = -(-sim.n_steps // sim.ctrl_every)
            c0 = time.process_time()
            res = sim.run(pipeline=False)
            times[k].append((time.process_time() - c0) / n_steps * 1e6)
            assert res.status == "ok", (k, res.reason)
    out = {"machine": platform.processor() or platform.machine(), "python": sys.version.split()[0],
           "steps": n_steps, "samples": n_samples, "repeats": args.repeats, "us_per_step": {}}
    print(f"{'case':<14} {'us/step min':>11} {'median':>8}   (CPU time, {args.repeats} "
          f"repeats of {args.duration:g} s, {n_steps} steps)")
    for k, ts in times.items():
        out["us_per_step"][k] = {"min": min(ts), "median": statistics.median(ts), "all": ts}
        print(f"{k:<14} {min(ts):11.3f} {statistics.median(ts):8.3f}")
    u = out["us_per_step"]
    ratio = u["pd compiled"]["min"] / u["cascade"]["min"]
    per_sample = (u["pd python"]["min"] - u["pd compiled"]["min"]) * n_steps / n_samples
    out["compiled_pd_over_cascade"] = ratio
    out["python_form_us_per_sample"] = per_sample
    print(f"compiled PD / cascade, loop per step: {ratio:.3f}")
    print(f"the Python form costs {per_sample:.1f} us per sample more than the compiled one "
          f"({n_steps // n_samples} steps per sample)")
    out["kernel_us_per_sample"] = kernel_costs(cfgs)
    for k, v in out["kernel_us_per_sample"].items():
        print(f"kernel alone, {k}: {v:.3f} us per sample")
    if args.out:
        Path(args.out).write_text(json.dumps(out, indent=2) + "\n")
    return 0


def kernel_costs(cfgs, n: int = 20000) -> dict:
    """Each compiled controller's kernel alone, called n times from a compiled loop at the
    initial state (the loop is compiled here, not cached)."""
    from numba import njit

    from hydrocascade._jit import kernel_arg
    from hydrocascade.controllers.api import Measurement
    from hydrocascade.sim import Simulation

    @njit
    def calls(update, meas, rec, u, n, T):
        for i in range(n):
            update(i * T, meas, rec, u)

    out = {}
    for k, cfg in cfgs.items():
        sim = Simulation(cfg)
        c = sim.loaded.compiled
        if c is None:
            continue
        d, arm, act = sim.d, sim.arm, sim.actuators
        meas = Measurement(d.qpos[arm.qpos_adr].copy(), d.qvel[arm.dof_adr].copy(),
                           act.p_a.copy(), act.p_b.copy(), arm.y(d).copy(),
                           np.zeros(sim.n_c))
        u = np.zeros(sim.n_c)
        f = kernel_arg(c.update)
        calls(f, meas, c.record, u, 10, 1e-3)
        best = np.inf
        for _ in range(5):
            c0 = time.process_time()
            calls(f, meas, c.record, u, n, 1e-3)
            best = min(best, (time.process_time() - c0) / n * 1e6)
        out[k] = best
    return out


if __name__ == "__main__":
    sys.exit(main())
