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

import numpy as np

from ._jit import jit_hot
from .config import Config, TrajectoryConfig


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


class Reference:
    """A reference for every joint, evaluated by one compiled kernel from its parameters.

    ``params`` is the kernel's parameter vector (:func:`reference_at`); subclasses build it
    and say where the phases of the task lie.
    """

    n_joints: int
    params: np.ndarray

    def evaluate(self, t: float, out: np.ndarray | None = None) -> np.ndarray:
        """(4, n_joints): rows q_d, qdot_d, qddot_d, qdddot_d at time t (rad or m, /s ...)."""
        out = np.zeros((4, self.n_joints)) if out is None else out
        reference_at_kernel(float(t), self.params, out)
        return out

    def evaluate_many(self, times) -> np.ndarray:
        """(K, 4, n_joints): :meth:`evaluate` at each of ``times`` (s), in one compiled call."""
        times = np.ascontiguousarray(times, dtype=float)
        out = np.zeros((times.shape[0], 4, self.n_joints))
        reference_along(times, self.params, out)
        return out

    def joint1(self, t: float) -> tuple[float, float, float, float]:
        """(q, qdot, qddot, qdddot) of joint 1 at time t."""
        r = self.evaluate(t)
        return float(r[0, 0]), float(r[1, 0]), float(r[2, 0]), float(r[3, 0])

    def kernel_params(self) -> np.ndarray:
        return self.params

    def knots(self) -> list[float]:
        """Times at which the reference changes its form (waypoints, phase ends)."""
        return [p[1] for p in self.phases() if math.isfinite(p[1])]

    def peak_velocity(self, joint: int = 0, samples: int = 4001) -> float:
        """Largest |qdot_d| of a joint (sampled over the reference's motion)."""
        ends = [p[2] for p in self.phases() if math.isfinite(p[2])]
        t_end = max(ends) if ends else 10.0
        ref = np.zeros((4, self.n_joints))
        return max(abs(self.evaluate(float(t), ref)[1, joint])
                   for t in np.linspace(0.0, t_end, samples))


class WaypointTrajectory(Reference):
    """Rest-to-rest septic segments through waypoints: at ``times[k]`` every joint is at rest
    at ``points[k]``; between two waypoints each joint follows

        q(t) = Q_k + (Q_k+1 - Q_k) p((t - t_k) / (t_k+1 - t_k)),   p the septic of Eq. 22,

    so position to jerk are continuous. After the last waypoint every joint holds it.
    """

    def __init__(self, times, points, phase_names: list[str] | None = None):
        times = np.asarray(times, dtype=float)
        points = np.atleast_2d(np.asarray(points, dtype=float))
        self.times, self.points = times, points
        self.n_joints = points.shape[1]
        self.params = waypoint_params(times, points)
        self._names = phase_names

    def phases(self) -> list[tuple[str, float, float]]:
        """(name, start, end): one phase per segment ("move k" or "hold k"), then "rest"."""
        t, Q = self.times, self.points
        if self._names is not None:
            ends = [*t[1:], math.inf]
            return [(n, float(a), float(b)) for n, a, b in zip(self._names, t, ends,
                                                               strict=True)]
        out = []
        for k in range(len(t) - 1):
            kind = "move" if np.any(Q[k + 1] != Q[k]) else "hold"
            out.append((f"{kind} {k + 1}", float(t[k]), float(t[k + 1])))
        out.append(("rest", float(t[-1]), math.inf))
        return out


class PaperTrajectory(WaypointTrajectory):
    """q_d(t) of Eq. 22 on joint 1; other joints hold ``hold`` (rad).

    Eq. 22 is four waypoints: (0, q_start), (t_move, q_end), (t_hold, q_end),
    (t_return, q_start), joined by the rest-to-rest septic; its phases are the paper's.
    """

    def __init__(self, cfg: TrajectoryConfig, hold: tuple[float, ...] = ()):
        self.cfg = cfg
        self.hold = tuple(hold)
        c = cfg
        col = [c.q_start, c.q_end, c.q_end, c.q_start]
        pts = [[q, *self.hold] for q in col]
        super().__init__([0.0, c.t_move, c.t_hold, c.t_return], pts,
                         ["motion", "hold", "return", "rest"])

    def peak_velocity(self, joint: int = 0, samples: int = 0) -> float:
        """Largest |qdot_d| of joint 1 (rad/s): 2.1875 dq / T at mid-motion."""
        c = self.cfg
        dq = abs(c.q_end - c.q_start)
        return 2.1875 * dq / min(c.t_move, c.t_return - c.t_hold or math.inf)


