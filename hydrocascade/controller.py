"""The paper's cascade controller and an open-loop player (built-in controllers).

A controller is sampled at ``controller.rate`` (zero-order hold on its output). Any class
constructed with a :class:`~hydrocascade.controllers.api.Context` and with this shape can
be run in the loop (:class:`Controller`, :mod:`hydrocascade.controllers`, docs/controllers.md):

    class MyController:
        telemetry_fields = (TelemetryField("e_y", "m", "cylinder", "..."),)  # optional
        def __init__(self, ctx: Context): ...
        def reset(self, t: float, meas: Measurement) -> None: ...
        def update(self, t: float, meas: Measurement) -> np.ndarray:  # valve commands (V)

The cascade controller is one of them: a compiled kernel (:func:`cascade_kernel`, calling
:func:`cascade_update`) that the loop calls inline, telemetry
:data:`~hydrocascade.logfields.CASCADE_TELEMETRY` and a probe (:func:`cascade_probe`) that
evaluates the Lyapunov function from the plant's true state at each log row. Its
telemetry includes the stability monitor (:mod:`hydrocascade.stability`, docs/stability.md):
alpha = lambda_min(N_2) at each sample, V's parts, dV/dt, D-bar and the residual set at
each log row.

The cascade controller (paper section 3), per sample of period T:

* errors (Eq. 15-17): e = q - q_d, qdot_r = qdot_d - Lambda e, s0 = qdot - qdot_r;
* friction observer (Eq. 11-13, A1) on y-dot = J-bar qdot of the controller's model:
  dz^/dt = ydot - A^(z^, ydot) z^ - K_obs J-bar s0, f_f^ = S0 z^ + S1 dz^/dt + S2 ydot
  (exact exponential step over T);
* mechanical law (Eq. 14): J-bar^T f_Hd = H qddot_r + C(q, qdot) qdot_r + G - K_P1 e - K_D s0,
  plus f_f^; H, C and G from the controller's *own* MuJoCo model at the measured q, qdot;
* hydraulic law (Eq. 18): g_u = -f_q + df_Hd/dt - K_P (f_H - f_Hd) - J-bar s0, inverted to the
  valve opening x (branch by the sign of g_u), then the dead-zone inverse to the command u.

df_Hd/dt is a backward difference of f_Hd over one sample (``fhd_derivative =
"difference"``, the default) or zero. The analytic derivative would need qddot, which
is not measured (only its model-based estimate through f_H - f_f^, which carries the
force error back into the law); the one-sample difference is what a DS1104-class
implementation computes, and docs/controller.md reports how much the choice moves the
tracking error.
"""

from __future__ import annotations

import csv
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import NamedTuple, Protocol

import mujoco
import numpy as np

from . import friction as fr
from . import hydraulics as hy
from ._jit import Specialised, jit, jit_hot, jit_inline
from ._mjc import (
    F_COMVEL,
    F_CRB,
    F_FULLM,
    F_MAKEM,
    F_RNE,
    call_md,
    call_md_int_ptr,
    call_md_ptr,
)
from .actuators import (
    A_A,
    A_B,
    BETA,
    C_LI,
    DP_E,
    FM_LUGRE,
    FM_VISCOUS,
    K_A,
    K_B,
    P_R,
    P_S,
    STROKE,
    U_HI,
    U_LO,
    U_MAX,
    V_A0,
    V_B0,
    cylinder_table,
    direction_params,
    friction_modes,
    friction_table,
    pressure_table,
)
from .config import Config, ConfigError, GainsConfig, controller_model_config
from .controllers.api import Compiled, Context, Measurement, Truth
from .logfields import CASCADE_TELEMETRY, MONITOR_TELEMETRY, CascadeTel
from .model import (
    ArmModel,
    Dynamics,
    ModelRecord,
    build_model,
    cylinder_rows,
    model_record,
    pose_at,
)
from .stability import (
    characteristic_weights,
    disturbance_norm,
    lyapunov_parts,
    model_rate,
    n2_alpha,
    n2_matrix,
    observer_rate,
    rho_norm,
)
from .trajectory import Reference, reference_at_kernel


@dataclass
class Telemetry:
    """What the cascade controller computed at its last sample (its f_Hd, f_f hat, z hat
    and V are the views of its logged telemetry, ``/controller/state``)."""

    n_joints: int
    n_cylinders: int
    q_desired: np.ndarray = field(init=False)
    qdot_desired: np.ndarray = field(init=False)
    qddot_desired: np.ndarray = field(init=False)
    s0: np.ndarray = field(init=False)
    f_hydraulic_desired: np.ndarray = field(init=False)
    f_friction_estimate: np.ndarray = field(init=False)
    z_estimate: np.ndarray = field(init=False)
    inertia: np.ndarray = field(init=False)  # H(q) at the sample, for the Lyapunov function
    lyapunov_V: np.ndarray = field(init=False)  # (1,): V at the last log row (the probe's)
    #: the logged telemetry's buffer (:class:`~hydrocascade.controllers.api.TelemetryBuffer`)
    buffer: object = None

    def __post_init__(self):
        nj, nc = self.n_joints, self.n_cylinders
        for name in ("q_desired", "qdot_desired", "qddot_desired", "s0"):
            setattr(self, name, np.zeros(nj))
        if self.buffer is None:
            from .controllers.api import TelemetryBuffer

            self.buffer = TelemetryBuffer(CASCADE_TELEMETRY, nj, nc)
        # the logged fields are views of the buffer; those a variant does not log, its own
        for name, n in (("f_hydraulic_desired", nc), ("f_friction_estimate", nc),
                        ("z_estimate", nc), ("lyapunov_V", 1)):
            view = getattr(self.buffer, name, None)
            setattr(self, name, view if view is not None else np.zeros(n))
        # the stability monitor's fields (hydrocascade.stability): views of the buffer too,
        # or (a variant that does not log them) one array of its own, consecutive as in
        # the buffer
        if all(getattr(self.buffer, f.name, None) is not None for f in MONITOR_TELEMETRY):
            for f in MONITOR_TELEMETRY:
                setattr(self, f.name, getattr(self.buffer, f.name))
            self.monitor = _monitor_view(self.buffer)
        else:
            self.monitor = np.zeros(len(MONITOR_TELEMETRY))
            for i, f in enumerate(MONITOR_TELEMETRY):
                setattr(self, f.name, self.monitor[i:i + 1])
        self.inertia = np.zeros((nj, nj))
        # where each field of CASCADE_TELEMETRY starts in the logged buffer (-1: not logged)
        starts, n = {}, 0
        for f in self.buffer.fields:
            starts[f.name] = n
            n += 1 if f.shape == "scalar" else (nj if f.shape == "joint" else nc)
        self.at = np.array([starts.get(f.name, -1) for f in CASCADE_TELEMETRY], dtype=np.int64)


