"""Controllers in the loop: the paper's cascade controller, an open-loop player, the protocol.

A controller is sampled at ``controller.rate`` (zero-order hold on its output).
Any object with this shape can be run in the loop (:class:`Controller`):

    class MyController:
        n_cylinders: int
        telemetry: Telemetry           # what it computed at its last sample
        def reset(self, t: float, meas: Measurement) -> None: ...
        def update(self, t: float, meas: Measurement) -> np.ndarray:  # valve commands (V)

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
from typing import Protocol

import numpy as np

from . import friction as fr
from . import hydraulics as hy
from ._jit import jit
from .actuators import (
    A_A, A_B, C_LI, DP_E, K_A, K_B, P_MIN, P_R, P_S, STROKE, U_HI, U_LO, U_MAX, V_A0, V_B0, BETA,
    cylinder_table, direction_params, friction_table, pressure_table,
)
from .config import Config, ConfigError, GainsConfig, controller_model_config
from .model import ArmModel, Dynamics, build_model
from .trajectory import PaperTrajectory


@dataclass
class Measurement:
    """What the controller reads at a sample (SI): joint angles, velocities, pressures."""

    q: np.ndarray
    qdot: np.ndarray
    p_a: np.ndarray
    p_b: np.ndarray


@dataclass
class Telemetry:
    """What a controller computed at its last sample (logged under /controller/state)."""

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

    def __post_init__(self):
        nj, nc = self.n_joints, self.n_cylinders
        for name in ("q_desired", "qdot_desired", "qddot_desired", "s0"):
            setattr(self, name, np.zeros(nj))
        for name in ("f_hydraulic_desired", "f_friction_estimate", "z_estimate"):
            setattr(self, name, np.zeros(nc))
        self.inertia = np.zeros((nj, nj))


class Controller(Protocol):
    """The protocol of a controller in the loop."""

    n_cylinders: int
    telemetry: Telemetry

    def reset(self, t: float, meas: Measurement) -> None: ...

    def update(self, t: float, meas: Measurement) -> np.ndarray: ...


# ------------------------------------------------------------------ kernels
@jit
def observer_update(z_hat, ydot, corr, T, fric, pdep, p_a, p_b, k_v, f_hat):
    """Eq. 11-13 for every cylinder over one sample T (z_hat updated in place)."""
    for i in range(z_hat.shape[0]):
        s0, s1, s2, fc, fs, vs, zba = direction_params(fric, pdep, i, ydot[i], p_a[i], p_b[i])
        z_hat[i], f_hat[i] = fr.observer_step(z_hat[i], ydot[i], corr[i], T, s0, s1, s2, fc, fs,
                                              vs, zba, k_v)


@jit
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


def lyapunov(H, s0, e, z_tilde, f_tilde, gains: GainsConfig, sigma0) -> float:
    """V of Eq. A11: 1/2 s0'H s0 + 1/2 e'K_P1 e + 1/2 z~'S0 K_obs^-1 z~ + 1/2 f~'f~.

    The paper adds J and N^2 with an implicit unit weight (docs/errata.md, E8);
    so does this function. With K_obs = 0 the observer term is dropped.
    """
    v = 0.5 * float(s0 @ H @ s0) + 0.5 * gains.K_P1 * float(e @ e) + 0.5 * float(f_tilde @ f_tilde)
    if gains.K_obs > 0.0:
        v += 0.5 * float(np.sum(sigma0 * z_tilde**2)) / gains.K_obs
    return v


# --------------------------------------------------------------- controllers
class CascadeController:
    """The paper's cascade controller with the LuGre friction observer (section 3)."""

    def __init__(self, cfg: Config, trajectory: PaperTrajectory):
        believed = controller_model_config(cfg)
        # its own MuJoCo model instance, built from what it believes the plant is
        self.arm = build_model(believed)
        self.dyn = Dynamics(self.arm)
        n = self.n_cylinders = self.arm.n_cylinders
        self.n_joints = self.arm.n_joints
        if n != self.n_joints:
            raise ConfigError(f"the cascade controller needs one cylinder per joint, the model "
                              f"has {self.n_joints} joints and {n} cylinders")
        self.g = cfg.controller.gains
        self.T = 1.0 / cfg.controller.rate
        # nothing to compensate in a model without friction
        self.compensate = bool(cfg.controller.friction_compensation and believed.friction.enabled)
        self.use_rate = cfg.controller.fhd_derivative == "difference"
        self.deadzone_inverse = bool(cfg.controller.deadzone_inverse)
        self.traj = trajectory
        self.cyl = cylinder_table(believed, n)
        self.fric = friction_table(believed, n)
        self.pdep = pressure_table(believed)
        self.telemetry = Telemetry(self.n_joints, n)
        self._ref = np.zeros((4, self.n_joints))
        self._z_hat = np.zeros(n)
        self._f_hat = np.zeros(n)
        self._f_hd_prev = np.zeros(n)
        self._rate = np.zeros(n)
        self._u = np.zeros(n)
        self._first = True

    def reset(self, t: float, meas: Measurement) -> None:
        self._z_hat[:] = 0.0
        self._f_hat[:] = 0.0
        self._first = True

    def update(self, t: float, meas: Measurement) -> np.ndarray:
        g, dyn, tel = self.g, self.dyn, self.telemetry
        ref = self.traj.evaluate(t, self._ref)
        q, qdot = meas.q, meas.qdot
        e = q - ref[0]
        edot = qdot - ref[1]
        qdot_r = ref[1] - g.Lambda * e
        qddot_r = ref[2] - g.Lambda * edot
        s0 = edot + g.Lambda * e
        dyn.set_state(q, qdot)
        H = dyn.inertia()
        tau = H @ qddot_r + dyn.coriolis_times(qdot, qdot_r) + dyn.gravity() \
            - g.K_P1 * e - g.K_D * s0
        J = dyn.jbar()
        y, ydot = dyn.y(), dyn.ydot()
        jbar_s0 = J @ s0
        if self.compensate:
            observer_update(self._z_hat, ydot, g.K_obs * jbar_s0, self.T, self.fric, self.pdep,
                            meas.p_a, meas.p_b, g.k_v, self._f_hat)
        f_hd = np.linalg.solve(J.T, tau) + self._f_hat
        if self.use_rate and not self._first:
            np.subtract(f_hd, self._f_hd_prev, out=self._rate)
            self._rate /= self.T
        else:
            self._rate[:] = 0.0
        self._first = False
        self._f_hd_prev[:] = f_hd
        force_law(f_hd, self._rate, y, ydot, meas.p_a, meas.p_b, jbar_s0, g.K_P, self.cyl,
                  self.deadzone_inverse, self._u)
        tel.q_desired[:] = ref[0]
        tel.qdot_desired[:] = ref[1]
        tel.qddot_desired[:] = ref[2]
        tel.s0[:] = s0
        tel.f_hydraulic_desired[:] = f_hd
        tel.f_friction_estimate[:] = self._f_hat
        tel.z_estimate[:] = self._z_hat
        tel.inertia[:] = H
        return self._u


class OpenLoopController:
    """Plays a valve-command profile (V) for identification work; no feedback."""

    def __init__(self, cfg: Config, trajectory: PaperTrajectory, n_cylinders: int,
                 n_joints: int):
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


def make_controller(cfg: Config, trajectory: PaperTrajectory, arm: ArmModel):
    """The controller the configuration names."""
    if cfg.controller.kind == "open_loop":
        return OpenLoopController(cfg, trajectory, arm.n_cylinders, arm.n_joints)
    return CascadeController(cfg, trajectory)


__all__ = ["Controller", "CascadeController", "OpenLoopController", "Measurement", "Telemetry",
           "lyapunov", "make_controller", "observer_update", "force_law"]
