"""The physics-in-the-loop step as one compiled kernel (the hot path of :mod:`hydrocascade.sim`).

:func:`run_steps` advances the plant's MuJoCo model step by step exactly as the loop
described in :mod:`hydrocascade.sim` does, calling MuJoCo's C functions directly
(:mod:`hydrocascade._mjc`) and the project's own kernels for every equation:

* the disturbance into ``qfrc_applied``; ``mj_step1``; at a log sample between controller
  samples, for a controller with a probe, the velocities at the step's time
  (:func:`step_velocities`); at a controller sample the reference (logged as q_d ...),
  what the sensors see (:func:`sample_state`: the joint and piston velocities and the
  chamber pressures at the step's time), then the ideal
  measurement and the controller's compiled kernel (:class:`InlineController`, any
  controller with a compiled form: the cascade among them), or, for a controller without
  one or a sensor model, a return to Python, which computes the command and resumes;
* the arm's response to the cylinder forces and the velocity-dependent forces at the
  step's time (:func:`arm_mobility`), :func:`hydrocascade.actuators.plant_step` (valve,
  pressures, friction) and ``ctrl = f_L``;
* at a log sample the controller's probe (if it has one) and one row of the columnar log
  (:func:`write_row`), then :func:`hydrocascade.actuators.plant_commit`; when the block is
  full, a return to Python (metrics, recorders, envelope, Ctrl-C), which resumes; at the
  end of a check block (:class:`LogRecord`) with more MuJoCo warnings than the run
  allows, the same return with the rows so far;
* ``mj_step2``.

How the plant follows MuJoCo's step (``simulation.coupling``) is docs/timestep.md.

Nothing is allocated per step and nothing per step crosses into Python, so a block of
log rows (0.1-1 s simulated) costs one call. The loop's clock is t = t0 + k dt, k the step
index: controller samples and log rows fall exactly on multiples of their periods at any
dt. (MuJoCo's own ``d.time`` adds dt at every step and drifts from k dt by rounding, about
1e-9 s over 10^6 steps; the caller checks that the two stay together, which catches a
reset of MuJoCo's state.)

The controller's kernels are arguments (:func:`hydrocascade._jit.kernel_arg`): the loop is
compiled once per controller kernel, on first use, and cached on disk; a controller
outside this package gets a loop of its own (:func:`loop_for`), cached under the stamp of
its source. Where to resume is the ``phase`` (:data:`PH_STEP1`, :data:`PH_PLANT`,
:data:`PH_STEP2`); the kernel returns ``(code, k, phase, rows, t)`` with ``code`` one of
:data:`DONE`, :data:`BLOCK_FULL`, :data:`NEED_CONTROL`, :data:`BAD_COMMAND`.
"""

from __future__ import annotations

import hashlib
import inspect
from typing import NamedTuple

import numpy as np

from ._jit import jit_hot, kernel_arg, variant
from ._mjc import (
    F_COMVEL,
    F_RNE,
    F_SOLVEM,
    F_STEP1,
    F_STEP2,
    call_md,
    call_md_int_ptr,
    call_md_ptr_ptr_int,
)
from .actuators import (
    A_A,
    A_B,
    COUPLING_SECOND,
    H_FF,
    H_FH,
    H_STEPS,
    OUT_FF,
    OUT_FL,
    OUT_X,
    S0,
    plant_commit,
    plant_step,
    plant_sync,
)
from .controllers.api import Measurement, Truth, finite_commands
from .hydraulics import hydraulic_force
from .logfields import Col
from .trajectory import reference_at_kernel

#: why :func:`run_steps` returned: the run is done, the log block is full, a controller
#: sample needs Python, the controller's kernel wrote a non-finite command
DONE, BLOCK_FULL, NEED_CONTROL, BAD_COMMAND = 0, 1, 2, 3
PH_STEP1, PH_PLANT, PH_STEP2 = 0, 1, 2


