#!/usr/bin/env python
"""Timestep convergence study of the paper experiment (issue 2 item 5, issue 4 item 4).

Runs the paper's experiment (default rig, 24 s) with and without friction compensation
for every MuJoCo timestep ``dt`` (each a whole divisor of the 1 ms controller period) and
every number of hydraulic sub-steps, and compares the tracking metrics of joint 1
(RMS and max |q1 - q_d1| over the run and per phase) with

* the same run at dt / 2 (the "halving" criterion: RMS changes by less than 1 %), and
* the converged reference: the smallest dt with the most sub-steps.

It then picks the largest dt (the fewest sub-steps that pay, at that dt) at which, for
both modes, the RMS and the max error change by less than ``--tol`` (1 %) when dt is
halved and lie within ``--tol`` of the reference. The table and the choice are written
as JSON (``--out``) and as the Markdown of docs/timestep.md (``--markdown``).

    python scripts/convergence.py --out convergence.json --markdown docs/timestep.md
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import sys
import time
from concurrent.futures import ProcessPoolExecutor

DTS = (1e-3, 5e-4, 2.5e-4, 1.25e-4, 6.25e-5)
SUBSTEPS = (1, 2, 4)
MODES = (("compensation", True), ("no compensation", False))
PHASES = ("motion", "hold", "return", "rest")


def run_case(dt: float, nsub: int, compensate: bool, duration: float) -> dict:
    """One run; the metrics of joint 1 (a pure function of its arguments)."""
    from hydrocascade.config import load_config
    from hydrocascade.sim import Simulation

    cfg = load_config(None, [f"simulation.timestep={dt!r}", f"simulation.hydraulic_substeps={nsub}",
                             f"controller.friction_compensation={str(compensate).lower()}",
                             f"simulation.duration={duration!r}"])
    w0 = time.perf_counter()
    res = Simulation(cfg).run(pipeline=False)
    wall = time.perf_counter() - w0
    j = res.metrics["joints"][res.joint_names[0]]
    out = {"dt": dt, "substeps": nsub, "compensation": compensate, "status": res.status,
           "reason": res.reason, "wall_s": wall, "rms": j["rms_error"], "max": j["max_abs_error"],
           "phases": {p: {"rms": v["rms_error"], "max": v["max_abs_error"]}
                      for p, v in j["phases"].items()}}
    return out


def _rel(a: float, b: float) -> float:
    return abs(a - b) / abs(b) if b else float("inf")


def analyse(rows: list[dict], tol: float) -> dict:
    """Halving changes, distance to the reference, and the choice."""
    by = {(r["dt"], r["substeps"], r["compensation"]): r for r in rows}
    dts = sorted({r["dt"] for r in rows}, reverse=True)
    subs = sorted({r["substeps"] for r in rows})
    ref_key = (min(dts), max(subs))
    for r in rows:
        ref = by[(ref_key[0], ref_key[1], r["compensation"])]
        half = by.get((r["dt"] / 2, r["substeps"], r["compensation"]))
        r["ref_rms_rel"] = _rel(r["rms"], ref["rms"])
        r["ref_max_rel"] = _rel(r["max"], ref["max"])
        r["ref_phase_rms_rel"] = {p: _rel(v["rms"], ref["phases"][p]["rms"])
                                  for p, v in r["phases"].items() if p in ref["phases"]}
        r["half_rms_rel"] = _rel(r["rms"], half["rms"]) if half else None
        r["half_max_rel"] = _rel(r["max"], half["max"]) if half else None

    def ok(dt, nsub):
        for _m, comp in MODES:
            r = by.get((dt, nsub, comp))
            if r is None or r["status"] != "ok" or r["half_rms_rel"] is None:
                return False
            if max(r["half_rms_rel"], r["half_max_rel"], r["ref_rms_rel"],
                   r["ref_max_rel"]) >= tol:
                return False
        return True

    choice = None
    for dt in dts:  # largest first; at a dt the fewest sub-steps that pass
        for nsub in subs:
            if ok(dt, nsub):
                choice = {"timestep": dt, "hydraulic_substeps": nsub}
                break
        if choice:
            break
    return {"reference": {"timestep": ref_key[0], "hydraulic_substeps": ref_key[1]},
            "tolerance": tol, "choice": choice}


def markdown(rows: list[dict], result: dict, meta: dict) -> str:
    ref = result["reference"]
    ch = result["choice"]
    pct = f"{100 * result['tolerance']:g} %"
    L = ["# Timestep: the convergence study", "",
         "The MuJoCo timestep `simulation.timestep` (with `simulation.hydraulic_substeps`, the",
         "pressure/spool/bristle sub-steps per MuJoCo step) is chosen by a convergence study of",
         "the paper's experiment on the default rig (24 s, joint 1 from 0.43 to 0.69 rad and",
         "back, with and without friction compensation). The controller runs at 1 kHz, so",
         "every timestep divides 1 ms. Regenerate this page with",
         "", "    python scripts/convergence.py --out convergence.json --markdown docs/timestep.md",
         "", "Criterion: the largest timestep at which, for both modes, the RMS and the maximum of",
         f"|q1 - q_d1| over the run change by less than {pct} when dt is halved, and lie within",
         f"{pct} of the converged values (the reference: dt = {ref['timestep']:g} s with "
         f"{ref['hydraulic_substeps']} sub-steps); at that dt the fewest sub-steps that pass.",
         "", "## Result", ""]
    if ch:
        L += [f"**Chosen: `simulation.timestep = {ch['timestep']:g}` s, "
              f"`simulation.hydraulic_substeps = {ch['hydraulic_substeps']}`** "
              "(the default in `hydrocascade/config.py`).", ""]
    else:
        L += ["No timestep of the study met the criterion.", ""]
    L += ["## Table", "",
          "RMS and max of |q1 - q_d1| (rad) over the run; `d half`: relative change when dt is "
          "halved (same sub-steps); `d ref`: relative distance to the reference; wall: seconds "
          "for the 24 s run without logs (one core, other work on the machine).", ""]
    for mode, comp in MODES:
        L += [f"### {mode}", "",
              "| dt (s) | sub | RMS (rad) | d half | d ref | max (rad) | d half | d ref "
              "| wall (s) |",
              "|---:|---:|---:|---:|---:|---:|---:|---:|---:|"]
        for r in sorted((r for r in rows if r["compensation"] == comp),
                        key=lambda r: (-r["dt"], r["substeps"])):
            def f(x):
                return "-" if x is None else f"{100 * x:.3f} %"
            if r["status"] != "ok":
                L.append(f"| {r['dt']:g} | {r['substeps']} | {r['status']}: {r['reason']} |"
                         " | | | | | |")
                continue
            L.append(f"| {r['dt']:g} | {r['substeps']} | {r['rms']:.6e} | {f(r['half_rms_rel'])} | "
                     f"{f(r['ref_rms_rel'])} | {r['max']:.6e} | {f(r['half_max_rel'])} | "
                     f"{f(r['ref_max_rel'])} | {r['wall_s']:.2f} |")
        L.append("")
        L += [f"Per phase ({mode}): RMS (rad) and its distance to the reference.", "",
              "| dt (s) | sub | " + " | ".join(f"{p} RMS | d ref" for p in PHASES) + " |",
              "|---:|---:|" + "---:|---:|" * len(PHASES)]
        for r in sorted((r for r in rows if r["compensation"] == comp and r["status"] == "ok"),
                        key=lambda r: (-r["dt"], r["substeps"])):
            cells = []
            for p in PHASES:
                if p in r["phases"]:
                    cells.append(f"{r['phases'][p]['rms']:.4e} | "
                                 f"{100 * r['ref_phase_rms_rel'][p]:.2f} %")
                else:
                    cells.append("- | -")
            L.append(f"| {r['dt']:g} | {r['substeps']} | " + " | ".join(cells) + " |")
        L.append("")
    L += ["## Machine", "", f"{meta['machine']}; hydrocascade {meta['version']}, "
          f"MuJoCo {meta['mujoco']}; {meta['when']}.", ""]
    return "\n".join(L)


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--out", default="convergence.json", help="JSON results")
    p.add_argument("--markdown", help="write the Markdown report here (docs/timestep.md)")
    p.add_argument("--tol", type=float, default=0.01, help="relative tolerance (0.01 = 1 %%)")
    p.add_argument("--duration", type=float, default=24.0)
    p.add_argument("--jobs", type=int, default=os.cpu_count() or 1)
    p.add_argument("--dts", type=float, nargs="*", default=list(DTS))
    p.add_argument("--substeps", type=int, nargs="*", default=list(SUBSTEPS))
    a = p.parse_args(argv)
    cases = [(dt, n, comp, a.duration) for dt in a.dts for n in a.substeps for _m, comp in MODES]
    import multiprocessing as mp

    with ProcessPoolExecutor(a.jobs, mp_context=mp.get_context("spawn")) as ex:
        rows = list(ex.map(run_case, *zip(*cases, strict=True)))
    result = analyse(rows, a.tol)
    import mujoco

    import hydrocascade
    meta = {"machine": f"{platform.processor() or platform.machine()}, {os.cpu_count()} cores, "
                       f"Python {platform.python_version()}",
            "version": hydrocascade.__version__, "mujoco": mujoco.__version__,
            "when": time.strftime("%Y-%m-%d %H:%M UTC", time.gmtime())}
    with open(a.out, "w", encoding="utf-8") as f:
        json.dump({"rows": rows, **result, "meta": meta}, f, indent=2)
    if a.markdown:
        with open(a.markdown, "w", encoding="utf-8") as f:
            f.write(markdown(rows, result, meta))
    for r in sorted(rows, key=lambda r: (not r["compensation"], -r["dt"], r["substeps"])):
        hr = "-" if r["half_rms_rel"] is None else f"{100 * r['half_rms_rel']:.3f}%"
        print(f"{'comp' if r['compensation'] else 'nocomp'} dt={r['dt']:<9g} sub={r['substeps']} "
              f"rms={r['rms']:.6e} max={r['max']:.6e} dhalf={hr} "
              f"dref={100 * r['ref_rms_rel']:.3f}% {r['status']} {r['wall_s']:.2f}s")
    print("choice:", result["choice"])
    return 0


if __name__ == "__main__":
    sys.exit(main())
