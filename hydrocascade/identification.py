r"""Friction identification helpers: the friction force an experimenter measures, and the fits.

An experimenter has the chamber pressure transducers, the joint encoders, the
arm's rigid-body model and the known load, not the friction force itself. The
friction force of each cylinder follows from Eq. 4 of the paper solved for f_f:

    f_f = f_H - (J-bar^T)^-1 (H(q) qddot + C(q, qdot) qdot + G(q)),
    f_H = A_a p_a - A_b p_b,

with p_a, p_b, q, qdot what the controller measured (``/controller/state``:
``measured_p_a``, ``measured_p_b``, ``measured_q``, ``measured_qdot``), qddot
the numerical derivative of the measured velocity, and H, C, G, J-bar and the
stroke y(q) from the arm's MuJoCo model built from the run's own configuration
(:func:`friction_from_log`). The true ``f_friction`` of the log is only read to
compare with.

Fits (SI units):

* :func:`fit_static_map`: the steady-state curve of one direction,
  |f| = F_c + (F_s - F_c) exp(-(v / v_s)^2) + sigma2 |v| (scipy's
  ``least_squares``, bounded), with standard errors from the Jacobian at the
  solution, sqrt(diag((J^T J)^-1) s^2), s^2 = SSR / (n - 4);
* :func:`fit_presliding`: in presliding (Dupont's elastic range |z| <= z_ba)
  z = y - y_c exactly, so f = sigma0 (y - y_c) + (sigma1 + sigma2) ydot: a linear
  regression f = k (y - mean y) + c+ max(ydot, 0) + c- min(ydot, 0) + f0, whose k
  estimates sigma0 and c+-, minus sigma2 of that direction, sigma1. Its standard
  errors are inflated for the residuals' lag-1 autocorrelation rho by
  sqrt((1 + rho) / (1 - rho)).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from .config import Config, FrictionSetConfig
from .trajectory import pin_length

__all__ = ["FrictionSamples", "friction_estimate", "friction_from_log", "q_of_y",
           "y_of_q", "steady_point", "fit_static_map", "fit_presliding", "true_static_force",
           "STATIC_PARAMS"]

STATIC_PARAMS = ("F_c", "F_s", "v_s", "sigma2")


# --------------------------------------------------------------------- geometry
def y_of_q(cfg: Config, q: float) -> float:
    """Cylinder 1 stroke (m) at shoulder angle q (rad): law of cosines of arm.mount1."""
    m1 = cfg.arm.mount1
    return pin_length(m1.base_distance, m1.eye_distance, q - m1.base_angle) - m1.l_min


def q_of_y(cfg: Config, y: float, near: float = 0.43) -> float:
    """Shoulder angle (rad) that puts cylinder 1 at stroke y (m), on the branch of ``near``."""
    m1 = cfg.arm.mount1
    a, b = m1.base_distance, m1.eye_distance
    c = (a * a + b * b - (m1.l_min + y) ** 2) / (2 * a * b)
    if not -1.0 < c < 1.0:
        raise ValueError(f"stroke y = {y} m is out of reach of cylinder 1's mount")
    phi0 = math.remainder(near - m1.base_angle, 2 * math.pi)
    return (near - phi0) + math.copysign(math.acos(c), phi0)


# ------------------------------------------------------------ friction from logs
@dataclass
class FrictionSamples:
    """Per-sample quantities of one run (arrays (k,) for cylinder ``cylinder``), SI."""

    t: np.ndarray
    y: np.ndarray  # stroke from the measured joint angle (m)
    ydot: np.ndarray  # J-bar measured qdot (m/s)
    f_hydraulic: np.ndarray  # from the measured pressures (N)
    f_load: np.ndarray  # (J-bar^T)^-1 (H qddot + C qdot + G) (N)
    f_inertia: np.ndarray  # the part of f_load due to H qddot + C qdot (N)
    f_friction: np.ndarray  # the estimate f_H - f_load (N)
    f_true: np.ndarray | None = None  # the plant's true friction (log), for comparison
    z_true: np.ndarray | None = None
    q: np.ndarray | None = None  # measured joint-1 angle (rad)
    inertia: np.ndarray | None = None  # H_11 (kg m^2)
    jbar: np.ndarray | None = None  # J-bar_11 (m/rad)


def _smooth_derivative(t: np.ndarray, x: np.ndarray, window: int) -> np.ndarray:
    """dx/dt by a local quadratic (Savitzky-Golay) fit over ``window`` samples (odd)."""
    if x.shape[0] < 3:
        return np.zeros_like(x)
    dt = float(np.median(np.diff(t)))
    window = max(3, window | 1)
    if window >= x.shape[0] or window == 3:
        return np.gradient(x, t, axis=0)
    from scipy.signal import savgol_filter

    return savgol_filter(x, window, 2, deriv=1, delta=dt, axis=0, mode="interp")


def friction_estimate(cfg: Config, t, q, qdot, p_a, p_b, *, qddot=None,
                      derivative_window: int = 3) -> FrictionSamples:
    """f_f = f_H - (J-bar^T)^-1 (H qddot + C qdot + G) from measurements (arrays (k, n)).

    ``qddot``: the joint acceleration if known, else the derivative of ``qdot`` (central
    differences for ``derivative_window`` = 3, a local quadratic fit over more samples).
    H, C, G, J-bar and y come from the MuJoCo model of ``cfg`` at the measured q, qdot.
    Returns the quantities of the first cylinder.
    """
    from .model import Dynamics, build_model

    t = np.asarray(t, dtype=float)
    q = np.atleast_2d(np.asarray(q, dtype=float).reshape(len(t), -1))
    qdot = np.atleast_2d(np.asarray(qdot, dtype=float).reshape(len(t), -1))
    p_a = np.asarray(p_a, dtype=float).reshape(len(t), -1)
    p_b = np.asarray(p_b, dtype=float).reshape(len(t), -1)
    if qddot is None:
        qddot = _smooth_derivative(t, qdot, derivative_window)
    arm = build_model(cfg)
    dyn = Dynamics(arm)
    A_a = math.pi / 4.0 * cfg.cylinder.bore ** 2
    A_b = A_a - math.pi / 4.0 * cfg.cylinder.rod ** 2
    k = len(t)
    nc = arm.n_cylinders
    y = np.zeros((k, nc))
    ydot = np.zeros((k, nc))
    H11 = np.zeros(k)
    J11 = np.zeros(k)
    f_load = np.zeros((k, nc))
    f_in = np.zeros((k, nc))
    for i in range(k):
        dyn.set_state(q[i], qdot[i])
        H = dyn.inertia()
        J = dyn.jbar()
        tau_i = H @ qddot[i] + dyn.coriolis_times(qdot[i], qdot[i])
        tau = tau_i + dyn.gravity()
        f_load[i] = np.linalg.solve(J.T, tau)
        f_in[i] = np.linalg.solve(J.T, tau_i)
        y[i] = dyn.y()
        ydot[i] = J @ qdot[i]
        H11[i] = H[0, 0]
        J11[i] = J[0, 0]
    f_h = A_a * p_a - A_b * p_b
    return FrictionSamples(t=t, y=y[:, 0], ydot=ydot[:, 0], f_hydraulic=f_h[:, 0],
                           f_load=f_load[:, 0], f_inertia=f_in[:, 0],
                           f_friction=f_h[:, 0] - f_load[:, 0], q=q[:, 0].copy(),
                           inertia=H11, jbar=J11)


def pressure_lead_default(cfg: Config) -> float:
    """How much later (s) the arm feels a measured pressure: 0, or half a physics step
    with the first-order coupling.

    A log row's measured pressure is the chamber state at the sample instant t. The
    second-order coupling (the default) applies the force centred on t, as the exact
    motion does, so it lines up with the central-difference acceleration at t. The
    first-order coupling advances the pressures over [t, t + dt] and accelerates the arm
    by the pressures at the step's end: against the acceleration at t its pressure
    channel is early by dt/2, and the estimator reads it dt/2 later. Steady means do not
    care; the presliding damping does (docs/identification.md).
    """
    if cfg.simulation.coupling == "first_order":
        return 0.5 * cfg.simulation.timestep
    return 0.0


def shift_later(t: np.ndarray, x: np.ndarray, lead: float) -> np.ndarray:
    """x read ``lead`` seconds later (linear interpolation; the last sample is held)."""
    if lead == 0.0:
        return x
    x2 = x.reshape(len(t), -1)
    return np.column_stack([np.interp(t + lead, t, x2[:, j]) for j in range(x2.shape[1])])


def friction_from_log(run, cfg: Config | None = None, *, t_min: float = 0.0,
                      t_max: float = math.inf, derivative_window: int = 3,
                      pressure_lead: float | None = None) -> FrictionSamples:
    """:func:`friction_estimate` from a run's log (:class:`hydrocascade.logs.RunLog`).

    Uses only what the controller measured (``/controller/state``) and the run's
    configuration (its ``config_toml`` metadata unless ``cfg`` is given); the true
    ``f_friction`` and ``z`` are attached for comparison. Samples outside
    [t_min, t_max] are dropped (after differentiating). The pressures are read
    ``pressure_lead`` seconds later (default :func:`pressure_lead_default`).
    """
    from .config import load_config_text

    if cfg is None:
        cfg = load_config_text(run.metadata["config_toml"], source=f"{run.path} config_toml")
    if pressure_lead is None:
        pressure_lead = pressure_lead_default(cfg)
    ctl = run.topics["/controller/state"]
    cyl = run.topics["/cylinder/state"]
    t = run.time
    qdot = ctl["measured_qdot"].reshape(len(t), -1)
    qddot = _smooth_derivative(t, qdot, derivative_window)
    p_a = shift_later(t, ctl["measured_p_a"], pressure_lead)
    p_b = shift_later(t, ctl["measured_p_b"], pressure_lead)
    sel = (t >= t_min) & (t <= t_max)
    s = friction_estimate(cfg, t[sel], ctl["measured_q"][sel], qdot[sel],
                          p_a[sel], p_b[sel], qddot=qddot[sel])
    s.f_true = cyl["f_friction"][sel, 0].copy()
    s.z_true = cyl["z"][sel, 0].copy()
    return s


def _block_se(x: np.ndarray, blocks: int = 10) -> float:
    """Standard error of the mean of a correlated series, from the means of ``blocks`` blocks."""
    n = x.shape[0]
    if n < 2 * blocks:
        return float(np.std(x) / math.sqrt(max(n - 1, 1)))
    m = np.array([b.mean() for b in np.array_split(x, blocks)])
    return float(np.std(m, ddof=1) / math.sqrt(blocks))


def steady_point(s: FrictionSamples, t0: float, t1: float) -> dict:
    """The friction and velocity of a steady window [t0, t1] of one run.

    velocity: the stroke travelled over the window (from the encoder) divided by its
    length; friction: the mean of the estimate, with its standard error (block means);
    the true mean friction and velocity beside them.
    """
    sel = (s.t >= t0) & (s.t <= t1)
    if np.count_nonzero(sel) < 10:
        raise ValueError(f"steady window [{t0}, {t1}] s holds fewer than 10 samples")
    t, y = s.t[sel], s.y[sel]
    # the stroke travelled over the window: a straight-line fit of the encoder's stroke
    v = float(np.polyfit(t - t[0], y, 1)[0])
    f = s.f_friction[sel]
    f_in = s.f_inertia[sel]
    if s.q is not None and s.inertia is not None and s.jbar is not None:
        # the small geometric acceleration of a constant cylinder speed, from a quadratic
        # fit of the measured angle over the window: the derivative of a quantised,
        # filtered velocity is noise (one encoder count in 1 ms is 0.3 rad/s)
        qddot = 2.0 * np.polyfit(t - t[0], s.q[sel], 2)[0]
        f_in_fit = s.inertia[sel] * qddot / s.jbar[sel]
        f = f + f_in - f_in_fit
        f_in = f_in_fit
    out = {"velocity": v, "friction": float(np.mean(f)), "friction_se": _block_se(f),
           "friction_std": float(np.std(f)), "velocity_mean_measured": float(np.mean(s.ydot[sel])),
           "f_inertia_mean": float(np.mean(f_in)), "window": [float(t0), float(t1)],
           "samples": int(np.count_nonzero(sel))}
    if s.f_true is not None:
        out["friction_true_mean"] = float(np.mean(s.f_true[sel]))
    return out


# ------------------------------------------------------------------ static map
def true_static_force(v, fs: FrictionSetConfig):
    """|f| of the steady-state curve of one direction at speed |v| (the rig's truth)."""
    v = np.abs(np.asarray(v, dtype=float))
    return fs.F_c + (fs.F_s - fs.F_c) * np.exp(-(v / fs.v_s) ** 2) + fs.sigma2 * v


def _static_model(x, v):
    F_c, F_s, v_s, s2 = x
    return F_c + (F_s - F_c) * np.exp(-(v / v_s) ** 2) + s2 * v


def _start_values(v: np.ndarray, f: np.ndarray) -> np.ndarray:
    order = np.argsort(v)
    v, f = v[order], f[order]
    n = len(v)
    hi = slice(max(0, n - max(3, n // 3)), n)
    slope, icpt = np.polyfit(v[hi], f[hi], 1) if n >= 2 else (0.0, float(f[0]))
    slope = max(float(slope), 0.0)
    F_c = float(icpt)
    F_s = float(max(f[0], F_c + 1e-6))
    excess = f - (F_c + slope * v)
    target = (F_s - F_c) / math.e
    v_s = float(np.median(v))
    for k in range(n - 1):
        if excess[k] >= target > excess[k + 1]:
            v_s = float(np.interp(target, [excess[k + 1], excess[k]], [v[k + 1], v[k]]))
            break
    return np.array([F_c, F_s, max(v_s, 1e-6), slope])


def fit_static_map(v, f) -> dict:
    """Fit |f| = F_c + (F_s - F_c) exp(-(|v|/v_s)^2) + sigma2 |v| to points of one direction.

    ``v``, ``f``: steady velocities (m/s) and friction forces (N) of one direction (either
    sign; magnitudes are fitted). Returns {"params": {F_c, F_s, v_s, sigma2},
    "stderr": {...}, "start": {...}, "rms_residual", "dof", "success", "message"}.
    """
    from scipy.optimize import least_squares

    v = np.abs(np.asarray(v, dtype=float))
    f = np.abs(np.asarray(f, dtype=float))
    ok = np.isfinite(v) & np.isfinite(f) & (v > 0)
    v, f = v[ok], f[ok]
    if len(v) < 4:
        raise ValueError(f"the static map needs at least 4 points per direction, got {len(v)}")
    x0 = _start_values(v, f)
    f_max = float(np.max(f))
    lo = np.array([0.0, 0.0, 0.05 * float(np.min(v)), 0.0])
    hi = np.array([10.0 * f_max, 10.0 * f_max, 10.0 * float(np.max(v)), 100.0 * f_max /
                   float(np.max(v))])
    x0 = np.clip(x0, lo + 1e-12 * (hi - lo), hi - 1e-12 * (hi - lo))
    scale = np.array([max(f_max, 1.0), max(f_max, 1.0), float(np.median(v)),
                      max(f_max, 1.0) / float(np.max(v))])
    res = least_squares(lambda x: _static_model(x, v) - f, x0, bounds=(lo, hi),
                        x_scale=scale, method="trf", xtol=1e-14, ftol=1e-14, gtol=1e-14,
                        max_nfev=20000)
    dof = len(v) - 4
    ssr = float(np.sum(res.fun ** 2))
    s2 = ssr / dof if dof > 0 else float("nan")
    J = res.jac
    try:
        cov = np.linalg.inv(J.T @ J) * s2
        se = np.sqrt(np.clip(np.diag(cov), 0.0, None))
    except np.linalg.LinAlgError:
        cov = np.full((4, 4), np.nan)
        se = np.full(4, np.nan)
    return {"params": dict(zip(STATIC_PARAMS, map(float, res.x), strict=True)),
            "stderr": dict(zip(STATIC_PARAMS, map(float, se), strict=True)),
            "start": dict(zip(STATIC_PARAMS, map(float, x0), strict=True)),
            "covariance": cov.tolist(), "rms_residual": math.sqrt(ssr / len(v)),
            "points": int(len(v)), "dof": dof, "success": bool(res.success),
            "message": str(res.message),
            "active_bounds": [STATIC_PARAMS[i] for i in np.flatnonzero(res.active_mask)]}


# ------------------------------------------------------------------ presliding
def fit_presliding(y, ydot, f) -> dict:
    """f = k (y - mean y) + c_plus max(ydot, 0) + c_minus min(ydot, 0) + f0, least squares.

    Returns {"k", "c_plus", "c_minus", "f0"} with standard errors ("*_se", inflated for the
    residuals' lag-1 autocorrelation), "rms_residual", "rho", "r2", "samples".
    """
    y = np.asarray(y, dtype=float)
    ydot = np.asarray(ydot, dtype=float)
    f = np.asarray(f, dtype=float)
    X = np.column_stack([y - y.mean(), np.maximum(ydot, 0.0), np.minimum(ydot, 0.0),
                         np.ones_like(y)])
    # columns of very different size: solve on unit columns
    norms = np.linalg.norm(X, axis=0)
    norms[norms == 0] = 1.0
    coef_s, *_ = np.linalg.lstsq(X / norms, f, rcond=None)
    coef = coef_s / norms
    r = f - X @ coef
    n, p = X.shape
    s2 = float(r @ r) / max(n - p, 1)
    rho = float(np.corrcoef(r[:-1], r[1:])[0, 1]) if n > 3 and np.std(r) > 0 else 0.0
    rho = min(max(rho, 0.0), 0.999)
    infl = math.sqrt((1 + rho) / (1 - rho))
    try:
        Xs = X / norms
        cov = np.linalg.inv(Xs.T @ Xs) * s2 / np.outer(norms, norms)
        se = np.sqrt(np.clip(np.diag(cov), 0.0, None)) * infl
    except np.linalg.LinAlgError:
        se = np.full(p, np.nan)
    tot = float(np.sum((f - f.mean()) ** 2))
    out = {"samples": int(n), "rms_residual": math.sqrt(float(r @ r) / n), "rho": rho,
           "r2": 1.0 - float(r @ r) / tot if tot > 0 else float("nan")}
    for name, c, e in zip(("k", "c_plus", "c_minus", "f0"), coef, se, strict=True):
        out[name] = float(c)
        out[name + "_se"] = float(e)
    return out
