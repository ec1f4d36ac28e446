"""The paper's reference trajectory (Eq. 22) with derivatives up to third order.

Joint 1 moves from ``q_start`` to ``q_end`` in ``t_move`` seconds, holds until
``t_hold``, returns to ``q_start`` by ``t_return`` and holds. Every other joint
holds its initial angle.

Erratum (docs/errata.md, E1-E2): the printed polynomial
``(-0.02 t^7 + 0.4 t^6 - 2.8 t^5 + 7 t^4) 1e-3`` is the rest-to-rest septic

    q(t) = q0 + dq * (35 s^4 - 84 s^5 + 70 s^6 - 20 s^7),   s = t / T,

with dq = 0.26 rad and T = 6 s rounded to one or two digits (35 dq / T^4 =
7.02e-3, 84 dq / T^5 = 2.81e-3, 70 dq / T^6 = 0.390e-3, 20 dq / T^7 =
0.0186e-3). Taken literally, the rounded coefficients end at 0.793 rad with
0.035 rad/s at t = 6 s and then jump to 0.69; and the return branch must read
``t - 12`` where it prints ``t``. The exact septic is used: position, velocity,
acceleration and jerk are continuous, and zero at both ends of each motion.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from .config import TrajectoryConfig


def septic(s: float) -> tuple[float, float, float, float]:
    """Rest-to-rest profile on s in [0, 1] and its first three derivatives in s."""
    if s <= 0.0:
        return 0.0, 0.0, 0.0, 0.0
    if s >= 1.0:
        return 1.0, 0.0, 0.0, 0.0
    s2 = s * s
    s3 = s2 * s
    s4 = s3 * s
    p = s4 * (35.0 - 84.0 * s + 70.0 * s2 - 20.0 * s3)
    dp = 140.0 * s3 - 420.0 * s4 + 420.0 * s4 * s - 140.0 * s4 * s2
    ddp = 420.0 * s2 - 1680.0 * s3 + 2100.0 * s4 - 840.0 * s4 * s
    dddp = 840.0 * s - 5040.0 * s2 + 8400.0 * s3 - 4200.0 * s4
    return p, dp, ddp, dddp


def paper_polynomial_as_printed(t: float) -> float:
    """Eq. 22's polynomial with the printed (rounded) coefficients, for the errata check."""
    return (-0.02 * t**7 + 0.4 * t**6 - 2.8 * t**5 + 7.0 * t**4) * 1e-3


@dataclass(frozen=True)
class PaperTrajectory:
    """q_d(t) of Eq. 22 on joint 1; other joints hold ``hold`` (rad)."""

    cfg: TrajectoryConfig
    hold: tuple[float, ...] = ()

    @property
    def n_joints(self) -> int:
        return 1 + len(self.hold)

    def joint1(self, t: float) -> tuple[float, float, float, float]:
        """(q, qdot, qddot, qdddot) of joint 1 at time t (SI: rad, rad/s, ...)."""
        c = self.cfg
        dq = c.q_end - c.q_start
        if t < c.t_move:
            T = c.t_move
            p, dp, ddp, dddp = septic(t / T)
            return (c.q_start + dq * p, dq * dp / T, dq * ddp / T**2, dq * dddp / T**3)
        if t <= c.t_hold:
            return c.q_end, 0.0, 0.0, 0.0
        if t < c.t_return:
            T = c.t_return - c.t_hold
            p, dp, ddp, dddp = septic((t - c.t_hold) / T)
            return (c.q_end - dq * p, -dq * dp / T, -dq * ddp / T**2, -dq * dddp / T**3)
        return c.q_start, 0.0, 0.0, 0.0

    def evaluate(self, t: float, out: np.ndarray | None = None) -> np.ndarray:
        """(4, n_joints): rows q_d, qdot_d, qddot_d, qdddot_d at time t."""
        out = np.zeros((4, self.n_joints)) if out is None else out
        out[:, 0] = self.joint1(t)
        if self.n_joints > 1:
            out[0, 1:] = self.hold
            out[1:, 1:] = 0.0
        return out

    def phases(self) -> list[tuple[str, float, float]]:
        """(name, start, end) of the experiment's four phases (the last ends at +inf)."""
        c = self.cfg
        return [("motion", 0.0, c.t_move), ("hold", c.t_move, c.t_hold),
                ("return", c.t_hold, c.t_return), ("rest", c.t_return, math.inf)]

    def peak_velocity(self) -> float:
        """Largest |qdot_d| of joint 1 (rad/s): 2.1875 dq / T at mid-motion."""
        c = self.cfg
        dq = abs(c.q_end - c.q_start)
        return 2.1875 * dq / min(c.t_move, c.t_return - c.t_hold or math.inf)
