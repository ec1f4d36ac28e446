#!/usr/bin/env python
"""Order of accuracy of the plant-MuJoCo coupling in open loop (docs/timestep.md).

A 3 V, 2 Hz sine valve command played open loop on the default rig for 1 s (the piston
breaks away from stiction, the spool crosses both edges of the dead zone and the motion
reverses twice a second), against the same loop as one ODE by ``solve_ivp``
(``scripts/ivp_reference.py``, LSODA, rtol 1e-10) at the 1 kHz samples: the largest
error of the joint angle q and of the velocity the sensors measure, for both couplings
over a range of steps.

    python scripts/coupling_order.py --markdown docs/timestep.md
"""

from __future__ import annotations

import argparse
import os
import sys
import time

import numpy as np

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))

BEGIN, END = "<!-- order:begin -->", "<!-- order:end -->"
SINE = ["controller.kind='open_loop'", "controller.open_loop.profile='sine'",
        "controller.open_loop.amplitude=3.0", "controller.open_loop.frequency=2.0",
        "simulation.duration=1.0"]
CASES = [("second_order", dt, 8) for dt in (1e-3, 5e-4, 2.5e-4, 1.25e-4)] + \
        [("first_order", dt, 1) for dt in (5e-4, 1.25e-4, 3.125e-5, 7.8125e-6)]


def reference() -> np.ndarray:
    """q, qdot at the samples, by solve_ivp."""
    import ivp_reference
    from scipy.integrate import solve_ivp

    from hydrocascade.config import load_config
    from hydrocascade.controller import Measurement

    cfg = load_config(overrides=SINE)
    sim, rhs, s, u_hold = ivp_reference.build(cfg)
    T = 1.0 / cfg.controller.rate
    n = int(round(cfg.simulation.duration / T))
    atol = np.array([1e-9, 1e-8, 1.0, 1.0, 1e-7, 1e-12]) * 1e-4
    meas = Measurement(np.zeros(1), np.zeros(1), np.zeros(1), np.zeros(1))
    out = np.zeros((n, 2))
    for k in range(n):
        meas.q[0], meas.qdot[0], meas.p_a[0], meas.p_b[0] = s[0], s[1], s[2], s[3]
        u_hold[:] = sim.controller.update(k * T, meas)
        out[k] = s[:2]
        s = solve_ivp(rhs, (k * T, (k + 1) * T), s, method="LSODA", rtol=1e-10,
                      atol=atol).y[:, -1]
    return out


def run(coupling: str, dt: float, nsub: int) -> tuple[np.ndarray, np.ndarray, float]:
    from hydrocascade.config import load_config
    from hydrocascade.sim import Simulation

    cfg = load_config(overrides=SINE + [f"simulation.coupling='{coupling}'"])
    cfg.simulation.timestep, cfg.simulation.hydraulic_substeps = dt, nsub
    w0 = time.perf_counter()
    h = Simulation(cfg).run(keep_history=True, pipeline=False).history
    return (h["/arm/state"]["q"][:, 0], h["/controller/state"]["measured_qdot"][:, 0],
            time.perf_counter() - w0)


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--markdown", help="write the table into this page's order markers")
    a = p.parse_args(argv)
    ref = reference()
    L = ["| coupling | dt (s) | sub | max error of q (rad) | ratio | max error of the "
         "measured qdot (rad/s) | wall (s) |", "|---|---:|---:|---:|---:|---:|---:|"]
    last = {}
    for coupling, dt, nsub in CASES:
        q, qd, wall = run(coupling, dt, nsub)
        eq = float(np.max(np.abs(q - ref[:, 0])))
        eqd = float(np.max(np.abs(qd - ref[:, 1])))
        ratio = f"{last[coupling] / eq:.1f}" if coupling in last else "-"
        last[coupling] = eq
        L.append(f"| {coupling.replace('_', '-')} | {dt:g} | {nsub} | {eq:.2e} | {ratio} | "
                 f"{eqd:.2e} | {wall:.2f} |")
    L += ["", "ratio: the error at the step above over the error at this one; the "
          "second-order rows halve the step (4 for a second-order error), the first-order "
          "rows quarter it (4 for a first-order error)."]
    text = "\n".join(L)
    print(text)
    if a.markdown:
        with open(a.markdown, encoding="utf-8") as f:
            page = f.read()
        head, rest = page.split(BEGIN, 1)
        _old, tail = rest.split(END, 1)
        with open(a.markdown, "w", encoding="utf-8") as f:
            f.write(f"{head}{BEGIN}\n{text}\n{END}{tail}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