class Controller(Protocol):
    """The protocol of a controller in the loop (:mod:`hydrocascade.controllers.api`)."""

    def reset(self, t: float, meas: Measurement) -> None: ...

    def update(self, t: float, meas: Measurement) -> np.ndarray: ...


# ------------------------------------------------------------------ kernels
@jit_hot
def observer_update(z_hat, ydot, corr, T, fric, pdep, fmode, p_a, p_b, k_v, f_hat):
    """Eq. 11-13 for every cylinder over one sample T (z_hat updated in place).

    A cylinder the model believes frictionless has f_f hat = 0; a viscous one sigma2 ydot
    (no observer state); LuGre and LuGre-Dupont cylinders the observer of Eq. 11-13.
    """
    for i in range(z_hat.shape[0]):
        s0, s1, s2, fc, fs, vs, zba = direction_params(fric, pdep, i, ydot[i], p_a[i], p_b[i])
        if fmode[i] >= FM_LUGRE:
            z_hat[i], f_hat[i] = fr.observer_step(z_hat[i], ydot[i], corr[i], T, s0, s1, s2,
                                                  fc, fs, vs, zba, k_v)
        elif fmode[i] == FM_VISCOUS:
            f_hat[i] = s2 * ydot[i]
        else:
            f_hat[i] = 0.0


@jit_hot
def force_law(f_hd, fhd_rate, y, ydot, p_a, p_b, jbar_s0, K_P, cyl, deadzone_inverse, u):
    """Eq. 18 for every cylinder: the valve command u (V) that makes f_H track f_Hd."""
    for i in range(y.shape[0]):
        A_a = cyl[i, A_A]
        A_b = cyl[i, A_B]
        yi = min(max(y[i], 0.0), cyl[i, STROKE])
        f_h = hy.hydraulic_force(p_a[i], p_b[i], A_a, A_b)
        fq = hy.f_q(yi, ydot[i], p_a[i], p_b[i], A_a, A_b, cyl[i, STROKE], cyl[i, V_A0],
                    cyl[i, V_B0], cyl[i, BETA], cyl[i, C_LI])
        g = -fq + fhd_rate[i] - K_P * (f_h - f_hd[i]) - jbar_s0[i]
        x = hy.g_u_inverse(g, yi, p_a[i], p_b[i], A_a, A_b, cyl[i, STROKE], cyl[i, V_A0],
                           cyl[i, V_B0], cyl[i, BETA], cyl[i, P_S], cyl[i, P_R], cyl[i, K_A],
                           cyl[i, K_B], cyl[i, DP_E])
        if deadzone_inverse:
            u[i] = hy.dead_zone_inverse(x, cyl[i, U_LO], cyl[i, U_HI], cyl[i, U_MAX])
        else:
            u[i] = x * cyl[i, U_MAX]
    return u


@jit
def lyapunov_value(H, s0, e, z, z_hat, f_h, f_hd, K_P1, K_obs, sigma0):
    """V of Eq. A11 with z~ = z - z_hat and f~ = f_h - f_hd (arrays over joints/cylinders):
    the sum of :func:`hydrocascade.stability.lyapunov_parts`,
    (V_mechanical + V_force) + V_observer."""
    mech, obs, force = lyapunov_parts(H, s0, e, z, z_hat, f_h, f_hd, K_P1, K_obs, sigma0)
    v = mech + force
    if K_obs > 0.0:
        v += obs
    return v


def lyapunov(H, s0, e, z_tilde, f_tilde, gains: GainsConfig, sigma0) -> float:
    """V of Eq. A11: 1/2 s0'H s0 + 1/2 e'K_P1 e + 1/2 z~'S0 K_obs^-1 z~ + 1/2 f~'f~.

    The paper adds J and N^2 with an implicit unit weight (docs/errata.md, E8);
    so does this function. With K_obs = 0 the observer term is dropped.
    """
    f = np.atleast_1d(np.asarray(f_tilde, dtype=float))
    z = np.atleast_1d(np.asarray(z_tilde, dtype=float))
    return float(lyapunov_value(np.atleast_2d(np.asarray(H, dtype=float)),
                                np.atleast_1d(np.asarray(s0, dtype=float)),
                                np.atleast_1d(np.asarray(e, dtype=float)), z, np.zeros_like(z),
                                f, np.zeros_like(f), float(gains.K_P1), float(gains.K_obs),
                                np.atleast_1d(np.asarray(sigma0, dtype=float))))


@jit_hot
def _bias(fns, m, d, qvel, dadr, v, rne, out):
    """out = C(q, v) v + G(q) of the controller's model at its current position."""
    for j in range(dadr.shape[0]):
        qvel[dadr[j]] = v[j]
    call_md(fns[F_COMVEL], m, d)
    call_md_int_ptr(fns[F_RNE], m, d, 0, rne.ctypes.data)
    for j in range(dadr.shape[0]):
        out[j] = rne[dadr[j]]


