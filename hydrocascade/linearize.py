r"""The sampled closed loop linearised about a hold point: state space, eigenvalues, margins.

:func:`linearize` differentiates the loop that :mod:`hydrocascade.sim` runs, with the
coupling the configuration names (``simulation.coupling``), with the project's own kernels
(no equation is typed out again here).

With the second-order coupling (the default) the plant follows the stroke predicted from
the arm's response and the last step, so one physics step with u held is differentiated
whole: the compiled loop's kernels in its order (``mj_step1``,
:func:`hydrocascade._loop.arm_mobility`, :func:`hydrocascade.actuators.plant_step`,
:func:`~hydrocascade.actuators.plant_commit`, ``mj_step2``) on copies of MuJoCo's data and
of the plant's record. The state holds the coupling's memory of the last step besides the
plant's state (MuJoCo's joint velocities of the step before, and per cylinder the stroke
and its rate at the last step, the rising halves of its hat-weighted forces, the force at
its start and the force it applied: :data:`_HIST_VARS`), and what the ideal sensors see at
a sample (:func:`hydrocascade._loop.sample_state`) is a map of that state.

With the first-order coupling the loop is differentiated piece by piece:

* the arm: MuJoCo's finite-difference transition matrices of one physics step
  (``mujoco.mjd_transitionFD``, the cylinder forces in ``ctrl`` as inputs), and the strokes
  y, dy/dt as functions of the arm's state (``mj_fwdPosition``, ``mj_fwdVelocity``);
* the cylinders: central differences of :func:`hydrocascade.actuators.plant_step` (valve
  with spool lag and overlap, chamber pressures, friction) in y, dy/dt, the held command u
  and the plant's state p_a, p_b, u_s, z, y_prev.

With either, the controller: central differences of
:func:`hydrocascade.controller.cascade_update` (Eq. 11-18 with the observer) in the
measurement q, qdot, p_a, p_b and its state z_hat, f_Hd (the previous sample's, for
df_Hd/dt).

One physics step of the arm and the cylinders with u held is a linear map
xi' = S xi + S_u u (xi: the arm's qpos, qvel and every cylinder's p_a, p_b, u_s, z, y_prev,
and with the second-order coupling its memory of the last step);
the controller samples every N = 1 / (controller.rate dt) steps and holds u (zero-order
hold), so over one controller period T

    xi(k+1) = S^N xi(k) + Gamma u(k),          Gamma = sum_{i<N} S^(N-1-i) S_u
    u(k)    = K_m M xi(k) + K_c c(k),          c(k+1) = X_m M xi(k) + X_c c(k)

(M picks the measurement from xi, or with the second-order coupling is the measurement's
Jacobian; c = (z_hat, f_Hd prev)), and the closed loop is the
discrete-time system x(k+1) = A x(k) + B w(k) with x = (xi, c) at the controller's sample
instants. Its inputs w are a joint torque disturbance (held over the period) and an offset
added to each valve command; its outputs the joint angles, the chamber pressures, f_H and the
valve commands. The Jacobians are taken at the operating point (the state at the start of the
period), so over the period the loop is linearised about that state.

Where the loop is not differentiable the linearisation has to choose a regime, and says which:

* ``valve``: ``actual`` uses the kernels as they are (at the paper run's hold the spool sits
  just above the overlap's upper edge, the valve open by a few 1e-6 on the + branch: smooth);
  ``open`` takes the branch's linear extension through x = 0 (the overlap removed from the
  plant's valve and from the controller's dead-zone inverse alike: the inverse then cancels
  the overlap exactly, as it does on either branch, and the spool lag acts on the opening);
  ``closed`` keeps the spool inside the overlap (no valve gain: the loop is open at the valve,
  the arm rests on its oil spring and friction);
* ``friction``: ``actual``; ``presliding`` the bristles elastic, dz/dt = dy/dt (Dupont's
  alpha = 0 up to z_ss: f_f = sigma0 z + (sigma1 + sigma2) dy/dt, the hold regime);
  ``sliding`` the bristles saturated, the friction's slope its viscous part sigma2 (the
  Coulomb force is a relay that a describing function treats, :func:`valve_describing_function`
  does so for the valve); ``off``;
* ``direction`` of the friction parameter sets (they switch with the sign of dy/dt): ``+``,
  ``-``, ``mean`` (their average: the first harmonic of a damper that switches at v = 0) or
  ``auto`` (the set of dy/dt's sign at the operating point, ``mean`` where dy/dt = 0). It
  applies to the plant's friction and to the observer's model alike.

Every Jacobian column is checked at two step sizes (h and h/4); where they disagree the step
is refined, and a column that keeps growing as h shrinks is a discontinuity at the operating
point (the dead-zone inverse's jump at x = 0 with the valve ``actual`` and the spool in the
overlap): :func:`linearize` then stops with a message naming the input and the choices.

The model is numpy matrices (:class:`LinearModel`); :meth:`LinearModel.to_scipy` and
:meth:`LinearModel.to_control` give ``scipy.signal`` and python-control state-space objects.
docs/linearization.md derives and checks it, and uses it on the gain map of docs/studies.md.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field

import mujoco
import numpy as np

from . import hydraulics as hy
from ._jit import jit
from ._loop import arm_mobility, sample_state
from .actuators import (
    A_A,
    A_B,
    COUPLING_SECOND,
    FM_LUGRE,
    FM_NONE,
    FM_VISCOUS,
    H_F0,
    H_FF,
    H_FH,
    H_STEPS,
    H_V,
    H_Y,
    OUT_FF,
    OUT_FH,
    OUT_FL,
    S0,
    TAU,
    U_HI,
    U_LO,
    U_MAX,
    ZBA,
    PlantRecord,
    plant_commit,
    plant_step,
)
from .config import Config, ConfigError
from .controller import CascadeController, CascadeState, TelemetryRecord, cascade_update

VALVE_MODES = ("actual", "open", "closed")
FRICTION_MODES = ("actual", "presliding", "sliding", "off")
DIRECTIONS = ("auto", "+", "-", "mean")
SOURCES = ("run", "equilibrium")

# natural scales of the variables (SI): finite-difference steps are 1e-5 of them, and a
# Jacobian entry below 1e-7 of (output scale / input scale) counts as zero when two step
# sizes are compared
_SCALE = {"qpos": 1e-3, "qvel": 1e-2, "p_a": 1e5, "p_b": 1e5, "u_s": 1.0, "z": 1e-5,
          "y_prev": 1e-3, "z_hat": 1e-5, "f_hd_prev": 10.0, "u": 1.0, "y": 1e-3,
          "ydot": 1e-3, "f_L": 10.0, "torque": 1.0,
          # the second-order coupling's memory of the last step (docs/timestep.md)
          "qvel_prev": 1e-2, "y_last": 1e-3, "ydot_last": 1e-3, "f_H_rise": 10.0,
          "f_f_rise": 10.0, "f_start": 10.0, "f_L_last": 10.0}
_H_REL = 1e-5
#: the first finite-difference step of the second-order coupling's maps: 4^_GROW x _H_REL
_GROW = 3
#: |z - 1| below which an eigenvalue is neutral: the bristles' anchor in presliding (z - y is
#: conserved while they stick elastically), a sealed cylinder's oil content, ...: another
#: equilibrium of the family, not a growing or decaying mode
NEUTRAL_TOL = 1e-7
_PLANT_VARS = ("p_a", "p_b", "u_s", "z", "y_prev")
#: the second-order coupling's plant state besides _PLANT_VARS (per cylinder): the stroke at
#: the last step, its rate over the last step, the rising halves of the hat-weighted f_H and
#: f_f of the last step, the force at its start and the force it applied
_HIST_VARS = ("y_last", "ydot_last", "f_H_rise", "f_f_rise", "f_start", "f_L_last")
_HIST_COLS = (H_Y, H_V, H_FH, H_FF, H_F0)
_CTRL_VARS = ("z_hat", "f_hd_prev")


# ------------------------------------------------------------------ the loop at a state
class HoldLoop:
    """A simulation's loop at a controller sample, with the kernels that advance it.

    Wraps a :class:`hydrocascade.sim.Simulation` whose state (MuJoCo's ``d``, the
    actuators' arrays and the cascade controller's record) is the state at the loop's step
    ``k`` (a controller sample, before ``mj_step1``). :meth:`advance` steps the loop exactly
    as the compiled loop does, with the same kernels (the disturbance and an optional joint
    torque in ``qfrc_applied``; ``mj_step1``; at a sample
    :func:`~hydrocascade._loop.sample_state`, the ideal measurement,
    :func:`~hydrocascade.controller.cascade_update` and an optional valve command offset;
    :func:`~hydrocascade._loop.arm_mobility`; :func:`~hydrocascade.actuators.plant_step`;
    ``ctrl = f_L``; :func:`~hydrocascade.actuators.plant_commit`; ``mj_step2``): the
    small-signal runs that the linear model is checked against. Either coupling
    (``simulation.coupling``); with the second-order one the state also holds the plant's
    memory of the last step (:data:`_HIST_VARS`) and MuJoCo's joint velocities of the step
    before (``qvel_prev``).
    """

    def __init__(self, sim, k: int):
        ctrl = sim.controller
        if type(ctrl) is not CascadeController:
            raise ConfigError(f"controller.kind = {sim.cfg.controller.kind!r}: linearize needs "
                              "the cascade controller (controller.kind = 'cascade')")
        if not sim.sensors.ideal:
            raise ConfigError("sensors: linearize needs ideal sensors (the sensor models' "
                              "filters, delays and noise are not part of the linear model)")
        m = sim.m
        if m.nq != m.nv or m.na:
            raise ConfigError(f"the arm has nq = {m.nq}, nv = {m.nv}, na = {m.na}: linearize "
                              "handles hinge and slide joints without actuator states")
        if k % sim.ctrl_every:
            raise ConfigError(f"step {k} is not a controller sample (every {sim.ctrl_every} "
                              "steps)")
        self.sim = sim
        self.cfg = sim.cfg
        self.m, self.d, self.arm = m, sim.d, sim.arm
        self.k = int(k)
        self.dt = float(sim.dt)
        self.N = int(sim.ctrl_every)
        self.T = self.N * self.dt
        self.plant: PlantRecord = sim.actuators.record
        #: the second-order coupling (``simulation.coupling = "second_order"``)
        self.second = self.plant.coupling == COUPLING_SECOND
        self.arm_rec = sim.arm_record()
        self.crec = ctrl.record
        self.nj, self.nc, self.nv = sim.n_j, sim.n_c, m.nv
        self.ids = np.asarray(self.arm.actuator_ids)
        self.qadr = np.asarray(self.arm.qpos_adr)
        self.vadr = np.asarray(self.arm.dof_adr)
        #: the plant's variables per cylinder in the state, in order
        self.plant_vars = _PLANT_VARS + (_HIST_VARS if self.second else ())
        #: where the plant's variables start in the state (after qpos, qvel[, qvel_prev])
        self.o_plant = (3 if self.second else 2) * self.nv
        #: the length of the physics state xi (the state without the controller's)
        self.n_xi = self.o_plant + len(self.plant_vars) * self.nc

    @property
    def t(self) -> float:
        return self.k * self.dt

    def offset(self, var: str) -> int:
        """Where the plant variable ``var`` (of :attr:`plant_vars`) starts in the state."""
        return self.o_plant + self.plant_vars.index(var) * self.nc

    # ---------------------------------------------------------------- state vector
    def names(self) -> list[str]:
        """Names of the entries of :meth:`state` (qpos and qvel of every joint of the model,
        with the second-order coupling qvel_prev too, then each plant variable of every
        cylinder, :attr:`plant_vars`, then z_hat and f_Hd prev)."""
        m = self.m
        joints = [m.joint(int(j)).name or f"joint{j}" for j in
                  np.argsort([m.jnt_qposadr[i] for i in range(m.njnt)])]
        cyl = list(self.arm.cylinder_names)
        arm = [f"q[{j}]" for j in joints] + [f"qdot[{j}]" for j in joints]
        if self.second:
            arm += [f"qvel_prev[{j}]" for j in joints]
        return (arm + [f"{v}[{c}]" for v in self.plant_vars for c in cyl]
                + [f"{v}[{c}]" for v in _CTRL_VARS for c in cyl])

    def kinds(self) -> list[str]:
        """The variable kind of each entry of :meth:`state` (``qpos``, ``p_a``, ...)."""
        nv, nc = self.nv, self.nc
        arm = ["qpos"] * nv + ["qvel"] * nv + (["qvel_prev"] * nv if self.second else [])
        return (arm + [v for v in self.plant_vars for _ in range(nc)]
                + [v for v in _CTRL_VARS for _ in range(nc)])

    def scales(self, steps: bool = True) -> np.ndarray:
        """The natural scale of each entry of :meth:`state`: of its finite-difference steps
        (``_H_REL`` of it; ``steps``) or of its values. The stroke of the last step enters
        the step as a velocity, (y - y_last) / dt: its steps are dt times the velocities'
        (a step of the stroke's own scale would move the velocity by a hundred times the
        arm's speed in a hold)."""
        dt = self.dt
        return np.array([_SCALE["ydot"] * dt if (steps and k == "y_last") else _SCALE[k]
                         for k in self.kinds()])

    def xi(self) -> np.ndarray:
        """The physics state: the first :attr:`n_xi` entries of :meth:`state`."""
        return _get_xi(self.d, self.plant, self.second)

    def state(self) -> np.ndarray:
        s = self.crec.state
        return np.concatenate([self.xi(), s.z_hat, s.f_hd_prev])

    def set_state(self, x: np.ndarray) -> None:
        x = np.asarray(x, dtype=float)
        _set_xi(self.d, self.plant, self.second, x[:self.n_xi])
        s = self.crec.state
        o, nc = self.n_xi, self.nc
        for arr in (s.z_hat, s.f_hd_prev):
            arr[:] = x[o:o + nc]
            o += nc
        s.first[0] = 0

    # ------------------------------------------------------------------- stepping
    def advance(self, periods: int, torque=None, du=None,
                record: Callable[[HoldLoop, int], None] | None = None) -> None:
        """Step the loop ``periods`` controller periods from its state (in place).

        ``torque``: (n_joints,) N m (or N) on the driven joints, held (``qfrc_applied``);
        ``du``: (n_cylinders,) V added to every valve command the controller computes;
        ``record(loop, i)``: called after each physics step i (0-based) of the stretch.
        """
        m, d, plant, crec, arm = self.m, self.d, self.plant, self.crec, self.arm_rec
        N, dt = self.N, self.dt
        ids, l_min = self.ids, self.arm.l_min
        u = crec.state.u
        tq = np.zeros(self.nj) if torque is None else np.asarray(torque, dtype=float)
        step = 0
        for _ in range(int(periods)):
            for i in range(N):
                _applied(d, arm, self.vadr, self.t, tq)
                mujoco.mj_step1(m, d)
                if i == 0:
                    sample_state(arm, plant, dt)
                    cascade_update(self.t, d.qpos[self.qadr].copy(), arm.qdot.copy(),
                                   plant.p_a.copy(), plant.p_b.copy(), crec)
                    if du is not None:
                        u += np.asarray(du, dtype=float)
                arm.y[:] = d.actuator_length[ids] - l_min
                arm.ydot[:] = d.actuator_velocity[ids]
                arm_mobility(arm, plant, dt)
                plant_step(arm.y, arm.ydot, u, dt, plant)
                plant.qv[:] = d.qvel
                d.ctrl[ids] = plant.out[:, OUT_FL]
                plant_commit(plant)
                mujoco.mj_step2(m, d)
                self.k += 1
                if record is not None:
                    record(self, step)
                step += 1
        _applied(d, arm, self.vadr, self.t, np.zeros(self.nj))

    def copy_state(self) -> dict:
        """Everything :meth:`restore` needs to come back to this state (MuJoCo's full
        integration state with ctrl and the applied forces, the plant's and the
        controller's arrays, the step)."""
        m, d = self.m, self.d
        spec = mujoco.mjtState.mjSTATE_INTEGRATION
        st = np.zeros(mujoco.mj_stateSize(m, spec))
        mujoco.mj_getState(m, d, st, spec)
        return {"mj": st, "k": self.k,
                "arrays": [a.copy() for a in self._arrays()]}

    def restore(self, snap: dict) -> None:
        m, d = self.m, self.d
        mujoco.mj_setState(m, d, snap["mj"], mujoco.mjtState.mjSTATE_INTEGRATION)
        self.k = snap["k"]
        for a, b in zip(self._arrays(), snap["arrays"], strict=True):
            a[:] = b

    def _arrays(self) -> tuple:
        p, s = self.plant, self.crec.state
        return (p.p_a, p.p_b, p.u_s, p.z, p.y_prev, p.out, p.hist, p.end, p.mob, p.mob_q,
                p.qv, p.contact, s.first, s.z_hat, s.f_hat, s.f_hd_prev, s.rate, s.u,
                s.theta)


def _applied(d, arm, vadr, t: float, torque: np.ndarray) -> None:
    """``qfrc_applied`` before a step at t, as the compiled loop sets it (the disturbance
    ``push`` while it acts), plus ``torque`` on the driven joints."""
    d.qfrc_applied[:] = 0.0
    if arm.push_t0 <= t < arm.push_t1:
        d.qfrc_applied[vadr] = arm.push
    d.qfrc_applied[vadr] += torque


def _get_xi(d, plant: PlantRecord, second: bool) -> np.ndarray:
    parts = [d.qpos, d.qvel]
    if second:
        parts.append(plant.qv)
    parts += [plant.p_a, plant.p_b, plant.u_s, plant.z, plant.y_prev]
    if second:
        parts += [plant.hist[:, c] for c in _HIST_COLS] + [plant.out[:, OUT_FL]]
    return np.concatenate(parts)


def _set_xi(d, plant: PlantRecord, second: bool, x: np.ndarray) -> None:
    nv, nc = d.qpos.shape[0], plant.p_a.shape[0]
    d.qpos[:] = x[:nv]
    d.qvel[:] = x[nv:2 * nv]
    o = 2 * nv
    if second:
        plant.qv[:] = x[o:o + nv]
        o += nv
    for arr in (plant.p_a, plant.p_b, plant.u_s, plant.z, plant.y_prev):
        arr[:] = x[o:o + nc]
        o += nc
    if second:
        for c in _HIST_COLS:
            plant.hist[:, c] = x[o:o + nc]
            o += nc
        plant.out[:, OUT_FL] = x[o:o + nc]


def hold_time(cfg: Config, n_joints: int | None = None) -> float:
    """The middle of the reference's first hold (the paper's experiment: 9 s), on a sample."""
    from .trajectory import make_trajectory

    if n_joints is None:
        from .model import build_model

        n_joints = build_model(cfg).n_joints
    ref = make_trajectory(cfg, n_joints)
    for _name, a, b in ref.phases():
        if math.isfinite(b) and _is_hold(ref, a, b):
            return _on_sample(cfg, 0.5 * (a + b))
    _name, a, b = ref.phases()[-1]
    return _on_sample(cfg, min(a + 3.0, cfg.simulation.duration) if math.isfinite(a) else
                      0.5 * cfg.simulation.duration)


def _is_hold(ref, a: float, b: float) -> bool:
    return all(np.allclose(ref.evaluate(float(t))[1:3], 0.0, atol=1e-12)
               for t in np.linspace(a, b, 7)[1:-1])


def _on_sample(cfg: Config, t: float) -> float:
    T = 1.0 / cfg.controller.rate
    return round(t / T) * T


def hold_loop(cfg: Config, t: float | None = None, source: str = "run",
              friction_load: Sequence[float] | None = None) -> HoldLoop:
    """The loop at a hold point: the state of a run of ``cfg`` at ``t`` (``source = "run"``),
    or the exact equilibrium at the reference's value at ``t`` (``"equilibrium"``).

    The equilibrium: q = q_d(t) at rest, the valve closed (spool at the overlap's centre),
    each cylinder's friction carrying ``friction_load`` (N, default 0; the bristle deflection
    f / sigma0), the chamber pressures equal and holding gravity and friction
    (:meth:`~hydrocascade.actuators.Actuators.equilibrium_pressures`), the observer's estimate
    equal to the friction, the controller's last f_Hd its own at this state. ``t`` (default:
    :func:`hold_time`) is rounded to a controller sample and must lie in a hold of the
    reference for the equilibrium.
    """
    from .sim import Simulation

    if source not in SOURCES:
        raise ConfigError(f"source = {source!r}: allowed {', '.join(SOURCES)}")
    if t is None:
        t = hold_time(cfg)
    if not (math.isfinite(t) and t >= 0.0):
        raise ConfigError(f"t = {t!r} s: the time of the operating point must be >= 0 s")
    T = 1.0 / cfg.controller.rate
    t = round(t / T) * T
    if source == "run":
        if friction_load is not None:
            raise ConfigError("friction_load: only with source = 'equilibrium' (a run has "
                              "its own friction state)")
        if t <= 0.0:
            raise ConfigError(f"t = {t!r} s: the run's state needs t > 0 s (or source = "
                              "'equilibrium')")
        c = dataclasses.replace(cfg, simulation=dataclasses.replace(cfg.simulation,
                                                                    duration=float(t)))
        sim = Simulation(c)
        res = sim.run()
        if res.status != "ok":
            raise ConfigError(f"the run to t = {t:g} s did not end ok ({res.status}: "
                              f"{res.reason}): no operating point")
        return HoldLoop(sim, sim.n_steps)
    sim = Simulation(cfg)
    loop = HoldLoop(sim, int(round(t / sim.dt)))
    _set_equilibrium(loop, friction_load)
    return loop


def _set_equilibrium(loop: HoldLoop, friction_load) -> None:
    from .model import Dynamics

    sim, m, d, arm = loop.sim, loop.m, loop.d, loop.arm
    ref = sim.trajectory.evaluate(loop.t)
    if not np.allclose(ref[1:3], 0.0, atol=1e-12):
        raise ConfigError(f"t = {loop.t:g} s is not in a hold of the reference (qdot_d = "
                          f"{np.array2string(ref[1], precision=4)} rad/s): the equilibrium "
                          "needs q_d at rest")
    q = ref[0]
    mujoco.mj_resetData(m, d)
    d.qpos[loop.qadr] = q
    mujoco.mj_forward(m, d)
    dyn = Dynamics(arm)
    dyn.set_state(q, np.zeros(loop.nj))
    J = dyn.jbar()
    f_L, *_ = np.linalg.lstsq(J.T, dyn.gravity(), rcond=None)
    nc = loop.nc
    load = np.zeros(nc) if friction_load is None else np.asarray(friction_load, dtype=float)
    if load.shape != (nc,):
        raise ConfigError(f"friction_load = {list(np.atleast_1d(load))}: expected {nc} "
                          f"value(s), one per cylinder ({', '.join(arm.cylinder_names)})")
    act = sim.actuators
    bristles = act.fmode >= FM_LUGRE
    if np.any(load[~bristles] != 0.0):
        raise ConfigError("friction_load: a cylinder without bristle friction (friction.model "
                          "viscous or none) carries no friction at rest")
    ctrl = sim.controller
    if np.any(load != 0.0) and not ctrl.compensate:
        raise ConfigError("friction_load: without the friction observer the arm holds a "
                          "friction load only off the reference (the error supplies it); give "
                          "no load, or controller.friction_compensation = true")
    z = np.where(bristles, load / act.fric[0, :, S0], 0.0)
    p_a, p_b = act.equilibrium_pressures(f_L + load)
    y = arm.y(d)
    centre = 0.5 * (act.cyl[:, U_LO] + act.cyl[:, U_HI])
    act.set_state(p_a, p_b, centre, z, y)
    act.out[:, OUT_FF] = load
    act.out[:, OUT_FL] -= load
    d.ctrl[arm.actuator_ids] = act.out[:, OUT_FL]
    if loop.second:
        # the second-order coupling's memory of a last step at rest: the stroke and no
        # rate, half of each constant force in the hat's rising half, the force at its start
        # the one applied; and MuJoCo's velocity of the step before (zero)
        act.hist[:, H_Y] = y
        act.hist[:, H_V] = 0.0
        act.hist[:, H_FH] = 0.5 * act.out[:, OUT_FH]
        act.hist[:, H_FF] = 0.5 * act.out[:, OUT_FF]
        act.hist[:, H_F0] = act.out[:, OUT_FL]
        act.hist[:, H_STEPS] = 1.0
        act.qv[:] = 0.0
        act.contact[:] = 0.0
        arm_mobility(loop.arm_rec, loop.plant, loop.dt)  # the mobility at this pose
        d.qfrc_applied[:] = 0.0
    st = ctrl.record.state
    sig0 = ctrl.fric[0, :, S0]
    st.z_hat[:] = np.where(ctrl.fmode >= FM_LUGRE, load / sig0, 0.0)
    st.f_hat[:] = np.where(ctrl.fmode >= FM_LUGRE, load, 0.0)
    z_hat = st.z_hat.copy()
    st.first[0] = 1  # one sample sets the controller's last f_Hd to its own at this state
    cascade_update(loop.t, d.qpos[loop.qadr].copy(), d.qvel[loop.vadr].copy(), p_a.copy(),
                   p_b.copy(), ctrl.record)
    st.z_hat[:] = z_hat
    st.u[:] = centre
    d.time = loop.t


# -------------------------------------------------------------------- the regimes
@dataclass
class Regime:
    """The tables the linearisation differentiates (copies, adjusted for the regime)."""

    plant_cyl: np.ndarray
    plant_fric: np.ndarray
    plant_fmode: np.ndarray
    ctrl_cyl: np.ndarray
    ctrl_fric: np.ndarray
    valve: str
    friction: str
    direction: str
    notes: list[str] = field(default_factory=list)


def _regime(loop: HoldLoop, valve: str, friction: str, direction: str,
            spool_lag: float | None) -> Regime:
    for name, val, allowed in (("valve", valve, VALVE_MODES), ("friction", friction,
                                                                FRICTION_MODES),
                               ("direction", direction, DIRECTIONS)):
        if val not in allowed:
            raise ConfigError(f"{name} = {val!r}: allowed {', '.join(allowed)}")
    p, cp = loop.plant, loop.crec.params
    cyl, fric, fmode = p.cyl.copy(), p.fric.copy(), p.fmode.copy()
    ccyl, cfric = cp.cyl.copy(), cp.fric.copy()
    notes = []
    if spool_lag is not None:
        if not spool_lag >= 0.0:
            raise ConfigError(f"spool_lag = {spool_lag!r} s: must be >= 0")
        cyl[:, TAU] = spool_lag
        ccyl[:, TAU] = spool_lag
    if valve == "open":
        for c in (cyl, ccyl):
            c[:, U_LO] = 0.0
            c[:, U_HI] = 0.0
    elif valve == "closed":
        cyl[:, U_LO] = -math.inf
        cyl[:, U_HI] = math.inf
        ccyl[:, U_LO] = 0.0
        ccyl[:, U_HI] = 0.0
    if friction == "presliding":
        bristles = fmode >= FM_LUGRE
        fric[:, bristles, ZBA] = math.inf  # Dupont's alpha = 0 for |z| < z_ss: elastic
    elif friction == "sliding":
        fmode[fmode >= FM_LUGRE] = FM_VISCOUS
    elif friction == "off":
        fmode[:] = FM_NONE
    if direction == "auto":
        mujoco.mj_fwdPosition(loop.m, loop.d)
        mujoco.mj_fwdVelocity(loop.m, loop.d)
        v = loop.d.actuator_velocity[loop.ids].copy()
        direction = "mean" if np.all(v == 0.0) else "auto"
        if direction == "auto":
            notes.append("friction sets of dy/dt's sign at the operating point ("
                         + ", ".join(f"{c}: {'+' if vi >= 0 else '-'}" for c, vi in
                                     zip(loop.arm.cylinder_names, v, strict=True)) + ")")
        else:
            notes.append("dy/dt = 0 at the operating point: the mean of the + and - sets")
    for f in (fric, cfric):
        if direction == "+":
            f[1] = f[0]
        elif direction == "-":
            f[0] = f[1]
        elif direction == "mean":
            f[:] = 0.5 * (f[0] + f[1])
    return Regime(cyl, fric, fmode, ccyl, cfric, valve, friction, direction, notes)


def _map_spool(u_s: np.ndarray, cyl_from: np.ndarray, cyl_to: np.ndarray) -> np.ndarray:
    """Spool voltages with the same opening under another overlap (the open branch)."""
    out = np.empty_like(u_s)
    for i in range(u_s.shape[0]):
        x = hy.dead_zone(u_s[i], cyl_from[i, U_LO], cyl_from[i, U_HI], cyl_from[i, U_MAX])
        out[i] = hy.dead_zone_inverse(x, cyl_to[i, U_LO], cyl_to[i, U_HI], cyl_to[i, U_MAX])
    return out


# ------------------------------------------------------------- finite differences
class Discontinuity(ConfigError):
    """The loop is not differentiable at the operating point in the chosen regime."""


def _jacobian(f: Callable[[np.ndarray], np.ndarray], x0: np.ndarray, in_scale: np.ndarray,
              out_scale: np.ndarray, in_names: Sequence[str], out_names: Sequence[str],
              what: str, grow: int = 0) -> np.ndarray:
    """Central-difference Jacobian of f at x0, each column checked at h and h/4.

    The first step is 4^grow times the natural one (``_H_REL`` of the input's scale):
    ``grow`` > 0 for a map whose outputs carry round-off far above their own epsilon (the
    second-order coupling's whole physics step: a pressure is the bulk modulus times
    logarithms of volume ratios, 1e-6 Pa of round-off on 1e7 Pa), whose smallest steps
    would compare noise; a kink close to the point still makes the larger steps disagree,
    and the steps then shrink as without ``grow``. Entries below 1e-7 of the natural ratio
    (output scale over input scale) count as zero; with ``grow`` also those below 1e-6 of
    the column's largest entry in that measure (a difference quotient over the step, such
    as the stroke's rate over the last step, carries round-off of eps y / dt)."""
    f0 = np.asarray(f(x0), dtype=float)
    J = np.zeros((f0.size, x0.size))

    def floor(j, col):
        ratio = out_scale / in_scale[j]
        if not grow:
            return 1e-7 * ratio
        return max(1e-7, 1e-6 * float(np.max(np.abs(col) / ratio))) * ratio

    for j in range(x0.size):
        h = _H_REL * in_scale[j] * 4.0 ** grow
        cols = []
        for _ in range(5 + grow):
            xp, xm = x0.copy(), x0.copy()
            xp[j] += h
            xm[j] -= h
            cols.append((np.asarray(f(xp)) - np.asarray(f(xm))) / (xp[j] - xm[j]))
            if len(cols) > 1:
                col, prev = cols[-1], cols[-2]
                tol = 1e-4 * np.maximum(np.abs(col), np.abs(prev)) + floor(j, prev)
                if not np.any(np.abs(col - prev) > tol):
                    break
            h *= 0.25
        else:
            col, prev = cols[-1], cols[-2]
            i = int(np.argmax(np.abs(col - prev) / (floor(j, prev) + 1e-4 * np.abs(col))))
            raise Discontinuity(
                f"the {what} is not differentiable at the operating point: d {out_names[i]} / "
                f"d {in_names[j]} is {cols[0][i]:.4g}, {cols[1][i]:.4g}, ... {col[i]:.4g} for "
                f"steps of {_H_REL * in_scale[j]:.3g} down to {h:.3g} (a kink or jump: the "
                "dead-zone inverse's jump at x = 0 with the spool inside the overlap, the "
                "friction sets switching at dy/dt = 0, ...); choose the regime: valve "
                "open|closed, friction presliding|sliding, direction +|-|mean")
        J[:, j] = col
    return J


def _plant_map(loop: HoldLoop, reg: Regime):
    """(y, ydot, u, w) -> (w', f_L) of one physics step, on copies of the plant's state."""
    nc = loop.nc
    rec = _plant_copy(loop.plant, reg)
    dt = loop.dt

    def f(v: np.ndarray) -> np.ndarray:
        y, ydot, u = v[:nc], v[nc:2 * nc], v[2 * nc:3 * nc]
        o = 3 * nc
        for arr in (rec.p_a, rec.p_b, rec.u_s, rec.z, rec.y_prev):
            arr[:] = v[o:o + nc]
            o += nc
        plant_step(np.ascontiguousarray(y), np.ascontiguousarray(ydot),
                   np.ascontiguousarray(u), dt, rec)
        return np.concatenate([rec.p_a, rec.p_b, rec.u_s, rec.z, rec.y_prev,
                               rec.out[:, OUT_FL]])
    return f


def _controller_map(loop: HoldLoop, reg: Regime):
    """(q, qdot, p_a, p_b, z_hat, f_hd_prev) -> (u, z_hat', f_hd_prev') of one sample, on
    copies of the controller's state."""
    nj, nc = loop.nj, loop.nc
    base = loop.crec
    s = base.state
    st = CascadeState(np.zeros(1, dtype=s.first.dtype), s.z_hat.copy(), s.f_hat.copy(),
                      s.f_hd_prev.copy(), s.rate.copy(), s.u.copy(), s.work.copy(),
                      s.theta.copy())
    tel = TelemetryRecord(*(a.copy() for a in base.tel))
    rec = base._replace(params=base.params._replace(cyl=reg.ctrl_cyl, fric=reg.ctrl_fric),
                        state=st, tel=tel)
    f_hat0 = s.f_hat.copy()
    t = loop.t

    def f(v: np.ndarray) -> np.ndarray:
        q, qd = v[:nj], v[nj:2 * nj]
        pa, pb = v[2 * nj:2 * nj + nc], v[2 * nj + nc:2 * nj + 2 * nc]
        st.first[0] = 0
        st.z_hat[:] = v[2 * nj + 2 * nc:2 * nj + 3 * nc]
        st.f_hd_prev[:] = v[2 * nj + 3 * nc:]
        st.f_hat[:] = f_hat0
        cascade_update(t, np.ascontiguousarray(q), np.ascontiguousarray(qd),
                       np.ascontiguousarray(pa), np.ascontiguousarray(pb), rec)
        return np.concatenate([st.u, st.z_hat, st.f_hd_prev])
    return f


def _strokes_jacobian(loop: HoldLoop, x_arm: np.ndarray):
    """d(y, ydot)/d(qpos, qvel) at the arm's state (2 nc x 2 nv), and (y, ydot) there."""
    m = loop.m
    d = mujoco.MjData(m)
    nv, ids, l_min = loop.nv, loop.ids, loop.arm.l_min

    def f(x):
        d.qpos[:] = x[:nv]
        d.qvel[:] = x[nv:]
        mujoco.mj_fwdPosition(m, d)
        mujoco.mj_fwdVelocity(m, d)
        return np.concatenate([d.actuator_length[ids] - l_min, d.actuator_velocity[ids]])

    sc = np.array([_SCALE["qpos"]] * nv + [_SCALE["qvel"]] * nv)
    out = np.array([_SCALE["y"]] * loop.nc + [_SCALE["ydot"]] * loop.nc)
    names_in = loop.names()[:2 * nv]
    names_out = [f"y[{c}]" for c in loop.arm.cylinder_names] + [
        f"ydot[{c}]" for c in loop.arm.cylinder_names]
    return _jacobian(f, x_arm, sc, out, names_in, names_out, "cylinder kinematics"), f(x_arm)


def _arm_jacobians(loop: HoldLoop, x_arm: np.ndarray, f_L: np.ndarray):
    """One physics step of the arm at its state with ctrl = f_L: MuJoCo's transition matrix
    A (2 nv x 2 nv, ``mjd_transitionFD``), and the columns for the cylinder forces (nc) and
    the driven joints' torques (nj).

    The input columns are central differences of ``mj_step`` with a 1 N (N m) step: the arm
    is linear in both, and ``mjd_transitionFD``'s one eps (1e-6, right for the state) moves
    qpos by about 3e-16 rad through a 1e-6 N force, at the round-off of qpos itself.
    """
    m = loop.m
    d = mujoco.MjData(m)
    spec = mujoco.mjtState.mjSTATE_INTEGRATION
    mujoco.mj_setState(m, d, _full_state(loop), spec)
    nv = loop.nv
    d.qpos[:] = x_arm[:nv]
    d.qvel[:] = x_arm[nv:]
    d.ctrl[loop.ids] = f_L
    d.qfrc_applied[:] = 0.0
    A = np.zeros((2 * nv, 2 * nv))
    mujoco.mjd_transitionFD(m, d, 1e-6, True, A, None, None, None)
    st = np.zeros(mujoco.mj_stateSize(m, spec))
    mujoco.mj_getState(m, d, st, spec)

    def column(arr, idx):
        cols = []
        for sgn in (1.0, -1.0):
            mujoco.mj_setState(m, d, st, spec)
            getattr(d, arr)[idx] += sgn
            mujoco.mj_step(m, d)
            cols.append(np.concatenate([d.qpos.copy(), d.qvel.copy()]))
        return 0.5 * (cols[0] - cols[1])

    B = np.stack([column("ctrl", int(a)) for a in loop.ids], axis=1)
    Bt = np.stack([column("qfrc_applied", int(v)) for v in loop.vadr], axis=1)
    mujoco.mj_setState(m, d, st, spec)
    return A, B, Bt


def _full_state(loop: HoldLoop) -> np.ndarray:
    spec = mujoco.mjtState.mjSTATE_INTEGRATION
    st = np.zeros(mujoco.mj_stateSize(loop.m, spec))
    mujoco.mj_getState(loop.m, loop.d, st, spec)
    return st


# ----------------------------------------------------------------- the linear model
@dataclass
class LinearModel:
    """The sampled closed loop x(k+1) = A x(k) + B w(k), out(k) = C x(k) + D w(k), period dt.

    ``states``, ``inputs``, ``outputs``: names; ``point``: the operating point;
    ``regime``: the choices of :func:`linearize`; ``pruned``: states that act on no other
    state (a frozen z without bristles, an unused f_Hd, ...), removed with their eigenvalue.
    ``parts`` keeps the pieces (per physics step S, S_u, the lifted Gamma, the controller's
    K_m, K_c, X_m, X_c, the measurement M) for the loop analyses.
    """

    A: np.ndarray
    B: np.ndarray
    C: np.ndarray
    D: np.ndarray
    dt: float
    states: list[str]
    inputs: list[str]
    outputs: list[str]
    point: dict
    regime: dict
    pruned: list[dict]
    parts: dict = field(repr=False, default_factory=dict)

    # ----------------------------------------------------------- eigenvalues
    def eigenvalues(self) -> list[dict]:
        """Every eigenvalue z of A, largest |z| first: |z|, the equivalent continuous
        s = ln(z) / dt, its frequency |s| / 2 pi [Hz], damping -Re(s) / |s| and time constant
        -1 / Re(s) [s], whether it is neutral (|z - 1| < NEUTRAL_TOL: a conserved quantity,
        a direction along a family of equilibria), and the states that take part most
        (participation factors |v_i w_i|, normalised, those >= 5 %). An eigenvalue with
        |z| < 1e-12 (a state overwritten every sample) has no s."""
        w, V = np.linalg.eig(self.A)
        try:
            W = np.linalg.inv(V)
        except np.linalg.LinAlgError:
            W = np.linalg.pinv(V)
        out = []
        for k in np.argsort(-np.abs(w), kind="stable"):
            z = complex(w[k])
            neutral = abs(z - 1.0) < NEUTRAL_TOL
            s = None if (abs(z) < 1e-12 or neutral) else complex(np.log(z)) / self.dt
            part = np.abs(V[:, k] * W[k, :])
            tot = part.sum() or 1.0
            top = np.argsort(-part)[:3]
            out.append({"z": [z.real, z.imag], "abs": abs(z), "neutral": neutral,
                        "s": [s.real, s.imag] if s is not None else None,
                        "frequency_hz": abs(s) / (2 * math.pi) if s is not None else None,
                        "damping": -s.real / abs(s) if s is not None else None,
                        "time_constant_s": -1.0 / s.real if s is not None and s.real < 0
                        else None,
                        "states": [[self.states[i], float(part[i] / tot)] for i in top
                                   if part[i] / tot >= 0.05]})
        return out

    @property
    def spectral_radius(self) -> float:
        """The largest |z|, neutral eigenvalues included."""
        return float(np.max(np.abs(np.linalg.eigvals(self.A)))) if self.A.size else 0.0

    @property
    def decay_radius(self) -> float:
        """The largest |z| of the non-neutral eigenvalues: < 1 means every small deviation
        that is not a move along the family of equilibria decays."""
        ev = np.abs(np.linalg.eigvals(self.A)) if self.A.size else np.zeros(0)
        ev = ev[np.abs(np.linalg.eigvals(self.A) - 1.0) >= NEUTRAL_TOL] if ev.size else ev
        return float(ev.max()) if ev.size else 0.0

    @property
    def stable(self) -> bool:
        """Every non-neutral eigenvalue inside the unit circle."""
        return self.decay_radius < 1.0

    # ----------------------------------------------------------- responses
    def response(self, w: np.ndarray, x0: np.ndarray | None = None) -> np.ndarray:
        """Outputs for the input sequence w (n_samples, n_inputs), from x0 (default 0)."""
        w = np.atleast_2d(np.asarray(w, dtype=float))
        x = np.zeros(self.A.shape[0]) if x0 is None else np.asarray(x0, dtype=float)
        out = np.zeros((w.shape[0], self.C.shape[0]))
        for k in range(w.shape[0]):
            out[k] = self.C @ x + self.D @ w[k]
            x = self.A @ x + self.B @ w[k]
        return out

    def step(self, inp: str | int, n: int, amplitude: float = 1.0) -> np.ndarray:
        """Outputs (n, n_outputs) after a step of ``amplitude`` on one input from sample 0."""
        j = self.inputs.index(inp) if isinstance(inp, str) else int(inp)
        w = np.zeros((n, len(self.inputs)))
        w[:, j] = amplitude
        return self.response(w)

    def frequency_response(self, omega: np.ndarray, inp: int | str, out: int | str):
        """out / inp at z = exp(j omega dt), omega in rad/s."""
        j = self.inputs.index(inp) if isinstance(inp, str) else int(inp)
        i = self.outputs.index(out) if isinstance(out, str) else int(out)
        return _freq(self.A, self.B[:, j], self.C[i], self.D[i, j], omega, self.dt)

    # ------------------------------------------------------------- loops
    def valve_loop(self, cylinder: int, lag: bool = True):
        """(A, B, C) of the loop opened at one cylinder's valve command (the others closed):
        B the command into the plant, C the controller's command; L = -C (zI - A)^-1 B.
        ``lag=False``: the plant without the spool lag (the describing function's linear
        block, whose input is the opening the valve actually has)."""
        P = self.parts
        S, Su = (P["S"], P["Su"]) if lag else _lag_free(P, cylinder)
        return _open_loop(P, S, Su, cylinder)

    def valve_block(self, omega: float, cylinder: int = 0) -> complex:
        """The describing function's linear block at omega [rad/s]: the controller's command
        (its demanded opening) over the opening the valve has, a harmonic exp(j omega t)
        at every physics step, the lag removed (it belongs to the valve chain,
        :func:`valve_describing_function`), the other cylinders' loops closed. A limit cycle
        of amplitude a needs valve_block(omega) N(a, omega) = 1."""
        P = self.parts
        S, Su = _lag_free(P, cylinder)
        A, B, C = _open_loop(P, S, Su, cylinder, omega)
        z = np.exp(1j * omega * self.dt)
        return complex(C @ np.linalg.solve(z * np.eye(A.shape[0]) - A, B))

    def margins(self) -> list[dict]:
        """Gain and phase margins of the loop opened at each cylinder's valve command."""
        out = []
        for r, name in enumerate(self.parts["cylinders"]):
            A, B, C = self.valve_loop(r)
            mar = loop_margins(A, B, C, self.dt)
            mar["cylinder"] = name
            out.append(mar)
        return out

    # ---------------------------------------------------------- conversions
    def to_scipy(self):
        """A ``scipy.signal.StateSpace`` (discrete, dt = the controller period)."""
        from scipy import signal

        return signal.StateSpace(self.A, self.B, self.C, self.D, dt=self.dt)

    def to_control(self):
        """A python-control ``StateSpace`` with the names (``pip install control``)."""
        try:
            import control
        except ImportError:
            raise ConfigError("to_control needs python-control: pip install "
                              "'hydrocascade[linear]' (or pip install control)") from None
        return control.ss(self.A, self.B, self.C, self.D, self.dt, states=list(self.states),
                          inputs=list(self.inputs), outputs=list(self.outputs))

    def as_dict(self, matrices: bool = True) -> dict:
        d = {"dt": self.dt, "point": self.point, "regime": self.regime,
             "states": self.states, "inputs": self.inputs, "outputs": self.outputs,
             "stable": self.stable, "spectral_radius": self.spectral_radius,
             "decay_radius": self.decay_radius,
             "eigenvalues": self.eigenvalues(), "margins": self.margins(),
             "pruned": self.pruned}
        if matrices:
            d["A"], d["B"], d["C"], d["D"] = (x.tolist() for x in (self.A, self.B, self.C,
                                                                    self.D))
        return _finite(d)


def _finite(obj):
    """JSON-safe: inf and NaN as strings."""
    if isinstance(obj, dict):
        return {k: _finite(v) for k, v in obj.items()}
    if isinstance(obj, list | tuple):
        return [_finite(v) for v in obj]
    if isinstance(obj, float | np.floating):
        f = float(obj)
        return f if math.isfinite(f) else str(f)
    if isinstance(obj, np.integer):
        return int(obj)
    if isinstance(obj, np.bool_):
        return bool(obj)
    return obj


def _freq(A, b, c, d, omega, dt):
    n = A.shape[0]
    out = np.empty(len(omega), dtype=complex)
    eye = np.eye(n)
    for k, w in enumerate(np.atleast_1d(omega)):
        out[k] = c @ np.linalg.solve(np.exp(1j * w * dt) * eye - A, b) + d
    return out


def _step_matrices(P, A_arm, B_arm, Jy, nv: int, nc: int):
    """One physics step xi' = S xi + S_u u from the plant's Jacobian P (rows w', f_L;
    columns y, ydot, u, w), the arm's transition matrices and the strokes' Jacobian Jy."""
    nw = 5 * nc
    Py, Pu, Pw = P[:nw, :2 * nc], P[:nw, 2 * nc:3 * nc], P[:nw, 3 * nc:]
    Fy, Fu, Fw = P[nw:, :2 * nc], P[nw:, 2 * nc:3 * nc], P[nw:, 3 * nc:]
    n = 2 * nv + nw
    S = np.zeros((n, n))
    S[:2 * nv, :2 * nv] = A_arm + B_arm @ Fy @ Jy
    S[:2 * nv, 2 * nv:] = B_arm @ Fw
    S[2 * nv:, :2 * nv] = Py @ Jy
    S[2 * nv:, 2 * nv:] = Pw
    return S, np.concatenate([B_arm @ Fu, Pu])


def _lag_free(P: dict, r: int):
    """S, S_u with cylinder r's spool lag removed (its rows of the plant's Jacobian from the
    lag-free one; every cylinder's plant step is its own; the second-order coupling: the
    whole step differentiated with that cylinder's lag set to 0)."""
    if "lag_free" in P:
        return P["lag_free"][r]
    nc = len(P["cylinders"])
    rows = [v * nc + r for v in range(6)]
    Pm = P["P"].copy()
    Pm[rows] = P["P0"][rows]
    return _step_matrices(Pm, P["A_arm"], P["B_arm"], P["Jy"], P["nv"], nc)


def _open_loop(P: dict, S: np.ndarray, Su: np.ndarray, r: int, omega: float | None = None):
    """The closed loop with cylinder r's command not fed back: (A, B, C); with ``omega``
    the input is a harmonic at every physics step (B for exp(j omega t))."""
    N, M, Km, Kc, Xm, Xc = P["N"], P["M"], P["Km"], P["Kc"], P["Xm"], P["Xc"]
    SN, G = _lift(S, Su, N)
    b = G[:, r] if omega is None else _lift(S, Su[:, r:r + 1], N, omega,
                                             P["physics_dt"])[1][:, 0]
    keep = [i for i in range(Km.shape[0]) if i != r]
    n, ncs = SN.shape[0], Xc.shape[0]
    A = np.zeros((n + ncs, n + ncs))
    A[:n, :n] = SN + G[:, keep] @ Km[keep] @ M
    A[:n, n:] = G[:, keep] @ Kc[keep]
    A[n:, :n] = Xm @ M
    A[n:, n:] = Xc
    B = np.concatenate([b, np.zeros(ncs)])
    C = np.concatenate([Km[r] @ M, Kc[r]])
    keep_s = P["keep"]
    return A[np.ix_(keep_s, keep_s)], B[keep_s], C[keep_s]


def _lift(S: np.ndarray, Su: np.ndarray, N: int, omega: float | None = None, dt: float = 0.0):
    """S^N and sum_{i<N} S^(N-1-i) Su e^(j omega i dt) (omega None: 1)."""
    SN = np.eye(S.shape[0])
    G = np.zeros(Su.shape, dtype=complex if omega is not None else float)
    for i in range(N):
        G = S @ G + (Su * np.exp(1j * omega * i * dt) if omega is not None else Su)
        SN = S @ SN
    return SN, G


def loop_margins(A: np.ndarray, B: np.ndarray, C: np.ndarray, dt: float,
                 n: int = 4000) -> dict:
    """Gain and phase margins of L(z) = -C (zI - A)^-1 B (negative feedback closes it).

    On a log grid from 1e-3 Hz to the Nyquist frequency, refined by bisection: the phase
    margin 180 deg + angle L at every gain crossover |L| = 1 (the smallest reported), the gain
    margin 1 / |L| at every phase crossover angle L = -180 deg (the smallest, in dB too).
    Phase crossovers where |L| > 1 are gain-reduction margins (the loop goes unstable if
    its gain drops by that factor: a conditionally stable loop, here the lightly damped
    oil-spring resonance seen through the integrators), listed under
    ``gain_reduction_margins``; ``gain_margin`` is the smallest of the others (|L| < 1).
    Also the open loop's poles outside and on the unit circle: with any, the margins alone do
    not decide stability (the closed loop's eigenvalues do).
    """
    f_nyq = 0.5 / dt
    w = 2 * math.pi * np.geomspace(1e-3, f_nyq * (1 - 1e-9), n)
    L = -_freq(A, B, C, 0.0, w, dt)

    def Lw(x):
        return -_freq(A, B, C, 0.0, np.array([x]), dt)[0]

    mag = np.abs(L)
    pm, gm, gr = [], [], []
    for k in range(n - 1):
        if (mag[k] - 1.0) * (mag[k + 1] - 1.0) < 0:
            a, b = w[k], w[k + 1]
            for _ in range(60):
                c = math.sqrt(a * b)
                if (abs(Lw(a)) - 1.0) * (abs(Lw(c)) - 1.0) <= 0:
                    b = c
                else:
                    a = c
            wc = math.sqrt(a * b)
            pm.append((math.degrees(math.pi + np.angle(Lw(wc))) % 360.0, wc))
        # phase crossover: L on the negative real axis (imag changes sign with real < 0)
        if L[k].imag * L[k + 1].imag < 0 and (L[k].real < 0 or L[k + 1].real < 0):
            a, b = w[k], w[k + 1]
            for _ in range(60):
                c = math.sqrt(a * b)
                if Lw(a).imag * Lw(c).imag <= 0:
                    b = c
                else:
                    a = c
            wc = math.sqrt(a * b)
            v = Lw(wc)
            if v.real < 0:
                (gm if abs(v) < 1.0 else gr).append((1.0 / abs(v), wc))
    pm = [(p - 360.0 if p > 180.0 else p, x) for p, x in pm]
    poles = np.abs(np.linalg.eigvals(A)) if A.size else np.zeros(0)
    res = {"phase_margin_deg": None, "phase_crossover_hz": None, "gain_margin": None,
           "gain_margin_db": None, "gain_crossover_hz": None,
           "open_loop_unstable_poles": int(np.sum(poles > 1.0 + 1e-9)),
           "open_loop_poles_on_circle": int(np.sum(np.abs(poles - 1.0) <= 1e-9)),
           "phase_margins": [[p, x / (2 * math.pi)] for p, x in pm],
           "gain_margins": [[g, x / (2 * math.pi)] for g, x in gm],
           "gain_reduction_margins": [[g, x / (2 * math.pi)] for g, x in gr]}
    if pm:
        p, x = min(pm, key=lambda t: abs(t[0]))
        res["phase_margin_deg"] = p
        res["gain_crossover_hz"] = x / (2 * math.pi)
    if gm:
        g, x = min(gm, key=lambda t: t[0])
        res["gain_margin"] = g
        res["gain_margin_db"] = 20 * math.log10(g)
        res["phase_crossover_hz"] = x / (2 * math.pi)
    return res


def linearize(cfg: Config | None = None, t: float | None = None, *, source: str = "run",
              valve: str = "actual", friction: str = "actual", direction: str = "auto",
              friction_load: Sequence[float] | None = None, spool_lag: float | None = None,
              loop: HoldLoop | None = None) -> LinearModel:
    """The sampled closed loop linearised about a hold point (the module's docstring).

    ``cfg``: the configuration (default: the paper's experiment); ``t`` the time of the
    operating point (default :func:`hold_time`, 9 s for the paper's hold); ``source``:
    ``run`` (the state of a run of ``cfg`` at ``t``) or ``equilibrium`` (the exact
    equilibrium at the reference's value, :func:`hold_loop`); ``valve``, ``friction``,
    ``direction``: the regime; ``spool_lag``: the spool time constant [s] of the plant and
    the controller's model (None: the configuration's); ``loop``: an operating point already
    built with :func:`hold_loop` (then ``cfg``, ``t``, ``source`` are not used).
    """
    if loop is None:
        if cfg is None:
            cfg = Config()
        loop = hold_loop(cfg, t, source, friction_load)
    return _build(loop, _regime(loop, valve, friction, direction, spool_lag))


def _build(loop: HoldLoop, reg: Regime) -> LinearModel:
    nv, nc, nj = loop.nv, loop.nc, loop.nj
    x_full = loop.state()
    names, kinds = loop.names(), loop.kinds()
    plant0 = loop.plant
    n = loop.n_xi
    # the operating point in the regime's coordinates (the open branch: same opening)
    u_s = _map_spool(plant0.u_s, plant0.cyl, reg.plant_cyl) if reg.valve == "open" else \
        plant0.u_s.copy()
    x_op = x_full.copy()
    o_us = loop.offset("u_s")
    x_op[o_us:o_us + nc] = u_s
    x_arm = x_op[:2 * nv]
    xi_op = x_op[:n]
    c_op = x_op[n:]
    cyl_names = list(loop.arm.cylinder_names)
    joint_names = list(loop.arm.joint_names)
    nm = 2 * nj + 2 * nc
    Jy, yv = _strokes_jacobian(loop, x_arm)
    # the measurement: what the sensors see at the sample, M its Jacobian in xi
    if loop.second:
        meas = _measurement_map(loop)
        m_op = meas(xi_op)
        m_names = ([f"q[{j}]" for j in joint_names] + [f"qdot[{j}]" for j in joint_names]
                   + [f"p_a[{c}]" for c in cyl_names] + [f"p_b[{c}]" for c in cyl_names])
        m_sc = np.array([_SCALE["qpos"]] * nj + [_SCALE["qvel"]] * nj
                        + [_SCALE["p_a"]] * 2 * nc)
        M = _jacobian(meas, xi_op, loop.scales()[:n], m_sc,
                      names[:n], m_names, "measurement", grow=_GROW)
    else:
        w_op = x_op[2 * nv:2 * nv + 5 * nc]
        m_op = np.concatenate([x_arm[loop.qadr], x_arm[nv + loop.vadr], w_op[:nc],
                               w_op[nc:2 * nc]])
        M = np.zeros((nm, n))
        for j in range(nj):
            M[j, loop.qadr[j]] = 1.0
            M[nj + j, nv + loop.vadr[j]] = 1.0
        for i in range(nc):
            M[2 * nj + i, 2 * nv + i] = 1.0
            M[2 * nj + nc + i, 2 * nv + nc + i] = 1.0
    # the controller's command at the point (held over the period): its map at the state
    cmap = _controller_map(loop, reg)
    cin = np.concatenate([m_op, c_op])
    cout = cmap(cin)
    u_op = cout[:nc]
    c_in_names = ([f"q[{j}]" for j in joint_names] + [f"qdot[{j}]" for j in joint_names]
                  + [f"p_a[{c}]" for c in cyl_names] + [f"p_b[{c}]" for c in cyl_names]
                  + [f"{v}[{c}]" for v in _CTRL_VARS for c in cyl_names])
    c_in_sc = np.array([_SCALE["qpos"]] * nj + [_SCALE["qvel"]] * nj
                       + [_SCALE["p_a"]] * 2 * nc + [_SCALE["z_hat"]] * nc
                       + [_SCALE["f_hd_prev"]] * nc)
    c_out_names = [f"u[{c}]" for c in cyl_names] + c_in_names[2 * nj + 2 * nc:]
    c_out_sc = np.array([_SCALE["u"]] * nc + [_SCALE["z_hat"]] * nc
                        + [_SCALE["f_hd_prev"]] * nc)
    Kc_all = _jacobian(cmap, cin, c_in_sc, c_out_sc, c_in_names, c_out_names, "controller")
    Km, Kc = Kc_all[:nc, :nm], Kc_all[:nc, nm:]
    Xm, Xc = Kc_all[nc:, :nm], Kc_all[nc:, nm:]

    parts = {}
    if loop.second:
        # one physics step of the whole loop, differentiated as it is (the coupling's
        # prediction, sub-steps and hat-weighted force have no separate arm and plant)
        S, Su, St = _step_jacobians(loop, reg, xi_op, u_op)
        parts["lag_free"] = []
        for r in range(nc):
            reg0 = dataclasses.replace(reg, plant_cyl=reg.plant_cyl.copy())
            reg0.plant_cyl[r, TAU] = 0.0
            parts["lag_free"].append(_step_jacobians(loop, reg0, xi_op, u_op)[:2])
        actual = _regime(loop, "actual", "actual", "auto", None)
        f_L_act = _step_map(loop, actual)(np.concatenate(
            [x_full[:n], loop.crec.state.u, np.zeros(nj)]))[n - nc:n]
        fL_reg = _step_map(loop, reg)(np.concatenate([xi_op, u_op, np.zeros(nj)]))[n - nc:n]
    else:
        w_op = x_op[2 * nv:2 * nv + 5 * nc]

        def plant_parts(reg_p: Regime, u_s_op: np.ndarray):
            pmap = _plant_map(loop, reg_p)
            w = w_op.copy()
            w[2 * nc:3 * nc] = u_s_op
            pin = np.concatenate([yv, u_op, w])
            p_in_names = ([f"y[{c}]" for c in cyl_names] + [f"ydot[{c}]" for c in cyl_names]
                          + [f"u[{c}]" for c in cyl_names] + names[2 * nv:2 * nv + 5 * nc])
            p_in_sc = np.array([_SCALE["y"]] * nc + [_SCALE["ydot"]] * nc
                               + [_SCALE["u"]] * nc
                               + [_SCALE[k] for k in kinds[2 * nv:2 * nv + 5 * nc]])
            p_out_names = names[2 * nv:2 * nv + 5 * nc] + [f"f_L[{c}]" for c in cyl_names]
            p_out_sc = np.array([_SCALE[k] for k in kinds[2 * nv:2 * nv + 5 * nc]]
                                + [_SCALE["f_L"]] * nc)
            P = _jacobian(pmap, pin, p_in_sc, p_out_sc, p_in_names, p_out_names, "plant")
            fL = pmap(pin)[5 * nc:]
            return P, fL

        P, fL_reg = plant_parts(reg, u_s)
        # the arm at the force that acts at the point (the actual plant's f_L)
        actual = _regime(loop, "actual", "actual", "auto", None)
        f_L_act = _plant_map(loop, actual)(np.concatenate(
            [yv, loop.crec.state.u, x_full[2 * nv:2 * nv + 5 * nc]]))[5 * nc:]
        A_arm, B_arm, B_tau = _arm_jacobians(loop, x_arm, f_L_act)

        S, Su = _step_matrices(P, A_arm, B_arm, Jy, nv, nc)
        St = np.concatenate([B_tau, np.zeros((5 * nc, nj))])
        # the plant without the spool lag, for the describing function's linear block
        reg0 = dataclasses.replace(reg, plant_cyl=reg.plant_cyl.copy())
        reg0.plant_cyl[:, TAU] = 0.0
        P0, _ = plant_parts(reg0, u_s)
        parts.update({"P": P, "P0": P0, "A_arm": A_arm, "B_arm": B_arm, "Jy": Jy})
    N = loop.N
    SN, G = _lift(S, Su, N)
    _, Gt = _lift(S, St, N)
    ncs = 2 * nc
    A = np.zeros((n + ncs, n + ncs))
    A[:n, :n] = SN + G @ Km @ M
    A[:n, n:] = G @ Kc
    A[n:, :n] = Xm @ M
    A[n:, n:] = Xc
    B = np.zeros((n + ncs, nj + nc))
    B[:n, :nj] = Gt
    B[:n, nj:] = G
    # outputs: driven joints' angles, p_a, p_b, f_H, the controller's commands
    Cq = np.concatenate([M[:nj], np.zeros((nj, ncs))], axis=1)
    o_pa, o_pb = loop.offset("p_a"), loop.offset("p_b")
    Cp = np.zeros((2 * nc, n + ncs))
    Cp[:nc, o_pa:o_pa + nc] = np.eye(nc)
    Cp[nc:, o_pb:o_pb + nc] = np.eye(nc)
    Af, Ab = plant0.cyl[:, A_A], plant0.cyl[:, A_B]
    Cf = np.zeros((nc, n + ncs))
    for i in range(nc):
        Cf[i, o_pa + i] = Af[i]
        Cf[i, o_pb + i] = -Ab[i]
    Cu = np.concatenate([Km @ M, Kc], axis=1)
    C = np.concatenate([Cq, Cp, Cf, Cu])
    D = np.zeros((C.shape[0], nj + nc))
    outputs = ([f"q[{j}]" for j in joint_names] + [f"p_a[{c}]" for c in cyl_names]
               + [f"p_b[{c}]" for c in cyl_names] + [f"f_H[{c}]" for c in cyl_names]
               + [f"u[{c}]" for c in cyl_names])
    inputs = [f"torque[{j}]" for j in joint_names] + [f"du[{c}]" for c in cyl_names]
    ref = loop.sim.trajectory.evaluate(loop.t)
    if not np.allclose(ref[1:3], 0.0, atol=1e-12):
        reg.notes.append(f"t = {loop.t:g} s is not in a hold: the reference moves (qdot_d = "
                         f"{np.array2string(ref[1], precision=4)} rad/s); the model is the "
                         "loop frozen at this instant")
    keep, pruned = _prune(A, names)
    # the drift of the operating point over one period (0 at an exact equilibrium)
    drift = _drift(loop)
    point = {"t": loop.t, "state": dict(zip(names, map(float, x_full), strict=True)),
             "valve_command": u_op.tolist(),
             "opening": [float(hy.dead_zone(plant0.u_s[i], plant0.cyl[i, U_LO],
                                            plant0.cyl[i, U_HI], plant0.cyl[i, U_MAX]))
                         for i in range(nc)],
             "ydot": yv[nc:].tolist(), "f_L": f_L_act.tolist(),
             "drift_per_period": drift,
             "coupling": "second_order" if loop.second else "first_order",
             "timestep": loop.dt, "hydraulic_substeps": int(plant0.nsub)}
    regime = {"valve": reg.valve, "friction": reg.friction, "direction": reg.direction,
              "spool_time_constant": reg.plant_cyl[:, TAU].tolist(), "notes": reg.notes}
    parts.update({"S": S, "Su": Su, "nv": nv, "St": St, "N": N, "M": M, "Km": Km, "Kc": Kc,
                  "Xm": Xm, "Xc": Xc, "keep": keep, "cylinders": cyl_names,
                  "joints": joint_names, "physics_dt": loop.dt, "nsub": int(plant0.nsub),
                  "x_op": x_op, "u_op": u_op, "regime": reg, "f_L_regime": fL_reg,
                  "orig_cyl": plant0.cyl.copy(),
                  "orig_ctrl_cyl": loop.crec.params.cyl.copy(),
                  "jbar": Jy[:nc, :nv][:, loop.vadr]})
    ks = np.array(keep)
    return LinearModel(A[np.ix_(ks, ks)], B[ks], C[:, ks], D, loop.T,
                       [names[i] for i in keep], inputs, outputs, point, regime, pruned, parts)


def _plant_copy(base: PlantRecord, reg: Regime | None = None) -> PlantRecord:
    """A copy of the plant's record (every array), with the regime's tables."""
    rec = PlantRecord(*(a.copy() if isinstance(a, np.ndarray) else a for a in base))
    if reg is not None:
        rec = rec._replace(cyl=reg.plant_cyl.copy(), fric=reg.plant_fric.copy(),
                           fmode=reg.plant_fmode.copy())
    return rec


def _step_map(loop: HoldLoop, reg: Regime):
    """(xi, u, torque) -> xi' of one physics step of the loop with u held (the second-order
    coupling: the compiled loop's kernels, in its order), on a copy of MuJoCo's data and of
    the plant's record with the regime's tables. The arm's mobility the last step left in the
    record (what the sensors' velocity uses) is the operating point's."""
    m = loop.m
    d = mujoco.MjData(m)
    spec = mujoco.mjtState.mjSTATE_INTEGRATION
    st0 = _full_state(loop)
    rec = _plant_copy(loop.plant, reg)
    arm = loop.sim.arm_record(d)
    n, nc, dt, t = loop.n_xi, loop.nc, loop.dt, loop.t
    ids, l_min, vadr = loop.ids, loop.arm.l_min, loop.vadr

    def f(v: np.ndarray) -> np.ndarray:
        mujoco.mj_setState(m, d, st0, spec)
        _set_xi(d, rec, True, v[:n])
        u = np.ascontiguousarray(v[n:n + nc])
        _applied(d, arm, vadr, t, v[n + nc:])
        mujoco.mj_step1(m, d)
        arm.y[:] = d.actuator_length[ids] - l_min
        arm.ydot[:] = d.actuator_velocity[ids]
        arm_mobility(arm, rec, dt)
        plant_step(arm.y, arm.ydot, u, dt, rec)
        rec.qv[:] = d.qvel
        d.ctrl[ids] = rec.out[:, OUT_FL]
        plant_commit(rec)
        mujoco.mj_step2(m, d)
        return _get_xi(d, rec, True)
    return f


def _step_jacobians(loop: HoldLoop, reg: Regime, xi_op: np.ndarray, u_op: np.ndarray):
    """S, S_u, S_tau of one physics step (:func:`_step_map`) at (xi_op, u_op, no torque)."""
    n, nc, nj = loop.n_xi, loop.nc, loop.nj
    names = loop.names()[:n]
    cyl, joints = list(loop.arm.cylinder_names), list(loop.arm.joint_names)
    x0 = np.concatenate([xi_op, u_op, np.zeros(nj)])
    sc = loop.scales(steps=False)[:n]
    in_sc = np.concatenate([loop.scales()[:n], [_SCALE["u"]] * nc, [_SCALE["torque"]] * nj])
    in_names = names + [f"u[{c}]" for c in cyl] + [f"torque[{j}]" for j in joints]
    J = _jacobian(_step_map(loop, reg), x0, in_sc, sc, in_names, names, "physics step",
                  grow=_GROW)
    return J[:, :n], J[:, n:n + nc], J[:, n + nc:]


def _measurement_map(loop: HoldLoop):
    """xi -> (q, qdot, p_a, p_b): what the ideal sensors measure at a sample (after
    ``mj_step1``, :func:`hydrocascade._loop.sample_state`), on copies. The arm's mobility
    of the last step is the operating point's."""
    m = loop.m
    d = mujoco.MjData(m)
    spec = mujoco.mjtState.mjSTATE_INTEGRATION
    st0 = _full_state(loop)
    rec = _plant_copy(loop.plant)
    arm = loop.sim.arm_record(d)
    dt, qadr = loop.dt, loop.qadr

    def f(xi: np.ndarray) -> np.ndarray:
        mujoco.mj_setState(m, d, st0, spec)
        _set_xi(d, rec, True, xi)
        mujoco.mj_step1(m, d)
        sample_state(arm, rec, dt)
        return np.concatenate([d.qpos[qadr], arm.qdot, rec.p_a, rec.p_b])
    return f


def _prune(A: np.ndarray, names: list[str]):
    """Indices of the states that act on some other state (repeatedly), and the others."""
    keep = list(range(A.shape[0]))
    pruned = []
    changed = True
    while changed:
        changed = False
        for i in list(keep):
            col = [A[r, i] for r in keep if r != i]
            if not np.any(col):
                keep.remove(i)
                pruned.append({"state": names[i], "eigenvalue": float(A[i, i])})
                changed = True
    return keep, pruned


def _drift(loop: HoldLoop) -> dict:
    """How far one period of the nonlinear loop moves the operating point (per state)."""
    snap = loop.copy_state()
    x0 = loop.state()
    try:
        loop.advance(1)
        x1 = loop.state()
    finally:
        loop.restore(snap)
    names = loop.names()
    return {n: float(b - a) for n, a, b in zip(names, x0, x1, strict=True)}


# ------------------------------------------------------------ the describing function
@jit
def _valve_chain(xc, T_steps, dt, nsub, tau, u_lo, u_hi, u_max, c_lo, c_hi, c_max, u_s0,
                 out, cmd):
    """The valve chain of one cylinder, driven by the held demanded openings xc[k]:
    the controller's dead-zone inverse (c_*) into cmd[k], the spool lag and the plant's
    overlap (u_*); out[k * T_steps + i] = the opening over physics step i of period k (the
    mean the flows see over its ``nsub`` hydraulic sub-steps,
    :func:`hydrocascade.hydraulics.mean_opening`). Returns the final spool voltage."""
    us = u_s0
    h = dt / nsub
    decays = hy.lag_decays(h, tau)
    for k in range(xc.shape[0]):
        u = hy.dead_zone_inverse(xc[k], c_lo, c_hi, c_max)
        cmd[k] = u
        for i in range(T_steps):
            x = 0.0
            for _ in range(nsub):
                x_mean, us = hy.spool_over_step(us, u, h, tau, u_lo, u_hi, u_max, decays)
                x += x_mean
            out[k * T_steps + i] = x / nsub
    return us


def valve_describing_function(model: LinearModel, amplitude: float, omega: float,
                              cylinder: int = 0, cycles: int = 20,
                              command_std: bool = False):
    """N(a, omega): the first harmonic of the valve's opening over that of the demanded one.

    The controller's demanded opening x_c(k) = a cos(omega k T), held over each period,
    goes through the controller's dead-zone inverse, the spool lag and the plant's overlap
    (the configuration's own, whatever the model's regime; the lag the model's) and the
    saturation; the opening the flows see at each physics step (:func:`_valve_chain`) is
    projected on exp(j omega t) over whole cycles after the lag has settled. N = 1 for the
    ideal inverse of an overlap without lag; N = 0 while the spool never leaves the overlap.
    ``command_std``: also return the standard deviation of the valve command [V] over the
    cycles (what the studies' ``residual.valve_command_std`` measures).
    """
    P = model.parts
    reg: Regime = P["regime"]
    loop_cyl = P["orig_cyl"][cylinder]
    ctrl_cyl = P["orig_ctrl_cyl"][cylinder]
    tau = float(reg.plant_cyl[cylinder, TAU])
    dt, N = P["physics_dt"], P["N"]
    T = N * dt
    period = 2 * math.pi / omega
    k_settle = int(math.ceil((5 * tau + period) / T))
    k_cycles = int(math.ceil(cycles * period / T))
    ks = np.arange(k_settle + k_cycles)
    xc = amplitude * np.cos(omega * ks * T)
    out = np.zeros(xc.size * N)
    cmd = np.zeros(xc.size)
    centre = 0.5 * (loop_cyl[U_LO] + loop_cyl[U_HI])
    _valve_chain(xc, N, dt, int(P.get("nsub", 1)), tau, loop_cyl[U_LO], loop_cyl[U_HI],
                 loop_cyl[U_MAX], ctrl_cyl[U_LO], ctrl_cyl[U_HI], ctrl_cyl[U_MAX], centre,
                 out, cmd)
    # whole cycles after the settling stretch
    t = np.arange(out.size) * dt  # step starts: the linear block's phase reference
    start = k_settle * N
    n_per = period / dt
    n_use = max(int(math.floor((out.size - start) / n_per) * n_per), 1)
    seg = slice(start, start + n_use)
    x1 = 2.0 / n_use * np.sum(out[seg] * np.exp(-1j * omega * t[seg]))
    n_val = complex(x1 / amplitude)
    if command_std:
        return n_val, float(np.std(cmd[k_settle:]))
    return n_val


def describing_function_table(model: LinearModel, amplitudes: np.ndarray,
                              frequencies: np.ndarray, cylinder: int = 0) -> np.ndarray:
    """N(a, 2 pi f) on a grid (len(amplitudes), len(frequencies)); it depends on the valve,
    the overlap, the lag and the sample and physics steps only, not on the gains."""
    out = np.zeros((len(amplitudes), len(frequencies)), dtype=complex)
    for i, a in enumerate(amplitudes):
        for j, f in enumerate(frequencies):
            out[i, j] = valve_describing_function(model, float(a), 2 * math.pi * float(f),
                                                  cylinder)
    return out


#: the grids of :func:`limit_cycles` (demanded opening amplitude, frequency in Hz)
DF_AMPLITUDES = np.geomspace(1e-4, 1e3, 57)
DF_FREQUENCIES = np.geomspace(1.0, 450.0, 64)


def limit_cycles(model: LinearModel, cylinder: int = 0, table: np.ndarray | None = None,
                 amplitudes: np.ndarray = DF_AMPLITUDES,
                 frequencies: np.ndarray = DF_FREQUENCIES, n_fine: int = 1500) -> list[dict]:
    """Limit cycles of the valve loop by harmonic balance: G(omega) N(a, omega) = 1.

    G is :meth:`LinearModel.valve_block` (the linear loop seen from the valve's opening,
    lag removed), N :func:`valve_describing_function` (dead-zone inverse, lag, overlap,
    saturation; ``table``: N on the grid of ``amplitudes`` x ``frequencies``, from
    :func:`describing_function_table`, else computed). For each amplitude of the grid the
    frequencies where G N crosses the positive real axis are found on a fine grid (G exact,
    N interpolated in ln f: it is smooth in f, while G is sharp at the oil-spring
    resonance); a cycle lies where Re(G N) - 1 changes sign between neighbouring
    amplitudes along such a crossing, and is polished by Newton's method in (ln a, ln f) on
    the functions themselves. Each cycle: frequency [Hz], the demanded opening's amplitude
    a, N, the valve command's standard deviation [V], the amplitude of each driven joint's
    angle [rad] (the linear block's q over the opening, times |N| a) and whether the cycle is
    stable (Loeb's criterion: a slightly larger amplitude decays).
    """
    if model.regime["valve"] == "closed":
        return []
    if table is None:
        table = describing_function_table(model, amplitudes, frequencies, cylinder)
    lf = np.log(frequencies)
    ff = np.geomspace(frequencies[0], frequencies[-1], n_fine)
    Gf = np.array([model.valve_block(2 * math.pi * f, cylinder) for f in ff])
    lff = np.log(ff)

    def n_interp(i):
        return (np.interp(lff, lf, table[i].real) + 1j * np.interp(lff, lf, table[i].imag))

    # per amplitude: the crossings of the positive real axis, (ln f, Re(G N) - 1)
    crossings = []
    for i in range(len(amplitudes)):
        Phi = Gf * n_interp(i)
        im = Phi.imag
        row = []
        for k in range(n_fine - 1):
            if im[k] * im[k + 1] < 0 and (Phi[k].real > 0 or Phi[k + 1].real > 0):
                w = im[k] / (im[k] - im[k + 1])
                row.append((lff[k] + w * (lff[k + 1] - lff[k]),
                            (1 - w) * Phi[k].real + w * Phi[k + 1].real - 1.0))
        crossings.append(row)
    la = np.log(amplitudes)
    seeds = []
    for i in range(len(amplitudes) - 1):
        for x0, r0 in crossings[i]:
            if not crossings[i + 1]:
                continue
            x1, r1 = min(crossings[i + 1], key=lambda c: abs(c[0] - x0))
            if abs(x1 - x0) < 0.2 and r0 * r1 <= 0:
                w = r0 / (r0 - r1) if r0 != r1 else 0.5
                seeds.append((la[i] + w * (la[i + 1] - la[i]), x0 + w * (x1 - x0)))

    def resid(x):
        a, f = math.exp(x[0]), math.exp(x[1])
        w = 2 * math.pi * f
        r = model.valve_block(w, cylinder) * valve_describing_function(model, a, w, cylinder)
        return np.array([r.real - 1.0, r.imag])

    found = []
    for x in seeds:
        x = np.array(x, dtype=float)
        ok = False
        for _ in range(30):
            r = resid(x)
            if np.hypot(*r) < 1e-6:
                ok = True
                break
            Jm = np.zeros((2, 2))
            for k in range(2):
                dx = np.zeros(2)
                dx[k] = 1e-5
                Jm[:, k] = (resid(x + dx) - resid(x - dx)) / 2e-5
            try:
                step = np.linalg.solve(Jm, -r)
            except np.linalg.LinAlgError:
                break
            n = np.hypot(*step)
            x = x + (step if n < 0.3 else step * 0.3 / n)
            if not (la[0] - 0.5 <= x[0] <= la[-1] + 0.5 and lf[0] <= x[1] <= lf[-1]):
                break
        if ok and not any(np.hypot(*(x - y)) < 1e-3 for y in found):
            found.append(x)
    out = []
    for x in found:
        a, f = math.exp(x[0]), math.exp(x[1])
        w = 2 * math.pi * f
        n_val, u_std = valve_describing_function(model, a, w, cylinder, command_std=True)
        out.append({"frequency_hz": f, "amplitude": a, "N": [n_val.real, n_val.imag],
                    "valve_command_std": u_std,
                    "joint_amplitude": _joint_amplitude(model, w, cylinder, abs(n_val) * a),
                    "stable": _loeb_stable(model, a, w, cylinder)})
    return sorted(out, key=lambda c: c["amplitude"])


def _joint_amplitude(model: LinearModel, omega: float, r: int, x_amp: float) -> list[float]:
    """|q| of every driven joint for an opening harmonic of amplitude x_amp at omega (the
    linear block with the lag removed; its input is in command volts of the open branch,
    u_max per unit opening)."""
    P = model.parts
    S, Su = _lag_free(P, r)
    A, B, _ = _open_loop(P, S, Su, r, omega)
    z = np.exp(1j * omega * model.dt)
    x = np.linalg.solve(z * np.eye(A.shape[0]) - A, B)
    M = P["M"]
    full = np.zeros(M.shape[1] + P["Xc"].shape[0], dtype=complex)
    full[P["keep"]] = x
    u_max = P["orig_cyl"][r, U_MAX]
    return [float(abs(M[j] @ full[:M.shape[1]]) * x_amp * u_max)
            for j in range(len(P["joints"]))]


def _loeb_stable(model: LinearModel, a: float, w: float, r: int) -> bool:
    """Loeb's criterion for the cycle at (a, w): with P(a, w) = 1/N(a, w) - G(w), the cycle
    is stable when Im[(dP/da) / (dP/dw)] < 0 (a larger amplitude moves the root of P into the
    left half plane)."""
    def Pf(aa, ww):
        return 1.0 / valve_describing_function(model, aa, ww, r) - model.valve_block(ww, r)
    da, dw = 1e-3 * a, 1e-4 * w
    dPa = (Pf(a + da, w) - Pf(a - da, w)) / (2 * da)
    dPw = (Pf(a, w + dw) - Pf(a, w - dw)) / (2 * dw)
    return bool((dPa / dPw).imag < 0)



def phase_excess(table: np.ndarray, amplitudes: np.ndarray = DF_AMPLITUDES,
                 reference: float = 1.0, floor: float = 0.1) -> np.ndarray:
    """Per frequency of a describing-function table: the largest extra phase lag [deg] of
    the valve chain at an amplitude below ``reference`` (where |N| is at least ``floor``
    times its value at ``reference``) over its lag at ``reference`` (a full opening: there N
    is the lag and the hold alone). A loop whose phase margin at its crossover is smaller
    than this can balance the phase at some amplitude: the dead zone's subcritical cycle."""
    i1 = int(np.argmin(np.abs(np.asarray(amplitudes) - reference)))
    out = np.zeros(table.shape[1])
    for j in range(table.shape[1]):
        ref = table[i1, j]
        ok = np.abs(table[:i1 + 1, j]) >= floor * abs(ref)
        if ok.any() and abs(ref) > 0:
            lag = np.angle(table[:i1 + 1, j][ok] / ref)
            out[j] = math.degrees(max(0.0, -float(lag.min())))
    return out


def format_report(model: LinearModel) -> str:
    """The model as text: operating point, regime, verdict, eigenvalues, margins."""
    P, pt, reg = model.parts, model.point, model.regime
    joints, cyls = P["joints"], P["cylinders"]
    st = pt["state"]
    q = ", ".join(f"{j} {st[f'q[{j}]']:.6g}" for j in joints)
    n_steps = P["N"]
    lines = [f"closed loop linearised at t = {pt['t']:g} s, controller period "
             f"{model.dt * 1e3:g} ms ({n_steps} physics step{'s' if n_steps != 1 else ''}), "
             f"{len(model.states)} states",
             f"loop: simulation.coupling = {pt['coupling']}, timestep "
             f"{pt['timestep'] * 1e3:g} ms, {pt['hydraulic_substeps']} hydraulic sub-step"
             f"{'s' if pt['hydraulic_substeps'] != 1 else ''}",
             f"regime: valve {reg['valve']}, friction {reg['friction']}, direction "
             f"{reg['direction']}, spool time constant "
             + ", ".join(f"{v * 1e3:g} ms" for v in reg["spool_time_constant"])]
    lines += [f"  {n}" for n in reg["notes"]]
    lines.append(f"operating point: q = {q} rad; opening "
                 + ", ".join(f"{c} {x:.3g}" for c, x in zip(cyls, pt["opening"], strict=True))
                 + "; dy/dt " + ", ".join(f"{v:.3g}" for v in pt["ydot"]) + " m/s")
    drift = pt["drift_per_period"]
    big = max(drift.items(), key=lambda kv: abs(kv[1]) / _SCALE[_kind(kv[0])])
    lines.append(f"  drift over one period (0 at an equilibrium): largest {big[0]} "
                 f"{big[1]:.3g}")
    ev = model.eigenvalues()
    neutral = sum(e["neutral"] for e in ev)
    verdict = "stable" if model.stable else "UNSTABLE"
    lines.append(f"{verdict}: largest non-neutral |z| = {model.decay_radius:.6f}"
                 + (f" ({neutral} neutral: a family of equilibria)" if neutral else ""))
    lines.append("eigenvalues, largest |z| first:")
    lines.append(f"  {'|z|':>9}  {'z':>24}  {'f [Hz]':>8}  {'damping':>8}  {'tau [s]':>9}  "
                 "states taking part")
    for e in ev:
        z = complex(*e["z"])
        if e["neutral"]:
            f_, zeta, tau = "neutral", "", ""
        elif e["frequency_hz"] is None:
            f_, zeta, tau = "-", "", ""
        else:
            f_ = f"{e['frequency_hz']:.3f}"
            zeta = f"{e['damping']:.4f}"
            tau = f"{e['time_constant_s']:.4g}" if e["time_constant_s"] else "grows"
        who = ", ".join(f"{n} ({100 * w:.0f} %)" for n, w in e["states"])
        lines.append(f"  {e['abs']:9.6f}  {z.real:+11.6f}{z.imag:+11.6f}j  {f_:>8}  {zeta:>8}  "
                     f"{tau:>9}  {who}")
    lines.append("margins of the loop opened at each valve command (the others closed):")
    for m in model.margins():
        pm = (f"phase margin {m['phase_margin_deg']:.1f} deg at {m['gain_crossover_hz']:.1f} Hz"
              if m["phase_margin_deg"] is not None else "no gain crossover")
        gm = (f"gain margin {m['gain_margin']:.3g} ({m['gain_margin_db']:.1f} dB) at "
              f"{m['phase_crossover_hz']:.1f} Hz" if m["gain_margin"] is not None
              else "no upper gain margin")
        lines.append(f"  {m['cylinder']}: {pm}, {gm}; open loop: "
                     f"{m['open_loop_unstable_poles']} pole(s) outside the unit circle, "
                     f"{m['open_loop_poles_on_circle']} on it")
    if model.pruned:
        lines.append("left out (they act on no other state): " + ", ".join(
            f"{p['state']} (z = {p['eigenvalue']:.4g})" for p in model.pruned))
    return "\n".join(lines)


def _kind(name: str) -> str:
    base = name.split("[", 1)[0]
    return {"q": "qpos", "qdot": "qvel"}.get(base, base)