class Clock(NamedTuple):
    """The run's clock: ``n_steps`` physics steps of ``dt`` [s] from ``t0`` [s]; the
    controller samples every ``ctrl_every`` steps, the log every ``log_every``."""

    n_steps: int
    t0: float
    dt: float
    ctrl_every: int
    log_every: int


class ArmRecord(NamedTuple):
    """The plant's MuJoCo model (struct addresses, :mod:`hydrocascade._mjc`), views of its
    MjData, the indices of the driven joints and cylinders, the strokes y, dy/dt [m,
    m/s] the loop reads each step, and the disturbance: ``qfrc`` (MjData's
    ``qfrc_applied``) gets ``push`` [N m or N per joint] over push_t0 <= t < push_t1 [s],
    as its mean over each step (:func:`push_weight`) (plus, with the second-order
    coupling, the correction of the velocity-dependent forces: :func:`arm_mobility`).
    For the second-order coupling: the cylinders' moment arms (MuJoCo's sparse
    ``actuator_moment``), ``qdot`` and ``ydot_s``: the driven joints' and
    the pistons' velocities at the step's time [rad/s, m/s], what the sensors measure at a
    controller sample (:func:`sample_state`; at a log row between samples, for a probe,
    :func:`step_velocities`), and MuJoCo's bias and constraint generalised forces."""

    fns: np.ndarray
    m: int
    d: int
    qpos: np.ndarray
    qvel: np.ndarray
    act_len: np.ndarray
    act_vel: np.ndarray
    ctrl: np.ndarray
    xpos: np.ndarray
    xquat: np.ndarray
    site_xpos: np.ndarray
    qadr: np.ndarray
    vadr: np.ndarray
    ids: np.ndarray
    l_min: np.ndarray
    y: np.ndarray
    ydot: np.ndarray
    qfrc: np.ndarray
    push: np.ndarray
    push_t0: float
    push_t1: float
    moment: np.ndarray
    moment_rownnz: np.ndarray
    moment_rowadr: np.ndarray
    moment_colind: np.ndarray
    qdot: np.ndarray
    ydot_s: np.ndarray
    qfrc_bias: np.ndarray
    qfrc_constraint: np.ndarray


class CommandRecord(NamedTuple):
    """The controller's output ``u`` [V] (held between samples) and the measurement it
    was computed from (:class:`~hydrocascade.controllers.api.Measurement`)."""

    u: np.ndarray
    meas: Measurement


class TaskRecord(NamedTuple):
    """What the log measures the arm against: the reference's kernel parameters
    (:func:`hydrocascade.trajectory.reference_at`), the reference at the last controller
    sample (4, n_joints: q_d, qdot_d, qddot_d, qdddot_d) and lambda [1/s] of the logged
    s0 = qdot - qdot_d + lambda (q - q_d)."""

    traj: np.ndarray
    ref: np.ndarray
    Lam: float


class InlineController(NamedTuple):
    """A controller's compiled form as the loop calls it, besides its two kernels (passed
    on their own: an argument that numba cannot fingerprint is typed in Python at every
    call, and this record holds the controller's): its record ``rec``, the
    :class:`~hydrocascade.controllers.api.Truth` record the loop fills for the probe,
    whether ``update(t, meas, rec, u)`` runs ``inline`` at each sample (ideal sensors;
    otherwise the sample returns to Python) and whether it has a probe
    (``probe(t, truth, probe_rec)`` at each log row, ``probe_rec`` the record it reads)."""

    rec: object
    probe_rec: object
    truth: Truth
    inline: bool
    has_probe: bool