@jit_hot
def _solve_transposed(J, b, x, lu):
    """x = J^-T b (Gaussian elimination with partial pivoting on J^T and b, copied into the
    scratch ``lu`` (n, n + 1); one division for n = 1)."""
    n = b.shape[0]
    if n == 1:
        x[0] = b[0] / J[0, 0]
        return
    for i in range(n):
        for k in range(n):
            lu[i, k] = J[k, i]
        lu[i, n] = b[i]
    for c in range(n):
        p = c
        for i in range(c + 1, n):
            if abs(lu[i, c]) > abs(lu[p, c]):
                p = i
        if p != c:
            for k in range(n + 1):
                lu[c, k], lu[p, k] = lu[p, k], lu[c, k]
        for i in range(c + 1, n):
            f = lu[i, c] / lu[c, c]
            for k in range(c, n + 1):
                lu[i, k] -= f * lu[c, k]
    for i in range(n - 1, -1, -1):
        s = lu[i, n]
        for k in range(i + 1, n):
            s -= lu[i, k] * x[k]
        x[i] = s / lu[i, i]


# rows of the controller's work array
(_W_E, _W_EDOT, _W_QDR, _W_QDDR, _W_S0, _W_TAU, _W_G, _W_C, _W_CP, _W_CM, _W_Y, _W_YDOT,
 _W_JS0, _W_CORR, _W_FHD, _W_V, _W_REF) = range(17)
N_WORK_ROWS = _W_REF + 4  # the reference's four rows (q_d ... qdddot_d) last


class CascadeGains(NamedTuple):
    """The paper's gains (section 4): lambda [1/s] (Eq. 16), K_P1 [N m/rad] and K_D
    [N m s/rad] (Eq. 14), K_obs [-] (Eq. 12), K_P [1/s] (Eq. 18), k_v [s/m] (Eq. A1)."""

    Lambda: float
    K_P1: float
    K_D: float
    K_obs: float
    K_P: float
    k_v: float


class CascadeParams(NamedTuple):
    """What the cascade controller is: its reference (kernel parameters of
    :func:`hydrocascade.trajectory.reference_at`), gains, sample period T [s], switches,
    and its model of the actuators (the tables of :mod:`hydrocascade.actuators`)."""

    traj: np.ndarray
    gains: CascadeGains
    T: float
    compensate: bool
    use_rate: bool
    deadzone_inverse: bool
    cyl: np.ndarray
    fric: np.ndarray
    pdep: np.ndarray
    fmode: np.ndarray
    fc_mode: int  # FC_OBSERVER, FC_STATIC or FC_ADAPTIVE
    adapt: np.ndarray  # FC_ADAPTIVE: gamma [1/J], theta's bounds lo, hi [-]


class CascadeState(NamedTuple):
    """The controller's state across samples, updated in place: ``first[0]`` = 1 before
    the first sample, the observer's z_hat [m] and f_hat [N], the last f_Hd [N] and its
    rate [N/s], the command u [V], a work array and the adapted friction level theta [-]
    (FC_ADAPTIVE)."""

    first: np.ndarray
    z_hat: np.ndarray
    f_hat: np.ndarray
    f_hd_prev: np.ndarray
    rate: np.ndarray
    u: np.ndarray
    work: np.ndarray
    theta: np.ndarray


class TelemetryRecord(NamedTuple):
    """Views of :class:`Telemetry`'s arrays that a sample writes, and the logged buffer with
    the start of each field of :data:`~hydrocascade.logfields.CASCADE_TELEMETRY` in it
    (``at[CascadeTel.NAME]``, -1 for a field the controller does not log; :func:`tel_set`)."""

    q_d: np.ndarray
    qdot_d: np.ndarray
    qddot_d: np.ndarray
    s0: np.ndarray
    f_hd: np.ndarray
    f_hat: np.ndarray
    z_hat: np.ndarray
    H: np.ndarray
    V: np.ndarray
    buf: np.ndarray
    at: np.ndarray


@jit_inline
def tel_set(tel, field, i, value):
    """Element i of the cascade's telemetry field ``field`` (``CascadeTel.NAME``) := value, if
    the controller logs that field. ``tel`` a :class:`TelemetryRecord`. A new field of the
    cascade is a line of :data:`~hydrocascade.logfields.CASCADE_TELEMETRY` and a call of
    this in :func:`cascade_kernel` or :func:`cascade_probe`."""
    a = tel.at[field]
    if a >= 0:
        tel.buf[a + i] = value


# the stability monitor's telemetry, in the order of MONITOR_TELEMETRY (one view ``out``)
(_M_MECH, _M_OBS, _M_FORCE, _M_MECH_S, _M_OBS_S, _M_FORCE_S, _M_RATE, _M_ALPHA, _M_D,
 _M_RHO, _M_BOUND) = range(11)
# its constants and the probe's state (``state``): the weights of the scaled parts
# (1/V_mechanical_c, 1/V_observer_c, 1/V_force_c), then the last row: has one, t [s], V [J]
_S_W_MECH, _S_W_OBS, _S_W_FORCE, _S_HAS_LAST, _S_T_LAST, _S_V_LAST = range(6)


class MonitorRecord(NamedTuple):
    """The stability monitor's part of the record (:mod:`hydrocascade.stability`): ``out``,
    the view of its telemetry (the fields of
    :data:`~hydrocascade.logfields.MONITOR_TELEMETRY`, consecutive in the telemetry
    buffer); ``state`` (rows ``_S_*``); ``NW``: N_2 and a work matrix (2, 2 n_j + 2 n_c,
    same); ``cw``: per-cylinder work rows sigma0, sigma1, A-hat or A~ (3, n_c). Four arrays,
    so that the loop's call costs little more to dispatch."""

    out: np.ndarray
    state: np.ndarray
    NW: np.ndarray
    cw: np.ndarray


