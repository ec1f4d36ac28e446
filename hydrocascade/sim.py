"""The loop and its clock: MuJoCo <- forces <- pressures <- valve <- controller <- sensors.

One physics step of length dt (``simulation.timestep``):

1. ``mj_step1``: positions and velocities of the arm at t; MuJoCo computes the
   cylinder lengths, velocities and moment arms (y, dy/dt, J-bar);
2. at a controller sample (every ``1 / (controller.rate dt)`` steps) the reference is
   evaluated, the sensors measure q, qdot, p_a, p_b (y, ydot exactly) and the controller
   computes the valve command u, held until the next sample (zero-order hold);
3. the actuators advance spool, pressures and friction over [t, t + dt] in sub-steps
   along the stroke predicted from the arm's response and write the load force
   f_L = f_H - f_f the step applies into ``ctrl`` (``simulation.coupling``,
   docs/timestep.md);
4. at a log sample the state at t goes into the columnar log buffer: the arm's q, qdot
   at t, the chamber pressures, spool and bristle state at t, and the forces the step
   applies;
5. ``mj_step2`` integrates the arm to t + dt.

No MuJoCo callback is installed: the forces go into ``ctrl`` between ``mj_step1`` and
``mj_step2``. A control callback (``mujoco.set_mjcb_control``) would be global to the
process, would run several times per step under RK4 and once more for every
``mj_forward``, and once installed from Python makes every later model compilation in the
process fail. Without one, runs can go side by side in one process. A run is a pure
function of its configuration: ``Simulation(cfg).run()``.

The steps run in one compiled kernel, :func:`hydrocascade._loop.run_steps` (MuJoCo's C
functions called directly, the plant, the controller's compiled form and the log rows
compiled in), which returns to Python once per log block (1 s simulated) for the envelope
checks (every 0.1 s of the block), metrics and recorders, and at each controller sample
for a controller without a compiled form or a sensor model. The controller is whatever
``controller.kind`` names (:mod:`hydrocascade.controllers`); the loop knows it only by its
interface: its compiled kernels and record, or its Python ``update``, and its declared
telemetry, which extends the run's log fields (:func:`hydrocascade.logfields.fields_for`).
The clock is t = k dt, k the step index (docs/performance.md).
"""

from __future__ import annotations

import contextlib
import datetime as _dt
import math
import os
import time
from collections.abc import Callable, Sequence
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field

import mujoco
import numpy as np

from . import __version__
from ._blockstats import (
    CLEAN,
    N_CAVITATION,
    N_END_STOP,
    N_SATURATION,
    S_CONTACTS,
    S_HAS_PREV,
    S_LAST_NS,
    block_check,
)
from ._jit import Specialised
from ._loop import (  # noqa: F401
    BAD_COMMAND,
    BLOCK_FULL,
    DONE,
    NEED_CONTROL,
    PH_STEP1,
    ArmRecord,
    Clock,
    CommandRecord,
    InlineController,
    LogRecord,
    TaskRecord,
    kernel_args,
    loop_for,
    run_steps,
)
from ._mjc import FNS
from .actuators import P_MIN, P_S, STROKE, U_MAX, Actuators
from .analysis import MetricsAccumulator
from .config import Config, to_toml
from .controllers import build_controller
from .controllers.api import Measurement, Truth
from .logfields import DEFAULT_TABLE, FieldTable, fields_for
from .model import ArmModel, Dynamics, build_model
from .recorders.base import LogBlock, Recorder, RunInfo, row_layout
from .sensors import Sensors
from .trajectory import make_trajectory


class Diverged(RuntimeError):
    """The simulation left the physical envelope (the message says how)."""


class Interrupted(RuntimeError):
    """The run was asked to stop (Ctrl-C, SIGTERM)."""


@dataclass
class RunResult:
    """The outcome of one run."""

    status: str  # "ok", "diverged" or "interrupted"
    reason: str | None
    metrics: dict
    events: dict
    t_end: float
    wall_time: float
    history: dict | None = None  # topic -> field -> array, and "time" (s), if kept
    joint_names: tuple = ()
    cylinder_names: tuple = ()


class _OutOfEnvelope(Diverged):
    """Raised by the envelope check of a block (that block's events are already counted);
    ``rows``: where the run stops in the block checked (the end of its check block that
    left the envelope), None for all of it."""

    rows: int | None = None


@dataclass
class _Envelope:
    """Limits beyond which a run is stopped as diverged, and the end-stop contacts so far.

    A piston that arrives at an end stop (y <= 0 or y >= stroke) is a contact, counted;
    one that arrives faster than ``impact_speed`` (the larger |dy/dt| of the sample
    before and the first sample at the stop) was driven hard into it: diverged.
    """

    p_max: float
    impact_speed: float = math.inf  # m/s (simulation.max_end_stop_speed)
    y_overtravel: float = 0.005  # m beyond an end stop: the stop itself gave way
    max_warnings: int = 0
    # state across blocks (reset at the start of every run)
    last_time_ns: int = -1
    prev_contact: np.ndarray | None = None
    prev_ydot: np.ndarray | None = None
    contacts: int = 0
    max_speed: float = 0.0
    # events of rows that the loop did not count (the block that diverged)
    extra: dict = field(default_factory=dict)

    def reset(self) -> _Envelope:
        self.last_time_ns, self.prev_contact, self.prev_ydot = -1, None, None
        self.contacts, self.max_speed, self.extra = 0, 0.0, {}
        return self

    def merge_into(self, events: dict) -> None:
        for k, v in self.extra.items():
            events[k] = events.get(k, 0) + v
        events["end_stop_contacts"] = self.contacts
        events["end_stop_max_speed"] = self.max_speed


#: the check blocks in one block of a run (:meth:`Simulation.run`'s default, with or
#: without recorders): the same checks at the same rows as blocks of one check block, and
#: the Python between two blocks, the recorders' hand-offs and their per-block work paid a
#: tenth as often (docs/performance.md)
CHECKS_PER_BLOCK = 10


def check_block_rows(cfg: Config) -> int:
    """Log rows per check block: 0.1 s simulated (``logging.rate`` >= 10 Hz).

    A run is checked (envelope, MuJoCo's warnings) at the end of every check block, and a
    run that leaves its envelope stops at the end of the check block where it did, so this
    bounds how long a diverging run goes on. A block of log rows handed to the recorders
    holds one check block or a whole number of them (:meth:`Simulation.run`), and the run
    is the same whatever their number.
    """
    return max(1, int(math.floor(0.1 * cfg.logging.rate + 1e-9)))