def waypoint_params(times: np.ndarray, points: np.ndarray) -> np.ndarray:
    """The kernel parameter vector of a waypoint reference (:func:`reference_at`)."""
    K, nj = points.shape
    p = np.zeros(N_KERNEL_PARAMS + 2 + K + K * nj)
    p[P_KIND] = KIND_WAYPOINTS
    p[WP_K], p[WP_NJ] = K, nj
    p[WP_0:WP_0 + K] = times
    p[WP_0 + K:] = points.reshape(-1)
    return p


def load_waypoints_csv(path: str) -> tuple[np.ndarray, np.ndarray]:
    """Waypoints from a CSV file: columns t [s], q_1 ... q_n (a header row, # comments)."""
    import csv

    from .config import ConfigError

    try:
        with open(path, newline="", encoding="utf-8") as fh:
            rows = [r for r in csv.reader(fh) if r and not r[0].lstrip().startswith("#")]
    except OSError as e:
        raise ConfigError(f"trajectory.file = {path!r}: cannot read ({e})") from None
    try:
        if rows:
            float(rows[0][0])
    except ValueError:
        rows = rows[1:]
    try:
        data = np.array([[float(x) for x in r] for r in rows])
    except ValueError:
        raise ConfigError(f"trajectory.file = {path!r}: every row must be numbers t, q_1 "
                          "... q_n") from None
    if data.ndim != 2 or data.shape[0] < 1 or data.shape[1] < 2:
        raise ConfigError(f"trajectory.file = {path!r}: expected columns t, q_1 ... q_n and "
                          "at least one row")
    if not np.all(np.isfinite(data)) or data[0, 0] != 0.0 or np.any(np.diff(data[:, 0]) <= 0):
        raise ConfigError(f"trajectory.file = {path!r}: times must start at 0 and ascend "
                          "strictly, values be finite")
    return data[:, 0], data[:, 1:]


# ----------------------------------------------------------------------------------------
# Identification references: cylinder 1 at constant speed, or oscillating about its start.
# ----------------------------------------------------------------------------------------
#: ``kind`` codes in a trajectory's kernel parameter vector (``kernel_params()``)
KIND_PAPER, KIND_CYLINDER_VELOCITY, KIND_CYLINDER_SINE = 0, 1, 2
_KINDS = {"paper": KIND_PAPER, "cylinder_velocity": KIND_CYLINDER_VELOCITY,
          "cylinder_sine": KIND_CYLINDER_SINE}
KIND_WAYPOINTS = 3
# layout of the kernel parameter vector: [0:5] the paper's (q_start, q_end, t_move, t_hold,
# t_return), then these
(P_KIND, P_A, P_B, P_BETA, P_LMIN, P_SIGN, P_Y0, P_YDOT, P_TRAMP, P_TCONST, P_AMP,
 P_OMEGA) = range(5, 17)
N_KERNEL_PARAMS = 17
# waypoints: then the number of waypoints K, of joints n, the K times and the K x n points
WP_K, WP_NJ, WP_0 = N_KERNEL_PARAMS, N_KERNEL_PARAMS + 1, N_KERNEL_PARAMS + 2
# cylinder_*: then the angles joints 2..n hold
HOLD_0 = N_KERNEL_PARAMS


def smooth_step_integral(s: float) -> float:
    """Integral of the septic rest-to-rest profile from 0 to s (0.5 at s = 1)."""
    if s <= 0.0:
        return 0.0
    if s >= 1.0:
        return 0.5 + (s - 1.0)
    s2 = s * s
    s5 = s2 * s2 * s
    return s5 * (7.0 - 14.0 * s + 10.0 * s2 - 2.5 * s2 * s)