class CascadeRecord(NamedTuple):
    """Everything :func:`cascade_update` takes after the measurement, with the stability
    monitor's record."""

    model: ModelRecord
    params: CascadeParams
    state: CascadeState
    tel: TelemetryRecord
    monitor: MonitorRecord


@jit_inline
def mechanical_terms(t, q, qdot, model, traj, gains, w, H_out, J):
    """Eq. 14-17 at the state (t, q, qdot) from the controller's own model, into the work
    array ``w``: the reference (rows _W_REF..), the errors e, qdot_r, qddot_r, s0, the torque
    H qddot_r + C(q, qdot) qdot_r + G - K_P1 e - K_D s0 (_W_TAU), the bias parts, y, ydot
    and J-bar s0 (_W_JS0); H into ``H_out``, J-bar into ``J``. ``model`` a
    :class:`ModelRecord`, ``traj`` the reference's kernel parameters, ``gains`` a
    :class:`CascadeGains` (lambda, K_P1, K_D)."""
    fns, m, d, qvel, dadr, rne, M = (model.fns, model.m, model.d, model.qvel, model.dadr,
                                     model.rne, model.M)
    nj = q.shape[0]
    nc = J.shape[0]
    Lam = gains.Lambda
    K_P1 = gains.K_P1
    K_D = gains.K_D
    # the reference of every joint (Eq. 22, waypoints, ...) and the errors (Eq. 15-17)
    ref = w[_W_REF:_W_REF + 4, :nj]
    reference_at_kernel(t, traj, ref)
    for j in range(nj):
        e = q[j] - ref[0, j]
        edot = qdot[j] - ref[1, j]
        w[_W_E, j] = e
        w[_W_EDOT, j] = edot
        w[_W_QDR, j] = ref[1, j] - Lam * e
        w[_W_QDDR, j] = ref[2, j] - Lam * edot
        w[_W_S0, j] = edot + Lam * e
    # the controller's model at the measured state (Dynamics.set_state): mj_fwdPosition's
    # parts that H, J-bar and y depend on (not camlight, collision, constraints, the
    # factorisation of M); dy/dt = J-bar qdot below (MuJoCo's actuator_velocity, without
    # the rest of mj_fwdVelocity)
    for j in range(qvel.shape[0]):
        qvel[j] = 0.0
    for j in range(nj):
        qvel[dadr[j]] = qdot[j]
    pose_at(model, q)
    call_md(fns[F_CRB], m, d)
    call_md(fns[F_MAKEM], m, d)
    # H (Dynamics.inertia)
    call_md_ptr(fns[F_FULLM], m, d, M.ctypes.data)
    for i in range(nj):
        for j in range(nj):
            H_out[i, j] = M[dadr[i], dadr[j]]
    # C(q, qdot) qdot_r by polarisation (Dynamics.coriolis_times), then G (Dynamics.gravity)
    any_v = False
    for j in range(nj):
        if w[_W_QDR, j] != 0.0 or qdot[j] != 0.0:
            any_v = True
    if nj == 1 or not any_v:
        for j in range(nj):
            w[_W_C, j] = 0.0
    else:
        for j in range(nj):
            w[_W_V, j] = qdot[j] + w[_W_QDR, j]
        _bias(fns, m, d, qvel, dadr, w[_W_V], rne, w[_W_CP])
        for j in range(nj):
            w[_W_V, j] = qdot[j] - w[_W_QDR, j]
        _bias(fns, m, d, qvel, dadr, w[_W_V], rne, w[_W_CM])
        for j in range(nj):
            w[_W_C, j] = 0.25 * (w[_W_CP, j] - w[_W_CM, j])
    for j in range(nj):
        w[_W_V, j] = 0.0
    _bias(fns, m, d, qvel, dadr, w[_W_V], rne, w[_W_G])
    # Eq. 14 without friction: H qddot_r + C qdot_r + G - K_P1 e - K_D s0
    for i in range(nj):
        hq = 0.0
        for j in range(nj):
            hq += H_out[i, j] * w[_W_QDDR, j]
        w[_W_TAU, i] = (hq + w[_W_C, i] + w[_W_G, i]) - K_P1 * w[_W_E, i] - K_D * w[_W_S0, i]
    # J-bar, y, ydot = J-bar qdot (qvel no longer holds qdot: the bias forces above set it)
    cylinder_rows(model, qdot, J, w[_W_Y, :nc], w[_W_YDOT, :nc])
    for r in range(nc):
        js = 0.0
        for j in range(nj):
            js += J[r, j] * w[_W_S0, j]
        w[_W_JS0, r] = js


#: how the cascade estimates friction (:attr:`CascadeParams.fc_mode`): the LuGre observer
#: (the paper), a static Stribeck feed-forward, the observer scaled by an adapted level
FC_OBSERVER, FC_STATIC, FC_ADAPTIVE = 0, 1, 2


@jit_hot
def static_friction(ydot, fric, pdep, fmode, p_a, p_b, k_v, f_hat):
    """The static Stribeck feed-forward for every cylinder: f_f hat = g_ss(ydot) m(ydot)
    + sigma2 ydot [N] with g_ss the Stribeck curve (:func:`hydrocascade.friction.g_ss`) and
    m(v) = 2/pi atan(k_v v) (Eq. A1) of the model's ydot, parameters of its direction; a
    viscous cylinder sigma2 ydot, a frictionless one 0."""
    for i in range(ydot.shape[0]):
        v = ydot[i]
        s0, s1, s2, fc, fs, vs, zba = direction_params(fric, pdep, i, v, p_a[i], p_b[i])
        if fmode[i] >= FM_LUGRE:
            f_hat[i] = fr.g_ss(v, fc, fs, vs) * fr.smooth_sign(v, k_v) + s2 * v
        elif fmode[i] == FM_VISCOUS:
            f_hat[i] = s2 * v
        else:
            f_hat[i] = 0.0


