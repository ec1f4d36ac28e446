#!/usr/bin/env python
"""Timestep convergence study of the paper experiment (docs/timestep.md).

Runs the paper's experiment (default rig, 24 s) with and without friction compensation
for every MuJoCo timestep ``dt`` (each a whole divisor of the 1 ms controller period) and
every number of hydraulic sub-steps, with the coupling of ``--coupling`` (default: the
second-order one), and compares the tracking metrics of joint 1 (RMS and max
|q1 - q_d1|, over the run and in each phase) with

* the same run at dt / 2 (the "halving" criterion), and
* the converged reference: the same closed loop as one ODE solved by ``solve_ivp``
  (``scripts/ivp_reference.py``, rtol 1e-8), cross-checked (``--fine-check``) by a
  fixed-step run of the first-order coupling far below the grid (dt = 3.9 us, 4
  sub-steps).

It then picks the largest dt (the fewest sub-steps that pass, at that dt) at which the
RMS and the max error, over the run and in every phase, change by less than ``--tol``
(1 %) when dt is halved and lie within ``--tol`` of the reference: for both modes
(``choice``) and for each alone. A few runs of the first-order coupling at its former
choices (``COMPARE``) are listed beside. The table and the choices are written as JSON
(``--out``) and as Markdown (``--markdown``; into the markers of docs/timestep.md).

    python scripts/convergence.py --fine-check --out docs/convergence.json \
        --markdown docs/timestep.md
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import sys
import time
from concurrent.futures import ProcessPoolExecutor

# five timesteps from 1 ms (the controller period), each half the last
DTS = (1e-3, 5e-4, 2.5e-4, 1.25e-4, 6.25e-5)
SUBSTEPS = (1, 2, 4, 8, 16)
# the first-order coupling at its former defaults (dt, sub-steps), for comparison
COMPARE = ((1.25e-4, 1), (5e-4, 16))
MODES = (("compensation", True), ("no compensation", False))
PHASES = ("motion", "hold", "return", "rest")


def run_case(dt: float, nsub: int, compensate: bool, duration: float,
             coupling: str = "second_order") -> dict:
    """One run; the metrics of joint 1 (a pure function of its arguments)."""
    from hydrocascade.config import load_config
    from hydrocascade.sim import Simulation

    cfg = load_config(None, [f"controller.friction_compensation={str(compensate).lower()}",
                             f"simulation.duration={duration!r}",
                             f"simulation.coupling='{coupling}'"])
    # set directly: the fine reference lies below the configuration's 10 us bound
    cfg.simulation.timestep, cfg.simulation.hydraulic_substeps = dt, nsub
    w0 = time.perf_counter()
    res = Simulation(cfg).run(pipeline=False)
    wall = time.perf_counter() - w0
    j = res.metrics["joints"][res.joint_names[0]]
    out = {"dt": dt, "substeps": nsub, "compensation": compensate, "coupling": coupling,
           "status": res.status,
           "reason": res.reason, "wall_s": wall, "rms": j["rms_error"], "max": j["max_abs_error"],
           "phases": {p: {"rms": v["rms_error"], "max": v["max_abs_error"]}
                      for p, v in j["phases"].items()}}
    return out


FINE = (3.90625e-6, 4)  # dt = 1 ms / 256, h ~ 1 us: the fixed-step cross-check (first order)


def ivp_case(compensate: bool, duration: float, rtol: float) -> dict:
    """The closed loop as one ODE with solve_ivp (scripts/ivp_reference.py)."""
    sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
    import ivp_reference

    from hydrocascade.config import load_config

    cfg = load_config(None, [f"controller.friction_compensation={str(compensate).lower()}",
                             f"simulation.duration={duration!r}"])
    r = ivp_reference.simulate(cfg, rtol=rtol)
    return {"compensation": compensate, "method": f"solve_ivp {r['method']} rtol={rtol:g}",
            "rms": r["rms"], "max": r["max"], "phases": r["phases"], "wall_s": r["wall_s"]}


def _rel(a: float, b: float) -> float:
    return abs(a - b) / abs(b) if b else float("inf")


def _dist(r: dict, ref: dict) -> dict:
    """Relative distances of run r's metrics to ref's: the run's RMS and max, and per phase."""
    d = {"rms": _rel(r["rms"], ref["rms"]), "max": _rel(r["max"], ref["max"])}
    for p, v in r["phases"].items():
        if p in ref["phases"]:
            d[f"{p} rms"] = _rel(v["rms"], ref["phases"][p]["rms"])
            d[f"{p} max"] = _rel(v["max"], ref["phases"][p]["max"])
    return d