class Simulation:
    """One run of the configured rig, controller and experiment."""

    def __init__(self, cfg: Config):
        self.cfg = cfg
        self.arm: ArmModel = build_model(cfg)
        arm = self.arm
        self.m = arm.model
        if not contacts_possible(self.m):
            # MuJoCo's collision pass would find nothing: skip it (about 15 % of a step,
            # the same numbers)
            self.m.opt.disableflags |= mujoco.mjtDisableBit.mjDSBL_CONTACT
        self.d = mujoco.MjData(self.m)
        self.n_j, self.n_c = arm.n_joints, arm.n_cylinders
        self.trajectory = make_trajectory(cfg, self.n_j)
        self.actuators = Actuators(cfg, arm.cylinder_names, n_dof=self.m.nv)
        #: the run's controller with its context, log fields and compiled form
        self.loaded = build_controller(cfg, self.trajectory, arm)
        self.controller = self.loaded.controller
        #: the run's log fields: the fixed ones and the controller's telemetry
        self.fields: FieldTable = self.loaded.table
        self.sensors = Sensors(cfg.sensors, 1.0 / cfg.controller.rate, self.n_j, self.n_c)
        dt = cfg.simulation.timestep
        self.dt = dt
        self.ctrl_every = int(round(1.0 / (cfg.controller.rate * dt)))
        self.log_every = int(round(1.0 / (cfg.logging.rate * dt)))
        self.check_rows = check_block_rows(cfg)
        self.n_steps = int(round(cfg.simulation.duration / dt))
        self.envelope = _Envelope(p_max=2.0 * cfg.valve.supply_pressure + 1e6,
                                  impact_speed=cfg.simulation.max_end_stop_speed)
        # the plant's own dynamics, for the initial equilibrium (gravity, J-bar) only: the logged
        # Lyapunov function V uses the controller's H, from its own model at the sample
        self._truth = Dynamics(arm)
        self._push = _per(cfg.disturbance.joint_force, arm.joint_names,
                          "disturbance.joint_force", 0.0)
        self._initialise()

    # ------------------------------------------------------------ initial state
    def _initialise(self) -> None:
        """The state at t = 0 (``initial``): by default at rest at q_d(0) + q_offset, z = 0,
        spool at 0 V, chamber pressures that hold the arm against gravity; or as given."""
        from .config import ConfigError

        m, d, arm, cfg = self.m, self.d, self.arm, self.cfg
        ini = cfg.initial
        mujoco.mj_resetData(m, d)
        joints, cyls = arm.joint_names, arm.cylinder_names
        q_ref = self.trajectory.evaluate(0.0)[0]
        if ini.mode == "given":
            if not ini.q:
                raise ConfigError("initial.q: initial.mode = 'given' needs the joint positions "
                                  f"({', '.join(joints)})")
            q0 = _per(ini.q, joints, "initial.q")
            qdot0 = _per(ini.qdot, joints, "initial.qdot", 0.0)
        else:
            q0 = q_ref + _per(ini.q_offset, joints, "initial.q_offset", 0.0)
            qdot0 = np.zeros(self.n_j)
            for key in ("q", "qdot", "p_a", "p_b", "z"):
                if getattr(ini, key):
                    raise ConfigError(f"initial.{key}: only used with initial.mode = 'given' "
                                      "(the equilibrium sets it)")
        d.qpos[arm.qpos_adr] = q0
        d.qvel[arm.dof_adr] = qdot0
        mujoco.mj_forward(m, d)
        y = arm.y(d)
        bad = (y < -1e-9) | (y > arm.stroke + 1e-9)
        if np.any(bad):
            i = int(np.argmax(bad))
            raise ConfigError(
                f"the initial pose puts {cyls[i]} at y = {y[i]:.4f} m, outside its stroke "
                f"[0, {arm.stroke[i]:g}] m ({_pose_keys(cfg)})")
        self._truth.set_state(q0, np.zeros(self.n_j))
        tau_g = self._truth.gravity()
        J = self._truth.jbar()
        _check_moment_arms(J, joints, cyls, cfg)
        f, *_ = np.linalg.lstsq(J.T, tau_g, rcond=None)
        if np.linalg.norm(J.T @ f - tau_g) > 1e-6 * (1.0 + np.linalg.norm(tau_g)):
            raise ConfigError(
                "the cylinders cannot hold the arm at the initial pose: no cylinder forces "
                f"balance gravity (J-bar = dy/dq = {np.array2string(J, precision=4)}, "
                f"gravity torques {np.array2string(tau_g, precision=4)})")
        p_a, p_b = self.actuators.equilibrium_pressures(f)
        if ini.p_a or ini.p_b:
            if not (ini.p_a and ini.p_b):
                raise ConfigError("initial.p_a, initial.p_b: give both chamber pressures or "
                                  "neither (neither: the equilibrium pressures)")
            p_a = _per(ini.p_a, cyls, "initial.p_a")
            p_b = _per(ini.p_b, cyls, "initial.p_b")
        z0 = _per(ini.z, cyls, "initial.z", 0.0)
        self.actuators.set_state(p_a, p_b, 0.0, z0, y)
        d.ctrl[arm.actuator_ids] = self.actuators.A_a * p_a - self.actuators.A_b * p_b

    def arm_record(self, d: mujoco.MjData | None = None) -> ArmRecord:
        """The loop's record of the plant's MuJoCo model and data (``d``, default the
        run's own), and the disturbance."""
        m, arm = self.m, self.arm
        d = self.d if d is None else d
        dist = self.cfg.disturbance
        return ArmRecord(FNS, m._address, d._address, d.qpos, d.qvel, d.actuator_length,
                         d.actuator_velocity, d.ctrl, d.xpos, d.xquat, d.site_xpos,
                         arm.qpos_adr, arm.dof_adr, arm.actuator_ids, arm.l_min,
                         np.zeros(self.n_c), np.zeros(self.n_c), d.qfrc_applied,
                         self._push, float(dist.t_start), float(dist.t_end),
                         d.actuator_moment, d.moment_rownnz, d.moment_rowadr,
                         d.moment_colind, np.zeros(self.n_j), np.zeros(self.n_c),
                         d.qfrc_bias, d.qfrc_constraint)

    def compile_log_kernels(self) -> None:
        """Compile (or load from numba's cache) the kernels that take this run's log blocks
        (the envelope checks, the MCAP encoder and its scene) for their argument types, on
        a block of two rows of zeros: nothing is simulated, and the controller and the
        loop are not needed. Their argument types are those of any run with this rig
        (arrays of the same dtypes, dimensions and layout, whatever the controller's
        telemetry), so a process that compiles them for a run built with another
        controller leaves them in the cache for this one
        (:func:`hydrocascade._jit.warm_up_logs`). The metrics' kernel is left out: its
        arguments include views of the controller's telemetry."""
        m = self.m
        buf = _LogBuffer(2, self.n_j, self.n_c, m.nbody, m.nsite, self.fields)
        buf.rows = 2
        buf.time_ns[:] = (0, int(round(self.log_every * self.dt * 1e9)))
        buf.poses["body_xquat"][..., 0] = 1.0
        _BlockChecker(self.envelope, self.arm, self.actuators, {}).check(buf, 2)
        with self.scratch_mcap() as rec:
            # two blocks: the first carries the scene's links, the next none
            for _ in range(2):
                rec.write(buf.block())
                buf.time_ns += 2 * buf.time_ns[1]

    @contextlib.contextmanager
    def scratch_mcap(self):
        """An MCAP recorder open on this run's info, in a temporary directory that is
        removed with the file once the recorder is closed (the warm-ups' logs)."""
        import tempfile
        from pathlib import Path

        from .recorders.mcap_log import McapRecorder

        with tempfile.TemporaryDirectory(prefix="hydrocascade-warm-") as d:
            rec = McapRecorder(Path(d) / "warm.mcap")
            rec.open(self.run_info())
            try:
                yield rec
            finally:
                rec.close("ok", None)

    def run_info(self, scenario: str | None = None) -> RunInfo:
        arm = self.arm
        return RunInfo(
            scenario=scenario or self.cfg.scenario,
            joint_names=list(arm.joint_names), cylinder_names=list(arm.cylinder_names),
            config_toml=to_toml(self.cfg), model_xml=arm.xml,
            body_names=arm.body_names(), site_names=arm.site_names(),
            cylinder_sites=arm.cylinder_sites(), version=__version__,
            mujoco_version=mujoco.__version__,
            created_utc=_dt.datetime.now(_dt.UTC).isoformat(timespec="seconds"),
            log_rate_hz=self.cfg.logging.rate, fields=self.fields)

    # -------------------------------------------------------------------- loop
    def run(self, recorders: Sequence[Recorder] = (), keep_history: bool = False,
            should_stop: Callable[[], bool] | None = None,
            progress: Callable[[float, float], None] | None = None,
            block_size: int | None = None, pipeline: bool | None = None) -> RunResult:
        """Simulate ``simulation.duration`` seconds; hand the log to ``recorders`` in blocks.

        Recorders must already be open. ``block_size``: log rows per block (default:
        :data:`CHECKS_PER_BLOCK` check blocks of 0.1 s, :func:`check_block_rows`: 1 s
        simulated). The run is checked at the end of every check block whatever the block
        size, so the run (status, reason, t_end, metrics, events, log) is the same for
        every multiple of it; a block size that is not a multiple is checked block by
        block. ``progress`` is called after every block is handed on (the last one too),
        ``should_stop`` after every block but the last.

        ``pipeline`` (default: :func:`pipeline_default`): the next block
        is simulated in a worker thread (the compiled loop releases the GIL) while this
        thread checks, records and accounts the last one, so logging and metrics stay off
        the simulation's critical path. Each block is checked before the next one starts,
        and written before ``progress`` reports it; the results are the same either way.
        """
        cfg, m, d, arm, act = self.cfg, self.m, self.d, self.arm, self.actuators
        ctrl = self.controller
        n_j, n_c = self.n_j, self.n_c
        if pipeline is None:
            pipeline = pipeline_default(bool(recorders))
        table = self.fields
        if block_size is None:
            block_size = self.check_rows * CHECKS_PER_BLOCK
        block_size = int(block_size)
        # the rows between two checks: a check block, or the whole block if it holds no
        # whole number of them
        check_rows = self.check_rows if block_size % self.check_rows == 0 else block_size
        bufs = [_LogBuffer(block_size, n_j, n_c, m.nbody, m.nsite, table) for _ in range(2)]
        metrics = MetricsAccumulator(self.trajectory.phases(), list(arm.joint_names),
                                     list(arm.cylinder_names), cfg.valve.command_limit)
        history: list[LogBlock] | None = [] if keep_history else None
        events = {"cavitation_samples": 0, "end_stop_samples": 0, "valve_saturation_samples": 0,
                  "mujoco_warnings": 0}
        dt, ctrl_every, log_every = self.dt, self.ctrl_every, self.log_every
        qadr, vadr = arm.qpos_adr, arm.dof_adr
        sensors = self.sensors
        loaded = self.loaded
        name = loaded.name
        compiled = loaded.compiled
        # a controller with a compiled form runs inside the compiled loop while the sensors
        # are ideal; otherwise the loop returns to Python at each sample
        inline = compiled is not None and sensors.ideal
        clock = Clock(int(self.n_steps), float(d.time), float(dt), int(ctrl_every),
                      int(log_every))
        arm_rec = self.arm_record()
        u = np.zeros(n_c)
        meas_rec = Measurement(np.zeros(n_j), np.zeros(n_j), np.zeros(n_c), np.zeros(n_c),
                               np.zeros(n_c), np.zeros(n_c))
        cmd = CommandRecord(u, meas_rec)
        task = TaskRecord(np.asarray(self.trajectory.kernel_params(), dtype=float),
                          np.zeros((4, n_j)), float(cfg.controller.gains.Lambda))
        tel = loaded.telemetry.buffer
        if compiled is not None:
            truth = Truth(*(np.zeros(n_j) for _ in range(2)), *(np.zeros(n_c) for _ in range(8)))
            k_update, k_probe = kernel_args(compiled.update, compiled.probe)
            # without a probe, the loop's do-nothing probe gets an empty array: a kernel of
            # this package never sees a type of the controller's (its cache index is shared)
            ctrl_rec = InlineController(compiled.record,
                                        compiled.probe_record if compiled.probe is not None
                                        else np.zeros(0), truth, inline,
                                        compiled.probe is not None)
        else:
            k_update = k_probe = ctrl_rec = None
        # the loop compiled for this run's records, called through its entry point
        loop_fn = Specialised(loop_for(compiled.update if compiled is not None else None))
        plant = act.record
        # MuJoCo's warning counts (a view of this MjData's), read by the loop and here
        warn = d.warning.number
        mute_mujoco_warnings(d)
        warn0 = _warning_count(warn)
        logs = [LogRecord(b.data, b.time_ns, b.col, b.tel_col, b.poses["body_xpos"],
                          b.poses["body_xquat"], b.poses["site_xpos"], int(check_rows), warn,
                          int(warn0 + self.envelope.max_warnings)) for b in bufs]
        act_len, act_vel, ids, l_min = d.actuator_length, d.actuator_velocity, \
            arm.actuator_ids, arm.l_min

        env = self.envelope.reset()
        checker = _BlockChecker(env, arm, act, events)
        status, reason = "ok", None
        wall0 = time.perf_counter()
        t = float(d.time)
        loop = {"k": 0, "phase": PH_STEP1, "t": t}
        t0 = clock.t0
        done_rows = [0]  # rows handed on before the block being checked
        if inline:  # the first measurement, as the loop takes it at its first sample
            meas_rec.q[:], meas_rec.qdot[:] = d.qpos[qadr], d.qvel[vadr]
            meas_rec.p_a[:], meas_rec.p_b[:] = act.p_a, act.p_b
            meas_rec.y[:], meas_rec.ydot[:] = act_len[ids] - l_min, act_vel[ids]
            _call_controller(ctrl.reset, name, "reset", t, meas_rec)

        def python_sample(tt: float, k: int) -> None:
            """A controller sample from Python (no compiled form, or a sensor model)."""
            meas = sensors.measure(d.qpos[qadr], arm_rec.qdot, act.p_a, act.p_b,
                                   act_len[ids] - l_min, arm_rec.ydot_s)
            if k == 0:
                _call_controller(ctrl.reset, name, "reset", tt, meas)
            ret = _call_controller(ctrl.update, name, "update", tt, meas)
            u[:] = _checked_commands(ret, name, tt, arm.cylinder_names)
            for dst, src in zip(meas_rec, meas, strict=True):
                dst[:] = src

        def advance(i: int) -> int:
            """Fill bufs[i] (the worker's side): steps until the block is full or the end."""
            b = bufs[i]
            k, phase, tt = loop["k"], loop["phase"], loop["t"]
            try:
                while True:
                    code, k, phase, b.rows, tt = loop_fn(
                        k, phase, tt, b.rows, clock, arm_rec, plant, cmd, task, k_update,
                        k_probe, ctrl_rec, tel, logs[i])
                    if abs(tt - d.time) > 1e-6:  # MuJoCo's clock went its own way
                        raise Diverged(f"MuJoCo's clock reads {d.time!r} s at t = {tt:.6f} s "
                                       "(its state was reset)")
                    if code == BAD_COMMAND:
                        raise Diverged(f"controller {name}: its compiled update wrote a "
                                       f"non-finite valve command u = {u.tolist()} V at "
                                       f"t = {tt:.4f} s")
                    if code != NEED_CONTROL:
                        return code
                    python_sample(tt, k)
            finally:
                loop["k"], loop["phase"], loop["t"] = k, phase, tt
                b.t_end = tt

        def flush(b: _LogBuffer):
            if b.rows == 0:
                return
            block = b.block()
            for r in recorders:
                r.write(block)
            metrics.update(block)
            if history is not None:
                history.append(block.copy())
            done_rows[0] += b.rows
            b.rows = 0

        def check(b: _LogBuffer) -> None:
            """The checks of every check block of ``b``; a run that left its envelope
            stops at the end of the check block where it did (``b`` cut there, its
            ``t_end`` the time of that block's last row: t0 + k dt, as the loop's clock)."""
            try:
                checker.check(b, check_rows)
            except _OutOfEnvelope as e:
                if e.rows is not None and e.rows < b.rows:
                    b.rows = e.rows
                    b.t_end = t0 + ((done_rows[0] + e.rows - 1) * log_every) * dt
                raise

        pool = ThreadPoolExecutor(1, thread_name_prefix="hydrocascade-loop") if pipeline \
            else None
        pending: list = []  # the block being simulated ahead: (buffer index, future)

        def start(i: int) -> None:
            pending.append((i, pool.submit(advance, i) if pool else None))

        def finish() -> int:
            """Wait for the block being simulated; returns its code (raises its errors)."""
            i, fut = pending.pop()
            return fut.result() if fut is not None else advance(i)

        def discard_ahead() -> None:
            """A stopped run: let the block in the worker end; drop it if simulated ahead."""
            while pending:
                i, fut = pending.pop()
                if fut is not None:
                    try:
                        fut.result()
                    except BaseException:  # noqa: BLE001 - that block is dropped anyway
                        pass
                if i != cur:
                    bufs[i].rows = 0

        cur = 0
        buf = bufs[cur]
        start(cur)
        try:
            while True:
                code = finish()
                t = buf.t_end
                if code == DONE:  # the final partial block
                    if buf.rows:
                        check(buf)
                        flush(buf)
                        if progress is not None:
                            progress(t, cfg.simulation.duration)
                    break
                check(buf)
                nw = _warning_count(warn) - warn0
                if nw > env.max_warnings:
                    raise Diverged(f"MuJoCo reported {nw} warning(s) at t = {t:.3f} s "
                                   "(unstable or ill-posed simulation)")
                start(1 - cur)  # simulate ahead while this block is written
                flush(buf)
                if progress is not None:
                    progress(t, cfg.simulation.duration)
                if should_stop is not None and should_stop():
                    raise Interrupted(f"stopped at t = {t:.3f} s")
                cur = 1 - cur
                buf = bufs[cur]
            t = loop["t"]
        except Diverged as e:
            discard_ahead()
            status, reason = "diverged", str(e)
            t = buf.t_end
            buf.trim_finite()
            flush(buf)
        except (ArithmeticError, np.linalg.LinAlgError) as e:  # e.g. a division by zero
            discard_ahead()
            t = buf.t_end
            status = "diverged"
            reason = f"numerical failure at t = {t:.4f} s ({type(e).__name__}: {e})"
            _account_unchecked(buf, env, act)
            flush(buf)
        except Interrupted as e:
            discard_ahead()
            status, reason = "interrupted", str(e)
            flush(buf)
        except KeyboardInterrupt:
            discard_ahead()
            t = buf.t_end
            status, reason = "interrupted", f"interrupted at t = {t:.3f} s"
            _account_unchecked(buf, env, act)
            flush(buf)
        finally:
            discard_ahead()
            if pool is not None:
                pool.shutdown(wait=True)
        checker.finish()
        events["mujoco_warnings"] = _warning_count(warn) - warn0
        env.merge_into(events)
        hist = _concat(history, arm) if history is not None else None
        return RunResult(status=status, reason=reason, metrics=metrics.result(), events=events,
                         t_end=float(t), wall_time=time.perf_counter() - wall0, history=hist,
                         joint_names=arm.joint_names, cylinder_names=arm.cylinder_names)


