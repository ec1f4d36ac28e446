"""The linearised loop against the measured gain map, the spool lag, the free elbow, the
valve's describing function: every table and figure of docs/linearization.md.

    python studies/linear_gain_map.py --out docs/linearization      # about 5 min, 1 core

Reads docs/studies/gain_map.parquet (study (b) of docs/studies.md: 450 runs of the paper's
experiment over lambda x K_obs x K_D), linearises the loop of every cell about its rest
point (21 s, q = 0.43 rad; the exact equilibrium, the valve's open branch, the bristles
elastic, the mean of the friction sets) with and without the 5 ms spool lag, and writes

* ``cells.csv``: one row per cell, the measured residual and valve activity, the linear
  model's largest non-neutral |z| with and without the lag, the phase margin at the force
  loop's crossover, the valve chain's extra phase lag there, the predictions;
* ``summary.json``: the numbers the docs cite (agreement, classes, the lag, the elbow, the
  describing function against runs);
* ``prediction_lambda{20,40,80}.png``, ``spool_lag.png``, ``describing_function.png``.

It also runs a few simulations (24 s each, the gain map's step): the map's rerun without
the lag over K_obs, the cycles compared with the describing function, the free elbow.
Everything here, models and runs, is on the gain map's loop (``LOOP``: the first-order
coupling at 125 us with one hydraulic sub-step), not on the default one.
"""

from __future__ import annotations

import argparse
import csv
import json
import math
import time
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from hydrocascade import linearize as L  # noqa: E402
from hydrocascade.actuators import A_A, A_B, P_S  # noqa: E402
from hydrocascade.config import load_config  # noqa: E402
from hydrocascade.model import Dynamics  # noqa: E402
from hydrocascade.sim import Simulation  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
#: the loop every number of docs/linearization.md sections 4-8 comes from: the first-order
#: coupling at 125 us with one hydraulic sub-step, the loop the gain map was measured on
LOOP = ["simulation.coupling=first_order", "simulation.timestep=1.25e-4",
        "simulation.hydraulic_substeps=1"]
BASE = ["controller.friction_compensation=true", *LOOP]
T_REST = 21.0          # the rest phase (18-24 s): the residual is measured over 23-24 s
CONVERGED = 5e-4       # docs/studies.md: "not converged" above 0.5 mrad
VALVE_ACTIVE = 1.05    # V: the command's std above the ~1 V of alternating overlap edges
MARGINAL = 2e-3        # |z| - 1 below this: growth slower than T / 2e-3 = 0.5 s


def gains(lam, k_obs, k_d, extra=()):
    return load_config(overrides=BASE + [f"controller.gains.Lambda={lam:.17g}",
                                         f"controller.gains.K_obs={k_obs:.17g}",
                                         f"controller.gains.K_D={k_d:.17g}", *extra])


def model(cfg, lag=None, t=T_REST):
    return L.linearize(cfg, t, source="equilibrium", valve="open", friction="presliding",
                       direction="mean", spool_lag=lag)


def force_crossover(m):
    """Phase margin [deg] and frequency [Hz] at the highest-frequency gain crossover of the
    loop opened at the valve (the force loop; lower ones come from the integrators)."""
    mar = m.margins()[0]
    if not mar["phase_margins"]:
        return math.nan, math.nan
    pm, f = max(mar["phase_margins"], key=lambda x: x[1])
    return pm, f


def read_map():
    import pyarrow.parquet as pq

    t = pq.read_table(ROOT / "docs/studies/gain_map.parquet")
    cols = ["controller.gains.Lambda", "controller.gains.K_obs", "controller.gains.K_D",
            "residual.max_abs_error", "residual.valve_command_std", "status"]
    return {c: t.column(c).to_numpy(zero_copy_only=False) for c in cols}