class LogRecord(NamedTuple):
    """The block of log rows being filled: ``rows`` (size, columns) with ``col[Col.X]`` the
    first column of fixed field X and ``tel_col`` the first of the controller's telemetry
    (:meth:`hydrocascade.logfields.FieldTable.layout`), their times [ns], and the poses of
    every body and site for the 3D views. The run's checks go by blocks of ``check_rows``
    rows (a divisor of the size): at the end of each, the loop returns early (as if the
    block were full) once MuJoCo's warning counts (``warn``, a view of
    ``MjData.warning.number``) add up to more than ``warn_limit``, so that the run stops
    where a block of ``check_rows`` rows would have stopped it."""

    rows: np.ndarray
    time_ns: np.ndarray
    col: np.ndarray
    tel_col: int
    body_xpos: np.ndarray
    body_xquat: np.ndarray
    site_pos: np.ndarray
    check_rows: int
    warn: np.ndarray
    warn_limit: int


@jit_hot
def warnings_over(warn, limit):
    """Whether MuJoCo's warning counts ``warn`` add up to more than ``limit``."""
    n = 0
    for i in range(warn.shape[0]):
        n += warn[i]
    return n > limit


@jit_hot
def no_probe(t, truth, rec):
    """The probe of a controller without one (does nothing)."""
    return


@jit_hot
def push_weight(t, dt, t0, t1):
    """The share (0 ... 1) of the step [t, t + dt) [s] that the disturbance's window
    [t0, t1) [s] covers: the push is applied as its mean over the step, so a window whose
    edges fall inside steps gives the arm the impulse it carries (push (t1 - t0)) at any
    dt. Shares within 1e-9 of 0 or 1 are 0 or 1: an edge on the step grid, up to the
    rounding of the loop's clock t = t0 + k dt, is on it."""
    lo = max(t, t0)
    hi = min(t + dt, t1)
    if hi <= lo:
        return 0.0
    w = (hi - lo) / dt
    if w > 1.0 - 1e-9:
        return 1.0
    if w < 1e-9:
        return 0.0
    return w


@jit_hot
def write_row(r, t, log, arm, plant, cmd, task, tel):
    """Row r of the log: the state at t, the forces the step from t applies, the
    controller's telemetry ``tel`` (its flat buffer) (:mod:`hydrocascade.logfields` says
    what each field is)."""
    col = log.col
    log.time_ns[r] = np.int64(np.rint(t * 1e9))
    row = log.rows[r]
    qpos, qvel, qadr, vadr = arm.qpos, arm.qvel, arm.qadr, arm.vadr
    y, ydot = arm.y, arm.ydot
    cyl, out = plant.cyl, plant.out
    meas, ref, Lam = cmd.meas, task.ref, task.Lam
    nj = qadr.shape[0]
    nc = y.shape[0]
    for j in range(nj):
        q = qpos[qadr[j]]
        qd = qvel[vadr[j]]
        e = q - ref[0, j]
        row[col[Col.q] + j] = q
        row[col[Col.qdot] + j] = qd
        row[col[Col.q_desired] + j] = ref[0, j]
        row[col[Col.qdot_desired] + j] = ref[1, j]
        row[col[Col.qddot_desired] + j] = ref[2, j]
        row[col[Col.q_error] + j] = e
        row[col[Col.qdot_error] + j] = qd - ref[1, j]
        row[col[Col.s0] + j] = (qd - ref[1, j]) + Lam * e
        row[col[Col.measured_q] + j] = meas.q[j]
        row[col[Col.measured_qdot] + j] = meas.qdot[j]
    for i in range(nc):
        row[col[Col.y] + i] = y[i]
        row[col[Col.ydot] + i] = ydot[i]
        row[col[Col.p_a] + i] = plant.p_a[i]
        row[col[Col.p_b] + i] = plant.p_b[i]
        row[col[Col.f_hydraulic] + i] = hydraulic_force(plant.p_a[i], plant.p_b[i],
                                                         cyl[i, A_A], cyl[i, A_B])
        row[col[Col.f_friction] + i] = out[i, OUT_FF]
        row[col[Col.z] + i] = plant.z[i]
        row[col[Col.valve_command] + i] = cmd.u[i]
        row[col[Col.spool] + i] = plant.u_s[i]
        row[col[Col.opening] + i] = out[i, OUT_X]
        row[col[Col.measured_p_a] + i] = meas.p_a[i]
        row[col[Col.measured_p_b] + i] = meas.p_b[i]
    c0 = log.tel_col
    for i in range(tel.shape[0]):
        row[c0 + i] = tel[i]
    # element by element: a whole-array assignment costs numba seconds of shape checks to
    # compile (and the same at run time)
    bx, bq, sp = log.body_xpos, log.body_xquat, log.site_pos
    for b in range(arm.xpos.shape[0]):
        for k in range(3):
            bx[r, b, k] = arm.xpos[b, k]
        for k in range(4):
            bq[r, b, k] = arm.xquat[b, k]
    for s in range(arm.site_xpos.shape[0]):
        for k in range(3):
            sp[r, s, k] = arm.site_xpos[s, k]