def _call_controller(fn, name: str, what: str, t: float, meas):
    """``fn(t, meas)`` of the run's controller; an exception in it ends the run as diverged,
    with a reason naming the controller."""
    try:
        return fn(t, meas)
    except (Diverged, KeyboardInterrupt):
        raise
    except Exception as e:  # noqa: BLE001 - the controller's own code failed
        raise Diverged(f"controller {name}: {what} raised {type(e).__name__} at "
                       f"t = {t:.4f} s: {e}") from e


def _checked_commands(ret, name: str, t: float, cylinder_names) -> np.ndarray:
    """The valve commands a controller's update returned, checked: one finite number per
    cylinder (otherwise the run ends as diverged, naming the controller)."""
    n = len(cylinder_names)
    try:
        u = np.asarray(ret, dtype=float)
    except (TypeError, ValueError):
        raise Diverged(f"controller {name}: update returned {ret!r} at t = {t:.4f} s, not "
                       f"valve commands (an array of {n} numbers [V], one per cylinder: "
                       f"{', '.join(cylinder_names)})") from None
    if u.shape != (n,):
        raise Diverged(f"controller {name}: update returned {u.size} valve command(s) of shape "
                       f"{u.shape} at t = {t:.4f} s; expected {n}, one per cylinder "
                       f"({', '.join(cylinder_names)})")
    if not np.all(np.isfinite(u)):
        raise Diverged(f"controller {name}: update returned a non-finite valve command "
                       f"u = {u.tolist()} V at t = {t:.4f} s")
    return u


