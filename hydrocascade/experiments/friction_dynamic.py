"""``hydrocascade experiment friction-dynamic``: presliding excursions, sigma0 and sigma1.

The presliding experiment of Canudas de Wit and Lischinsky (1997) on the
simulated rig: small sinusoidal excursions of cylinder 1 about its start
stroke (``trajectory.kind = "cylinder_sine"``, closed loop, no friction
compensation), small enough that the friction stays below break-away. In
Dupont's elastic range (|z| <= z_ba = 0.5 F_c / sigma0 = 110 um on the rig)
the bristles follow the piston, z = y - y_c, so

    f_f = sigma0 (y - y_c) + (sigma1 + sigma2) ydot    (sigma1, sigma2 of sign(ydot))

and a linear regression of the measured friction force (chamber pressures and
the arm's model, :mod:`hydrocascade.identification`) on the encoder's
displacement and velocity gives sigma0 (the presliding stiffness, the slope of
force against displacement) and the damping c = sigma1 + sigma2 per direction,
hence sigma1 = c - sigma2 (sigma2 from the static map; here the rig's values,
which ``friction-map`` recovers within about 1 %).

Runs (each an ordinary run directory ``OUT/runs/<name>/``): an amplitude sweep
at 1 Hz, from well inside presliding to beyond break-away (where the Dupont
band makes the response nonlinear), and a frequency sweep at 50 um. Each
run's estimates, their standard errors (autocorrelation-corrected), the truth
and the errors; the regression of the *true* friction on the true stroke
(what a perfect force measurement would give); the estimate without the
half-step alignment of the pressures (the timing sensitivity that decides
sigma1); and the diagnostics of why it fails: time the spool spends in the
valve's dead zone, the leakage flow against the piston flow, the encoder's
resolution against the excursion. The combined sigma0 and sigma1 are the
inverse-variance means over the runs the experimenter would accept as
presliding (peak |f_f| below half the smaller Coulomb force). Written:
``friction_dynamic.json``, ``friction_dynamic.md`` and ``friction_dynamic.png``
(force against displacement, per run).
"""

from __future__ import annotations

import json
import math
import sys
import time
from pathlib import Path

import numpy as np

from ..config import Config, ConfigError, load_config, load_config_text, to_toml
from ..friction import breakaway_deflection
from ..runner import json_safe
from .friction_map import (
    check_out,
    check_overrides,
    default_out,
    pct,
    run_pool,
    sensors_label,
)

__all__ = ["run_friction_dynamic", "run_plan", "EXCURSIONS", "QUICK_EXCURSIONS"]

OUTPUT_FILES = ("friction_dynamic.json", "friction_dynamic.md", "friction_dynamic.png")
#: (reference amplitude [m], frequency [Hz]) of each excursion
EXCURSIONS = ((2e-5, 1.0), (5e-5, 1.0), (1e-4, 1.0), (2e-4, 1.0), (4e-4, 1.0),
              (5e-5, 0.5), (5e-5, 2.0), (5e-5, 5.0))
QUICK_EXCURSIONS = ((5e-5, 1.0), (4e-4, 1.0))
T_RAMP = 0.5  # s, envelope of the sine
T_SETTLE = 0.5  # s after the ramp before the analysis window


def run_name(k: int, amp: float, freq: float) -> str:
    return f"exc_{k:02d}_{amp * 1e6:.3g}um_{freq:g}Hz"


def run_plan(overrides: list[str], quick: bool = False,
             excursions=None) -> dict[str, dict]:
    check_overrides(overrides, "friction-dynamic")
    base = load_config(None, list(overrides))
    if not base.arm.elbow_locked:
        raise ConfigError("experiment friction-dynamic: needs arm.elbow_locked = true")
    exc = excursions if excursions is not None else (QUICK_EXCURSIONS if quick else EXCURSIONS)
    plan = {}
    for k, (amp, freq) in enumerate(exc):
        cycles = 3 if quick else 5
        window = max(cycles / freq, 2.0 if quick else 3.0)
        t0 = T_RAMP + T_SETTLE
        ov = list(overrides) + [
            "scenario=friction-dynamic", "trajectory.kind=cylinder_sine",
            f"trajectory.amplitude={amp!r}", f"trajectory.frequency={freq!r}",
            f"trajectory.t_ramp={T_RAMP!r}", f"simulation.duration={t0 + window + 0.01!r}"]
        if not any(o.split("=", 1)[0].strip() == "controller.friction_compensation"
                   for o in overrides):
            ov.append("controller.friction_compensation=false")
        plan[run_name(k, amp, freq)] = {"amplitude": amp, "frequency": freq,
                                        "window": (t0, t0 + window),
                                        "config": load_config(None, ov)}
    return plan