@jit_hot
def adapt_level(theta, ydot, js0, T, gamma, lo, hi, fric, pdep, fmode, p_a, p_b, f_hat):
    """The adaptive friction level (after Canudas de Wit and Lischinsky, 1997): the
    observer's dynamic part phi = f_f hat - sigma2 ydot [N] is scaled by theta [-],
    adapted by dtheta/dt = -gamma (J-bar s0) phi [gamma in 1/J] over the sample T (Euler,
    projected onto [lo, hi]); f_f hat = theta phi + sigma2 ydot. In place."""
    for i in range(theta.shape[0]):
        if fmode[i] < FM_LUGRE:
            continue
        v = ydot[i]
        s0, s1, s2, fc, fs, vs, zba = direction_params(fric, pdep, i, v, p_a[i], p_b[i])
        phi = f_hat[i] - s2 * v
        th = theta[i] - T * gamma * js0[i] * phi
        theta[i] = min(max(th, lo), hi)
        f_hat[i] = theta[i] * phi + s2 * v


@jit_hot
def cascade_update(t, q, qdot, p_a, p_b, rec):
    """One sample of the cascade controller (paper section 3); the valve command into
    ``rec.state.u``.

    t: sample time (s); q, qdot, p_a, p_b: the measurement; ``rec``: a
    :class:`CascadeRecord` (the controller's model, parameters, state and telemetry).
    Everything is updated in place. (:func:`cascade_kernel` with the measurement as a
    record.)
    """
    cascade_kernel(t, Measurement(q, qdot, p_a, p_b, p_a, p_b), rec, rec.state.u)


@jit_hot
def cascade_kernel(t, meas, rec, u):
    """The cascade's compiled form (:class:`~hydrocascade.controllers.api.Compiled`): one
    sample of the controller (paper section 3) at the measurement ``meas``; the valve
    commands into ``u`` and ``rec.state.u``, everything else in place in ``rec`` (a
    :class:`CascadeRecord`)."""
    q, qdot, p_a, p_b = meas.q, meas.qdot, meas.p_a, meas.p_b
    (traj, gains, T, compensate, use_rate, deadzone_inverse, cyl, fric, pdep, fmode,
     fc_mode, adapt) = rec.params
    state, z_hat, f_hat, f_hd_prev, rate, u_state, work, theta = rec.state
    tel = rec.tel
    q_d, qdot_d, qddot_d, s0_out = tel.q_d, tel.qdot_d, tel.qddot_d, tel.s0
    f_hd_out, f_hat_out, z_hat_out, H_out = tel.f_hd, tel.f_hat, tel.z_hat, tel.H
    J = rec.model.J
    nj = q.shape[0]
    nc = u.shape[0]
    K_obs = gains.K_obs
    K_P = gains.K_P
    k_v = gains.k_v
    w = work
    mechanical_terms(t, q, qdot, rec.model, traj, gains, w, H_out, J)
    for j in range(nj):
        q_d[j] = w[_W_REF, j]
        qdot_d[j] = w[_W_REF + 1, j]
        qddot_d[j] = w[_W_REF + 2, j]
    for r in range(nc):
        w[_W_CORR, r] = K_obs * w[_W_JS0, r]
    # friction observer (Eq. 11-13), or the variant's estimate
    if compensate:
        if fc_mode == FC_STATIC:
            static_friction(w[_W_YDOT], fric, pdep, fmode, p_a, p_b, k_v, f_hat)
        else:
            observer_update(z_hat, w[_W_YDOT], w[_W_CORR], T, fric, pdep, fmode, p_a, p_b,
                            k_v, f_hat)
            if fc_mode == FC_ADAPTIVE:
                adapt_level(theta, w[_W_YDOT], w[_W_JS0], T, adapt[0], adapt[1], adapt[2],
                            fric, pdep, fmode, p_a, p_b, f_hat)
    # J-bar^T f_Hd = tau, plus the friction estimate
    _solve_transposed(J, w[_W_TAU, :nj], w[_W_FHD, :nc], rec.model.lu)
    first = state[0] != 0
    for r in range(nc):
        f_hd = w[_W_FHD, r] + f_hat[r]
        w[_W_FHD, r] = f_hd
        if use_rate and not first:
            rate[r] = (f_hd - f_hd_prev[r]) / T
        else:
            rate[r] = 0.0
        f_hd_prev[r] = f_hd
    state[0] = 0
    # Eq. 18: the valve command
    force_law(w[_W_FHD, :nc], rate, w[_W_Y, :nc], w[_W_YDOT, :nc], p_a, p_b, w[_W_JS0, :nc],
              K_P, cyl, deadzone_inverse, u)
    for r in range(nc):
        u_state[r] = u[r]
    for j in range(nj):
        s0_out[j] = w[_W_S0, j]
    for r in range(nc):
        f_hd_out[r] = w[_W_FHD, r]
        f_hat_out[r] = f_hat[r]
        z_hat_out[r] = z_hat[r]
    # the stability monitor: alpha = lambda_min(N_2) (Eq. A15, A22) at this sample, with
    # A-hat(z hat, ydot) of Eq. 13 (0 without the observer)
    mon = rec.monitor
    cw = mon.cw
    K_D, K_P1, Lam = gains.K_D, gains.K_P1, gains.Lambda
    for r in range(nc):
        s0_, s1_, _s2, fc, fs, vs, zba = direction_params(fric, pdep, r, w[_W_YDOT, r], p_a[r],
                                                          p_b[r])
        cw[0, r] = s0_
        cw[1, r] = s1_
        if compensate and fmode[r] >= FM_LUGRE:
            cw[2, r] = observer_rate(z_hat[r], w[_W_YDOT, r], s0_, fc, fs, vs, zba, k_v)
        else:
            cw[2, r] = 0.0
    n2_matrix(K_D, K_P1, Lam, K_P, K_obs, J, cw[0], cw[1], cw[2], mon.NW[0])
    mon.out[_M_ALPHA] = n2_alpha(mon.NW[0], nj, nc, K_obs, mon.NW[1])