def _per(values, names, key: str, default: float | None = None) -> np.ndarray:
    """A list from the configuration with one value per joint or cylinder ([]: default)."""
    from .config import ConfigError

    if not values and default is not None:
        return np.full(len(names), default)
    if len(values) != len(names):
        per = "joint" if key.endswith(("q", "qdot", "q_offset", "joint_force")) else "cylinder"
        raise ConfigError(f"{key} = {list(values)}: expected {len(names)} value(s), one per "
                          f"{per} ({', '.join(names)})")
    return np.asarray(values, dtype=float)


def _pose_keys(cfg: Config) -> str:
    if cfg.initial.mode == "given":
        return "initial.q"
    if cfg.arm.geometry == "lasship" and cfg.trajectory.kind == "paper":
        return "trajectory.q_start / arm.elbow_angle"
    return "the reference at t = 0 (trajectory) and initial.q_offset"


def _check_moment_arms(J: np.ndarray, joints, cyls, cfg: Config) -> None:
    """Every cylinder moves some joint, every joint is moved by some cylinder, and the
    cylinders' moment arms J-bar = dy/dq are not singular at the initial pose."""
    from .config import ConfigError

    if not np.all(np.isfinite(J)):
        raise ConfigError(f"J-bar = dy/dq is not finite at the initial pose ({_pose_keys(cfg)})")
    tol = 1e-9
    for i, c in enumerate(cyls):
        if np.all(np.abs(J[i]) < tol):
            raise ConfigError(
                f"cylinder {c} has no moment arm: dy/dq = 0 about every joint "
                f"({', '.join(joints)}) at the initial pose: its two pivots on one rigid body, "
                "on bodies that none of the joints moves (arm.cylinders / arm.joints), or in "
                "line with the joint (a dead point of the mount geometry)")
    for j, name in enumerate(joints):
        if np.all(np.abs(J[:, j]) < tol):
            raise ConfigError(f"joint {name} is moved by no cylinder (dy/dq = 0 for every "
                              f"cylinder at the initial pose; arm.joints / arm.cylinders)")
    if np.linalg.svd(J, compute_uv=False).min() <= tol * max(1.0, np.abs(J).max()):
        raise ConfigError(
            f"at the initial pose ({_pose_keys(cfg)}) the cylinders have no moment arm about "
            f"the joints (J-bar = dy/dq = {np.array2string(J, precision=4)} m/rad is "
            "singular): they can neither hold nor move the arm (a dead point of the mount "
            "geometry)")


