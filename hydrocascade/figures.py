"""PNG figures from run logs: the ``analyze --plots`` set and the paper's Figs. 4-9.

Everything is drawn from :class:`hydrocascade.logs.RunLog` s (MCAP read back),
plus, where a figure needs the rig itself, the run's configuration: the
actuator references of Figs. 5-6 come from the arm's geometry (MuJoCo, through
:mod:`hydrocascade.model`), the static friction map of Fig. 7 from
:func:`hydrocascade.friction.steady_state_force`.

matplotlib is used through its object interface (``Figure`` and the Agg canvas),
so importing this module does not touch pyplot or the user's backend.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

import numpy as np
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure

from .config import Config
from .logs import RunLog

__all__ = ["analysis_figures", "analysis_figure_set", "paper_figures",
           "static_friction_map_figure", "actuator_reference", "friction_params",
           "stability_figure", "PAPER_FIGURES", "STABILITY_FIGURE"]

DPI = 130
COLORS = ["tab:blue", "tab:red", "tab:green", "tab:orange", "tab:purple", "tab:brown",
          "tab:pink", "tab:gray", "tab:olive", "tab:cyan"]
WITH_COLOR, WITHOUT_COLOR = "tab:blue", "tab:red"
#: the two quantities of a panel of one run (p_a / p_b, u / u_s, f_H / f_Hd, ...)
QUANTITY_COLORS = ("tab:blue", "tab:orange")

PAPER_FIGURES = ("fig4_joint_reference.png", "fig5_actuator_position_reference.png",
                 "fig6_actuator_velocity_reference.png", "fig7_static_friction_map.png",
                 "fig8_estimated_friction.png", "fig9_tracking_error.png")
#: the stability monitor's figure of the paper experiment (docs/stability.md)
STABILITY_FIGURE = "stability_monitor.png"


def _figure(w: float = 8.0, h: float = 4.5, rows: int = 1, cols: int = 1, **kw):
    fig = Figure(figsize=(w, h), layout="constrained")
    FigureCanvasAgg(fig)
    axes = fig.subplots(rows, cols, squeeze=False, **kw)
    return fig, axes


def _save(fig: Figure, path: Path) -> Path:
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=DPI)
    return path


def _phase_lines(ax, cfg: Config | None, t_end: float) -> None:
    """Thin vertical lines at the phase boundaries of the trajectory."""
    if cfg is None:
        return
    tr = cfg.trajectory
    for t in (tr.t_move, tr.t_hold, tr.t_return):
        if 0.0 < t < t_end:
            ax.axvline(t, color="0.7", lw=0.8, ls=":", zorder=0)


def _phase_names(ax, cfg: Config | None, t_end: float) -> None:
    """The phase names (motion, hold, return, rest) above the axes, centred on each phase."""
    if cfg is None:
        return
    tr = cfg.trajectory
    edges = [0.0, tr.t_move, tr.t_hold, tr.t_return, max(t_end, tr.t_return)]
    ticks, names = [], []
    names_all = ("motion", "hold", "return", "rest")
    for name, a, b in zip(names_all, edges[:-1], edges[1:], strict=True):
        a, b = min(a, t_end), min(b, t_end)
        if b - a > 0.04 * t_end:
            ticks.append(0.5 * (a + b))
            names.append(name)
    top = ax.secondary_xaxis("top")
    top.set_xticks(ticks, names, fontsize=8, color="0.35")
    top.tick_params(length=0)


def _time_axis(ax, t_end: float) -> None:
    ax.set_xlim(0.0, t_end)
    ax.grid(True, lw=0.4, alpha=0.6)


def _t_end(runs: Sequence[tuple[str, RunLog]]) -> float:
    return max((float(r.time[-1]) for _, r in runs if len(r)), default=1.0)


def _run_rows(runs: Sequence[tuple[str, RunLog]], cyls: list[str]):
    """(cylinder, run index, label, run) per panel row: cylinder by cylinder, run by run."""
    return [(c, k, label, r) for c in cyls for k, (label, r) in enumerate(runs)
            if c in r.cylinder_names]


def _run_title(ax, label: str, k: int, n_runs: int) -> None:
    """The run's name on its panel, in the colour it has in tracking_error.png."""
    if n_runs > 1 or label:
        ax.set_title(label, fontsize=9, loc="left", color=COLORS[k % 10])