def _truth(cfg: Config) -> dict:
    p, m = cfg.friction.plus, cfg.friction.minus
    return {"sigma0": {"+": p.sigma0, "-": m.sigma0}, "sigma1": {"+": p.sigma1, "-": m.sigma1},
            "sigma2": {"+": p.sigma2, "-": m.sigma2},
            "z_ba": {"+": breakaway_deflection(p.breakaway_ratio, p.F_c, p.sigma0),
                     "-": breakaway_deflection(m.breakaway_ratio, m.F_c, m.sigma0)},
            "F_c": {"+": p.F_c, "-": m.F_c}}


def analyse_samples(s, cfg: Config, s_unaligned=None) -> dict:
    """The presliding regression of one run's samples, with truth and diagnostics."""
    from ..identification import fit_presliding

    tr = _truth(cfg)
    fit = fit_presliding(s.y, s.ydot, s.f_friction)
    s1p = fit["c_plus"] - tr["sigma2"]["+"]
    s1m = fit["c_minus"] - tr["sigma2"]["-"]
    rec = {"fit": fit,
           "sigma0": fit["k"], "sigma0_se": fit["k_se"],
           "sigma0_error_percent": pct(fit["k"], tr["sigma0"]["+"]),
           "sigma1": {"+": s1p, "-": s1m},
           "sigma1_se": {"+": fit["c_plus_se"], "-": fit["c_minus_se"]},
           "sigma1_error_percent": {"+": pct(s1p, tr["sigma1"]["+"]),
                                    "-": pct(s1m, tr["sigma1"]["-"])},
           "peak_friction": float(np.max(np.abs(s.f_friction - np.mean(s.f_friction)))),
           "excursion": float(0.5 * np.ptp(s.y))}
    if s.f_true is not None:
        # what a perfect force and stroke measurement would give (model limit)
        rec["true_force_fit"] = fit_presliding(s.y, s.ydot, s.f_true)
        rec["true_z_max"] = float(np.max(np.abs(s.z_true)))
        rec["in_presliding_truth"] = bool(rec["true_z_max"] <= min(tr["z_ba"].values()))
    if s_unaligned is not None:
        fu = fit_presliding(s_unaligned.y, s_unaligned.ydot, s_unaligned.f_friction)
        rec["unaligned"] = {"sigma0": fu["k"], "sigma1": {"+": fu["c_plus"] - tr["sigma2"]["+"],
                                                          "-": fu["c_minus"] - tr["sigma2"]["-"]}}
    return rec