def contacts_possible(m: mujoco.MjModel) -> bool:
    """Whether any two geoms of the model can collide (contype/conaffinity, explicit pairs)."""
    if m.npair > 0 or m.nflex > 0:
        return True
    if m.ngeom == 0:
        return False
    ct = np.asarray(m.geom_contype, dtype=np.int64)
    ca = np.asarray(m.geom_conaffinity, dtype=np.int64)
    return bool(np.any((ct[:, None] & ca[None, :]) != 0))


def pipeline_default(recording: bool = True) -> bool:
    """Whether :meth:`Simulation.run` pipelines by default: on with
    ``HYDROCASCADE_PIPELINE=1`` (and more than one core), otherwise off.

    Measured on the shared 2-core machine it gains up to 15 % with logs when the second
    core is free and loses as much when it is not (docs/performance.md), so one thread,
    which is predictable, is the default.
    """
    env = os.environ.get("HYDROCASCADE_PIPELINE", "").strip()
    del recording  # the same rule with and without logs, for now
    return env == "1" and (os.cpu_count() or 1) > 1


def _warning_count(numbers: np.ndarray) -> int:
    """The sum of MuJoCo's warning counts (``MjData.warning.number``, or a view of it)."""
    return int(numbers.sum())


def mute_mujoco_warnings(d) -> None:
    """Keep MuJoCo from printing this MjData's warnings (and appending them to
    ``MUJOCO_LOG.TXT`` in the working directory), without any process-wide callback.

    MuJoCo reports a kind of warning only the first time it occurs in an MjData
    (``d.warning[kind].number == 0``); with every count started at 1 it only counts.
    :func:`mujoco_warning_texts` rebuilds the texts from the counts.
    """
    np.maximum(d.warning.number, 1, out=d.warning.number)


def mujoco_warning_texts(d, before: np.ndarray) -> list[str]:
    """MuJoCo's text of each kind of warning counted in ``d`` since the counts ``before``."""
    return [mujoco.mju_warningText(i, int(d.warning.lastinfo[i]))
            for i in np.flatnonzero(d.warning.number > before)]