class CascadeProbeRecord(NamedTuple):
    """What :func:`cascade_probe` reads: the telemetry views, the controller's parameters
    (gains, friction model), its J-bar (n_c, n_j, at the last sample), a work array (rows e,
    s0, f_H) and the stability monitor's record."""

    tel: TelemetryRecord
    params: CascadeParams
    J: np.ndarray
    work: np.ndarray
    monitor: MonitorRecord


@jit_hot
def cascade_probe(t, truth, rec):
    """At a log row: V of Eq. A11 and its parts (:func:`lyapunov_value`,
    :func:`hydrocascade.stability.lyapunov_parts`) from the plant's true state (q, qdot,
    z, f_H, sigma0) and the controller's last sample (q_d, qdot_d, H, z hat, f_Hd), into
    the telemetry ``lyapunov_V`` and the stability monitor's fields: the scaled parts,
    dV/dt (backward difference to the last row), D-bar (Eq. A16, with A~ of Eq. A2 at the
    true z and ydot, the controller's friction model and J-bar), ||rho|| and the
    residual-set bound D-bar / alpha (-1 where alpha = 0); ``rec`` a
    :class:`CascadeProbeRecord`."""
    tel = rec.tel
    gains = rec.params.gains
    w = rec.work
    mon = rec.monitor
    nj = truth.q.shape[0]
    nc = truth.z.shape[0]
    Lam = gains.Lambda
    K_obs = gains.K_obs
    for j in range(nj):
        e = truth.q[j] - tel.q_d[j]
        w[0, j] = e
        w[1, j] = (truth.qdot[j] - tel.qdot_d[j]) + Lam * e
    for i in range(nc):
        w[2, i] = truth.f_hydraulic[i]
    mech, obs, force = lyapunov_parts(tel.H, w[1, :nj], w[0, :nj], truth.z, tel.z_hat,
                                      w[2, :nc], tel.f_hd, gains.K_P1, K_obs, truth.sigma0)
    V = mech + force
    if K_obs > 0.0:
        V += obs
    tel.V[0] = V
    out = mon.out
    st = mon.state
    out[_M_MECH] = mech
    out[_M_OBS] = obs
    out[_M_FORCE] = force
    out[_M_MECH_S] = mech * st[_S_W_MECH]
    out[_M_OBS_S] = obs * st[_S_W_OBS]
    out[_M_FORCE_S] = force * st[_S_W_FORCE]
    if st[_S_HAS_LAST] > 0.0 and t > st[_S_T_LAST]:
        out[_M_RATE] = (V - st[_S_V_LAST]) / (t - st[_S_T_LAST])
    else:
        out[_M_RATE] = 0.0
    st[_S_HAS_LAST] = 1.0
    st[_S_T_LAST] = t
    st[_S_V_LAST] = V
    # D (Eq. A16) with A~ = A(z, ydot) - A-hat(z hat, ydot) (Eq. A2) at the true state
    p = rec.params
    cw = mon.cw
    for i in range(nc):
        v = truth.ydot[i]
        s0_, s1_, _s2, fc, fs, vs, zba = direction_params(p.fric, p.pdep, i, v, truth.p_a[i],
                                                          truth.p_b[i])
        cw[0, i] = s0_
        cw[1, i] = s1_
        if p.fmode[i] >= FM_LUGRE:
            a_t = model_rate(truth.z[i], v, s0_, fc, fs, vs, zba)
            if p.compensate:
                a_t -= observer_rate(tel.z_hat[i], v, s0_, fc, fs, vs, zba, gains.k_v)
            cw[2, i] = a_t
        else:
            cw[2, i] = 0.0
    D = disturbance_norm(rec.J, cw[0], cw[1], cw[2], truth.z, K_obs)
    out[_M_D] = D
    out[_M_RHO] = rho_norm(w[1, :nj], w[0, :nj], truth.z, tel.z_hat, w[2, :nc], tel.f_hd,
                           K_obs)
    a = out[_M_ALPHA]
    out[_M_BOUND] = D / a if a > 0.0 else -1.0


def _monitor_view(buffer) -> np.ndarray:
    """The view of a telemetry buffer's monitor fields (consecutive scalars, in the order of
    :data:`~hydrocascade.logfields.MONITOR_TELEMETRY`)."""
    flat = buffer.buffer
    first = getattr(buffer, MONITOR_TELEMETRY[0].name)
    start = (first.__array_interface__["data"][0] - flat.__array_interface__["data"][0]) // \
        flat.itemsize
    view = flat[start:start + len(MONITOR_TELEMETRY)]
    for i, f in enumerate(MONITOR_TELEMETRY):  # the fields are where the view says
        assert np.shares_memory(getattr(buffer, f.name), view[i:i + 1]), f.name
    return view


# --------------------------------------------------------------- controllers
def own_model(believed: Config) -> tuple[ArmModel, Dynamics, ModelRecord]:
    """A controller's own MuJoCo model of the arm, built from what it believes
    (``believed``: :func:`hydrocascade.config.controller_model_config`), with the
    :class:`ModelRecord` its kernels evaluate it through (:func:`mechanical_terms`).

    Only H, C, G, J-bar, y and ydot of it are evaluated, which contacts, constraints and
    passive forces never enter: computing them is switched off (about 1 us a sample)."""
    arm = build_model(believed)
    D = mujoco.mjtDisableBit
    arm.model.opt.disableflags |= (D.mjDSBL_CONTACT | D.mjDSBL_CONSTRAINT | D.mjDSBL_SPRING |
                                   D.mjDSBL_DAMPER)
    dyn = Dynamics(arm)
    return arm, dyn, model_record(arm, dyn.d)