def _share_y_per_cylinder(axes, rows) -> None:
    """One y scale for all runs' panels of the same cylinder."""
    first: dict[str, object] = {}
    for a, (c, *_r) in zip(axes, rows, strict=True):
        if c in first:
            a.sharey(first[c])
        else:
            first[c] = a

# ------------------------------------------------------------------- analyze --plots
def analysis_figures(runs: Sequence[tuple[str, RunLog]], out: Path,
                     cfgs: Sequence[Config] | None = None) -> list[Path]:
    """tracking_error.png (all runs overlaid), pressures.png, forces.png, valve_command.png.

    The last three chatter wherever the valve command jumps across the dead zone, and
    one run's chatter would cover another's: they have one row of panels per run and
    cylinder (the run named above its panel), with one y scale per cylinder.
    """
    out = Path(out)
    return [_save(fig, out / name) for name, fig in analysis_figure_set(runs, cfgs).items()]


def analysis_figure_set(runs: Sequence[tuple[str, RunLog]],
                        cfgs: Sequence[Config] | None = None) -> dict[str, Figure]:
    """The Figures of :func:`analysis_figures`, by file name."""
    cfg0 = cfgs[0] if cfgs else None
    t_end = _t_end(runs)
    joints = list(dict.fromkeys(j for _, r in runs for j in r.joint_names))
    cyls = list(dict.fromkeys(c for _, r in runs for c in r.cylinder_names))
    written: dict[str, Figure] = {}

    # tracking error
    fig, ax = _figure(9, 2.6 + 1.6 * len(joints), rows=len(joints), sharex=True)
    for i, j in enumerate(joints):
        a = ax[i, 0]
        for k, (label, r) in enumerate(runs):
            if j in r.joint_names:
                jj = r.joint_names.index(j)
                a.plot(r.time, 1e3 * r.topics["/arm/state"]["q_error"][:, jj],
                       color=COLORS[k % 10], lw=0.9, label=label)
        a.axhline(0.0, color="k", lw=0.5)
        a.set_ylabel(f"{j}: q - q_d [mrad]")
        _phase_lines(a, cfg0, t_end)
        _time_axis(a, t_end)
    ax[0, 0].legend(loc="best", fontsize=8)
    ax[-1, 0].set_xlabel("time [s]")
    fig.suptitle("Joint tracking error q - q_d")
    written["tracking_error.png"] = fig

    # pressures, forces and the valve chatter while the piston breaks away: overlaid, one
    # run's chatter would hide another's, so each run gets its own row (shared axes)
    rows = _run_rows(runs, cyls)
    fig, ax = _figure(9, 1.3 + 2.0 * len(rows), rows=len(rows), sharex=True)
    for i, (c, k, label, r) in enumerate(rows):
        a = ax[i, 0]
        cc = r.cylinder_names.index(c)
        cs = r.topics["/cylinder/state"]
        a.plot(r.time, 1e-5 * cs["p_a"][:, cc], color=QUANTITY_COLORS[0], lw=0.8,
               label="p_a (cap side)")
        a.plot(r.time, 1e-5 * cs["p_b"][:, cc], color=QUANTITY_COLORS[1], lw=0.8,
               label="p_b (rod side)")
        a.set_ylabel(f"{c}: pressure [bar]")
        _run_title(a, label, k, len(runs))
        _phase_lines(a, cfg0, t_end)
        _time_axis(a, t_end)
    _share_y_per_cylinder(ax[:, 0], rows)
    ax[0, 0].legend(loc="best", fontsize=7, ncol=2)
    ax[-1, 0].set_xlabel("time [s]")
    fig.suptitle("Chamber pressures (gauge)")
    written["pressures.png"] = fig

    # forces: hydraulic vs desired, friction true vs estimated
    fig, ax = _figure(10, 1.3 + 2.3 * len(rows), rows=len(rows), cols=2, sharex=True)
    for i, (c, k, label, r) in enumerate(rows):
        ah, af = ax[i, 0], ax[i, 1]
        cc = r.cylinder_names.index(c)
        cs, ct = r.topics["/cylinder/state"], r.topics["/controller/state"]
        ah.plot(r.time, cs["f_hydraulic"][:, cc], color=QUANTITY_COLORS[0], lw=0.8,
                label="f_H")
        ah.plot(r.time, ct["f_hydraulic_desired"][:, cc], color=QUANTITY_COLORS[1], lw=0.9,
                ls="--", label="f_Hd")
        af.plot(r.time, cs["f_friction"][:, cc], color=QUANTITY_COLORS[0], lw=0.9,
                label="f_f (true)")
        af.plot(r.time, ct["f_friction_estimate"][:, cc], color=QUANTITY_COLORS[1], lw=0.9,
                ls="--", label="f_f hat (estimate)")
        ah.set_ylabel(f"{c}: hydraulic force [N]")
        af.set_ylabel(f"{c}: friction force [N]")
        for a in (ah, af):
            _run_title(a, label, k, len(runs))
            _phase_lines(a, cfg0, t_end)
            _time_axis(a, t_end)
    _share_y_per_cylinder(ax[:, 0], rows)
    _share_y_per_cylinder(ax[:, 1], rows)
    ax[0, 0].legend(loc="best", fontsize=7)
    ax[0, 1].legend(loc="best", fontsize=7)
    ax[-1, 0].set_xlabel("time [s]")
    ax[-1, 1].set_xlabel("time [s]")
    fig.suptitle("Cylinder forces: hydraulic force f_H and desired f_Hd (Eq. 14); "
                 "friction f_f and its estimate f_f hat (Eq. 11)", fontsize=11)
    written["forces.png"] = fig

    # valve command
    fig, ax = _figure(9, 1.3 + 2.0 * len(rows), rows=len(rows), sharex=True)
    for i, (c, k, label, r) in enumerate(rows):
        a = ax[i, 0]
        cc = r.cylinder_names.index(c)
        cs = r.topics["/cylinder/state"]
        if cfg0 is not None:
            a.axhspan(cfg0.valve.deadzone_lower, cfg0.valve.deadzone_upper, color="0.88",
                      zorder=0, label="spool overlap (dead zone)")
        a.plot(r.time, cs["valve_command"][:, cc], color=QUANTITY_COLORS[0], lw=0.6,
               alpha=0.8, label="command u")
        a.plot(r.time, cs["spool"][:, cc], color=QUANTITY_COLORS[1], lw=0.8,
               label="spool u_s")
        a.set_ylabel(f"{c}: valve [V]")
        _run_title(a, label, k, len(runs))
        _phase_lines(a, cfg0, t_end)
        _time_axis(a, t_end)
    _share_y_per_cylinder(ax[:, 0], rows)
    ax[0, 0].legend(loc="best", fontsize=7, ncol=3)
    ax[-1, 0].set_xlabel("time [s]")
    fig.suptitle("Valve command and spool position")
    written["valve_command.png"] = fig
    return written