class _BlockChecker:
    """The envelope checks and event counts of a run's blocks: the compiled
    :func:`hydrocascade._blockstats.block_check` for a clean block, and for any other the
    Python checks (:func:`_check_envelope`, which stop the run with their message) and
    counts. ``events``: the run's event counts, added to by :meth:`finish`."""

    def __init__(self, env: _Envelope, arm: ArmModel, act: Actuators, events: dict):
        self.env, self.arm, self.act, self.events = env, arm, act, events
        n = arm.n_cylinders
        self.stroke = np.ascontiguousarray(arm.stroke, dtype=float)
        self.p_min = np.ascontiguousarray(act.cyl[:, P_MIN], dtype=float)
        self.stroke_events = np.ascontiguousarray(act.cyl[:, STROKE], dtype=float)
        self.u_max = np.ascontiguousarray(act.cyl[:, U_MAX], dtype=float)
        self.state = np.zeros(3, dtype=np.int64)
        self.max_speed = np.zeros(1)
        self.prev_c = np.zeros(n, dtype=np.uint8)
        self.prev_v = np.zeros(n)
        self.counts = np.zeros(3, dtype=np.int64)
        self._load()

    def _load(self) -> None:
        """The envelope's state into the kernel's arrays (they hold it from now on)."""
        env = self.env
        self.state[S_LAST_NS] = env.last_time_ns
        self.state[S_HAS_PREV] = env.prev_contact is not None
        self.state[S_CONTACTS] = env.contacts
        self.max_speed[0] = env.max_speed
        if env.prev_contact is not None:
            self.prev_c[:] = env.prev_contact
            self.prev_v[:] = env.prev_ydot
        self._in_env = False

    def _store(self) -> None:
        """The kernel's state back into the envelope (which holds it from now on)."""
        if self._in_env:
            return
        env = self.env
        env.last_time_ns = int(self.state[S_LAST_NS])
        env.contacts = int(self.state[S_CONTACTS])
        env.max_speed = float(self.max_speed[0])
        if self.state[S_HAS_PREV]:
            env.prev_contact = self.prev_c.astype(bool)
            env.prev_ydot = self.prev_v.copy()
        self._in_env = True

    def check(self, buf: _LogBuffer, check_rows: int | None = None) -> None:
        """Check the block, ``check_rows`` rows at a time (default: all of it), each as
        :func:`_check_envelope` checks a block (raising :class:`Diverged` with the end of
        that check block as ``rows``), and count its events."""
        r = buf.rows
        step = r if not check_rows else int(check_rows)
        a = 0
        while a < r:
            b = min(a + step, r)
            self._check_rows(buf, a, b)
            a = b

    def _check_rows(self, buf: _LogBuffer, a: int, end: int) -> None:
        """Rows a ... end-1 of ``buf``, as one block."""
        env = self.env
        if not self._in_env and block_check(
                buf.data[a:end], buf.time_ns[a:end], end - a, buf.col, env.p_max,
                env.impact_speed, env.y_overtravel, self.stroke, self.p_min,
                self.stroke_events, self.u_max, self.state, self.max_speed, self.prev_c,
                self.prev_v, self.counts) == CLEAN:
            return
        if (a, end) != (0, buf.rows):
            buf = buf.window(a, end)
        self._store()
        try:
            _check_envelope(buf, env, self.arm, self.act)
        except _OutOfEnvelope as e:
            e.rows = end
            raise
        ev, act = self.events, self.act
        ev["cavitation_samples"] += buf.count_cavitation(act.cyl[:, P_MIN])
        ev["end_stop_samples"] += buf.count_end_stop(act.cyl[:, STROKE])
        ev["valve_saturation_samples"] += buf.count_saturation(act.cyl[:, U_MAX])
        self._load()

    def finish(self) -> None:
        """The counts into ``events``, the state into the envelope (the run is over)."""
        self._store()
        ev = self.events
        for key, i in (("cavitation_samples", N_CAVITATION), ("end_stop_samples", N_END_STOP),
                       ("valve_saturation_samples", N_SATURATION)):
            ev[key] += int(self.counts[i])
        self.counts[:] = 0


def _finite_rows(buf: _LogBuffer) -> int:
    """The number of leading rows of the block whose every logged value is finite."""
    r = buf.rows
    if np.isfinite(buf.data[:r]).all():  # the fields are the columns of buf.data
        return r
    ok = np.ones(r, dtype=bool)
    for group in (buf.arm, buf.cyl, buf.ctl):
        for arr in group.values():
            ok &= np.all(np.isfinite(arr[:r].reshape(r, -1)), axis=1)
    return r if ok.all() else int(np.argmin(ok))


def _count_extra(buf: _LogBuffer, env: _Envelope, act: Actuators, rows: int) -> None:
    """Count the events of the first ``rows`` rows into ``env.extra`` (rows the loop skips)."""
    r = buf.rows
    buf.rows = rows
    try:
        for key, n in (("cavitation_samples", buf.count_cavitation(act.cyl[:, P_MIN])),
                       ("end_stop_samples", buf.count_end_stop(act.cyl[:, STROKE])),
                       ("valve_saturation_samples", buf.count_saturation(act.cyl[:, U_MAX]))):
            env.extra[key] = env.extra.get(key, 0) + n
    finally:
        buf.rows = r


def _account_unchecked(buf: _LogBuffer, env: _Envelope, act: Actuators) -> None:
    """Rows logged but not yet checked (a run stopped mid-block): keep the finite ones,
    count their events; end-stop contacts are not tracked for them."""
    buf.rows = _finite_rows(buf)
    _count_extra(buf, env, act, buf.rows)


def _check_envelope(buf: _LogBuffer, env: _Envelope, arm: ArmModel, act: Actuators) -> None:
    """Stop the run (:class:`Diverged`) if the block leaves the physical envelope.

    Checks, in order: every logged value finite (a NaN is never passed on: MuJoCo's
    auto-reset is disabled by the model builder, and a clock that goes backwards is
    caught here as well); chamber pressures within ``p_max``; arrivals at an end stop
    no faster than ``impact_speed`` (each arrival is counted); no piston more than
    ``y_overtravel`` beyond a stop. When it raises, the events of the rows the run
    keeps (the finite ones) are counted into ``env.extra``.
    """
    r = buf.rows
    if r == 0:
        return
    t_ns = buf.time_ns[:r]
    keep = _finite_rows(buf)

    def stop(msg: str, rows: int = r):
        _count_extra(buf, env, act, min(rows, keep))
        raise _OutOfEnvelope(msg)

    if keep < r:
        for group in (buf.arm, buf.cyl, buf.ctl):
            for name, arr in group.items():
                if not np.all(np.isfinite(arr[keep].reshape(-1))):
                    stop(f"non-finite {name} at t = {t_ns[keep] * 1e-9:.4f} s")
    if t_ns[0] <= env.last_time_ns or np.any(np.diff(t_ns) <= 0):
        stop(f"the simulation clock went backwards near t = {t_ns[0] * 1e-9:.4f} s "
             "(MuJoCo reset its state)")
    env.last_time_ns = int(t_ns[-1])
    for name in ("p_a", "p_b"):
        p = buf.cyl[name][:r]
        if np.any(np.abs(p) > env.p_max):
            k = int(np.argmax(np.any(np.abs(p) > env.p_max, axis=1)))
            stop(f"{name} = {p[k].max():.4g} Pa at t = {t_ns[k] * 1e-9:.4f} s, "
                 f"far beyond supply ({act.cyl[0, P_S]:.4g} Pa)")
    y, ydot = buf.cyl["y"][:r], buf.cyl["ydot"][:r]
    at_stop = (y <= 0.0) | (y >= arm.stroke)
    prev_c = np.zeros(y.shape[1], dtype=bool) if env.prev_contact is None else env.prev_contact
    prev_v = ydot[0] if env.prev_ydot is None else env.prev_ydot
    before_c = np.vstack([prev_c[None, :], at_stop[:-1]])
    before_v = np.vstack([prev_v[None, :], ydot[:-1]])
    arrive = at_stop & ~before_c
    if np.any(arrive):
        # speed toward the stop, on the sample before and the first sample at it
        toward = np.where(y <= 0.0, -1.0, 1.0)
        speed = np.maximum(toward * before_v, toward * ydot) * arrive
        env.contacts += int(arrive.sum())
        env.max_speed = max(env.max_speed, float(speed.max()))
        fast = speed > env.impact_speed
        if np.any(fast):
            k, i = (int(x[0]) for x in np.nonzero(fast))
            side = "retracted" if y[k, i] <= 0.0 else "extended"
            stop(f"{arm.cylinder_names[i]} driven hard into its {side} end stop: it arrived "
                 f"at {speed[k, i]:.3g} m/s at t = {t_ns[k] * 1e-9:.4f} s (more than "
                 f"simulation.max_end_stop_speed = {env.impact_speed:g} m/s)")
    env.prev_contact, env.prev_ydot = at_stop[-1].copy(), ydot[-1].copy()
    over = (y < -env.y_overtravel) | (y > arm.stroke + env.y_overtravel)
    if np.any(over):
        k = int(np.argmax(np.any(over, axis=1)))
        stop(f"cylinder driven {1000 * env.y_overtravel:.0f} mm or more into its end "
             f"stop (y = {y[k]} m) at t = {t_ns[k] * 1e-9:.4f} s")