class CascadeController:
    """The paper's cascade controller with the LuGre friction observer (section 3).

    Constructed from a :class:`~hydrocascade.controllers.api.Context` (as every controller
    of a run), or from a configuration and a reference (``CascadeController(cfg, ref)``).
    Its gains are ``controller.gains``; ``controller.friction_compensation``,
    ``fhd_derivative`` and ``deadzone_inverse`` are its switches.
    """

    telemetry_fields = CASCADE_TELEMETRY
    #: how friction is estimated (variants: :mod:`hydrocascade.controllers.cascade_variants`)
    fc_mode = FC_OBSERVER
    #: FC_ADAPTIVE: (gamma [1/J], lower and upper bound of theta [-]) and theta at reset
    adapt = (0.0, 0.0, 0.0)
    theta0 = 1.0

    def __init__(self, ctx: Context | Config, trajectory: Reference | None = None):
        if isinstance(ctx, Context):
            cfg, trajectory, buffer = ctx.config, ctx.reference, ctx.telemetry
        else:
            cfg, buffer = ctx, None
        believed = controller_model_config(cfg)
        # its own MuJoCo model instance, built from what it believes the plant is
        self.arm, self.dyn, model_rec = own_model(believed)
        n = self.n_cylinders = self.arm.n_cylinders
        self.n_joints = self.arm.n_joints
        if n != self.n_joints:
            raise ConfigError(f"the cascade controller needs one cylinder per joint, the model "
                              f"has {self.n_joints} joints and {n} cylinders")
        self.g = self.gains_of(cfg)
        self.T = 1.0 / cfg.controller.rate
        # nothing to compensate in a model without friction
        self.compensate = bool(cfg.controller.friction_compensation and believed.friction.enabled)
        self.use_rate = cfg.controller.fhd_derivative == "difference"
        self.deadzone_inverse = bool(cfg.controller.deadzone_inverse)
        self.traj = trajectory
        names = self.arm.cylinder_names
        self.cyl = cylinder_table(believed, names)
        self.fric = friction_table(believed, names)
        self.fmode = friction_modes(believed, names)
        self.pdep = pressure_table(believed)
        self.telemetry = Telemetry(self.n_joints, n, buffer)
        self._z_hat = np.zeros(n)
        self._f_hat = np.zeros(n)
        self._f_hd_prev = np.zeros(n)
        self._rate = np.zeros(n)
        self._u = np.zeros(n)
        # the measurement as update passes it to the kernel (float64, contiguous: one
        # compilation, called through its entry point)
        self._in = (np.zeros(self.n_joints), np.zeros(self.n_joints), np.zeros(n), np.zeros(n))
        self._kernel = Specialised(cascade_update)
        self._state = np.ones(1, dtype=np.int64)  # [0]: 1 before the first sample
        self._theta = np.full(n, float(self.theta0))
        self._work = np.zeros((N_WORK_ROWS, max(n, self.n_joints)))
        self._J, self._rne, self._M = model_rec.J, model_rec.rne, model_rec.M
        g = self.g
        tel = self.telemetry
        #: everything cascade_update takes after the measurement (views, not copies)
        self.record = CascadeRecord(
            model_rec,
            CascadeParams(np.asarray(trajectory.kernel_params(), dtype=float),
                          CascadeGains(float(g.Lambda), float(g.K_P1), float(g.K_D),
                                       float(g.K_obs), float(g.K_P), float(g.k_v)),
                          float(self.T), self.compensate, self.use_rate,
                          self.deadzone_inverse, self.cyl, self.fric, self.pdep, self.fmode,
                          int(self.fc_mode), np.asarray(self.adapt, dtype=float)),
            CascadeState(self._state, self._z_hat, self._f_hat, self._f_hd_prev, self._rate,
                         self._u, self._work, self._theta),
            TelemetryRecord(tel.q_desired, tel.qdot_desired, tel.qddot_desired, tel.s0,
                            tel.f_hydraulic_desired, tel.f_friction_estimate, tel.z_estimate,
                            tel.inertia, tel.lyapunov_V, tel.buffer.buffer, tel.at),
            self._monitor_record(tel, g))
        #: the compiled form the loop calls inline (the probe with a record of its own:
        #: each array of a record costs at every call)
        r = self.record
        self.compiled = Compiled(cascade_kernel, r, cascade_probe,
                                 CascadeProbeRecord(r.tel, r.params, r.model.J,
                                                    np.zeros((3, max(n, self.n_joints))),
                                                    r.monitor))

    def _monitor_record(self, tel: Telemetry, g: GainsConfig) -> MonitorRecord:
        """The stability monitor's record: the telemetry views, the scaled parts' weights
        (:func:`hydrocascade.stability.characteristic_weights` at the reference's start
        pose in the controller's own model) and work arrays."""
        nj, nc = self.n_joints, self.n_cylinders
        self.dyn.set_state(np.asarray(self.traj.evaluate(0.0)[0], dtype=float), np.zeros(nj))
        weights = characteristic_weights(g, self.fric, self.dyn.inertia(), self.dyn.jbar())
        m = 2 * nj + 2 * nc
        self._monitor_state = np.zeros(6)
        self._monitor_state[:3] = weights
        return MonitorRecord(tel.monitor, self._monitor_state, np.zeros((2, m, m)),
                             np.zeros((3, nc)))

    def gains_of(self, cfg: Config) -> GainsConfig:
        """The gains it runs with: ``controller.gains`` (a variant may fix some)."""
        return cfg.controller.gains

    def reset(self, t: float, meas: Measurement) -> None:
        self._z_hat[:] = 0.0
        self._f_hat[:] = 0.0
        self._theta[:] = self.theta0
        self._state[0] = 1
        self._monitor_state[_S_HAS_LAST:] = 0.0

    def update(self, t: float, meas: Measurement) -> np.ndarray:
        """Eq. 14-18 at the measurement ``meas`` (see :func:`cascade_update`)."""
        q, qdot, p_a, p_b = self._in
        q[:], qdot[:], p_a[:], p_b[:] = meas.q, meas.qdot, meas.p_a, meas.p_b
        self._kernel(float(t), q, qdot, p_a, p_b, self.record)
        return self._u