def _worst(d: dict | None) -> tuple[float | None, str]:
    """The largest of a run's distances and which metric it is."""
    if not d:
        return None, ""
    k = max(d, key=d.get)
    return d[k], k


def analyse(rows: list[dict], tol: float, refs: dict, coupling: str = "second_order") -> dict:
    """Halving changes, distances to the reference (``refs``: compensation -> run), choices.

    Every metric counts: the RMS and the max over the run and in every phase. ``choice``:
    the largest dt (at it the fewest sub-steps) of ``coupling``'s rows that passes in both
    modes; ``choice_by_mode``: the same for each mode alone.
    """
    main = [r for r in rows if r.get("coupling", "first_order") == coupling]
    by = {(r["dt"], r["substeps"], r["compensation"]): r for r in main}
    dts = sorted({r["dt"] for r in main}, reverse=True)
    subs = sorted({r["substeps"] for r in main})
    for r in rows:
        ref = refs[r["compensation"]]
        r["ref"] = _dist(r, ref)
        r["ref_rms_rel"], r["ref_max_rel"] = r["ref"]["rms"], r["ref"]["max"]
        r["ref_phase_rms_rel"] = {p: r["ref"][f"{p} rms"] for p in r["phases"]
                                  if f"{p} rms" in r["ref"]}
        half = by.get((r["dt"] / 2, r["substeps"], r["compensation"])) if r in main else None
        r["half"] = _dist(r, half) if half else None
        r["half_rms_rel"] = r["half"]["rms"] if half else None
        r["half_max_rel"] = r["half"]["max"] if half else None
        r["worst_half"], r["worst_half_metric"] = _worst(r["half"])
        r["worst_ref"], r["worst_ref_metric"] = _worst(r["ref"])

    def ok(dt, nsub, modes):
        for comp in modes:
            r = by.get((dt, nsub, comp))
            if r is None or r["status"] != "ok" or r["half"] is None:
                return False
            if max(r["worst_half"], r["worst_ref"]) >= tol:
                return False
        return True

    def choose(modes):
        for dt in dts:  # largest first; at a dt the fewest sub-steps that pass
            for nsub in subs:
                if ok(dt, nsub, modes):
                    return {"timestep": dt, "hydraulic_substeps": nsub}
        return None

    return {"reference": {("compensation" if c else "no compensation"): refs[c] for c in refs},
            "tolerance": tol, "coupling": coupling, "choice": choose([c for _m, c in MODES]),
            "choice_by_mode": {m: choose([c]) for m, c in MODES}}


def _pct(x: float | None, digits: int = 3) -> str:
    return "-" if x is None else f"{100 * x:.{digits}f} %"


def _at_default(rows: list[dict], result: dict, default: dict) -> list[str]:
    """The run at the default step against both references, over the run and per phase."""
    L = []
    checks = result.get("cross_check", {})
    for mode, comp in MODES:
        r = next((r for r in rows if r["compensation"] == comp
                  and r.get("coupling") == result["coupling"]
                  and r["dt"] == default["timestep"]
                  and r["substeps"] == default["hydraulic_substeps"]), None)
        if r is None:
            continue
        fine = checks.get(mode)
        L += [f"### {mode}", "",
              "| | RMS (rad) | d solve_ivp | d 3.9 us | max (rad) | d solve_ivp | d 3.9 us |",
              "|---|---:|---:|---:|---:|---:|---:|"]
        dfine = _dist(r, fine) if fine else {}
        for label, key, src in [("whole run", "", r)] + [(p, p, r["phases"][p]) for p in PHASES
                                                       if p in r["phases"]]:
            k_r, k_m = (f"{key} rms", f"{key} max") if key else ("rms", "max")
            L.append(f"| {label} | {src['rms']:.6e} | {_pct(r['ref'].get(k_r))} | "
                     f"{_pct(dfine.get(k_r))} | {src['max']:.6e} | {_pct(r['ref'].get(k_m))} | "
                     f"{_pct(dfine.get(k_m))} |")
        L.append("")
    return L