def measure(cfg, t0=22.0, joint=0):
    """Frequency [Hz] and half peak-to-peak [rad] of q - q_d over t >= t0, the valve
    command's std [V]."""
    res = Simulation(cfg).run(keep_history=True)
    h = res.history
    m = h["time"] >= t0
    e = h["/arm/state"]["q_error"][m, joint]
    u = h["/cylinder/state"]["valve_command"][m, joint]
    v = h["/cylinder/state"]["ydot"][m, joint]
    dt = h["time"][1] - h["time"][0]
    ee = e - e.mean()
    spec = np.abs(np.fft.rfft(ee * np.hanning(ee.size)))
    fr = np.fft.rfftfreq(ee.size, dt)
    return {"frequency_hz": float(fr[1 + np.argmax(spec[1:])]),
            "amplitude": float(0.5 * (e.max() - e.min())), "max_abs_error": float(
                np.abs(e).max()), "valve_command_std": float(u.std()),
            "piston_speed_max": float(np.abs(v).max())}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", default="docs/linearization", help="output directory")
    args = ap.parse_args(argv)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    t_start = time.perf_counter()
    summary: dict = {}

    # ---------------------------------------------------------------- the valve's DF
    ref = model(gains(40.0, 0.01, 300.0))
    table = L.describing_function_table(ref, L.DF_AMPLITUDES, L.DF_FREQUENCIES)
    excess = L.phase_excess(table)
    thresholds = {}
    for f in (20.0, 40.0):  # the largest demanded opening that leaves the valve closed
        w, a = 2 * math.pi * f, 1e-5
        while a < 1.0 and L.valve_describing_function(ref, a, w) == 0.0:
            a *= 1.02
        thresholds[f"{f:g}_hz"] = a / 1.02
    summary["describing_function"] = {
        "closed_below": thresholds,
        "phase_excess_deg": {f"{f:g}_hz": float(np.interp(np.log(f), np.log(
            L.DF_FREQUENCIES), excess)) for f in (20, 35, 40, 45, 50)}}

    # ---------------------------------------------------------------- every cell
    d = read_map()
    rows = []
    for i in range(len(d["status"])):
        lam, k_obs, k_d = (float(d[k][i]) for k in ("controller.gains.Lambda",
                                                    "controller.gains.K_obs",
                                                    "controller.gains.K_D"))
        cfg = gains(lam, k_obs, k_d)
        m = model(cfg)
        pm, fc = force_crossover(m)
        rho0 = model(cfg, lag=0.0).decay_radius
        ex = float(np.interp(math.log(fc), np.log(L.DF_FREQUENCIES), excess)) if \
            math.isfinite(fc) else math.nan
        res, ustd = float(d["residual.max_abs_error"][i]), float(
            d["residual.valve_command_std"][i])
        rows.append({"Lambda": lam, "K_obs": k_obs, "K_D": k_d, "residual": res,
                     "valve_std": ustd, "converged": res < CONVERGED,
                     "valve_active": ustd > VALVE_ACTIVE, "radius": m.decay_radius,
                     "radius_no_lag": rho0, "pm_force_deg": pm, "f_force_hz": fc,
                     "dead_zone_phase_deg": ex})
    for r in rows:
        r["linear_cycle"] = r["radius"] > 1.0
        r["df_cycle"] = r["linear_cycle"] or (r["pm_force_deg"] < r["dead_zone_phase_deg"])
        r["marginal"] = abs(r["radius"] - 1.0) < MARGINAL and r["radius"] > 1.0
    with open(out / "cells.csv", "w", newline="", encoding="utf-8") as fh:
        w = csv.DictWriter(fh, fieldnames=list(rows[0]))
        w.writeheader()
        w.writerows(rows)

    def frac(pred, label, sel=None):
        sel = sel if sel is not None else [True] * len(rows)
        pairs = [(r[pred], r[label]) for r, s in zip(rows, sel, strict=True) if s]
        return sum(a == b for a, b in pairs), len(pairs)

    conv_label = [{**r, "not_converged": not r["converged"]} for r in rows]
    rows_nc = conv_label
    agree = {}
    for pred in ("linear_cycle", "df_cycle"):
        a1, n1 = sum(r[pred] == r["not_converged"] for r in rows_nc), len(rows)
        a2, n2 = frac(pred, "valve_active")
        agree[pred] = {"vs_not_converged": [a1, n1], "vs_valve_active": [a2, n2]}
        for lam in (20.0, 40.0, 80.0):
            sel = [r["Lambda"] == lam for r in rows]
            agree[pred][f"lambda_{lam:g}"] = {
                "vs_not_converged": [sum(r[pred] == r["not_converged"] for r, s in
                                         zip(rows_nc, sel, strict=True) if s), sum(sel)],
                "vs_valve_active": list(frac(pred, "valve_active", sel))}
    nonmarg = [not r["marginal"] for r in rows]
    agree["linear_cycle"]["outside_marginal_vs_valve_active"] = list(
        frac("linear_cycle", "valve_active", nonmarg))
    agree["linear_cycle"]["outside_marginal_vs_not_converged"] = [
        sum(r["linear_cycle"] == r["not_converged"] for r, s in zip(rows_nc, nonmarg,
                                                                    strict=True) if s),
        sum(nonmarg)]
    summary["agreement"] = agree

    # the classes of disagreement (linear prediction vs the study's threshold)
    classes = {"slow (stable, not converged, K_obs <= 0.01)": [],
               "marginal (1 < |z| < 1.002, converged)": [],
               "subcritical (stable, a cycle above 0.5 mrad)": [],
               "cycle below the threshold (unstable, residual < 0.5 mrad, valve active)": [],
               "other": []}
    for r in rows:
        nc = not r["converged"]
        if r["linear_cycle"] == nc:
            continue
        if not r["linear_cycle"] and nc and r["K_obs"] <= 0.01 and not r["valve_active"]:
            k = "slow (stable, not converged, K_obs <= 0.01)"
        elif r["marginal"] and not nc:
            k = "marginal (1 < |z| < 1.002, converged)"
        elif not r["linear_cycle"] and nc and r["valve_active"]:
            k = "subcritical (stable, a cycle above 0.5 mrad)"
        elif r["linear_cycle"] and not nc and r["valve_active"]:
            k = "cycle below the threshold (unstable, residual < 0.5 mrad, valve active)"
        else:
            k = "other"
        classes[k].append([r["Lambda"], r["K_obs"], round(r["K_D"], 1), r["radius"],
                           r["residual"], r["valve_std"]])
    summary["disagreements"] = {k: {"n": len(v), "cells": v} for k, v in classes.items()}
    stable_cyc = [r["pm_force_deg"] for r in rows if not r["linear_cycle"] and
                  r["valve_active"]]
    stable_quiet = [r["pm_force_deg"] for r in rows if not r["linear_cycle"] and
                    not r["valve_active"]]
    summary["subcritical_pm"] = {"stable_with_valve_active_pm_range": [min(stable_cyc),
                                                                       max(stable_cyc)],
                                 "stable_quiet_pm_min": min(stable_quiet),
                                 "dead_zone_phase_at_35_50_hz": [
                                     float(np.interp(np.log(f), np.log(L.DF_FREQUENCIES),
                                                     excess)) for f in (35, 40, 45, 50)]}
    marg = [r for r in rows if r["marginal"]]
    for r in marg:  # how much the friction's parameter sets move them
        cfg = gains(r["Lambda"], r["K_obs"], r["K_D"])
        loop = L.hold_loop(cfg, T_REST, "equilibrium")
        r["radius_by_direction"] = {dr: L.linearize(loop=loop, valve="open",
                                                    friction="presliding",
                                                    direction=dr).decay_radius
                                    for dr in ("+", "-")}
    summary["marginal"] = {"n": len(marg), "max_residual": max(r["residual"] for r in marg),
                           "valve_std_range": [min(r["valve_std"] for r in marg),
                                               max(r["valve_std"] for r in marg)],
                           "K_D_max": max(r["K_D"] for r in marg),
                           "largest_shift_by_direction": max(
                               abs(v - r["radius"]) for r in marg
                               for v in r["radius_by_direction"].values()),
                           "stable_with_one_set": sum(
                               min(r["radius_by_direction"].values()) < 1.0 for r in marg)}
    slow = classes["slow (stable, not converged, K_obs <= 0.01)"]
    summary["slow_time_constants_s"] = sorted({round(1e-3 / (1.0 - c[3]), 1) for c in slow})

    # ------------------------------------------------------- the spool lag, quantified
    lag = {}
    nolag_unstable = [r for r in rows if r["radius_no_lag"] > 1.0]
    lag["cells_unstable_with_lag"] = sum(r["radius"] > 1.0 for r in rows)
    lag["cells_unstable_without_lag"] = len(nolag_unstable)
    lag["unstable_without_lag"] = [[r["Lambda"], r["K_obs"], round(r["K_D"], 1),
                                    r["radius_no_lag"]] for r in nolag_unstable]

    def k_obs_critical(tau, lam=40.0, k_d=300.0):
        lo, hi = 0.0, 6.5  # log10 K_obs
        if model(gains(lam, 10 ** hi, k_d), lag=tau).decay_radius < 1.0:
            return math.inf
        for _ in range(30):
            mid = 0.5 * (lo + hi)
            if model(gains(lam, 10 ** mid, k_d), lag=tau).decay_radius < 1.0:
                lo = mid
            else:
                hi = mid
        return 10 ** (0.5 * (lo + hi))
    taus = [0.0, 0.25e-3, 0.5e-3, 1e-3, 2e-3, 3e-3, 5e-3, 8e-3]
    crit = [k_obs_critical(t) for t in taus]
    pms = []
    for t in taus:
        pm, fc = force_crossover(model(gains(40.0, 0.01, 300.0), lag=t))
        pms.append([pm, fc, math.degrees(math.atan(2 * math.pi * fc * t))])
    lag["tau_s"] = taus
    lag["k_obs_critical"] = crit
    lag["paper_gains_pm_fc_lagphase"] = pms
    # the map's rerun without the lag (lambda = 40, K_D = 300) against the linear model
    rerun = []
    for k_obs in (10.0, 20.0, 30.0, 50.0, 100.0, 1e3, 1e4, 1e5, 1e6):
        cfg = gains(40.0, k_obs, 300.0, ["valve.spool_time_constant=0"])
        r = measure(cfg)
        rerun.append({"K_obs": k_obs, "radius_no_lag": model(cfg, lag=0.0).decay_radius,
                      "residual": r["max_abs_error"], "valve_std": r["valve_command_std"]})
    lag["rerun_without_lag"] = rerun
    summary["spool_lag"] = lag

    # --------------------------------------------------- the paper run's hold, 9 s
    hold = L.linearize(load_config(overrides=LOOP), 9.0)
    ev = [e for e in hold.eigenvalues() if not e["neutral"]]
    summary["paper_hold"] = {"decay_radius": hold.decay_radius, "margins": hold.margins(),
                             "slowest": ev[0], "force_mode": [e for e in ev if
                                                              e["frequency_hz"] and 20 <
                                                              e["frequency_hz"] < 100][0]}
    closed = L.linearize(load_config(overrides=BASE), T_REST, source="equilibrium",
                         valve="closed", friction="presliding", direction="mean")
    summary["closed_valve_mode_at_rest_hz"] = [e["frequency_hz"] for e in
                                               closed.eigenvalues() if e["frequency_hz"] and
                                               e["z"][1] > 0][0]

    # ------------------------------------------------------------- cycles and runs
    cycles = []
    for lam, k_obs, k_d in ((40.0, 1.0, 3.0), (40.0, 10.0, 646.33040701),
                            (80.0, 10.0, 30.0), (80.0, 10.0, 300.0),
                            (40.0, 3.0, 1392.47665008), (40.0, 0.1, 3000.0),
                            (40.0, 20.0, 300.0), (40.0, 100.0, 300.0)):
        cfg = gains(lam, k_obs, k_d)
        m = model(cfg)
        meas = measure(cfg)
        cyc = L.limit_cycles(m, table=table)
        unstable = [e for e in m.eigenvalues() if not e["neutral"] and e["abs"] > 1.0]
        loop = L.hold_loop(cfg, T_REST, "equilibrium")
        dyn = Dynamics(loop.arm)
        dyn.set_state(loop.d.qpos[loop.qadr], np.zeros(1))
        J, H = abs(float(dyn.jbar()[0, 0])), float(dyn.inertia()[0, 0])
        cyl = loop.plant.cyl[0]
        half = 0.5 * (cyl[A_A] + cyl[A_B]) * cyl[P_S]  # half the range of f_H
        w = 2 * math.pi * meas["frequency_hz"]
        relay = 4 / math.pi * half * J / (H * w * w)
        cycles.append({"cell": [lam, k_obs, k_d], "measured": meas,
                       "radius": m.decay_radius,
                       "unstable_mode_hz": unstable[0]["frequency_hz"] if unstable else None,
                       "pm_force": force_crossover(m),
                       "describing_function": [
                           {k: c[k] for k in ("frequency_hz", "amplitude", "valve_command_std",
                                              "joint_amplitude", "stable")} for c in cyc],
                       "force_relay_amplitude_at_measured_f": relay})
    summary["cycles"] = cycles

    # --------------------------------------------------------------- the free elbow
    elbow = []
    for kp, kd, tau in ((300, 300, None), (300, 300, 0.0), (100, 200, None)):
        ov = ["rig=paper-2dof", f"controller.gains.K_P={kp}", f"controller.gains.K_D={kd}"]
        if tau is not None:
            ov.append(f"valve.spool_time_constant={tau}")
        cfg = load_config(overrides=ov + LOOP + ["simulation.duration=12"])
        m = L.linearize(cfg, 9.0, source="equilibrium", valve="open", friction="presliding",
                        direction="mean", spool_lag=tau)
        top = [e for e in m.eigenvalues() if not e["neutral"]][0]
        meas = measure(cfg, t0=8.0, joint=1)
        elbow.append({"K_P": kp, "K_D": kd, "spool_lag": tau, "decay_radius": m.decay_radius,
                      "top_mode": top, "margins": m.margins(), "measured_elbow": meas})
    summary["free_elbow"] = elbow
    summary["wall_time_s"] = time.perf_counter() - t_start
    (out / "summary.json").write_text(json.dumps(L._finite(summary), indent=1) + "\n",
                                      encoding="utf-8")

    # ---------------------------------------------------------------------- figures
    for lam in (20.0, 40.0, 80.0):
        sel = [r for r in rows if r["Lambda"] == lam]
        ko = sorted({r["K_obs"] for r in sel})
        kd = sorted({r["K_D"] for r in sel})
        Z = np.full((len(kd), len(ko)), np.nan)
        for r in sel:
            Z[kd.index(r["K_D"]), ko.index(r["K_obs"])] = r["radius"] - 1.0
        fig, ax = plt.subplots(figsize=(8.5, 4.8))
        v = np.sign(Z) * np.log10(1 + np.abs(Z) / 1e-4)
        im = ax.pcolormesh(np.arange(len(ko) + 1), np.arange(len(kd) + 1), v, cmap="RdBu_r",
                           vmin=-3.5, vmax=3.5, shading="flat")
        for r in sel:
            x, y = ko.index(r["K_obs"]) + 0.5, kd.index(r["K_D"]) + 0.5
            mk = "o" if r["converged"] else "x"
            ax.plot(x, y, mk, color="k", ms=5 if mk == "o" else 7, mfc="none")
            if r["valve_active"]:
                ax.plot(x, y, "s", color="k", ms=11, mfc="none", lw=0.6)
        ax.set_xticks(np.arange(len(ko)) + 0.5, [f"{k:g}" for k in ko], rotation=60)
        ax.set_yticks(np.arange(len(kd)) + 0.5, [f"{k:.3g}" for k in kd])
        ax.set_xlabel("K_obs")
        ax.set_ylabel("K_D [N m s/rad]")
        ax.set_title(f"lambda = {lam:g} 1/s: linear model's largest |z| - 1 (red: unstable)\n"
                     "o converged, x not (0.5 mrad), square: valve active (> 1.05 V)")
        cb = fig.colorbar(im, ax=ax)
        ticks = np.array([-1e-1, -1e-2, -1e-3, 0.0, 1e-3, 1e-2, 1e-1])
        cb.set_ticks(np.sign(ticks) * np.log10(1 + np.abs(ticks) / 1e-4),
                     labels=[f"{t:g}" for t in ticks])
        fig.tight_layout()
        fig.savefig(out / f"prediction_lambda{lam:g}.png", dpi=110)
        plt.close(fig)

    fig, (a1, a2) = plt.subplots(1, 2, figsize=(10, 4))
    finite = [(t * 1e3, c) for t, c in zip(taus, crit, strict=True) if math.isfinite(c)]
    a1.semilogy([t for t, _ in finite], [c for _, c in finite], "o-")
    a1.axhline(20, color="0.6", ls=":", label="measured: K_obs = 20 cycles")
    a1.set_xlabel("spool time constant [ms]")
    a1.set_ylabel("largest stable K_obs")
    a1.set_title("lambda = 40, K_D = 300: the linear model's K_obs limit")
    a1.legend()
    a2.plot([t * 1e3 for t in taus], [p[0] for p in pms], "o-", label="phase margin")
    a2.plot([t * 1e3 for t in taus], [p[2] for p in pms], "s--",
            label="lag's phase at the crossover")
    a2.set_xlabel("spool time constant [ms]")
    a2.set_ylabel("deg")
    a2.set_title("the paper's gains: force loop opened at the valve")
    a2.legend()
    fig.tight_layout()
    fig.savefig(out / "spool_lag.png", dpi=110)
    plt.close(fig)

    fig, (a1, a2) = plt.subplots(1, 2, figsize=(10, 4))
    for f in (5.0, 20.0, 40.0, 80.0):
        j = int(np.argmin(np.abs(L.DF_FREQUENCIES - f)))
        a1.semilogx(L.DF_AMPLITUDES, np.abs(table[:, j]), label=f"{L.DF_FREQUENCIES[j]:.0f} Hz")
        a2.semilogx(L.DF_AMPLITUDES, np.degrees(np.angle(table[:, j])),
                    label=f"{L.DF_FREQUENCIES[j]:.0f} Hz")
    a1.set_xlabel("demanded opening amplitude a")
    a1.set_ylabel("|N(a, f)|")
    a2.set_xlabel("demanded opening amplitude a")
    a2.set_ylabel("arg N [deg]")
    a1.set_title("valve chain: dead-zone inverse, 5 ms lag, overlap")
    a2.set_title("its phase (the lag and the hold at a ~ 1)")
    a1.legend()
    fig.tight_layout()
    fig.savefig(out / "describing_function.png", dpi=110)
    plt.close(fig)
    print(json.dumps(L._finite({"agreement": agree, "wall_time_s": summary["wall_time_s"]}),
                     indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