@jit_hot
def fill_truth(truth, arm, plant):
    """The plant's true state at this step into ``truth`` (for a controller's probe): the
    positions and the pressures its log row shows (the pressures on the stroke MuJoCo
    reached), and the velocities at the step's time that ``arm.qdot`` and ``arm.ydot_s``
    hold (:func:`step_velocities`, evaluated before the plant stepped: at a sample by
    :func:`sample_state`), the ones the sensors measure, so that a probe sees the
    velocity its controller's sample saw."""
    qpos, qadr = arm.qpos, arm.qadr
    cyl, out = plant.cyl, plant.out
    for j in range(qadr.shape[0]):
        truth.q[j] = qpos[qadr[j]]
        truth.qdot[j] = arm.qdot[j]
    for i in range(arm.y.shape[0]):
        truth.y[i] = arm.y[i]
        truth.ydot[i] = arm.ydot_s[i]
        truth.p_a[i] = plant.p_a[i]
        truth.p_b[i] = plant.p_b[i]
        truth.z[i] = plant.z[i]
        truth.f_hydraulic[i] = hydraulic_force(plant.p_a[i], plant.p_b[i], cyl[i, A_A],
                                               cyl[i, A_B])
        truth.f_friction[i] = out[i, OUT_FF]
        truth.sigma0[i] = plant.fric[0, i, S0]


@jit_hot
def arm_mobility(arm, plant, dt):
    """The arm at the current pose (after ``mj_step1``), second-order coupling only.

    Into the plant's record its response to the cylinder forces: ``mob_q`` rows
    M^-1 J-bar_i^T (joint accelerations per unit force of cylinder i) and
    ``mob`` = J-bar M^-1 J-bar^T (stroke accelerations), from MuJoCo's factorised mass
    matrix (``mj_solveM``). And the velocity-dependent forces at the step's time: MuJoCo
    evaluates C(q, qdot) qdot with ``qvel``, the mean velocity over the last step (half a
    step old); the step needs them at the velocity at t_k (:func:`joint_velocity`), so the
    difference is added to ``qfrc_applied`` (which holds the disturbance, set before
    ``mj_step1``; nothing is added for one hinge, where C vanishes).
    """
    if plant.coupling != COUPLING_SECOND:
        return
    jrow, mob_q, mob = plant.jrow, plant.mob_q, plant.mob
    nc, nv = jrow.shape
    if nv == 0:
        return
    # did the last step's kick include constraint forces (an end stop, a joint limit)? Its
    # acceleration is then no guide to this step's: the plant and the sensors fall back
    # to the last step's mean velocity (plant.contact)
    touched = 0.0
    for v in range(nv):
        if arm.qfrc_constraint[v] != 0.0:
            touched = 1.0
    plant.contact[0] = touched
    moment, rownnz, rowadr, colind = (arm.moment, arm.moment_rownnz, arm.moment_rowadr,
                                      arm.moment_colind)
    for i in range(nc):
        a = arm.ids[i]
        for v in range(nv):
            jrow[i, v] = 0.0
        for q in range(rowadr[a], rowadr[a] + rownnz[a]):
            jrow[i, colind[q]] = moment[q]
    call_md_ptr_ptr_int(arm.fns[F_SOLVEM], arm.m, arm.d, mob_q.ctypes.data, jrow.ctypes.data,
                        nc)
    for i in range(nc):
        for j in range(nc):
            acc = 0.0
            for v in range(nv):
                acc += jrow[i, v] * mob_q[j, v]
            mob[i, j] = acc
    # the first step (qvel is the velocity at t_0), and one degree of freedom (a constant
    # inertia: no velocity-dependent force) need no correction
    if plant.hist[0, H_STEPS] == 0.0 or touched > 0.0 or nv == 1:
        return
    qvel, qw = arm.qvel, plant.qwork
    joint_velocity(arm, plant, dt, qw[0])
    for v in range(nv):  # swap in the velocity at t_k, C qdot + G there, swap back
        qw[1, v] = qvel[v]
        qvel[v] = qw[0, v]
    call_md(arm.fns[F_COMVEL], arm.m, arm.d)
    call_md_int_ptr(arm.fns[F_RNE], arm.m, arm.d, 0, qw[2].ctypes.data)
    for v in range(nv):
        qvel[v] = qw[1, v]
    call_md(arm.fns[F_COMVEL], arm.m, arm.d)
    for v in range(nv):
        arm.qfrc[v] += arm.qfrc_bias[v] - qw[2, v]