def _cylinder_stroke_reference(t, p):
    """(y - y0, ydot, yddot, ydddot) of cylinder 1's reference at t (kind in p[P_KIND])."""
    if t <= 0.0:
        return 0.0, 0.0, 0.0, 0.0
    Tr = p[P_TRAMP]
    if p[P_KIND] == KIND_CYLINDER_VELOCITY:
        v = p[P_YDOT]
        Tc = p[P_TCONST]
        if t < Tr:
            s = t / Tr
            r, dr, ddr, _ = _septic_k(s)
            return v * Tr * _step_integral_k(s), v * r, v * dr / Tr, v * ddr / (Tr * Tr)
        if t < Tr + Tc:
            return v * (0.5 * Tr + (t - Tr)), v, 0.0, 0.0
        if t < 2.0 * Tr + Tc:
            s = (t - Tr - Tc) / Tr
            r, dr, ddr, _ = _septic_k(s)
            return (v * (0.5 * Tr + Tc + Tr * (s - _step_integral_k(s))), v * (1.0 - r),
                    -v * dr / Tr, -v * ddr / (Tr * Tr))
        return v * (Tr + Tc), 0.0, 0.0, 0.0
    # cylinder_sine: A w(t) sin(w0 t), w the septic envelope over t_ramp
    A = p[P_AMP]
    w0 = p[P_OMEGA]
    if t < Tr:
        w, dw, ddw, dddw = _septic_k(t / Tr)
        dw = dw / Tr
        ddw = ddw / (Tr * Tr)
        dddw = dddw / (Tr * Tr * Tr)
    else:
        w, dw, ddw, dddw = 1.0, 0.0, 0.0, 0.0
    S = math.sin(w0 * t)
    C = math.cos(w0 * t)
    return (A * w * S, A * (dw * S + w * w0 * C),
            A * (ddw * S + 2.0 * dw * w0 * C - w * w0 * w0 * S),
            A * (dddw * S + 3.0 * ddw * w0 * C - 3.0 * dw * w0 * w0 * S - w * w0 * w0 * w0 * C))


def cylinder_joint1(t, p):
    """(q, qdot, qddot, qdddot) of joint 1 that give cylinder 1 its stroke reference at t.

    The pin length l = l_min + y and the shoulder angle are tied by the law of cosines of
    the mount, l^2 = a^2 + b^2 - 2 a b cos(phi), phi = q - beta (a: base pivot distance,
    beta: its direction, b: rod-eye distance). With P = l l' = a b sin(phi) phi' (half the
    derivative of l^2):

        phi'   = P / (a b sin phi)
        phi''  = (P' - a b cos(phi) phi'^2) / (a b sin phi),          P'  = l'^2 + l l''
        phi''' = (P''/(a b) + sin(phi) phi'^3 - 3 cos(phi) phi' phi'') / sin phi,
                                                                    P'' = 3 l' l'' + l l'''

    on the branch of phi that holds the start pose (sign p[P_SIGN]).
    """
    dy, y1, y2, y3 = _cylinder_stroke_reference(t, p)
    a = p[P_A]
    b = p[P_B]
    K = a * b
    l0 = p[P_LMIN] + p[P_Y0] + dy
    c = (a * a + b * b - l0 * l0) / (2.0 * K)
    c = min(max(c, -1.0), 1.0)
    phi = p[P_SIGN] * math.acos(c)
    sn = math.sin(phi)
    cs = math.cos(phi)
    P0 = l0 * y1
    P1 = y1 * y1 + l0 * y2
    P2 = 3.0 * y1 * y2 + l0 * y3
    d1 = P0 / (K * sn)
    d2 = (P1 - K * cs * d1 * d1) / (K * sn)
    d3 = (P2 / K + sn * d1 * d1 * d1 - 3.0 * cs * d1 * d2) / sn
    return p[P_BETA] + phi, d1, d2, d3


def _waypoints_at(t, p, out):
    """Rows q, qdot, qddot, qdddot of every joint of a waypoint reference at t, into ``out``."""
    K = int(p[WP_K])
    nj = int(p[WP_NJ])
    q0 = WP_0 + K
    k = 0
    while k < K - 1 and t >= p[WP_0 + k + 1]:
        k += 1
    if k == K - 1:  # at or after the last waypoint (or a single one): hold it
        for j in range(nj):
            out[0, j] = p[q0 + k * nj + j]
            out[1, j] = 0.0
            out[2, j] = 0.0
            out[3, j] = 0.0
        return
    t0 = p[WP_0 + k]
    T = p[WP_0 + k + 1] - t0
    s, ds, dds, ddds = _septic_k((t - t0) / T)
    for j in range(nj):
        a = p[q0 + k * nj + j]
        dq = p[q0 + (k + 1) * nj + j] - a
        out[0, j] = a + dq * s
        out[1, j] = dq * ds / T
        out[2, j] = dq * dds / (T * T)
        out[3, j] = dq * ddds / (T * T * T)


def reference_at(t, p, out):
    """The reference of every joint at t from its kernel parameters p: (4, n) rows q_d,
    qdot_d, qddot_d, qdddot_d into ``out`` (waypoints, Eq. 22 among them; or joint 1 on a
    cylinder_* identification reference and joints 2..n holding)."""
    if p[P_KIND] == KIND_WAYPOINTS:
        _waypoints_at_k(t, p, out)
        return
    q, q1, q2, q3 = cylinder_joint1_kernel(t, p)
    out[0, 0] = q
    out[1, 0] = q1
    out[2, 0] = q2
    out[3, 0] = q3
    for j in range(1, out.shape[1]):
        out[0, j] = p[HOLD_0 + j - 1]
        out[1, j] = 0.0
        out[2, j] = 0.0
        out[3, j] = 0.0