class OpenLoopController:
    """Plays a valve-command profile (V) for identification work; no feedback.

    Constructed from a :class:`~hydrocascade.controllers.api.Context`, or as
    ``OpenLoopController(cfg, trajectory, n_cylinders, n_joints)``.
    """

    def __init__(self, ctx, trajectory: Reference | None = None, n_cylinders: int | None = None,
                 n_joints: int | None = None):
        if isinstance(ctx, Context):
            cfg, trajectory = ctx.config, ctx.reference
            n_cylinders, n_joints = ctx.n_cylinders, ctx.n_joints
        else:
            cfg = ctx
        self.cfg = cfg.controller.open_loop
        self.duration = cfg.simulation.duration
        self.limit = cfg.valve.command_limit
        self.n_cylinders = n_cylinders
        self.traj = trajectory
        self.telemetry = Telemetry(n_joints, n_cylinders)
        self._u = np.zeros(n_cylinders)
        self._ref = np.zeros((4, n_joints))
        self._table = None
        if self.cfg.profile == "file":
            self._table = load_profile(self.cfg.file, n_cylinders)
        if self.cfg.cylinder >= n_cylinders:
            raise ConfigError(f"controller.open_loop.cylinder = {self.cfg.cylinder}: the model "
                              f"has {n_cylinders} cylinder(s) (allowed -1 .. {n_cylinders - 1})")

    def command(self, t: float) -> np.ndarray:
        """The profile's command at time t (before saturation), per cylinder."""
        c = self.cfg
        if c.profile == "constant":
            u = np.full(self.n_cylinders, c.offset)
        elif c.profile == "steps":
            k = int(np.searchsorted(np.asarray(c.step_times), t, side="right"))
            u = np.full(self.n_cylinders, c.offset if k == 0 else c.step_values[k - 1])
        elif c.profile == "sine":
            u = np.full(self.n_cylinders, c.offset + c.amplitude *
                        math.sin(2 * math.pi * c.frequency * t))
        elif c.profile == "chirp":
            # linear chirp from frequency to frequency_end over the run
            k = (c.frequency_end - c.frequency) / self.duration
            u = np.full(self.n_cylinders, c.offset + c.amplitude *
                        math.sin(2 * math.pi * (c.frequency * t + 0.5 * k * t * t)))
        else:
            ts, us = self._table
            u = np.array([np.interp(t, ts, us[:, j]) for j in range(self.n_cylinders)])
        if c.cylinder >= 0:
            only = np.zeros(self.n_cylinders)
            only[c.cylinder] = u[c.cylinder]
            u = only
        return u

    def reset(self, t: float, meas: Measurement) -> None:
        pass

    def update(self, t: float, meas: Measurement) -> np.ndarray:
        np.clip(self.command(t), -self.limit, self.limit, out=self._u)
        ref = self.traj.evaluate(t, self._ref)
        self.telemetry.q_desired[:] = ref[0]
        self.telemetry.qdot_desired[:] = ref[1]
        self.telemetry.qddot_desired[:] = ref[2]
        return self._u


def load_profile(path: str, n: int) -> tuple[np.ndarray, np.ndarray]:
    """CSV with columns t [s], u_1 [V] (, u_2 ...); one u column applies to every cylinder."""
    p = Path(path)
    try:
        with p.open(newline="", encoding="utf-8") as fh:
            rows = [r for r in csv.reader(fh) if r and not r[0].lstrip().startswith("#")]
    except OSError as e:
        raise ConfigError(f"controller.open_loop.file = {path!r}: cannot read ({e})") from None
    try:
        if rows and not _is_number(rows[0][0]):
            rows = rows[1:]
        data = np.array([[float(x) for x in r] for r in rows])
    except ValueError:
        raise ConfigError(f"controller.open_loop.file = {path!r}: every row must be numbers "
                          "t, u_1[, u_2 ...]") from None
    if data.ndim != 2 or data.shape[0] < 1 or data.shape[1] not in (2, n + 1):
        raise ConfigError(f"controller.open_loop.file = {path!r}: expected columns t, u "
                          f"(or t and {n} command columns)")
    if np.any(np.diff(data[:, 0]) < 0) or not np.all(np.isfinite(data)):
        raise ConfigError(f"controller.open_loop.file = {path!r}: times must ascend and "
                          "values be finite")
    us = data[:, 1:] if data.shape[1] == n + 1 else np.repeat(data[:, 1:2], n, axis=1)
    return data[:, 0], us


def _is_number(s: str) -> bool:
    try:
        float(s)
        return True
    except ValueError:
        return False


def make_controller(cfg: Config, trajectory: Reference, arm: ArmModel):
    """The controller the configuration names (:func:`hydrocascade.controllers.build_controller`
    gives it with its context, field table and compiled form)."""
    from .controllers import build_controller

    return build_controller(cfg, trajectory, arm).controller


__all__ = ["Controller", "CascadeController", "OpenLoopController", "Measurement", "Telemetry",
           "Truth", "lyapunov", "lyapunov_value", "make_controller", "observer_update",
           "force_law", "cascade_update", "cascade_kernel", "cascade_probe", "tel_set",
           "CascadeTel"]