class _LogBuffer:
    """Preallocated log rows: one (size, columns) array; the fields are views of its columns.

    ``arm``, ``cyl``, ``ctl``: field -> (size, n) or (size,) view; ``col``: the first column
    of each fixed field (:data:`hydrocascade.logfields.Col`), ``tel_col`` the first of the
    controller's telemetry (:meth:`hydrocascade.logfields.FieldTable.layout`; the compiled
    loop writes a row in place, ``row[col[Col.NAME] + i]``).
    """

    def __init__(self, size: int, n_j: int, n_c: int, nbody: int, nsite: int,
                 table: FieldTable = DEFAULT_TABLE):
        self.size = size
        self.rows = 0
        self.t_end = 0.0  # simulation time at the last row (set by the loop)
        self.time_ns = np.zeros(size, dtype=np.int64)
        self.table = table
        ncol, start, self.col, self.tel_col = table.layout(n_j, n_c)
        self.data = np.zeros((size, ncol))

        def cols(topic):
            out = {}
            for f in table.topics[topic]:
                c, w = start[f], table.width(f, n_j, n_c)
                out[f] = self.data[:, c] if f in table.scalar_fields else self.data[:, c:c + w]
            return out
        self.arm = cols("/arm/state")
        self.cyl = cols("/cylinder/state")
        self.ctl = cols("/controller/state")
        self.poses = {"body_xpos": np.zeros((size, nbody, 3)),
                      "body_xquat": np.zeros((size, nbody, 4)),
                      "site_xpos": np.zeros((size, nsite, 3))}
        self.layout = row_layout(table, n_j, n_c)  # the columns of self.data, per field

    def window(self, a: int, b: int) -> _LogBuffer:
        """Rows a ... b-1 as a buffer of their own (views of this one's arrays, all filled)."""
        w = object.__new__(_LogBuffer)
        w.size = w.rows = b - a
        w.t_end = self.t_end
        w.time_ns = self.time_ns[a:b]
        w.table, w.col, w.tel_col, w.layout = self.table, self.col, self.tel_col, self.layout
        w.data = self.data[a:b]
        w.arm = {k: v[a:b] for k, v in self.arm.items()}
        w.cyl = {k: v[a:b] for k, v in self.cyl.items()}
        w.ctl = {k: v[a:b] for k, v in self.ctl.items()}
        w.poses = {k: v[a:b] for k, v in self.poses.items()}
        return w

    def block(self) -> LogBlock:
        """The rows filled so far as a :class:`LogBlock` of views (a full block: the
        buffer's own field views, in new dicts)."""
        r = self.rows
        if r == self.size:
            return LogBlock(time_ns=self.time_ns,
                            topics={"/arm/state": dict(self.arm),
                                    "/cylinder/state": dict(self.cyl),
                                    "/controller/state": dict(self.ctl)},
                            poses=dict(self.poses), rows=self.data, layout=self.layout)
        return LogBlock(
            time_ns=self.time_ns[:r],
            topics={"/arm/state": {k: v[:r] for k, v in self.arm.items()},
                    "/cylinder/state": {k: v[:r] for k, v in self.cyl.items()},
                    "/controller/state": {k: v[:r] for k, v in self.ctl.items()}},
            poses={k: v[:r] for k, v in self.poses.items()}, rows=self.data[:r],
            layout=self.layout)

    def trim_finite(self) -> None:
        """Keep only the leading rows whose every value is finite (diverged runs)."""
        r = self.rows
        if r == 0:
            return
        ok = np.ones(r, dtype=bool)
        for group in (self.arm, self.cyl, self.ctl):
            for arr in group.values():
                ok &= np.all(np.isfinite(arr[:r].reshape(r, -1)), axis=1)
        self.rows = int(np.argmin(ok)) if not ok.all() else r

    def count_cavitation(self, p_min) -> int:
        r = self.rows
        return int(np.sum((self.cyl["p_a"][:r] <= p_min + 1.0) |
                          (self.cyl["p_b"][:r] <= p_min + 1.0)))

    def count_end_stop(self, stroke) -> int:
        r = self.rows
        y = self.cyl["y"][:r]
        return int(np.sum((y <= 0.0) | (y >= stroke)))

    def count_saturation(self, u_max) -> int:
        r = self.rows
        return int(np.sum(np.abs(self.cyl["valve_command"][:r]) >= u_max - 1e-12))


def _concat(blocks: list[LogBlock], arm: ArmModel) -> dict:
    if not blocks:
        return {"time": np.zeros(0)}
    out: dict = {"time": np.concatenate([b.time_ns for b in blocks]) * 1e-9}
    for topic, fields in blocks[0].topics.items():
        out[topic] = {f: np.concatenate([b.topics[topic][f] for b in blocks]) for f in fields}
    return out


