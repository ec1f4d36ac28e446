#!/usr/bin/env python
"""Self-convergence of every bundled rig at the default step (docs/timestep.md).

For each bundled rig (``hydrocascade rigs``), with and without friction compensation, the
rig's own experiment at the default step (``simulation.timestep``, ``hydraulic_substeps``,
``coupling``), at half that step (same sub-steps) and at a fine step (dt / 16 with 2
sub-steps); for every joint the RMS and the max of |q - q_d| over the run and in every
phase. Reported: the whole-run RMS of each joint, and the largest relative change of any
of these metrics when the step is halved and against the fine run (with the metric that
gives it).

    python scripts/rig_convergence.py --markdown docs/timestep.md --out rigs.json
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from concurrent.futures import ProcessPoolExecutor

BEGIN, END = "<!-- rigs:begin -->", "<!-- rigs:end -->"


def run_case(rig: str, compensate: bool, dt: float | None, nsub: int | None) -> dict:
    """One run of a rig (dt None: the default step); its metrics, flat."""
    from hydrocascade.config import load_config
    from hydrocascade.sim import Simulation

    cfg = load_config(None, [f"rig='{rig}'",
                             f"controller.friction_compensation={str(compensate).lower()}"])
    if dt is not None:
        cfg.simulation.timestep, cfg.simulation.hydraulic_substeps = dt, nsub
    w0 = time.perf_counter()
    res = Simulation(cfg).run(pipeline=False)
    wall = time.perf_counter() - w0
    m = {}
    for jn, j in res.metrics["joints"].items():
        m[f"{jn} rms"], m[f"{jn} max"] = j["rms_error"], j["max_abs_error"]
        for p, v in j["phases"].items():
            m[f"{jn} {p} rms"], m[f"{jn} {p} max"] = v["rms_error"], v["max_abs_error"]
    return {"rig": rig, "compensation": compensate, "dt": cfg.simulation.timestep,
            "substeps": cfg.simulation.hydraulic_substeps, "status": res.status,
            "wall_s": wall, "joints": list(res.metrics["joints"]), "metrics": m}


def _worst(a: dict, b: dict) -> tuple[float, str]:
    d = {k: abs(a[k] - b[k]) / abs(b[k]) for k in a if k in b and b[k]}
    k = max(d, key=d.get)
    return d[k], k


def markdown(results: list[dict]) -> str:
    L = ["| rig | mode | dt (s) | sub | RMS at the default (mrad) | halving: largest change | "
         "against dt / 16: largest | wall (s) |", "|---|---|---:|---:|---|---|---|---:|"]
    for r in results:
        d, h, f = r["default"], r["half"], r["fine"]
        rms = ", ".join(f"{j} {1e3 * d['metrics'][f'{j} rms']:.4g}" for j in d["joints"])
        wh, kh = _worst(d["metrics"], h["metrics"])
        wf, kf = _worst(d["metrics"], f["metrics"])
        mode = "compensation" if d["compensation"] else "no compensation"
        L.append(f"| {d['rig']} | {mode} | {d['dt']:g} | {d['substeps']} | {rms} | "
                 f"{100 * wh:.2f} % ({kh}) | "
                 f"{100 * wf:.2f} % ({kf}) | {d['wall_s']:.2f} |")
    L += ["", "dt, sub: the rig's default step and sub-steps; halving: dt / 2 with the same "
          "sub-steps; fine: dt / 16 with 2 sub-steps; the largest relative change of any "
          "joint's RMS or max |q - q_d|, over the run or in a phase; wall: the run at the "
          "default, without logs."]
    return "\n".join(L)


def write_markdown(path: str, text: str) -> None:
    with open(path, encoding="utf-8") as f:
        page = f.read()
    if BEGIN not in page or END not in page:
        raise SystemExit(f"{path}: no {BEGIN} ... {END} markers")
    head, rest = page.split(BEGIN, 1)
    _old, tail = rest.split(END, 1)
    with open(path, "w", encoding="utf-8") as f:
        f.write(f"{head}{BEGIN}\n{text.strip()}\n{END}{tail}")


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--out", help="JSON results")
    p.add_argument("--markdown", help="write the table into this page's rigs markers")
    p.add_argument("--jobs", type=int, default=os.cpu_count() or 1)
    a = p.parse_args(argv)
    from hydrocascade.config import load_config
    from hydrocascade.rigs import bundled_rigs

    rigs = [r.name for r in bundled_rigs()]
    steps = {}
    for rig in rigs:  # each rig's own default step
        sim = load_config(None, [f"rig='{rig}'"]).simulation
        dt, n = sim.timestep, sim.hydraulic_substeps
        steps[rig] = {"default": (None, None), "half": (dt / 2, n), "fine": (dt / 16, 2)}
    import multiprocessing as mp

    w0 = time.perf_counter()
    with ProcessPoolExecutor(a.jobs, mp_context=mp.get_context("spawn")) as ex:
        futs = {(rig, comp, k): ex.submit(run_case, rig, comp, *st) for rig in rigs
                for comp in (True, False) for k, st in steps[rig].items()}
        results = [{k: futs[(rig, comp, k)].result() for k in steps[rig]} for rig in rigs
                   for comp in (True, False)]
    text = markdown(results) + f" The whole check took {time.perf_counter() - w0:.0f} s."
    print(text)
    if a.out:
        with open(a.out, "w", encoding="utf-8") as f:
            json.dump(results, f, indent=2)
    if a.markdown:
        write_markdown(a.markdown, text)
    return 0


if __name__ == "__main__":
    sys.exit(main())
