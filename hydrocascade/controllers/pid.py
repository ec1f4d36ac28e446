"""``pid``: the industrial baseline, a joint PID with velocity feed-forward and the dead-zone
inverse.

A proportional valve with a flow-control spool makes each cylinder a velocity source: at
rest it needs no command to hold a load (the chamber pressures do), and a command u opens
it to a speed. So the industrial position loop is a P(I)D on the joint error whose output
is a speed, with the reference's speed as feed-forward (the "PD + gravity feed-forward" of a
torque-controlled arm becomes "P + velocity feed-forward" here, and the integral term
takes up what leaks and sticks). Per sample of period T, with e = q_d - q:

    w = k_ff qdot_d + K_p e + K_i I + K_d (qdot_d - qdot)        [rad/s per joint]
    v = J0 w                                                      [m/s per cylinder]
    x = v / v_nom (clipped to [-1, 1]),  u = dead-zone inverse of x   [V]
    I <- I + T e while no valve is saturated (anti-windup: conditional integration)

J0 = J-bar = dy/dq at the initial reference pose (the controller's model; a constant gain,
as an industrial controller has), v_nom the piston speed per unit opening with half the
supply pressure across the metering edge, k_a sqrt(p_s / 2) / A_a extending and
k_b sqrt(p_s / 2) / A_b retracting. With this normalisation K_p is the bandwidth of the
position loop [1/s] on any rig. Gains found by ``studies/pid_gains.toml`` (objective: the
RMS tracking error over the paper's experiment, ideal sensors; docs/controllers.md).
Sources: the servo-loop gain of hydraulic position control (H. E. Merritt, Hydraulic
Control Systems, Wiley, 1967, ch. 8); the dead-zone inverse of Cunha et al. (2002), as
the cascade uses it.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import NamedTuple

import numpy as np

from .. import hydraulics as hy
from ..actuators import A_A, A_B, K_A, K_B, P_S, U_HI, U_LO, U_MAX
from ..config import _p
from ..logfields import TelemetryField
from ..model import Dynamics
from ..trajectory import reference_at_kernel
from .api import Compiled, CompiledController, hot_kernel

__all__ = ["JointPID", "PIDParams", "pid_update"]


@dataclass
class PIDParams:
    """The PID's gains (``controller.params``), the same for every joint."""

    K_p: float = _p(5.0, "1/s", "proportional gain: bandwidth of the position loop "
                    "(studies/pid_gains.toml)", ge=0.0)
    K_i: float = _p(400.0, "1/s^2", "integral gain (studies/pid_gains.toml)", ge=0.0)
    K_d: float = _p(0.0, "-", "derivative gain on the velocity error", ge=0.0)
    k_ff: float = _p(1.0, "-", "velocity feed-forward factor (1: the reference's speed)",
                     ge=0.0)
    deadzone_inverse: bool = _p(True, "-", "invert the valve dead zone in the command")


class PIDRecord(NamedTuple):
    """The PID's record: reference parameters, gains (K_p, K_i, K_d, k_ff), T [s], J0
    (n_cyl, n_joint), v_nom (2, n_cyl: extending, retracting) [m/s], the believed valve
    table, the dead-zone switch, the integral I [rad s], the reference work array (4,
    n_joint) and the telemetry views (w [rad/s], I [rad s])."""

    traj: np.ndarray
    gains: np.ndarray
    T: float
    J0: np.ndarray
    v_nom: np.ndarray
    cyl: np.ndarray
    deadzone_inverse: bool
    integral: np.ndarray
    ref: np.ndarray
    w: np.ndarray


@hot_kernel
def pid_update(t, meas, rec, u):
    """One sample of the PID (module docstring); valve commands into ``u``."""
    nj = meas.q.shape[0]
    nc = u.shape[0]
    K_p, K_i, K_d, k_ff = rec.gains[0], rec.gains[1], rec.gains[2], rec.gains[3]
    ref = rec.ref
    reference_at_kernel(t, rec.traj, ref)
    w, integral = rec.w, rec.integral
    for j in range(nj):
        e = ref[0, j] - meas.q[j]
        w[j] = k_ff * ref[1, j] + K_p * e + K_i * integral[j] + K_d * (ref[1, j] - meas.qdot[j])
    saturated = False
    cyl = rec.cyl
    for i in range(nc):
        v = 0.0
        for j in range(nj):
            v += rec.J0[i, j] * w[j]
        x = v / (rec.v_nom[0, i] if v >= 0.0 else rec.v_nom[1, i])
        if x > 1.0:
            x, saturated = 1.0, True
        elif x < -1.0:
            x, saturated = -1.0, True
        if rec.deadzone_inverse:
            u[i] = hy.dead_zone_inverse(x, cyl[i, U_LO], cyl[i, U_HI], cyl[i, U_MAX])
        else:
            u[i] = x * cyl[i, U_MAX]
    if not saturated:
        for j in range(nj):
            integral[j] += rec.T * (ref[0, j] - meas.q[j])


class JointPID(CompiledController):
    """The industrial baseline: joint PID + velocity feed-forward + dead-zone inverse."""

    Params = PIDParams
    telemetry_fields = (
        TelemetryField("pid_velocity_command", "rad/s", "joint",
                       "w = k_ff qdot_d + K_p e + K_i I + K_d edot"),
        TelemetryField("pid_integral", "rad s", "joint", "integral I of the joint error"),
    )

    def __init__(self, ctx):
        p = ctx.params
        if ctx.n_cylinders != ctx.n_joints:
            raise ValueError(f"one cylinder per joint is needed, the rig has {ctx.n_joints} "
                             f"joints and {ctx.n_cylinders} cylinders")
        self.n_cylinders = ctx.n_cylinders
        cyl, _fric, _pdep, _fmode = ctx.actuator_tables()
        # J-bar at the initial reference pose of the controller's own model
        dyn = Dynamics(ctx.model())
        dyn.set_state(ctx.reference.evaluate(0.0)[0], np.zeros(ctx.n_joints))
        J0 = np.ascontiguousarray(dyn.jbar(), dtype=float)
        half = np.sqrt(0.5 * cyl[:, P_S])
        v_nom = np.vstack([cyl[:, K_A] * half / cyl[:, A_A], cyl[:, K_B] * half / cyl[:, A_B]])
        if not np.all(np.isfinite(v_nom) & (v_nom > 0.0)):
            raise ValueError(f"the valve's nominal speeds {v_nom.tolist()} m/s are not positive")
        tel = ctx.telemetry
        self.record = PIDRecord(
            np.asarray(ctx.reference.kernel_params(), dtype=float),
            np.array([p.K_p, p.K_i, p.K_d, p.k_ff], dtype=float), float(ctx.period), J0,
            np.ascontiguousarray(v_nom), cyl, bool(p.deadzone_inverse), tel.pid_integral,
            np.zeros((4, ctx.n_joints)), tel.pid_velocity_command)
        self.compiled = Compiled(pid_update, self.record)

    def reset(self, t, meas) -> None:
        self.record.integral[:] = 0.0