@jit_hot
def joint_velocity(arm, plant, dt, out):
    """The velocity of every degree of freedom at the step's time t_k, into ``out`` (nv,).

    MuJoCo's ``qvel`` after a semi-implicit Euler step is the mean velocity over that step,
    (q_k - q_{k-1}) / dt, half a step old. The velocity at t_k is that plus the integral
    of the acceleration over the step weighted by (t - t_{k-1}) / dt: half the step's mean
    acceleration ((qvel - qvel of the step before) / dt), and the arm's response
    (``mob_q``) to the difference between the rising half of the hat-weighted force
    (:func:`hydrocascade.actuators.plant_step_second_order`) and half the force applied.
    Before the first step, and after a step whose kick included constraint forces (an
    impact on an end stop is no smooth acceleration): ``qvel``.
    """
    hist, fout, mob_q, qv, qvel = plant.hist, plant.out, plant.mob_q, plant.qv, arm.qvel
    nc = hist.shape[0]
    started = nc > 0 and hist[0, H_STEPS] > 0.0 and plant.contact[0] == 0.0
    for v in range(out.shape[0]):
        qd = qvel[v]
        if started:
            qd += 0.5 * (qvel[v] - qv[v])
            for i in range(nc):
                qd += dt * mob_q[i, v] * ((hist[i, H_FH] - hist[i, H_FF])
                                          - 0.5 * fout[i, OUT_FL])
        out[v] = qd


@jit_hot
def step_velocities(arm, plant, dt, qdot, ydot):
    """The driven joints' and the pistons' velocities at the step's time t_k, after
    ``mj_step1`` and before the plant steps, into ``qdot`` (n_j,) [rad/s or m/s] and
    ``ydot`` (n_c,) [m/s]: what the sensors measure at a sample.

    The second-order coupling: the velocity at t_k (:func:`joint_velocity`) and the
    pistons' J-bar times it. The first-order coupling: ``qvel`` and ``actuator_velocity``
    as they are (the mean over the last step).
    """
    qvel, vadr, ids = arm.qvel, arm.vadr, arm.ids
    nj = vadr.shape[0]
    nc = ids.shape[0]
    if plant.coupling != COUPLING_SECOND or plant.qv.shape[0] == 0:
        for j in range(nj):
            qdot[j] = qvel[vadr[j]]
        for i in range(nc):
            ydot[i] = arm.act_vel[ids[i]]
        return
    qw = plant.qwork
    joint_velocity(arm, plant, dt, qw[0])
    for j in range(nj):
        qdot[j] = qw[0, vadr[j]]
    moment, rownnz, rowadr, colind = (arm.moment, arm.moment_rownnz, arm.moment_rowadr,
                                      arm.moment_colind)
    for i in range(nc):
        a = ids[i]
        acc = 0.0
        for q in range(rowadr[a], rowadr[a] + rownnz[a]):
            acc += moment[q] * qw[0, colind[q]]
        ydot[i] = acc