def markdown(rows: list[dict], result: dict, meta: dict) -> str:
    refs = result["reference"]
    ch = result["choice"]
    pct = f"{100 * result['tolerance']:g} %"
    coupling = result.get("coupling", "second_order")

    def c(x):
        return "none" if not x else (f"dt = {x['timestep']:g} s with {x['hydraulic_substeps']} "
                                     "sub-steps")
    L = ["# Timestep: the convergence study", "",
         "Regenerate with", "",
         "    python scripts/convergence.py --fine-check --out docs/convergence.json \\",
         "        --markdown docs/timestep.md",
         "", f"Criterion: the RMS and the maximum of |q1 - q_d1|, over the run and in every "
         f"phase, change by less than {pct} when dt is halved and lie within {pct} of the "
         "converged values.", "",
         f"## Choices (computed, the {coupling.replace('_', '-')} coupling)", "",
         f"* both modes: **{c(ch)}**",
         *[f"* {m} alone: {c(v)}" for m, v in result["choice_by_mode"].items()], "",
         "## References", "",
         "| mode | reference | RMS (rad) | max (rad) | wall (s) |", "|---|---|---:|---:|---:|"]
    for mode, r in refs.items():
        L.append(f"| {mode} | {r['method']} | {r['rms']:.6e} | {r['max']:.6e} | "
                 f"{r['wall_s']:.1f} |")
    for mode, r in result.get("cross_check", {}).items():
        L.append(f"| {mode} | {r['method']} | {r['rms']:.6e} | {r['max']:.6e} | "
                 f"{r['wall_s']:.1f} |")
    L.append("")
    default = meta.get("default")
    if default:
        L += [f"## At the default (dt = {default['timestep']:g} s, "
              f"{default['hydraulic_substeps']} sub-steps)", "",
              "|q1 - q_d1| over the run and in each phase; `d solve_ivp`, `d 3.9 us`: relative "
              "distance to the two references.", ""]
        L += _at_default(rows, result, default)
    L += ["## Table", "",
          "RMS and max of |q1 - q_d1| (rad) over the run; `d half`: relative change when dt is "
          "halved (same sub-steps); `d ref`: relative distance to the solve_ivp reference; "
          "`worst`: the largest of these over the run's and every phase's RMS and max; wall: "
          "seconds for the 24 s run without logs (one core, other work on the machine).", ""]
    for mode, comp in MODES:
        L += [f"### {mode}", "",
              "| dt (s) | sub | RMS (rad) | d half | d ref | max (rad) | d half | d ref "
              "| worst d half | worst d ref | wall (s) |",
              "|---:|---:|---:|---:|---:|---:|---:|---:|---|---|---:|"]
        grid = [r for r in rows if r["compensation"] == comp and r.get("coupling") == coupling]
        for r in sorted(grid, key=lambda r: (-r["dt"], r["substeps"])):
            if r["status"] != "ok":
                L.append(f"| {r['dt']:g} | {r['substeps']} | {r['status']}: {r['reason']} |"
                         " | | | | | | | |")
                continue
            wh = (f"{_pct(r['worst_half'])} ({r['worst_half_metric']})"
                  if r["worst_half"] is not None else "-")
            L.append(f"| {r['dt']:g} | {r['substeps']} | {r['rms']:.6e} | "
                     f"{_pct(r['half_rms_rel'])} | {_pct(r['ref_rms_rel'])} | {r['max']:.6e} | "
                     f"{_pct(r['half_max_rel'])} | {_pct(r['ref_max_rel'])} | {wh} | "
                     f"{_pct(r['worst_ref'])} ({r['worst_ref_metric']}) | {r['wall_s']:.2f} |")
        L.append("")
        L += [f"Per phase ({mode}): RMS (rad) and its distance to the reference.", "",
              "| dt (s) | sub | " + " | ".join(f"{p} RMS | d ref" for p in PHASES) + " |",
              "|---:|---:|" + "---:|---:|" * len(PHASES)]
        for r in sorted((r for r in grid if r["status"] == "ok"),
                        key=lambda r: (-r["dt"], r["substeps"])):
            cells = []
            for p in PHASES:
                if p in r["phases"]:
                    cells.append(f"{r['phases'][p]['rms']:.4e} | "
                                 f"{_pct(r['ref_phase_rms_rel'][p], 2)}")
                else:
                    cells.append("- | -")
            L.append(f"| {r['dt']:g} | {r['substeps']} | " + " | ".join(cells) + " |")
        L.append("")
    others = [r for r in rows if r.get("coupling") != coupling]
    if others:
        L += ["## The first-order coupling at its former choices", "",
              "| mode | dt (s) | sub | RMS (rad) | d ref | max (rad) | d ref | worst d ref "
              "| wall (s) |", "|---|---:|---:|---:|---:|---:|---:|---|---:|"]
        for r in sorted(others, key=lambda r: (not r["compensation"], -r["dt"])):
            mode = "compensation" if r["compensation"] else "no compensation"
            L.append(f"| {mode} | {r['dt']:g} | {r['substeps']} | {r['rms']:.6e} | "
                     f"{_pct(r['ref_rms_rel'])} | {r['max']:.6e} | {_pct(r['ref_max_rel'])} | "
                     f"{_pct(r['worst_ref'])} ({r['worst_ref_metric']}) | {r['wall_s']:.2f} |")
        L.append("")
    L += ["## Machine", "", f"{meta['machine']}; hydrocascade {meta['version']}, "
          f"MuJoCo {meta['mujoco']}; {meta['when']}"
          + (f"; the whole study took {meta['study_wall_s']:.0f} s with {meta['jobs']} workers"
             if meta.get("study_wall_s") else "") + ".", ""]
    return "\n".join(L)