# compiled forms (plain Python without numba); the cascade controller's kernel calls
# ``trajectory_joint1_kernel`` with ``trajectory.kernel_params()``
_septic_k = jit_hot(septic)
_step_integral_k = jit_hot(smooth_step_integral)
_cylinder_stroke_reference = jit_hot(_cylinder_stroke_reference)
cylinder_joint1_kernel = jit_hot(cylinder_joint1)
_waypoints_at_k = jit_hot(_waypoints_at)
reference_at_kernel = jit_hot(reference_at)


@jit_hot
def reference_along(times, p, out):
    """:func:`reference_at` at each of ``times`` (s): ``out[k]`` its (4, n) rows at
    ``times[k]``, ``out`` (K, 4, n)."""
    for k in range(times.shape[0]):
        reference_at_kernel(times[k], p, out[k])


def pin_length(a: float, b: float, phi: float) -> float:
    """Pin-to-pin length (m) of a cylinder mount by the law of cosines.

    l = sqrt(max(a^2 + b^2 - 2 a b cos(phi), 0)), with a, b the distances (m) of the two
    pins from the joint axis and phi (rad) the angle between them (for cylinder 1:
    a = base_distance, b = eye_distance, phi = q1 - base_angle). Evaluated as
    sqrt(max((a a + b b) - ((2 a) b) cos(phi), 0)).
    """
    return math.sqrt(max(a * a + b * b - 2.0 * a * b * math.cos(phi), 0.0))


def _mount_geometry(cfg: Config) -> tuple[float, float, float, float, float]:
    """(a, b, beta, l_min, stroke) of cylinder 1 from the configuration."""
    m1 = cfg.arm.mount1
    return m1.base_distance, m1.eye_distance, m1.base_angle, m1.l_min, cfg.cylinder.stroke


class CylinderTrajectory(Reference):
    """Joint 1 moved so that cylinder 1 follows a stroke reference (identification runs).

    ``cylinder_velocity``: from the stroke y0 = y(q_start) the speed ramps smoothly (septic)
    to ``ydot`` over ``t_ramp``, holds for ``t_constant``, ramps down over ``t_ramp`` and the
    stroke holds. ``cylinder_sine``: y = y0 + amplitude w(t) sin(2 pi frequency t), w the
    septic envelope rising over ``t_ramp``. Position to jerk are continuous. Other joints
    hold ``hold`` (rad). Same interface as :class:`PaperTrajectory`.
    """

    def __init__(self, cfg: TrajectoryConfig, hold: tuple[float, ...] = (),
                 geometry: tuple[float, float, float, float, float] = (0.45, 0.15, -1.0108,
                                                                       0.35, 0.2)):
        self.cfg = cfg
        self.hold = tuple(hold)
        self.geometry = geometry
        self.n_joints = 1 + len(self.hold)
        self.params = self.kernel_params()

    @property
    def kind(self) -> str:
        return self.cfg.kind

    def y_of_q(self, q: float) -> float:
        """Cylinder 1 stroke y (m) at shoulder angle q (rad), law of cosines."""
        a, b, beta, l_min, _ = self.geometry
        return pin_length(a, b, q - beta) - l_min

    def jbar_of_q(self, q: float) -> float:
        """dy/dq (m/rad) at q: a b sin(q - beta) / l."""
        a, b, beta, l_min, _ = self.geometry
        return a * b * math.sin(q - beta) / (self.y_of_q(q) + l_min)

    def kernel_params(self) -> np.ndarray:
        c = self.cfg
        a, b, beta, l_min, _ = self.geometry
        phi0 = math.remainder(c.q_start - beta, 2.0 * math.pi)
        p = np.zeros(N_KERNEL_PARAMS + len(self.hold))
        p[HOLD_0:] = self.hold
        p[:5] = (c.q_start, c.q_end, c.t_move, c.t_hold, c.t_return)
        p[P_KIND] = _KINDS[c.kind]
        p[P_A], p[P_B], p[P_BETA], p[P_LMIN] = a, b, beta, l_min
        p[P_SIGN] = 1.0 if phi0 >= 0.0 else -1.0
        # beta + sign acos(.) must give back q_start: absorb its 2 pi wrap into beta
        p[P_BETA] = c.q_start - phi0
        p[P_Y0] = self.y_of_q(c.q_start)
        p[P_YDOT], p[P_TRAMP], p[P_TCONST] = c.ydot, c.t_ramp, c.t_constant
        p[P_AMP], p[P_OMEGA] = c.amplitude, 2.0 * math.pi * c.frequency
        return p

    def stroke(self, t: float) -> tuple[float, float, float, float]:
        """(y, ydot, yddot, ydddot) of cylinder 1's reference at t."""
        p = self.kernel_params()
        dy, y1, y2, y3 = _cylinder_stroke_reference(float(t), p)
        return p[P_Y0] + dy, y1, y2, y3

    def joint1(self, t: float) -> tuple[float, float, float, float]:
        return tuple(float(x) for x in cylinder_joint1_kernel(float(t), self.params))

    def end_of_motion(self) -> float:
        c = self.cfg
        return 2.0 * c.t_ramp + c.t_constant if c.kind == "cylinder_velocity" else math.inf

    def phases(self) -> list[tuple[str, float, float]]:
        """(name, start, end): ramp, constant, stop, rest (velocity); ramp, oscillation (sine)."""
        c = self.cfg
        if c.kind == "cylinder_velocity":
            t1, t2 = c.t_ramp, c.t_ramp + c.t_constant
            return [("ramp", 0.0, t1), ("constant", t1, t2), ("stop", t2, t2 + c.t_ramp),
                    ("rest", t2 + c.t_ramp, math.inf)]
        return [("ramp", 0.0, c.t_ramp), ("oscillation", c.t_ramp, math.inf)]

    def peak_velocity(self) -> float:
        """Largest |qdot_d| of joint 1 (rad/s) over the motion (sampled)."""
        c = self.cfg
        t_end = self.end_of_motion()
        if not math.isfinite(t_end):
            t_end = c.t_ramp + 2.0 / c.frequency
        return max(abs(self.joint1(float(t))[1]) for t in np.linspace(0.0, t_end, 2001))