def _worker(name: str, cfg_toml: str, out: str, force: bool, window) -> dict:
    from ..identification import friction_from_log
    from ..logs import load_run
    from ..runner import run_to_directory

    cfg = load_config_text(cfg_toml, source=f"{name} configuration")
    outcome = run_to_directory(cfg, Path(out), force=force, handle_signals=False)
    res = outcome.result
    rec = {"name": name, "status": res.status, "reason": res.reason, "t_end": res.t_end,
           "wall_time": res.wall_time, "directory": str(outcome.directory),
           "amplitude_reference": cfg.trajectory.amplitude,
           "frequency": cfg.trajectory.frequency}
    if res.status != "ok":
        return rec
    run = load_run(Path(out) / "run.mcap")
    t0, t1 = window
    s = friction_from_log(run, t_min=t0, t_max=t1)
    s0 = friction_from_log(run, t_min=t0, t_max=t1, pressure_lead=0.0)
    rec.update(analyse_samples(s, cfg, s0))
    # diagnostics: dead zone, leakage, encoder resolution
    sel = (run.time >= t0) & (run.time <= t1)
    cyl = run.topics["/cylinder/state"]
    rec["deadzone_fraction"] = float(np.mean(cyl["opening"][sel, 0] == 0.0))
    A_a = math.pi / 4 * cfg.cylinder.bore ** 2
    dp = cyl["p_a"][sel, 0] - cyl["p_b"][sel, 0]
    leak = cfg.cylinder.leakage * np.abs(dp) / A_a
    rec["leakage_speed_rms"] = float(np.sqrt(np.mean(leak ** 2)))
    rec["piston_speed_rms"] = float(np.sqrt(np.mean(s.ydot ** 2)))
    from ..trajectory import make_trajectory

    J = make_trajectory(cfg, 1).jbar_of_q(cfg.trajectory.q_start)
    counts = cfg.sensors.encoder_counts
    rec["encoder_stroke_resolution"] = 2 * math.pi / counts * J if counts else 0.0
    # decimated traces for the figure
    k = max(1, len(s.t) // 1500)
    rec["trace"] = {"y": (s.y[::k] - float(np.mean(s.y))).tolist(),
                    "f": s.f_friction[::k].tolist(),
                    "f_true": s.f_true[::k].tolist() if s.f_true is not None else None}
    return rec


def combine(results: list[dict], cfg: Config) -> dict:
    """Inverse-variance means over the runs accepted as presliding, with spread and errors."""
    tr = _truth(cfg)
    limit = 0.5 * min(tr["F_c"].values())
    acc = [r for r in results if r.get("peak_friction", math.inf) < limit]
    out: dict = {"acceptance": f"peak |f_f - mean| < {limit:g} N (half the smaller Coulomb "
                 "force from the static map)", "runs": [r["name"] for r in acc]}
    if not acc:
        out["error"] = "no run stayed in presliding"
        return out

    def wmean(vals, ses):
        v, e = np.asarray(vals, float), np.asarray(ses, float)
        ok = np.isfinite(v) & np.isfinite(e) & (e > 0)
        if not ok.any():
            return float(np.mean(v)), float("nan"), float(np.std(v))
        w = 1.0 / e[ok] ** 2
        m = float(np.sum(w * v[ok]) / np.sum(w))
        return m, float(1.0 / math.sqrt(np.sum(w))), float(np.std(v[ok]))

    m, se, sd = wmean([r["sigma0"] for r in acc], [r["sigma0_se"] for r in acc])
    out["sigma0"] = {"estimate": m, "stderr": se, "spread": sd, "true": tr["sigma0"]["+"],
                     "error_percent": pct(m, tr["sigma0"]["+"])}
    out["sigma1"] = {}
    for d in ("+", "-"):
        m, se, sd = wmean([r["sigma1"][d] for r in acc], [r["sigma1_se"][d] for r in acc])
        un = float(np.mean([r["unaligned"]["sigma1"][d] for r in acc if "unaligned" in r]))
        # the pressure/motion alignment is known to lie between 0 and half a physics step
        # (docs/identification.md): the estimates at both ends bound the systematic error
        out["sigma1"][d] = {"estimate": m, "stderr": se, "spread": sd, "true": tr["sigma1"][d],
                            "error_percent": pct(m, tr["sigma1"][d]),
                            "without_alignment": un,
                            "without_alignment_error_percent": pct(un, tr["sigma1"][d]),
                            "systematic_range": [min(m, un), max(m, un)]}
    return out


def markdown(doc: dict) -> str:
    lines = [f"# Presliding (friction-dynamic), sensors: {doc['sensors']}", "",
             "Regression f_f = sigma0 (y - y_c) + (sigma1 + sigma2) ydot per direction on the "
             "friction measured from the chamber pressures and the arm's model; sigma1 = c - "
             "sigma2 with the rig's sigma2.", "",
             "| run | ref. amplitude [um] | f [Hz] | excursion [um] | peak f_f [N] | true max z "
             "[um] | sigma0 [N/m] (err %) | sigma1+ [N s/m] (err %) | sigma1- [N s/m] (err %) "
             "| sigma1+ unaligned | dead zone % |",
             "|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|"]
    for r in doc["runs"]:
        if r["status"] != "ok":
            lines.append(f"| {r['name']} | {r['status']}: {r.get('reason')} |||||||||| |")
            continue
        lines.append(
            f"| {r['name']} | {r['amplitude_reference'] * 1e6:.3g} | {r['frequency']:g} | "
            f"{r['excursion'] * 1e6:.3g} | {r['peak_friction']:.3g} | "
            f"{r.get('true_z_max', float('nan')) * 1e6:.3g} | {r['sigma0']:.4g} "
            f"({r['sigma0_error_percent']:+.2f}) | {r['sigma1']['+']:.4g} "
            f"({r['sigma1_error_percent']['+']:+.0f}) | {r['sigma1']['-']:.4g} "
            f"({r['sigma1_error_percent']['-']:+.0f}) | {r['unaligned']['sigma1']['+']:.4g} | "
            f"{100 * r['deadzone_fraction']:.0f} |")
    c = doc["combined"]
    lines += ["", f"Combined over the runs accepted as presliding ({c['acceptance']}): "
              f"{', '.join(c['runs']) or 'none'}", ""]
    if "sigma0" in c:
        lines += ["| parameter | estimate | std. error | spread over runs | true | error % |",
                  "|---|---:|---:|---:|---:|---:|",
                  f"| sigma0 [N/m] | {c['sigma0']['estimate']:.5g} | {c['sigma0']['stderr']:.2g}"
                  f" | {c['sigma0']['spread']:.2g} | {c['sigma0']['true']:.4g} | "
                  f"{c['sigma0']['error_percent']:+.2f} |"]
        for d in ("+", "-"):
            e = c["sigma1"][d]
            lines.append(f"| sigma1 {d} [N s/m] | {e['estimate']:.4g} | {e['stderr']:.2g} | "
                         f"{e['spread']:.2g} | {e['true']:.4g} | {e['error_percent']:+.0f} "
                         f"(without the half-step alignment: {e['without_alignment']:.4g}, "
                         f"{e['without_alignment_error_percent']:+.0f}) |")
    w = doc["wall_time"]
    lines += ["", f"Wall time: {w['total']:.1f} s ({w['runs']:.1f} s for the runs, "
              f"{w['workers']} worker processes)."]
    return "\n".join(lines) + "\n"


def plot(doc: dict, path: Path) -> None:
    """friction_dynamic.png: :func:`figure` of ``doc``."""
    figure(doc).savefig(path, dpi=120)


def figure(doc: dict):
    """Force against displacement, one panel per run on its own scale.

    The excursions span 20x in stroke and force; on common axes the largest loop
    covers the small ones, so every run has its panel: the friction measured from the
    pressures and the arm's model, the true friction, the true sigma0 slope, and the
    run's estimates (marked when the run is not accepted as presliding).
    """
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    runs = [r for r in doc["runs"] if r["status"] == "ok"]
    failed = [r for r in doc["runs"] if r["status"] != "ok"]
    accepted = set(doc.get("combined", {}).get("runs", ()))
    s0 = doc["truth"]["sigma0"]["+"]
    n = max(len(runs), 1)
    ncols = min(n, 4)
    nrows = math.ceil(n / ncols)
    fig = Figure(figsize=(3.6 * ncols + 0.6, 3.3 * nrows + 0.9), layout="constrained")
    FigureCanvasAgg(fig)
    axes = fig.subplots(nrows, ncols, squeeze=False)
    for axi in axes.flat[len(runs):]:
        axi.set_visible(False)
    for axi, r in zip(axes.flat, runs, strict=False):
        y = np.asarray(r["trace"]["y"]) * 1e6
        if r["trace"].get("f_true") is not None:
            axi.plot(y, r["trace"]["f_true"], "-", color="tab:orange", lw=1.8, alpha=0.6,
                     label="true f_f (plant)")
        axi.plot(y, r["trace"]["f"], "-", color="tab:blue", lw=0.7,
                 label="measured f_f (pressures and model)")
        lim = 1.08 * max(float(np.max(np.abs(y))), 1e-3)
        yl = np.array([-lim, lim])
        axi.plot(yl, s0 * yl * 1e-6, "k--", lw=0.9, label="true sigma0 slope")
        axi.set_xlim(-lim, lim)
        axi.set_title(f"{r['amplitude_reference'] * 1e6:.3g} um, {r['frequency']:g} Hz: "
                      f"excursion {r['excursion'] * 1e6:.3g} um", fontsize=9)
        ok = r["name"] in accepted
        note = (f"sigma0 = {r['sigma0']:.4g} N/m ({r['sigma0_error_percent']:+.2f} %)\n"
                f"sigma1 = {r['sigma1']['+']:.3g} / {r['sigma1']['-']:.3g} N s/m\n"
                f"peak |f_f| {r['peak_friction']:.3g} N"
                + ("" if ok else "\nnot accepted as presliding"))
        axi.text(0.03, 0.97, note, transform=axi.transAxes, va="top", ha="left", fontsize=7,
                 color="k" if ok else "tab:red",
                 bbox={"boxstyle": "round", "fc": "white", "ec": "0.8", "alpha": 0.85})
        axi.grid(True, alpha=0.3)
        axi.tick_params(labelsize=8)
    for i, axi in enumerate(axes.flat[:len(runs)]):
        if i + ncols >= len(runs):  # nothing drawn below it
            axi.set_xlabel("stroke y - mean [um] (encoder)", fontsize=8)
    for axi in axes[:, 0]:
        axi.set_ylabel("friction force f_f [N]", fontsize=8)
    if runs:
        handles, labels = axes.flat[0].get_legend_handles_labels()
        fig.legend(handles, labels, loc="outside lower center", ncol=3, fontsize=8)
    title = ("Presliding: friction force against stroke, one run per panel (own scales); "
             f"accepted: peak |f_f| < {0.5 * min(doc['truth']['F_c'].values()):g} N")
    if failed:
        title += f"; not ok: {', '.join(r['name'] for r in failed)}"
    fig.suptitle(title, fontsize=10)
    return fig


def run_friction_dynamic(out: Path | None, overrides: list[str] | None = None,
                         force: bool = False, quick: bool = False, workers: int = 2,
                         excursions=None) -> int:
    """Every excursion, the regressions from the logs, the combined estimate; exit status."""
    from ..sim import Simulation

    overrides = list(overrides or [])
    plan = run_plan(overrides, quick, excursions)
    out = Path(out) if out is not None else default_out("friction-dynamic")
    check_out(out, list(plan), OUTPUT_FILES, force)
    for p in plan.values():
        Simulation(p["config"])
    cfg0 = next(iter(plan.values()))["config"]
    wall0 = time.perf_counter()
    print(f"experiment friction-dynamic: {len(plan)} presliding excursions of cylinder 1 "
          f"({'quick' if quick else 'full'}), {workers} worker processes -> {out}", flush=True)
    jobs = {name: (name, to_toml(p["config"]), str(out / "runs" / name), force, p["window"])
            for name, p in plan.items()}
    try:
        results = run_pool(_worker, jobs, workers, warm=[p["config"] for p in plan.values()])
    except KeyboardInterrupt:
        print("interrupted: the runs' logs were closed as 'interrupted'; nothing fitted",
              file=sys.stderr)
        return 130
    t_runs = time.perf_counter() - wall0
    runs = list(results.values())
    ok = [r for r in runs if r["status"] == "ok"]
    for r in runs:
        if r["status"] != "ok":
            print(f"  {r['name']}: {r['status']} ({r.get('reason')})", file=sys.stderr)
            continue
        print(f"  {r['name']}: sigma0 = {r['sigma0']:.5g} N/m ({r['sigma0_error_percent']:+.2f} "
              f"%), sigma1 = {r['sigma1']['+']:.4g} / {r['sigma1']['-']:.4g} N s/m, peak f_f = "
              f"{r['peak_friction']:.3g} N", flush=True)
    doc = {"experiment": "friction-dynamic", "overrides": overrides, "quick": quick,
           "sensors": sensors_label(cfg0), "truth": _truth(cfg0),
           "model": "f_f = sigma0 (y - y_c) + (sigma1 + sigma2) ydot in presliding",
           "units": {"sigma0": "N/m", "sigma1": "N s/m", "excursion": "m",
                     "peak_friction": "N"},
           "runs": runs, "combined": combine(ok, cfg0),
           "wall_time": {"runs": t_runs, "workers": workers}}
    plot(doc, out / "friction_dynamic.png")
    doc["wall_time"]["total"] = time.perf_counter() - wall0
    md = markdown(doc)
    (out / "friction_dynamic.md").write_text(md, encoding="utf-8")
    (out / "friction_dynamic.json").write_text(json.dumps(json_safe(doc), indent=2) + "\n",
                                               encoding="utf-8")
    print()
    print(md)
    print(f"wrote {out / 'friction_dynamic.json'}, friction_dynamic.md and "
          f"friction_dynamic.png in {doc['wall_time']['total']:.1f} s")
    return 3 if len(ok) < len(runs) else 0