# ------------------------------------------------------------------ rig quantities
def actuator_reference(cfg: Config, q_d: np.ndarray, qdot_d: np.ndarray,
                       cylinder: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """y_d and dy_d/dt (m, m/s) of one cylinder along joint references (k, n_joints).

    From the rig's geometry: MuJoCo's cylinder length at q_d minus l_min, and
    J-bar(q_d) qdot_d with J-bar = dy/dq the tendon's moment arm.
    """
    from .model import Dynamics, build_model

    dyn = Dynamics(build_model(cfg))
    k = q_d.shape[0]
    y = np.empty(k)
    ydot = np.empty(k)
    for i in range(k):
        dyn.set_state(q_d[i], qdot_d[i])
        y[i] = dyn.y()[cylinder]
        ydot[i] = (dyn.jbar() @ qdot_d[i])[cylinder]
    return y, ydot


def friction_params(cfg: Config, n: int = 1):
    """The plant's LuGre-Dupont parameters as :class:`hydrocascade.friction.FrictionParams`."""
    from .friction import FrictionParams, breakaway_deflection

    def fset(s):
        return {"sigma0": s.sigma0, "sigma1": s.sigma1, "sigma2": s.sigma2, "F_c": s.F_c,
                "F_s": s.F_s, "v_s": s.v_s,
                "z_ba": breakaway_deflection(s.breakaway_ratio, s.F_c, s.sigma0)}
    return FrictionParams.from_sets(fset(cfg.friction.plus), fset(cfg.friction.minus), n)


# --------------------------------------------------------------------- the paper
def paper_figures(with_run: RunLog, without_run: RunLog, cfg: Config, out: Path,
                  stride: int = 1) -> list[Path]:
    """The paper's Figs. 4-9 (file names in :data:`PAPER_FIGURES`) from the two logs.

    ``cfg``: the configuration of the run with compensation (the rig's geometry and
    friction). ``stride``: use every stride-th sample for the geometry of Figs. 5-6.
    """
    from .trajectory import paper_polynomial_as_printed

    out = Path(out)
    written = []
    t = with_run.time
    t_end = float(t[-1])
    arm_w = with_run.topics["/arm/state"]
    q_d = arm_w["q_desired"]
    qdot_d = arm_w["qdot_desired"]
    tr = cfg.trajectory

    # Fig. 4: joint 1 position reference
    fig, ax = _figure(8, 4.2)
    a = ax[0, 0]
    a.plot(t, q_d[:, 0], color="k", lw=1.4, label="q_d1 (logged reference, exact septic)")
    if tr.t_move <= t_end:
        tp = np.linspace(0.0, tr.t_move, 400)
        a.plot(tp, tr.q_start + np.array([paper_polynomial_as_printed(x) for x in tp]),
               color="tab:orange", lw=1.0, ls="--",
               label="Eq. 22 as printed (rounded coefficients), t < 6 s")
    a.set_xlabel("time [s]")
    a.set_ylabel("joint 1 position reference q_d1 [rad]")
    a.set_title("Fig. 4: Joint 1 position reference")
    _phase_lines(a, cfg, t_end)
    _phase_names(a, cfg, t_end)
    _time_axis(a, t_end)
    a.legend(loc="upper right", fontsize=8)
    written.append(_save(fig, out / PAPER_FIGURES[0]))

    # Figs. 5-6: actuator 1 references from the geometry
    sl = slice(None, None, max(1, int(stride)))
    ts = t[sl]
    y_d, ydot_d = actuator_reference(cfg, q_d[sl], qdot_d[sl], 0)
    fig, ax = _figure(8, 4.2)
    a = ax[0, 0]
    a.plot(ts, 1e3 * y_d, color="k", lw=1.4, label="y_d1 = y(q_d) from the rig's geometry")
    a.set_xlabel("time [s]")
    a.set_ylabel("actuator 1 position reference y_d1 [mm]")
    a.set_title("Fig. 5: Actuator 1 position reference")
    _phase_lines(a, cfg, t_end)
    _phase_names(a, cfg, t_end)
    _time_axis(a, t_end)
    a.legend(loc="center right", fontsize=8)
    written.append(_save(fig, out / PAPER_FIGURES[1]))

    fig, ax = _figure(8, 4.2)
    a = ax[0, 0]
    a.plot(ts, 1e3 * ydot_d, color="k", lw=1.4,
           label="dy_d1/dt = J-bar(q_d) dq_d/dt")
    a.axhline(0.0, color="k", lw=0.5)
    a.set_xlabel("time [s]")
    a.set_ylabel("actuator 1 velocity reference dy_d1/dt [mm/s]")
    a.set_title("Fig. 6: Actuator 1 velocity reference")
    _phase_lines(a, cfg, t_end)
    _phase_names(a, cfg, t_end)
    _time_axis(a, t_end)
    a.legend(loc="upper right", fontsize=8)
    written.append(_save(fig, out / PAPER_FIGURES[2]))

    # Fig. 7: static friction map of the rig's model (true curve)
    fig = static_friction_map_figure(cfg, with_run, without_run)
    written.append(_save(fig, out / PAPER_FIGURES[3]))
    cs_w = with_run.topics["/cylinder/state"]

    # Fig. 8: estimated friction force (with compensation), with the true one
    ct_w = with_run.topics["/controller/state"]
    fig, ax = _figure(8, 4.5)
    a = ax[0, 0]
    a.plot(t, cs_w["f_friction"][:, 0], color="0.45", lw=1.0, label="f_f (true, plant)")
    a.plot(t, ct_w["f_friction_estimate"][:, 0], color=WITH_COLOR, lw=1.1, ls="--",
           label="f_f hat (observer estimate, Eq. 11)")
    a.axhline(0.0, color="k", lw=0.5)
    a.set_xlabel("time [s]")
    a.set_ylabel("actuator 1 friction force [N]")
    a.set_title("Fig. 8: Estimated friction force (actuator 1)")
    _phase_lines(a, cfg, t_end)
    _phase_names(a, cfg, t_end)
    _time_axis(a, t_end)
    a.legend(loc="best", fontsize=8)
    written.append(_save(fig, out / PAPER_FIGURES[4]))

    # Fig. 9: tracking error, (a) with and (b) without compensation
    e_w = with_run.topics["/arm/state"]["q_error"][:, 0]
    e_wo = without_run.topics["/arm/state"]["q_error"][:, 0]
    lim = 1.1e3 * max(float(np.nanmax(np.abs(e_w))), float(np.nanmax(np.abs(e_wo))), 1e-9)
    fig, ax = _figure(8, 6.2, rows=2, sharex=True)
    for a, tt, e, col, tag in ((ax[0, 0], with_run.time, e_w, WITH_COLOR,
                                "(a) with friction compensation"),
                               (ax[1, 0], without_run.time, e_wo, WITHOUT_COLOR,
                                "(b) without friction compensation")):
        a.plot(tt, 1e3 * e, color=col, lw=1.0)
        a.axhline(0.0, color="k", lw=0.5)
        a.set_ylim(-lim, lim)
        a.set_ylabel("q1 - q_d1 [mrad]")
        rms = float(np.sqrt(np.mean(e**2)))
        a.set_title(f"{tag}: RMS {1e3 * rms:.3g} mrad, max |e| "
                    f"{1e3 * float(np.max(np.abs(e))):.3g} mrad", fontsize=10)
        _phase_lines(a, cfg, t_end)
        _time_axis(a, t_end)
    _phase_names(ax[0, 0], cfg, t_end)
    ax[1, 0].set_xlabel("time [s]")
    fig.suptitle("Fig. 9: Tracking error of joint 1, (a) with and (b) without friction "
                 "compensation")
    written.append(_save(fig, out / PAPER_FIGURES[5]))
    return written


def static_friction_map_figure(cfg: Config, with_run: RunLog, without_run: RunLog) -> Figure:
    """Fig. 7: the rig's true steady-state friction map of cylinder 1 with the logged points.

    Left: the map over -50 .. 50 mm/s with the friction parameters in the quadrant that
    the map never enters (ydot > 0, f_f < 0); right: a zoom on the Stribeck region.
    The velocity range each run visited is shaded; the legend sits below both panels.
    """
    from .friction import steady_state_force

    params = friction_params(cfg, 1)
    v = np.linspace(-0.05, 0.05, 4001)
    f_ss = steady_state_force(v[:, None], params)[:, 0]
    plus, minus = cfg.friction.plus, cfg.friction.minus
    viscous = np.where(v >= 0, plus.sigma2, minus.sigma2) * v
    cs_w = with_run.topics["/cylinder/state"]
    cs_wo = without_run.topics["/cylinder/state"]
    ranges = [(float(np.nanmin(cs["ydot"][:, 0])), float(np.nanmax(cs["ydot"][:, 0])))
              for cs in (cs_w, cs_wo)]
    same = np.allclose(ranges[0], ranges[1], rtol=0.02, atol=2e-4)
    fig, ax = _figure(10, 5.6, cols=2, gridspec_kw={"width_ratios": [1.5, 1]})
    n = len(cs_w["ydot"])
    step = max(1, n // 6000)
    for a, lim in ((ax[0, 0], 50.0), (ax[0, 1], 15.0)):
        spans = [(ranges[0], WITH_COLOR, "with" if not same else "both runs")]
        if not same:
            spans.append((ranges[1], WITHOUT_COLOR, "without"))
        for (lo, hi), col, who in spans:
            a.axvspan(1e3 * lo, 1e3 * hi, color=col, alpha=0.07, zorder=0)
            for x in (lo, hi):
                a.axvline(1e3 * x, color=col, lw=0.8, ls="--", zorder=0)
            a.plot([], [], color=col, lw=6, alpha=0.2,
                   label=f"velocity range visited ({who}): "
                         f"{1e3 * lo:.1f} .. {1e3 * hi:.1f} mm/s")
        a.plot(1e3 * cs_w["ydot"][::step, 0], cs_w["f_friction"][::step, 0], ".", ms=1.5,
               color="0.6", label="logged f_f vs dy/dt (run with compensation)", zorder=1,
               gid="logged")
        a.plot(1e3 * v, viscous, color="tab:green", lw=1.0, ls="--",
               label="viscous part sigma2 v", zorder=2, gid="viscous")
        a.plot(1e3 * v, f_ss - viscous, color="tab:purple", lw=1.0, ls="-.",
               label="Coulomb + Stribeck part g_ss(v) sign(v)", zorder=2, gid="coulomb")
        a.plot(1e3 * v, f_ss, color="k", lw=1.6,
               label="steady-state map g_ss(v) sign(v) + sigma2 v", zorder=3, gid="map")
        a.axhline(0.0, color="k", lw=0.5)
        a.axvline(0.0, color="k", lw=0.5)
        a.set_xlim(-lim, lim)
        a.set_xlabel("actuator velocity dy/dt [mm/s]")
        a.grid(True, lw=0.4, alpha=0.6)
    ax[0, 0].set_ylabel("friction force f_f [N]")
    ax[0, 0].set_title("the map over -50 .. 50 mm/s", fontsize=10)
    ax[0, 1].set_title(f"zoom: the Stribeck region (v_s = {1e3 * plus.v_s:g} mm/s)",
                       fontsize=10)
    # the parameters go where the map cannot be: extending (ydot > 0) with f_f < 0
    ax[0, 0].text(0.975, 0.03,
                  f"extending (+):\nF_c = {plus.F_c:g} N, F_s = {plus.F_s:g} N\n"
                  f"sigma2 = {plus.sigma2:g} N s/m\n"
                  f"retracting (-):\nF_c = {minus.F_c:g} N, F_s = {minus.F_s:g} N\n"
                  f"sigma2 = {minus.sigma2:g} N s/m",
                  transform=ax[0, 0].transAxes, va="bottom", ha="right", fontsize=8,
                  multialignment="left", linespacing=1.25, gid="parameters", zorder=4,
                  bbox={"boxstyle": "round", "fc": "white", "ec": "0.7"})
    handles, labels = ax[0, 0].get_legend_handles_labels()
    fig.legend(handles, labels, loc="outside lower center", ncol=2, fontsize=8)
    fig.suptitle("Fig. 7: Static friction map for actuator 1 "
                 "(the true steady-state curve of the rig's model)")
    return fig


# ------------------------------------------------------------ the stability monitor
def _positive(x: np.ndarray) -> np.ndarray:
    """x with the values a log axis cannot show (<= 0) as gaps."""
    x = np.asarray(x, dtype=float)
    return np.where(x > 0, x, np.nan)


def stability_figure(runs: Sequence[tuple[str, RunLog]], cfg: Config | None = None) -> Figure:
    """The stability monitor of each run (one column per run, docs/stability.md): V's parts
    in the paper's form (J) and scaled (1), alpha = lambda_min(N_2), D-bar, and the
    residual set D-bar/alpha against |e| (log scales; grey where alpha = 0: no finite
    set). The runs must log the monitor (:func:`hydrocascade.stability.has_monitor`)."""
    t_end = _t_end(runs)
    fig, ax = _figure(5.2 * len(runs) + 1.0, 12.5, rows=5, cols=len(runs), sharex=True,
                      sharey="row")
    parts = (("mechanical", "V_mechanical: 1/2 s0'H s0 + 1/2 e'K_P1 e"),
             ("observer", "V_observer: 1/2 z~'Sigma0 K_obs^-1 z~"),
             ("force", "V_force: 1/2 f~'f~"))
    for k, (label, r) in enumerate(runs):
        ct = r.topics["/controller/state"]
        t = r.time
        e = r.topics["/arm/state"]["q_error"]
        e_norm = np.sqrt(np.sum(e * e, axis=1))
        alpha = ct["stability_alpha"]
        none = alpha <= 0.0
        a = ax[0, k]
        a.plot(t, _positive(ct["lyapunov_V"]), color="k", lw=1.4, label="V (Eq. A11)")
        for i, (p, text) in enumerate(parts):
            a.plot(t, _positive(ct[f"lyapunov_V_{p}"]), color=COLORS[i], lw=0.8, label=text)
        a.set_yscale("log")
        a.set_title(label, fontsize=10, loc="left", color=COLORS[k % 10])
        a = ax[1, k]
        for i, (p, _text) in enumerate(parts):
            a.plot(t, _positive(ct[f"lyapunov_V_{p}_scaled"]), color=COLORS[i], lw=0.8,
                   label=f"V_{p}, scaled")
        a.axhline(1.0, color="0.4", lw=0.7, ls="--")
        a.set_yscale("log")
        a = ax[2, k]
        a.plot(t, alpha, color="tab:purple", lw=0.8, label="alpha = lambda_min(N_2)")
        a = ax[3, k]
        a.plot(t, _positive(ct["stability_D_bar"]), color="tab:brown", lw=0.8,
               label="D-bar = |D| (Eq. A16)")
        a.set_yscale("log")
        a = ax[4, k]
        bound = np.where(ct["stability_residual_bound"] >= 0, ct["stability_residual_bound"],
                         np.nan)
        a.plot(t, 1e3 * _positive(bound), color="tab:green", lw=0.8,
               label="residual set D-bar / alpha (Eq. A26)")
        a.plot(t, 1e3 * _positive(e_norm), color="k", lw=0.9, label="|e| = |q - q_d|")
        a.set_yscale("log")
        for row in range(5):
            b = ax[row, k]
            b.fill_between(t, 0, 1, where=none, color="0.85", lw=0, zorder=0,
                           transform=b.get_xaxis_transform(),
                           label="alpha = 0: no finite set" if row == 4 else None)
            _phase_lines(b, cfg, t_end)
            _time_axis(b, t_end)
        _phase_names(ax[0, k], cfg, t_end)
        ax[-1, k].set_xlabel("time [s]")
    ax[0, 0].set_ylabel("V and its parts [J]")
    ax[1, 0].set_ylabel("scaled parts [1]")
    ax[2, 0].set_ylabel("alpha [SI]")
    ax[3, 0].set_ylabel("D-bar [SI]")
    ax[4, 0].set_ylabel("[mrad]")
    for row, decades in ((0, 12), (1, 12), (3, 8), (4, 8)):
        _log_floor(ax[row, :], decades)
    for row in range(5):
        ax[row, -1].legend(loc="upper left", bbox_to_anchor=(1.02, 1.0), fontsize=7,
                           borderaxespad=0.0)
    fig.suptitle("Stability monitor (appendix A): V's parts, alpha, D-bar and the residual set")
    return fig


def _log_floor(axes, decades: float) -> None:
    """A log axis shared by ``axes`` from ``decades`` below its largest value (the start
    of a run reaches 1e-30 and below, which would squash everything else)."""
    top = -np.inf
    for a in axes:
        for line in a.get_lines():
            y = np.asarray(line.get_ydata(), dtype=float)
            y = y[np.isfinite(y) & (y > 0)]
            if y.size:
                top = max(top, float(np.max(y)))
    if np.isfinite(top):
        axes[0].set_ylim(top * 10.0 ** -decades, top * 10.0)


def stability_figures(runs: Sequence[tuple[str, RunLog]], cfg: Config | None, out: Path
                      ) -> Path:
    """:func:`stability_figure` written to ``out / STABILITY_FIGURE``."""
    return _save(stability_figure(runs, cfg), Path(out) / STABILITY_FIGURE)