class Stepper:
    """The loop one controller sample at a time, with the valve commands given by the caller.

    ``reset()`` puts the rig in its initial state and runs to the first sample (t = 0);
    ``step(u)`` holds the valve commands ``u`` [V] (one per cylinder) over one controller
    period and stops at the next sample. Both return ``None`` while the run is within
    its physical envelope, or the reason it left it (the checks of
    :meth:`Simulation.run`, on the log rows of that period). After each call the
    arrays ``meas`` (the measurement after the sensor models), ``q``, ``qdot`` (the true
    joint state), ``y``, ``ydot`` (cylinder strokes and rates; the velocities are those the
    loop's sensors see: with the second-order coupling at the step's time, docs/timestep.md),
    ``ref`` (q_d and its derivatives, :meth:`~hydrocascade.trajectory.Reference.evaluate`)
    and ``t`` [s] describe the sample. The disturbance (``disturbance``) acts as in
    :meth:`Simulation.run`. A run has ``n_samples`` periods: ``simulation.duration`` in whole
    controller periods. Nothing is logged: the rows only feed the envelope checks.
    """

    def __init__(self, sim: Simulation):
        self.sim = sim
        m, n_j, n_c = sim.m, sim.n_j, sim.n_c
        self.n_samples = max(1, int(round(sim.cfg.simulation.duration * sim.cfg.controller.rate)))
        rows = -(-sim.ctrl_every // sim.log_every) + 1  # the rows of one period, and one more
        self._buf = b = _LogBuffer(rows, n_j, n_c, m.nbody, m.nsite, fields_for(()))
        self.u = np.zeros(n_c)
        self.q, self.qdot = np.zeros(n_j), np.zeros(n_j)
        self.y, self.ydot = np.zeros(n_c), np.zeros(n_c)
        self.meas = None
        self.t = 0.0
        self.sample = 0
        # one step past the last period: the kernel stops at that sample (mj_step1 done)
        self._clock = Clock(self.n_samples * sim.ctrl_every + 1, 0.0, float(sim.dt),
                            int(sim.ctrl_every), int(sim.log_every))
        self._arm = sim.arm_record()
        self._meas = Measurement(np.zeros(n_j), np.zeros(n_j), np.zeros(n_c), np.zeros(n_c),
                                 np.zeros(n_c), np.zeros(n_c))
        self._cmd = CommandRecord(self.u, self._meas)
        self._task = TaskRecord(np.asarray(sim.trajectory.kernel_params(), dtype=float),
                                np.zeros((4, n_j)), float(sim.cfg.controller.gains.Lambda))
        #: the reference at the sample: q_d and its derivatives (4, n_joints)
        self.ref = self._task.ref
        self._plant = sim.actuators.record  # views of the plant's state
        self._tel = np.zeros(0)  # no controller: no telemetry
        self._loop = Specialised(loop_for(None))  # through its entry point
        # the Stepper checks MuJoCo's warnings itself, at every sample: the loop never stops
        # for them (a check block of the whole buffer, no limit it could pass)
        self._log = LogRecord(b.data, b.time_ns, b.col, b.tel_col, b.poses["body_xpos"],
                              b.poses["body_xquat"], b.poses["site_xpos"], int(b.size),
                              sim.d.warning.number, np.iinfo(np.int64).max)
        self._sensors = sim.sensors
        self._state = (0, PH_STEP1, 0.0)
        self._warn0 = 0
        self._checker = _BlockChecker(sim.envelope, sim.arm, sim.actuators, {})

    def reset(self, sensor_seed: int | None = None) -> str | None:
        """The initial state, run to the first sample; ``sensor_seed`` (default
        ``sensors.seed``) seeds the sensor noise of this run."""
        import dataclasses

        sim = self.sim
        sim._initialise()
        scfg = sim.cfg.sensors if sensor_seed is None else \
            dataclasses.replace(sim.cfg.sensors, seed=int(sensor_seed))
        self._sensors = Sensors(scfg, 1.0 / sim.cfg.controller.rate, sim.n_j, sim.n_c)
        sim.envelope.reset()
        # the compiled envelope checks of Simulation.run (the Python ones for a row that is
        # not clean, with their message)
        self._checker = _BlockChecker(sim.envelope, sim.arm, sim.actuators, {})
        self._buf.rows = 0
        self.u[:] = 0.0
        mute_mujoco_warnings(sim.d)
        self._warn0 = _warning_count(sim.d.warning.number)
        self._state = (0, PH_STEP1, float(sim.d.time))
        self.sample = -1
        return self._advance()

    def step(self, u) -> str | None:
        """Hold the valve commands ``u`` [V] for one controller period."""
        if self.sample >= self.n_samples:
            raise RuntimeError(f"the run ended at t = {self.t:g} s (simulation.duration): "
                               "reset it first")
        self.u[:] = u
        return self._advance()

    def _advance(self) -> str | None:
        sim, buf, d = self.sim, self._buf, self.sim.d
        k, phase, t = self._state
        try:
            while True:
                code, k, phase, buf.rows, t = self._loop(
                    k, phase, t, buf.rows, self._clock, self._arm, self._plant,
                    self._cmd, self._task, None, None, None, self._tel, self._log)
                self._state = (k, phase, t)
                if abs(t - d.time) > 1e-6:  # MuJoCo's clock went its own way
                    raise Diverged(f"MuJoCo's clock reads {d.time!r} s at t = {t:.6f} s "
                                   "(its state was reset)")
                self._checker.check(buf)
                buf.rows = 0
                if code == NEED_CONTROL:
                    break
            nw = _warning_count(d.warning.number) - self._warn0
            if nw > sim.envelope.max_warnings:
                raise Diverged(f"MuJoCo reported {nw} warning(s) at t = {t:.3f} s "
                               "(unstable or ill-posed simulation)")
        except Diverged as e:
            reason = str(e)
        except (ArithmeticError, np.linalg.LinAlgError) as e:  # e.g. a division by zero
            reason = f"numerical failure at t = {t:.4f} s ({type(e).__name__}: {e})"
        else:
            reason = None
        arm, act = sim.arm, sim.actuators
        self.t = t
        self.sample += 1
        self.q[:] = d.qpos[arm.qpos_adr]
        # what the loop's sample saw (:func:`hydrocascade._loop.sample_state`): with the
        # second-order coupling the velocities at the step's time, not MuJoCo's qvel
        self.qdot[:] = self._arm.qdot
        self.y[:] = d.actuator_length[arm.actuator_ids] - arm.l_min
        self.ydot[:] = self._arm.ydot_s
        if reason is not None:
            self.sample = self.n_samples  # nothing more to step
            return reason
        self.meas = meas = self._sensors.measure(self.q, self.qdot, act.p_a, act.p_b,
                                                 self.y, self.ydot)
        for dst, src in zip(self._meas, meas, strict=True):
            dst[:] = src
        return None


def simulate(cfg: Config, **kw) -> RunResult:
    """Run one configuration without recorders (library convenience)."""
    return Simulation(cfg).run(**kw)


__all__ = ["Simulation", "RunResult", "Diverged", "Interrupted", "simulate"]
