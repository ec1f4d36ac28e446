"""``backstepping``: the backstepping controller of Sirouspour and Salcudean for hydraulic
manipulators, with the analytic derivative of the desired force and no friction model.

M. R. Sirouspour and S. E. Salcudean, Nonlinear control of hydraulic robots, IEEE
Transactions on Robotics and Automation 17(2), 173-182, 2001: the arm's position loop is
the Slotine-Li law with the actuator forces as virtual control, and the valve command is
designed by backstepping through the force (pressure) dynamics, with the time derivative of
the desired force computed from the model rather than differenced. Per sample of period T,
with the controller's own model (H, C, G, J-bar at the measured q, qdot):

    e = q - q_d, qdot_r = qdot_d - Lambda e, s0 = qdot - qdot_r
    J-bar^T f_Hd = H qddot_r + C(q, qdot) qdot_r + G - K_P1 e - K_D s0          (no f_f hat)
    df_Hd/dt: the derivative of f_Hd along the model's motion, (f_Hd(t + h) - f_Hd(t)) / h
        with q(t + h) = q + h qdot, qdot(t + h) = qdot + h qddot_hat and the model's
        acceleration H qddot_hat = J-bar^T f_H - C(q, qdot) qdot - G (f_H from the
        measured pressures, friction neglected), h = ``derivative_step``
    g_u = -f_q + df_Hd/dt - K_P (f_H - f_Hd) - J-bar s0,  inverted to x, then the
        dead-zone inverse to u                                                       [V]

It differs from the paper's cascade in two things: the derivative of f_Hd (model-based
where the cascade differences it over a sample) and no friction compensation. Its gains
(``controller.params``, the same meaning as the cascade's) are found by
``studies/backstepping_gains.toml`` (objective: the RMS tracking error over the paper's
experiment, ideal sensors; docs/controllers.md).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import NamedTuple

import numpy as np

from ..actuators import A_A, A_B, cylinder_table
from ..config import _p
from ..controller import (
    _W_FHD,
    _W_JS0,
    _W_TAU,
    _W_Y,
    _W_YDOT,
    N_WORK_ROWS,
    CascadeGains,
    ModelRecord,
    _bias,
    _solve_transposed,
    force_law,
    mechanical_terms,
    own_model,
)
from ..hydraulics import hydraulic_force
from ..logfields import TelemetryField
from .api import Compiled, CompiledController, hot_kernel

__all__ = ["Backstepping", "BacksteppingParams", "backstepping_update"]


@dataclass
class BacksteppingParams:
    """The backstepping controller's gains (``controller.params``), as the cascade's."""

    Lambda: float = _p(80.0, "1/s", "lambda of qdot_r = qdot_d - lambda e "
                       "(studies/backstepping_gains.toml)", gt=0.0)
    K_P1: float = _p(20.0, "N m/rad", "position gain of the mechanical law (the paper's)",
                     ge=0.0)
    K_D: float = _p(1000.0, "N m s/rad", "s0 gain of the mechanical law "
                    "(studies/backstepping_gains.toml)", ge=0.0)
    K_P: float = _p(1000.0, "1/s", "force-tracking gain of the hydraulic law "
                    "(studies/backstepping_gains.toml)", ge=0.0)
    derivative_step: float = _p(1e-4, "s", "h of the model-based derivative of f_Hd",
                                gt=0.0, le=0.01)
    deadzone_inverse: bool = _p(True, "-", "invert the valve dead zone in the command")


class BacksteppingRecord(NamedTuple):
    """The backstepping controller's record: its own model, reference parameters, gains,
    K_P [1/s], h [s], the believed cylinder table, the dead-zone switch, two work arrays
    and their H and J-bar (at the state and at the predicted state), f_Hd, its rate, the
    model's acceleration and a right-hand side, and the telemetry views."""

    model: ModelRecord
    traj: np.ndarray
    gains: CascadeGains
    K_P: float
    h: float
    cyl: np.ndarray
    deadzone_inverse: bool
    w: np.ndarray
    w1: np.ndarray
    H: np.ndarray
    H1: np.ndarray
    J1: np.ndarray
    f_hd: np.ndarray
    rate: np.ndarray
    qdd: np.ndarray
    rhs: np.ndarray
    q1: np.ndarray
    qd1: np.ndarray
    bias: np.ndarray
    f_hd1: np.ndarray
    tel_f_hd: np.ndarray
    tel_rate: np.ndarray