def make_trajectory(cfg: Config, n_joints: int | None = None) -> Reference:
    """The reference the configuration names (``trajectory.kind``) for ``n_joints`` joints
    (default: the lasship arm's, 1 with the elbow locked, else 2).

    ``paper`` and ``cylinder_*`` move joint 1; joints 2..n hold ``trajectory.hold`` (on the
    lasship arm ``arm.elbow_angle`` when that is empty). ``waypoints`` and ``csv`` give every
    joint its own reference.
    """
    tr = cfg.trajectory
    if n_joints is None:
        n_joints = 1 if cfg.arm.geometry == "lasship" and cfg.arm.elbow_locked else (
            2 if cfg.arm.geometry == "lasship" else None)
    if tr.kind in ("waypoints", "csv"):
        times, points = (np.asarray(tr.times), np.asarray(tr.points)) if tr.kind == "waypoints" \
            else load_waypoints_csv(tr.file)
        if n_joints is not None and points.shape[1] != n_joints:
            from .config import ConfigError

            src = "trajectory.points" if tr.kind == "waypoints" else f"trajectory.file = " \
                f"{tr.file!r}"
            raise ConfigError(f"{src}: {points.shape[1]} value(s) per waypoint, the rig has "
                              f"{n_joints} joint(s)")
        return WaypointTrajectory(times, points)
    if n_joints is None:
        from .config import ConfigError

        raise ConfigError(f"trajectory.kind = {tr.kind!r} needs the rig's joints")
    hold = tuple(tr.hold)
    if not hold and n_joints > 1 and cfg.arm.geometry == "lasship":
        hold = (cfg.arm.elbow_angle,)
    if len(hold) != n_joints - 1:
        from .config import ConfigError

        raise ConfigError(f"trajectory.hold = {list(tr.hold)}: joints 2..{n_joints} of the rig "
                          f"need {n_joints - 1} value(s) to hold (trajectory.kind = "
                          f"{tr.kind!r} moves joint 1 only)")
    if tr.kind == "paper":
        return PaperTrajectory(tr, hold)
    return CylinderTrajectory(tr, hold, _mount_geometry(cfg))


def phases(cfg: Config) -> list[tuple[str, float, float]]:
    """(name, start, end) of the task's phases, from the configuration alone."""
    return make_trajectory(cfg, _n_joints_hint(cfg)).phases()


def _n_joints_hint(cfg: Config) -> int | None:
    tr = cfg.trajectory
    if tr.kind == "waypoints":
        return len(tr.points[0]) if tr.points else None
    if tr.kind == "csv":
        return None
    return 1 + len(tr.hold) if tr.hold or cfg.arm.geometry != "lasship" else None
