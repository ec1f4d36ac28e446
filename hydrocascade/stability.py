r"""The stability monitor: the paper's Lyapunov argument (appendix A) evaluated along a run.

Every run of the cascade controller logs, under ``/controller/state``, the quantities of
the paper's convergence proof at each log row (:data:`hydrocascade.logfields.MONITOR_TELEMETRY`;
docs/stability.md, "The stability monitor"). SI units throughout; e = q - q_d (Eq. 15),
s0 (Eq. 17), z~ = z - z hat (true bristle state minus the observer's), f~ = f_H - f_Hd
(Eq. 9).

* **V** (Eq. A11) and its three parts, as the paper writes them::

      V_mechanical = 1/2 s0' H s0 + 1/2 e' K_P1 e        [J]   (V_1 of Eq. A6 without z~)
      V_observer   = 1/2 z~' Sigma0 K_obs^-1 z~           [J]   (the z~ term of Eq. A6)
      V_force      = 1/2 f~' f~                           [J]   (V_2, Eq. A9)

  V_force carries the implicit weight 1 m/N of docs/errata.md E8: dV/dt of Eq. A14 holds
  only with the weight w for which the cross terms s0' J-bar' f~ (from Eq. A5) and
  -f~' J-bar s0 (from Eq. A10) cancel, w k = 1 where k is the factor of J-bar s0 in
  Eq. 18 (1 N/m in the paper and in the code). So the paper's sum is in joules, and with
  that weight the force part dominates V (a force error of 100 N is 5000 J, the
  mechanical energy of a 1 mrad error about 0.01 J).
* **Scaled parts** (dimensionless, to compare the three): each part divided by its value
  at one static friction force's worth of error in its own channel (F_s the larger of the
  two directions' static friction of each cylinder in the controller's model):
  V_force over 1/2 sum F_s^2 (= (f~/F_s)^2 for one cylinder), V_observer over
  1/2 sum F_s^2 / (sigma0 K_obs) (a bristle error of F_s/sigma0, = (sigma0 z~/F_s)^2),
  V_mechanical over its value at the standing error e_c that F_s causes against the
  mechanical law at rest, K_P1 e_c + K_D lambda e_c = |J-bar|' F_s (s0 = lambda e_c;
  H and J-bar at the reference's start pose). 1 means: as large as an uncompensated
  static friction force would make it.
* **dV/dt**: the backward difference of V between consecutive log rows (0 at the first).
* **N_2** (Eq. A15) at the controller's sample, from K_D, J-bar, Sigma1, A-hat(z hat, ydot)
  (Eq. 13), K_obs, Sigma0, K_P1, lambda, K_P (:func:`n2_matrix`, the one home of its
  entries: ``hydrocascade check-gains`` takes its block condition from it too), and
  **alpha** = its smallest eigenvalue (Eq. A22-A23) (:func:`n2_alpha`).
* **D-bar**: the norm of the disturbance vector D (Eq. A16) at the row's state,
  D = [J-bar' Sigma1 A~ z; 0; -Sigma0 K_obs^-1 A~ z; 0] with A~ = A(z, ydot) -
  A-hat(z hat, ydot) (Eq. A2) and z the true bristle state: the smallest D-bar that Eq.
  A24 -> A25 can use at that instant (:func:`disturbance_norm`).
* **||rho||**, rho = [s0; e; z~; f~] (Eq. A12), and the **residual-set bound**
  D-bar/alpha (Eq. A26, Eq. 21): while ||rho|| > D-bar/alpha, Eq. A25 makes V decrease,
  and |e| <= ||rho||, so D-bar/alpha bounds |e| in the set. Where alpha = 0 (the piston
  at rest or the observer's bristle inside its break-away deflection make A-hat = 0, as
  the paper notes after Eq. A16) there is no finite set and the log holds -1.

The entries of N_2, D and rho carry different units (N m s/rad^2, N/(m s), 1/s ...), so
alpha, D-bar and the bound depend on the unit system, as Gershgorin's bound of Eq. 20
does (docs/errata.md E9); they are SI numbers here.

From the logs, :func:`stability_report` reports per phase whether the error stayed inside
the set, how often V rose, and where V rose although Eq. A25 forbids it (or the error
left the set), which assumption of the proof failed there (:func:`row_causes`):
valve saturation, dead-zone mismatch, spool lag, model error, no friction compensation,
or none of these (the sampled controller itself).
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from typing import Any

import numpy as np

from . import friction as fr
from . import hydraulics as hy
from ._jit import jit, jit_hot
from .actuators import (
    A_A,
    A_B,
    BETA,
    DP_E,
    FS,
    K_A,
    K_B,
    P_R,
    P_S,
    S0,
    STROKE,
    U_HI,
    U_LO,
    U_MAX,
    V_A0,
    V_B0,
)

__all__ = ["lyapunov_parts", "model_rate", "observer_rate", "n2_matrix", "n2_alpha",
           "smallest_eigenvalue", "disturbance_norm", "rho_norm", "characteristic_weights",
           "row_causes", "stability_report", "format_report", "CAUSES", "CAUSE_TEXT",
           "RISE_TOLERANCE", "CAUSE_SHARE"]


# ------------------------------------------------------------------------------ kernels
@jit_hot
def lyapunov_parts(H, s0, e, z, z_hat, f_h, f_hd, K_P1, K_obs, sigma0):
    """The parts of V (Eq. A11): (V_mechanical, V_observer, V_force) [J].

    V_mechanical = 1/2 s0'H s0 + 1/2 K_P1 e'e, V_observer = 1/2 sum sigma0 (z - z_hat)^2 /
    K_obs (0 when K_obs <= 0: the term is dropped), V_force = 1/2 sum (f_h - f_hd)^2 (the
    unit weight of docs/errata.md E8). Arrays over joints (H, s0, e) and cylinders.
    V = (V_mechanical + V_force) + V_observer, the order of
    :func:`hydrocascade.controller.lyapunov_value`.
    """
    n = s0.shape[0]
    sHs = 0.0
    for j in range(n):
        w = 0.0
        for i in range(n):
            w += s0[i] * H[i, j]
        sHs += w * s0[j]
    ee = 0.0
    for j in range(n):
        ee += e[j] * e[j]
    ff = 0.0
    zz = 0.0
    for i in range(f_h.shape[0]):
        ft = f_h[i] - f_hd[i]
        ff += ft * ft
        zt = z[i] - z_hat[i]
        zz += sigma0[i] * (zt * zt)
    mech = 0.5 * sHs + 0.5 * K_P1 * ee
    force = 0.5 * ff
    obs = 0.5 * zz / K_obs if K_obs > 0.0 else 0.0
    return mech, obs, force


@jit
def model_rate(z, v, sigma0, F_c, F_s, v_s, z_ba):
    """A(z, ydot) of Eq. 8 [1/s]: alpha(z, v) sigma0 |v| / g_ss(v) (Dupont's alpha; z_ba < 0
    for plain LuGre, alpha = 1)."""
    g = fr.g_ss(v, F_c, F_s, v_s)
    return fr.dupont_alpha(z, v, z_ba, g / sigma0) * sigma0 * abs(v) / g


@jit
def observer_rate(z_hat, v, sigma0, F_c, F_s, v_s, z_ba, k_v):
    """A-hat(z hat, ydot) of Eq. 13 [1/s]: alpha(z hat, v) sigma0 m(v) v / g_ss(v), m of Eq.
    A1 (the rate :func:`hydrocascade.friction.observer_step` relaxes z hat with). With
    z_ba < 0 (alpha = 1) it is the worst case A-hat_max of Eq. 20."""
    g = fr.g_ss(v, F_c, F_s, v_s)
    return fr.dupont_alpha(z_hat, v, z_ba, g / sigma0) * sigma0 * (fr.smooth_sign(v, k_v)
                                                                   * v) / g


@jit_hot
def n2_matrix(K_D, K_P1, Lam, K_P, K_obs, J, sigma0, sigma1, A_hat, N):
    """N_2 of Eq. A15 into the leading (2 n_j + 2 n_c) square of N, in the order of rho
    (Eq. A12): s0 (n_j), e (n_j), z~ (n_c), f~ (n_c).

    J: J-bar (n_c, n_j) [m/rad]; sigma0 [N/m], sigma1 [N s/m], A_hat [1/s] per cylinder;
    gains scalar. Entries: [s0, s0] = K_D I + J' Sigma1 K_obs J; [e, e] = K_P1 lambda I;
    [s0, z~] = [z~, s0]' = 1/2 J' Sigma1 A-hat; [z~, z~] = Sigma0 K_obs^-1 A-hat (+inf for
    K_obs <= 0: z~ is then not part of V, :func:`n2_alpha` leaves it out);
    [f~, f~] = K_P I (the weight of docs/errata.md E8); all other entries 0.
    """
    nj = J.shape[1]
    nc = J.shape[0]
    m = 2 * nj + 2 * nc
    for a in range(m):
        for b in range(m):
            N[a, b] = 0.0
    for j in range(nj):
        for k in range(nj):
            acc = K_D if j == k else 0.0
            for i in range(nc):
                acc += K_obs * (J[i, j] * sigma1[i] * J[i, k])
            N[j, k] = acc
        N[nj + j, nj + j] = K_P1 * Lam
    z0 = 2 * nj
    f0 = 2 * nj + nc
    for i in range(nc):
        for j in range(nj):
            c = 0.5 * J[i, j] * sigma1[i] * A_hat[i]
            N[j, z0 + i] = c
            N[z0 + i, j] = c
        N[z0 + i, z0 + i] = sigma0[i] * A_hat[i] / K_obs if K_obs > 0.0 else math.inf
        N[f0 + i, f0 + i] = K_P


@jit_hot
def smallest_eigenvalue(A, m):
    """The smallest eigenvalue of the symmetric leading m x m block of A (cyclic Jacobi
    rotations in place: A is overwritten; accurate to about 1e-16 of A's largest entry)."""
    if m == 1:
        return A[0, 0]
    for _sweep in range(100):
        off = 0.0
        diag = 0.0
        for p in range(m):
            diag += A[p, p] * A[p, p]
            for q in range(p + 1, m):
                off += A[p, q] * A[p, q]
        if not off > 1e-34 * diag:
            break
        for p in range(m - 1):
            for q in range(p + 1, m):
                apq = A[p, q]
                if apq == 0.0:
                    continue
                theta = (A[q, q] - A[p, p]) / (2.0 * apq)
                if abs(theta) > 1e150:
                    t = 0.5 / theta
                else:
                    t = 1.0 / (abs(theta) + math.sqrt(theta * theta + 1.0))
                    if theta < 0.0:
                        t = -t
                c = 1.0 / math.sqrt(t * t + 1.0)
                s = t * c
                tau = s / (1.0 + c)
                A[p, p] -= t * apq
                A[q, q] += t * apq
                A[p, q] = 0.0
                A[q, p] = 0.0
                for r in range(m):
                    if r != p and r != q:
                        g = A[r, p]
                        h = A[r, q]
                        A[r, p] = g - s * (h + g * tau)
                        A[p, r] = A[r, p]
                        A[r, q] = h + s * (g - h * tau)
                        A[q, r] = A[r, q]
    lo = A[0, 0]
    for p in range(1, m):
        if A[p, p] < lo:
            lo = A[p, p]
    return lo


@jit_hot
def n2_alpha(N, nj, nc, K_obs, W):
    """alpha = lambda_min(N_2) (Eq. A22) of the matrix :func:`n2_matrix` wrote into N, with
    the z~ rows left out when K_obs <= 0; W is a work array of N's size."""
    m = 0
    full = 2 * nj + 2 * nc
    z0 = 2 * nj
    for a in range(full):
        if K_obs <= 0.0 and z0 <= a < z0 + nc:
            continue
        n = 0
        for b in range(full):
            if K_obs <= 0.0 and z0 <= b < z0 + nc:
                continue
            W[m, n] = N[a, b]
            n += 1
        m += 1
    return smallest_eigenvalue(W, m)


@jit_hot
def disturbance_norm(J, sigma0, sigma1, A_tilde, z, K_obs):
    """||D|| of Eq. A16: D = [J' Sigma1 A~ z; 0; -Sigma0 K_obs^-1 A~ z; 0] (the z~ rows only
    when K_obs > 0). J (n_c, n_j); per cylinder sigma0, sigma1, A~ [1/s], z the true
    bristle deflection [m]."""
    nj = J.shape[1]
    nc = J.shape[0]
    d2 = 0.0
    for j in range(nj):
        s = 0.0
        for i in range(nc):
            s += J[i, j] * (sigma1[i] * A_tilde[i] * z[i])
        d2 += s * s
    if K_obs > 0.0:
        for i in range(nc):
            w = sigma0[i] * A_tilde[i] * z[i] / K_obs
            d2 += w * w
    return math.sqrt(d2)


@jit_hot
def rho_norm(s0, e, z, z_hat, f_h, f_hd, K_obs):
    """||rho|| of Eq. A12, rho = [s0; e; z~; f~] (z~ only when K_obs > 0), in SI numbers."""
    r2 = 0.0
    for j in range(s0.shape[0]):
        r2 += s0[j] * s0[j] + e[j] * e[j]
    for i in range(f_h.shape[0]):
        ft = f_h[i] - f_hd[i]
        r2 += ft * ft
        if K_obs > 0.0:
            zt = z[i] - z_hat[i]
            r2 += zt * zt
    return math.sqrt(r2)


@jit
def _lag_force_rates(u, x, y, p_a, p_b, cyl, out):
    """g_u(dead_zone(u)) - g_u(x) per row and cylinder [N/s]: the force rate a lag-free valve
    would add to the actual one (x the logged opening), at the logged y and pressures."""
    for r in range(u.shape[0]):
        for i in range(u.shape[1]):
            c = cyl[i]
            yi = min(max(y[r, i], 0.0), c[STROKE])
            xf = hy.dead_zone(u[r, i], c[U_LO], c[U_HI], c[U_MAX])
            gf = hy.g_u(xf, yi, p_a[r, i], p_b[r, i], c[A_A], c[A_B], c[STROKE], c[V_A0],
                        c[V_B0], c[BETA], c[P_S], c[P_R], c[K_A], c[K_B], c[DP_E])
            ga = hy.g_u(x[r, i], yi, p_a[r, i], p_b[r, i], c[A_A], c[A_B], c[STROKE],
                        c[V_A0], c[V_B0], c[BETA], c[P_S], c[P_R], c[K_A], c[K_B], c[DP_E])
            out[r, i] = gf - ga


@jit
def _lag_force_error(delta, t, K_P, out):
    """The force error the lag alone leaves [N]: the force loop of Eq. A8 driven by the
    lag's force-rate deficit, d f_lag/dt = -K_P f_lag - delta, delta held over each row
    interval (exact for a held delta), from f_lag = 0 at the first row."""
    for i in range(delta.shape[1]):
        out[0, i] = 0.0
    for r in range(1, delta.shape[0]):
        h = t[r] - t[r - 1]
        if K_P > 0.0:
            a = math.exp(-K_P * h)
            b = -math.expm1(-K_P * h) / K_P
        else:
            a = 1.0
            b = h
        for i in range(delta.shape[1]):
            out[r, i] = a * out[r - 1, i] - b * delta[r - 1, i]


# ----------------------------------------------------------------- the weights (Python)
def characteristic_weights(gains, fric: np.ndarray, H: np.ndarray, J: np.ndarray
                           ) -> np.ndarray:
    """(1/V_mechanical_c, 1/V_observer_c, 1/V_force_c): the reciprocals of the parts' values at
    one static friction force's worth of error (module docstring), 0 where a part has no
    such value (K_obs = 0: no observer part; K_P1 = K_D = 0: no static stiffness).

    gains: the cascade's gains (Lambda, K_P1, K_D, K_obs); fric: the controller's friction
    table (:func:`hydrocascade.actuators.friction_table`, (2, n_c, 7)); H (n_j, n_j) and
    J-bar (n_c, n_j) at the reference's start pose.
    """
    f_c = np.max(fric[:, :, FS], axis=0)  # N, per cylinder
    sigma0 = fric[0, :, S0]
    v_force = 0.5 * float(np.sum(f_c * f_c))
    w_force = 1.0 / v_force if v_force > 0 else 0.0
    w_obs = 0.0
    if gains.K_obs > 0:
        v_obs = 0.5 * float(np.sum(f_c * f_c / sigma0)) / gains.K_obs
        w_obs = 1.0 / v_obs if v_obs > 0 else 0.0
    stiffness = gains.K_P1 + gains.K_D * gains.Lambda  # N m/rad, the static stiffness at rest
    w_mech = 0.0
    if stiffness > 0:
        e_c = (np.abs(J).T @ f_c) / stiffness  # rad
        v_mech = 0.5 * gains.Lambda ** 2 * float(e_c @ H @ e_c) + 0.5 * gains.K_P1 * float(
            e_c @ e_c)
        w_mech = 1.0 / v_mech if v_mech > 0 else 0.0
    return np.array([w_mech, w_obs, w_force])


# ------------------------------------------------------------------- from the logs
#: a rise of V smaller than this fraction of V is rounding, not a rise
RISE_TOLERANCE = 1e-12
#: a cause is named for a phase when it accounts for at least this share of the rows
#: where the proof's claims failed
CAUSE_SHARE = 0.05
#: the assumptions of the proof that :func:`row_causes` checks, in report order
CAUSES = ("valve_saturation", "dead_zone", "spool_lag", "model_error", "no_compensation",
          "other")
CAUSE_TEXT = {
    "valve_saturation": "valve saturation (|u| at the command limit: Eq. 18 not realised)",
    "dead_zone": "dead-zone mismatch (the command inside the plant's overlap band while the "
                 "controller's valve model had it open, or the reverse)",
    "spool_lag": "spool lag (the force error the lag alone leaves, the force loop of Eq. A8 "
                 "driven by the force rate a lag-free valve would have added, is at least the "
                 "rest of the force error)",
    "model_error": "model error (controller.model_error is set)",
    "no_compensation": "no friction compensation (the proof's Eq. A5 assumes the observer's "
                       "estimate)",
    "other": "none of these (the sampled controller itself: zero-order hold, df_Hd/dt by "
             "difference, Eq. 18 inverted once per sample)",
}
MONITOR_NEEDED = ("lyapunov_V", "lyapunov_V_mechanical", "lyapunov_V_observer",
                  "lyapunov_V_force", "lyapunov_V_rate", "stability_alpha", "stability_D_bar",
                  "stability_rho_norm", "stability_residual_bound")


def has_monitor(topics: Mapping) -> bool:
    """Whether a log's ``/controller/state`` holds the stability monitor's fields."""
    ctl = topics.get("/controller/state", {})
    return all(f in ctl for f in MONITOR_NEEDED)


def _compensating(cfg) -> bool:
    from .config import controller_model_config

    return bool(cfg.controller.friction_compensation
                and controller_model_config(cfg).friction.enabled)


def row_causes(time: np.ndarray, topics: Mapping, cylinder_names, cfg
               ) -> dict[str, np.ndarray]:
    """For every log row, which assumption of the proof did not hold (bool arrays by
    :data:`CAUSES` name, ``other`` left out; computed from the logged fields and the run's
    configuration):

    * ``valve_saturation``: some |u| at its cylinder's ``valve.command_limit``;
    * ``dead_zone``: some command inside the plant's overlap band [u_lo, u_hi] while the
      controller's valve model gives it a nonzero opening (its own band with the dead-zone
      inverse, none without), or outside the plant's band while the model has it closed;
    * ``spool_lag``: for some cylinder, the force error that the lag alone leaves is at
      least half the force error f~ = f_H - f_Hd. The lag's force-rate deficit is
      delta = g_u(x(u)) - g_u(x) (x(u) the opening a lag-free valve gives the held command,
      x the logged opening, g_u of the plant at the logged stroke and pressures), and the
      force error it leaves is the force loop of Eq. A8 driven by it,
      d f_lag/dt = -K_P f_lag - delta (:func:`_lag_force_error`); the criterion is
      |f_lag| >= |f~| / 2 with f_lag != 0;
    * ``model_error``: every row, when ``controller.model_error`` is set;
    * ``no_compensation``: every row, when the controller does not compensate friction.
    """
    from .actuators import cylinder_table
    from .config import controller_model_config

    names = list(cylinder_names)
    cs = topics["/cylinder/state"]
    ct = topics["/controller/state"]
    u = np.asarray(cs["valve_command"], dtype=float)
    k = u.shape[0]
    plant = cylinder_table(cfg, names)
    model = cylinder_table(controller_model_config(cfg), names)
    sat = np.any(np.abs(u) >= plant[:, U_MAX] - 1e-12, axis=1)
    closed_plant = (u >= plant[:, U_LO]) & (u <= plant[:, U_HI])
    if cfg.controller.deadzone_inverse:
        closed_model = (u >= model[:, U_LO]) & (u <= model[:, U_HI])
    else:  # the controller takes the valve for critical-centre: closed only at u = 0
        closed_model = u == 0.0
    dz = np.any(closed_plant != closed_model, axis=1)
    delta = np.zeros_like(u)
    _lag_force_rates(u, np.asarray(cs["opening"], dtype=float), np.asarray(cs["y"], dtype=float),
                     np.asarray(cs["p_a"], dtype=float), np.asarray(cs["p_b"], dtype=float),
                     plant, delta)
    f_lag = np.zeros_like(u)
    _lag_force_error(delta, np.asarray(time, dtype=float), float(cfg.controller.gains.K_P),
                     f_lag)
    f_err = np.asarray(cs["f_hydraulic"]) - np.asarray(ct["f_hydraulic_desired"])
    lag = np.any((f_lag != 0.0) & (np.abs(f_lag) >= np.abs(f_err - f_lag)), axis=1)
    return {"valve_saturation": sat, "dead_zone": dz, "spool_lag": lag,
            "model_error": np.full(k, bool(cfg.controller.model_error)),
            "no_compensation": np.full(k, not _compensating(cfg))}


def _max(a: np.ndarray) -> float | None:
    return float(np.max(a)) if a.size else None


def stability_report(time: np.ndarray, topics: Mapping, cylinder_names, cfg) -> dict[str, Any]:
    """Per phase of the run's trajectory (and the whole run): did the error stay inside the
    residual set, how often did V rise, and which assumption of the proof failed where its
    claims did not hold. From the logged monitor fields (:func:`has_monitor`) and the
    run's configuration; JSON-ready, SI units.

    Per row: the bound b = D-bar/alpha (infinite where alpha = 0); ``inside``: ||e|| <= b;
    ``rose``: dV/dt > 0 by more than rounding (:data:`RISE_TOLERANCE` of V per row);
    ``forbidden``: Eq. A25 forbids a rise, alpha ||rho|| >= D-bar, at the row and at the row
    before (the difference spans both); the proof's claims fail on the rows where V rose
    although forbidden, or where the error is outside the set. Those rows' causes
    (:func:`row_causes`) are counted; a cause with at least :data:`CAUSE_SHARE` of them is
    named in ``failed`` (``other`` when none of the listed assumptions failed).

    Per phase: ``samples``; ``max_abs_error`` (max ||e||, rad); ``alpha`` min/max and the
    fraction of rows with alpha = 0; ``D_bar_max``; ``bound_constant`` = max D-bar / min
    alpha (the constants of Eq. A23 and A25 over the phase; None when infinite);
    ``bound_min`` (the smallest finite instantaneous bound; None if none);
    ``inside_fraction``, ``inside``; ``V_rose_fraction``; ``forbidden_rise_fraction``;
    ``outside_fraction``; ``failure_fraction``; ``causes`` (share of the failure rows per
    cause); ``failed`` (cause names); ``peaks`` of V and its parts (paper's form, J, and
    scaled) and of |dV/dt|.
    """
    from .trajectory import phases

    t = np.asarray(time, dtype=float)
    arm = topics["/arm/state"]
    ct = topics["/controller/state"]
    e = np.asarray(arm["q_error"], dtype=float)
    e_norm = np.sqrt(np.sum(e * e, axis=1)) if e.ndim == 2 else np.abs(e)
    V = np.asarray(ct["lyapunov_V"], dtype=float)
    rate = np.asarray(ct["lyapunov_V_rate"], dtype=float)
    alpha = np.asarray(ct["stability_alpha"], dtype=float)
    D = np.asarray(ct["stability_D_bar"], dtype=float)
    rho = np.asarray(ct["stability_rho_norm"], dtype=float)
    b_log = np.asarray(ct["stability_residual_bound"], dtype=float)
    bound = np.where(b_log >= 0.0, b_log, np.inf)
    dt = np.diff(t, prepend=t[0])
    rose = (rate > 0.0) & (rate * dt > RISE_TOLERANCE * np.abs(V))
    forbid_here = alpha * rho >= D
    forbid = forbid_here & np.concatenate([[True], forbid_here[:-1]])
    forbidden_rise = rose & forbid
    outside = e_norm > bound
    failure = forbidden_rise | outside
    causes = row_causes(t, topics, cylinder_names, cfg)
    listed = np.zeros(len(t), dtype=bool)
    for c in causes.values():
        listed |= c
    causes["other"] = ~listed
    parts = {"V": V}
    for p in ("mechanical", "observer", "force"):
        parts[f"V_{p}"] = np.asarray(ct[f"lyapunov_V_{p}"], dtype=float)
        if f"lyapunov_V_{p}_scaled" in ct:
            parts[f"V_{p}_scaled"] = np.asarray(ct[f"lyapunov_V_{p}_scaled"], dtype=float)

    def summary(sel: np.ndarray) -> dict:
        n = int(np.sum(sel))
        out: dict[str, Any] = {"samples": n}
        if n == 0:
            return out
        a = alpha[sel]
        fin = bound[sel][np.isfinite(bound[sel])]
        n_fail = int(np.sum(failure[sel]))
        shares = {c: (float(np.sum(causes[c][sel] & failure[sel])) / n_fail if n_fail else 0.0)
                  for c in CAUSES}
        failed = [c for c in CAUSES if n_fail and shares[c] >= CAUSE_SHARE]
        a_min = float(np.min(a))
        d_max = float(np.max(D[sel]))
        out.update({
            "max_abs_error": float(np.max(e_norm[sel])),
            "alpha_min": a_min, "alpha_max": float(np.max(a)),
            "alpha_zero_fraction": float(np.mean(a <= 0.0)),
            "D_bar_max": d_max,
            "bound_constant": d_max / a_min if a_min > 0 else None,
            "bound_min": float(np.min(fin)) if fin.size else None,
            "inside_fraction": float(np.mean(~outside[sel])),
            "outside_samples": int(np.sum(outside[sel])),
            "inside": bool(not np.any(outside[sel])),
            "V_rose_fraction": float(np.mean(rose[sel])),
            "forbidden_rise_fraction": float(np.mean(forbidden_rise[sel])),
            "outside_fraction": float(np.mean(outside[sel])),
            "failure_fraction": n_fail / n,
            "causes": shares, "failed": failed,
            "peaks": {k_: float(np.max(v[sel])) for k_, v in parts.items()}
                     | {"abs_V_rate": float(np.max(np.abs(rate[sel])))},
        })
        return out

    report: dict[str, Any] = {"phases": {}, "whole": summary(np.ones(len(t), dtype=bool)),
                              "compensation": _compensating(cfg),
                              "model_error": sorted(cfg.controller.model_error)}
    for name, t0, t1 in phases(cfg):
        sel = (t >= t0) & (t < t1)
        if np.any(sel):
            report["phases"][name] = summary(sel)
    return report


def _pct(x: float | None) -> str:
    if x is None:
        return "-"
    return f"{100 * x:.1f} %" if x == 0 or x >= 0.001 else f"{100 * x:.2g} %"


def verdict_lines(report: Mapping) -> list[str]:
    """One sentence per phase: inside the set or not, how often V rose, what failed."""
    lines = []
    for name, ph in report.get("phases", {}).items():
        if not ph.get("samples"):
            continue
        if ph["inside"]:
            where = "the error stayed inside the residual set" + (
                "" if ph["alpha_zero_fraction"] < 1.0 else
                " (unbounded: alpha = 0 throughout)")
        else:
            where = (f"the error left the residual set on {ph['outside_samples']} of "
                     f"{ph['samples']} samples ({_pct(ph['outside_fraction'])})")
        s = (f"{name}: {where}; V rose on {_pct(ph['V_rose_fraction'])} of samples, "
             f"{_pct(ph['forbidden_rise_fraction'])} where Eq. A25 forbids it")
        if ph["failed"]:
            named = ", ".join(f"{c.replace('_', ' ')} {_pct(ph['causes'][c])}"
                              for c in ph["failed"])
            s += f"; assumptions failed there: {named}"
        else:
            s += "; none of the proof's claims failed"
        lines.append(s)
    return lines


def format_report(report: Mapping) -> str:
    """:func:`verdict_lines` with the legend of the causes."""
    lines = verdict_lines(report)
    used = sorted({c for ph in report.get("phases", {}).values() for c in ph.get("failed", [])},
                  key=CAUSES.index)
    if used:
        lines.append("causes: " + "; ".join(f"{c.replace('_', ' ')}: {CAUSE_TEXT[c]}"
                                            for c in used))
    return "\n".join(lines)