@jit_hot
def sample_state(arm, plant, dt):
    """What the sensors measure at a controller sample, after ``mj_step1``: the driven
    joints' and the pistons' velocities at the step's time into ``arm.qdot`` and
    ``arm.ydot_s`` (:func:`step_velocities`) and (second-order coupling) the plant's
    chamber pressures brought to the strokes MuJoCo reached.
    """
    if plant.coupling == COUPLING_SECOND and plant.qv.shape[0] > 0:
        y, ids = arm.y, arm.ids
        for i in range(ids.shape[0]):
            y[i] = arm.act_len[ids[i]] - arm.l_min[i]
        plant_sync(y, plant)
    step_velocities(arm, plant, dt, arm.qdot, arm.ydot_s)


@jit_hot
def run_steps(k, phase, t, r, clock, arm, plant, cmd, task, update, probe, ctrl, tel, log):
    """Advance from step k (at ``phase``) until the run ends, the block is full, a
    controller sample needs Python (``ctrl`` None, or not inline) or the controller's
    kernel wrote a non-finite command. Returns (code, k, phase, r, t); t = t0 + k dt is the
    time of step k (pass it back in), r the next row of the block.

    ``clock`` a :class:`Clock`; ``arm`` an :class:`ArmRecord`; ``plant`` the
    :class:`~hydrocascade.actuators.PlantRecord`; ``cmd`` a :class:`CommandRecord`;
    ``task`` a :class:`TaskRecord`; ``update``, ``probe`` the controller's kernels
    (:func:`kernel_args`) and ``ctrl`` its :class:`InlineController`, or all three None;
    ``tel`` the controller's telemetry buffer (float64, logged with every row); ``log`` a
    :class:`LogRecord`.
    """
    n_steps, t0, dt, ctrl_every, log_every = clock
    qpos, qvel, act_len, act_vel, ctrl_f = arm.qpos, arm.qvel, arm.act_len, arm.act_vel, arm.ctrl
    qadr, vadr, ids, l_min, y, ydot = arm.qadr, arm.vadr, arm.ids, arm.l_min, arm.y, arm.ydot
    u, meas = cmd
    out = plant.out
    size = log.rows.shape[0]
    nj = qadr.shape[0]
    nc = ids.shape[0]
    while True:
        if phase == PH_STEP1:
            if k >= n_steps:
                return DONE, k, phase, r, t
            w_push = push_weight(t, dt, arm.push_t0, arm.push_t1)
            for v in range(arm.qfrc.shape[0]):  # the disturbance (zero without one)
                arm.qfrc[v] = 0.0
            if w_push > 0.0:
                for j in range(nj):
                    arm.qfrc[vadr[j]] = w_push * arm.push[j]
            call_md(arm.fns[F_STEP1], arm.m, arm.d)
            if k % ctrl_every != 0 and k % log_every == 0 and ctrl is not None:
                if ctrl.has_probe:  # a row between samples: the probe's velocities
                    step_velocities(arm, plant, dt, arm.qdot, arm.ydot_s)
            if k % ctrl_every == 0:
                reference_at_kernel(t, task.traj, task.ref)
                sample_state(arm, plant, dt)
                if ctrl is None:
                    return NEED_CONTROL, k, PH_PLANT, r, t
                if not ctrl.inline:
                    return NEED_CONTROL, k, PH_PLANT, r, t
                for j in range(nj):  # ideal sensors
                    meas.q[j] = qpos[qadr[j]]
                    meas.qdot[j] = arm.qdot[j]
                for i in range(nc):
                    meas.p_a[i] = plant.p_a[i]
                    meas.p_b[i] = plant.p_b[i]
                    meas.y[i] = act_len[ids[i]] - l_min[i]
                    meas.ydot[i] = arm.ydot_s[i]
                update(t, meas, ctrl.rec, u)
                if not finite_commands(u):
                    return BAD_COMMAND, k, PH_PLANT, r, t
            phase = PH_PLANT
        if phase == PH_PLANT:
            for i in range(nc):
                y[i] = act_len[ids[i]] - l_min[i]
                ydot[i] = act_vel[ids[i]]
            arm_mobility(arm, plant, dt)
            plant_step(y, ydot, u, dt, plant)
            for v in range(plant.qv.shape[0]):
                plant.qv[v] = qvel[v]
            for i in range(nc):
                ctrl_f[ids[i]] = out[i, OUT_FL]
            phase = PH_STEP2
            logged = k % log_every == 0
            if logged:
                if ctrl is not None:
                    if ctrl.has_probe:
                        fill_truth(ctrl.truth, arm, plant)
                        probe(t, ctrl.truth, ctrl.probe_rec)
                write_row(r, t, log, arm, plant, cmd, task, tel)
                r += 1
            plant_commit(plant)
            if logged:
                if r >= size:
                    return BLOCK_FULL, k, phase, r, t
                if r % log.check_rows == 0 and warnings_over(log.warn, log.warn_limit):
                    return BLOCK_FULL, k, phase, r, t  # the run stops at this check
        call_md(arm.fns[F_STEP2], arm.m, arm.d)
        k += 1
        t = t0 + k * dt
        phase = PH_STEP1