@hot_kernel
def backstepping_update(t, meas, rec, u):
    """One sample of the backstepping controller (module docstring); commands into ``u``."""
    q, qdot, p_a, p_b = meas.q, meas.qdot, meas.p_a, meas.p_b
    model = rec.model
    J = model.J
    nj = q.shape[0]
    nc = u.shape[0]
    w, w1, cyl, h = rec.w, rec.w1, rec.cyl, rec.h
    # the mechanical law at the measured state: f_Hd = J-bar^-T tau
    mechanical_terms(t, q, qdot, model, rec.traj, rec.gains, w, rec.H, J)
    _solve_transposed(J, w[_W_TAU, :nj], rec.f_hd, model.lu)
    # the model's acceleration: H qddot = J-bar^T f_H - (C qdot + G), friction neglected
    _bias(model.fns, model.m, model.d, model.qvel, model.dadr, qdot, model.rne, rec.bias)
    for j in range(nj):
        s = -rec.bias[j]
        for i in range(nc):
            s += J[i, j] * hydraulic_force(p_a[i], p_b[i], cyl[i, A_A], cyl[i, A_B])
        rec.rhs[j] = s
    _solve_transposed(rec.H, rec.rhs, rec.qdd, model.lu)  # H is symmetric: H^-T = H^-1
    # f_Hd a step h along the model's motion, and the derivative
    for j in range(nj):
        rec.q1[j] = q[j] + h * qdot[j]
        rec.qd1[j] = qdot[j] + h * rec.qdd[j]
    mechanical_terms(t + h, rec.q1, rec.qd1, model, rec.traj, rec.gains, w1, rec.H1, rec.J1)
    _solve_transposed(rec.J1, w1[_W_TAU, :nj], rec.f_hd1, model.lu)
    for i in range(nc):
        rec.rate[i] = (rec.f_hd1[i] - rec.f_hd[i]) / h
        w[_W_FHD, i] = rec.f_hd[i]
    # the hydraulic law (Eq. 18's form) at the measured state
    force_law(w[_W_FHD, :nc], rec.rate, w[_W_Y, :nc], w[_W_YDOT, :nc], p_a, p_b,
              w[_W_JS0, :nc], rec.K_P, cyl, rec.deadzone_inverse, u)
    for i in range(nc):
        rec.tel_f_hd[i] = rec.f_hd[i]
        rec.tel_rate[i] = rec.rate[i]


class Backstepping(CompiledController):
    """Backstepping (Sirouspour and Salcudean, 2001) with the model-based df_Hd/dt."""

    Params = BacksteppingParams
    telemetry_fields = (
        TelemetryField("f_hydraulic_desired", "N", "cylinder",
                       "desired hydraulic force f_Hd (the virtual control)"),
        TelemetryField("f_hydraulic_desired_rate", "N/s", "cylinder",
                       "df_Hd/dt along the model's motion"),
    )

    def __init__(self, ctx):
        p = ctx.params
        if ctx.n_cylinders != ctx.n_joints:
            raise ValueError(f"one cylinder per joint is needed, the rig has {ctx.n_joints} "
                             f"joints and {ctx.n_cylinders} cylinders")
        believed = ctx.model_config
        self.arm, self.dyn, model_rec = own_model(believed)
        nj, nc = ctx.n_joints, ctx.n_cylinders
        self.n_cylinders = nc
        width = max(nj, nc)
        tel = ctx.telemetry
        self.record = BacksteppingRecord(
            model_rec, np.asarray(ctx.reference.kernel_params(), dtype=float),
            CascadeGains(float(p.Lambda), float(p.K_P1), float(p.K_D), 0.0, float(p.K_P), 1.0),
            float(p.K_P), float(p.derivative_step),
            cylinder_table(believed, list(ctx.cylinder_names)),
            bool(p.deadzone_inverse), np.zeros((N_WORK_ROWS, width)),
            np.zeros((N_WORK_ROWS, width)), np.zeros((nj, nj)), np.zeros((nj, nj)),
            np.zeros((nc, nj)), np.zeros(nc), np.zeros(nc), np.zeros(nj), np.zeros(nj),
            np.zeros(nj), np.zeros(nj), np.zeros(nj), np.zeros(nc), tel.f_hydraulic_desired,
            tel.f_hydraulic_desired_rate)
        self.compiled = Compiled(backstepping_update, self.record)