BEGIN, END = "<!-- convergence:begin -->", "<!-- convergence:end -->"


def write_markdown(path: str, text: str) -> None:
    """Write the report; into an existing page only between its BEGIN and END markers."""
    try:
        with open(path, encoding="utf-8") as f:
            page = f.read()
    except FileNotFoundError:
        page = ""
    if BEGIN in page and END in page:
        head, rest = page.split(BEGIN, 1)
        _old, tail = rest.split(END, 1)
        body = text[text.index("## Choices"):] if "## Choices" in text else text
        page = f"{head}{BEGIN}\n{body.strip()}\n{END}{tail}"
    else:
        page = text
    with open(path, "w", encoding="utf-8") as f:
        f.write(page)


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--out", default="convergence.json", help="JSON results")
    p.add_argument("--markdown", help="write the Markdown report here (docs/timestep.md)")
    p.add_argument("--tol", type=float, default=0.01, help="relative tolerance (0.01 = 1 %%)")
    p.add_argument("--duration", type=float, default=24.0)
    p.add_argument("--jobs", type=int, default=os.cpu_count() or 1)
    p.add_argument("--dts", type=float, nargs="*", default=list(DTS))
    p.add_argument("--substeps", type=int, nargs="*", default=list(SUBSTEPS))
    p.add_argument("--coupling", default="second_order", choices=["second_order", "first_order"],
                   help="the coupling of the grid (simulation.coupling)")
    p.add_argument("--ivp-rtol", type=float, default=1e-8, help="the reference's tolerance")
    p.add_argument("--fine-check", action="store_true",
                   help=f"cross-check the reference with a fixed-step run at dt = {FINE[0]:g} s, "
                        f"{FINE[1]} sub-steps (about 30 s a mode)")
    p.add_argument("--rows-from", help="reuse the runs of an earlier JSON (new references only)")
    p.add_argument("--report-only", action="store_true",
                   help="rewrite --markdown from the JSON in --out (no runs)")
    a = p.parse_args(argv)
    if a.report_only:
        with open(a.out, encoding="utf-8") as f:
            d = json.load(f)
        write_markdown(a.markdown, markdown(d["rows"], d, d["meta"]))
        return 0
    cases = [(dt, n, comp, a.duration, a.coupling) for dt in a.dts for n in a.substeps
             for _m, comp in MODES]
    if a.coupling != "first_order":
        cases += [(dt, n, comp, a.duration, "first_order") for dt, n in COMPARE
                  for _m, comp in MODES]
    import multiprocessing as mp

    w0 = time.perf_counter()
    ctx = mp.get_context("spawn")
    with ProcessPoolExecutor(a.jobs, mp_context=ctx) as ex:
        ivps = {comp: ex.submit(ivp_case, comp, a.duration, a.ivp_rtol) for _m, comp in MODES}
        fine = {comp: ex.submit(run_case, FINE[0], FINE[1], comp, a.duration, "first_order")
                for _m, comp in MODES} if a.fine_check else {}
        if a.rows_from:
            with open(a.rows_from, encoding="utf-8") as f:
                rows = [r for r in json.load(f)["rows"]
                        if (r["dt"], r["substeps"], r.get("coupling", "first_order")) in
                        {(c[0], c[1], c[4]) for c in cases}]
        else:
            rows = list(ex.map(run_case, *zip(*cases, strict=True)))
        refs = {comp: f.result() for comp, f in ivps.items()}
        checks = {comp: f.result() for comp, f in fine.items()}
    study_wall = time.perf_counter() - w0
    result = analyse(rows, a.tol, refs, a.coupling)
    result["cross_check"] = {}
    for comp, r in checks.items():
        mode = "compensation" if comp else "no compensation"
        r["method"] = f"fixed step dt = {r['dt']:g} s, {r['substeps']} sub-steps"
        r["rms_rel_to_reference"] = _rel(r["rms"], refs[comp]["rms"])
        r["max_rel_to_reference"] = _rel(r["max"], refs[comp]["max"])
        result["cross_check"][mode] = r
    import mujoco

    import hydrocascade
    from hydrocascade.config import load_config

    sim_default = load_config().simulation
    meta = {"machine": f"{platform.processor() or platform.machine()}, {os.cpu_count()} cores, "
                       f"Python {platform.python_version()}",
            "version": hydrocascade.__version__, "mujoco": mujoco.__version__,
            "when": time.strftime("%Y-%m-%d %H:%M UTC", time.gmtime()),
            "default": {"timestep": sim_default.timestep,
                        "hydraulic_substeps": sim_default.hydraulic_substeps,
                        "coupling": sim_default.coupling},
            "study_wall_s": study_wall, "jobs": a.jobs}
    with open(a.out, "w", encoding="utf-8") as f:
        json.dump({"rows": rows, **result, "meta": meta}, f, indent=2)
    if a.markdown:
        write_markdown(a.markdown, markdown(rows, result, meta))
    for r in sorted(rows, key=lambda r: (r["coupling"], not r["compensation"], -r["dt"],
                                         r["substeps"])):
        wh = "-" if r["worst_half"] is None else f"{100 * r['worst_half']:.3f}%"
        print(f"{r['coupling']} {'comp' if r['compensation'] else 'nocomp'} dt={r['dt']:<9g} "
              f"sub={r['substeps']} rms={r['rms']:.6e} max={r['max']:.6e} worst dhalf={wh} "
              f"worst dref={100 * r['worst_ref']:.3f}% {r['status']} {r['wall_s']:.2f}s")
    print("choice:", result["choice"], "by mode:", result["choice_by_mode"],
          f"({study_wall:.0f} s)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