# ------------------------------------------------------- the loop for a controller
_PACKAGE = __name__.rsplit(".", 1)[0]
_VARIANTS: dict[tuple[str, bytes], object] = {}


def _module_of(fn) -> str:
    return getattr(getattr(fn, "py_func", fn), "__module__", "") or ""


def source_stamp(*fns) -> str:
    """SHA-256 (16 hex digits) of the source files of the kernels ``fns`` (what changes when
    a controller's kernel is edited)."""
    h = hashlib.sha256()
    for fn in fns:
        if fn is None:
            continue
        py = getattr(fn, "py_func", fn)
        try:
            path = inspect.getsourcefile(py)
            with open(path, "rb") as f:
                h.update(f.read())
        except (OSError, TypeError):
            h.update(py.__code__.co_code)
    return h.hexdigest()[:16]


def in_package(fn) -> bool:
    """Whether a kernel belongs to this package (its loop shares the package's cache)."""
    mod = _module_of(fn)
    return mod == _PACKAGE or mod.startswith(_PACKAGE + ".")


def kernel_args(update, probe) -> tuple:
    """A compiled controller's kernels as arguments of the loop (``probe`` None: one that
    does nothing), typed by name and, outside this package, the stamp of their sources."""
    stamp = "" if in_package(update) and (probe is None or in_package(probe)) else \
        source_stamp(update, probe)
    return (kernel_arg(update, stamp),
            kernel_arg(probe if probe is not None else no_probe, stamp))


def loop_for(update) -> object:
    """The compiled loop for a controller whose kernel is ``update`` (None: a controller
    without a compiled form): :func:`run_steps` for this package's controllers, a variant
    of it with a cache of its own for each controller module outside (compiled on first
    use, then read from the cache)."""
    if update is None or in_package(update):
        return run_steps
    mod = _module_of(update)
    stamp = source_stamp(update).encode()
    key = (mod, stamp)
    fn = _VARIANTS.get(key)
    if fn is None:
        tag = hashlib.sha256(mod.encode()).hexdigest()[:10]
        fn = _VARIANTS[key] = variant(run_steps, tag, stamp)
    return fn
