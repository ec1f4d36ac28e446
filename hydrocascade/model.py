"""The arm in MuJoCo: build the MJCF model from the configuration, and named accessors.

The bundled MJCF (``models/lasship_2dof.xml``) is edited with ``mujoco.MjSpec``
so that masses, link lengths, pivots and end stops follow the configuration;
locking the elbow deletes its joint and welds link 2 at ``arm.elbow_angle``
(the paper's experiment), leaving one joint and one cylinder.

Each active cylinder ``i`` is a spatial tendon ``cylinder{i}`` between the sites
``cylinder{i}_base`` and ``cylinder{i}_eye``, driven by a motor of the same
name. From MuJoCo (after ``mj_step1`` / ``mj_forward``):

* stroke ``y = actuator_length - l_min`` (m),
* ``dy/dt = actuator_velocity`` (m/s),
* ``J-bar = dy/dq = actuator_moment`` (m/rad), one row per cylinder.

``ArmModel`` holds the compiled ``MjModel`` and index arrays only; every run
(plant and the controller's own copy) makes its own ``MjData``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from functools import cached_property
from pathlib import Path
from typing import NamedTuple

import mujoco
import numpy as np

from ._jit import jit_hot, jit_inline
from ._mjc import F_COMPOS, F_KINEMATICS, F_TENDON, F_TRANSMISSION, FNS, call_md
from .config import Config, ConfigError, cylinder_sections
from .rigs import models_dir, resolve_file

INTEGRATORS = {
    "Euler": mujoco.mjtIntegrator.mjINT_EULER,
    "implicit": mujoco.mjtIntegrator.mjINT_IMPLICIT,
    "implicitfast": mujoco.mjtIntegrator.mjINT_IMPLICITFAST,
}


def bundled_model_path() -> Path:
    """Path of the bundled lasship-2dof MJCF."""
    return models_dir() / "lasship_2dof.xml"


def _required(spec: mujoco.MjSpec, source: str, n_cyl: int) -> None:
    missing = []
    for name in ("link1", "link2"):
        if spec.body(name) is None:
            missing.append(f"body '{name}'")
    for name in ("shoulder", "elbow"):
        if spec.joint(name) is None:
            missing.append(f"joint '{name}'")
    for i in range(1, n_cyl + 1):
        for s in (f"cylinder{i}_base", f"cylinder{i}_eye"):
            if spec.site(s) is None:
                missing.append(f"site '{s}'")
        if spec.tendon(f"cylinder{i}") is None:
            missing.append(f"spatial tendon 'cylinder{i}'")
        if spec.actuator(f"cylinder{i}") is None:
            missing.append(f"motor actuator 'cylinder{i}' on tendon 'cylinder{i}'")
    for name in ("link1", "link2"):
        if spec.geom(name) is None:
            missing.append(f"geom '{name}'")
    if missing:
        raise ConfigError(f"arm.model = {source}: the MJCF lacks what the rig needs: "
                          + ", ".join(missing))


def _select(model: mujoco.MjModel, cfg: Config, source: str) -> tuple[tuple, tuple]:
    """(joint names, cylinder names) of the rig: the lasship arm's, those the configuration
    lists (``arm.joints``, ``arm.cylinders``), or every hinge/slide joint and every motor on
    a tendon of the MJCF."""
    if cfg.arm.geometry == "lasship":
        if cfg.arm.elbow_locked:
            return ("shoulder",), ("cylinder1",)
        return ("shoulder", "elbow"), ("cylinder1", "cylinder2")
    J = mujoco.mjtJoint
    movable = [model.joint(i).name for i in range(model.njnt)
               if int(model.jnt_type[i]) in (int(J.mjJNT_HINGE), int(J.mjJNT_SLIDE))]
    tendon_motors = [model.actuator(i).name for i in range(model.nu)
                     if int(model.actuator_trntype[i]) == int(mujoco.mjtTrn.mjTRN_TENDON)]
    joints = tuple(cfg.arm.joints) or tuple(movable)
    cyls = tuple(cfg.arm.cylinders) or tuple(tendon_motors)
    missing = [f"joint '{j}'" for j in joints if j not in movable and
               mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_JOINT, j) < 0]
    missing += [f"actuator '{c}'" for c in cyls
                if mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_ACTUATOR, c) < 0]
    if missing:
        raise ConfigError(f"arm.model = {source}: the MJCF lacks what the rig names "
                          f"(arm.joints, arm.cylinders): {', '.join(missing)}")
    if not joints:
        raise ConfigError(f"arm.model = {source}: the MJCF has no hinge or slide joint")
    if not cyls:
        raise ConfigError(f"arm.model = {source}: the MJCF has no cylinder (a <motor> on a "
                          "straight two-site spatial tendon)")
    if len(set(cyls)) != len(cyls) or len(set(joints)) != len(joints):
        raise ConfigError(f"arm.joints / arm.cylinders: a name is listed twice ({joints}, "
                          f"{cyls})")
    return joints, cyls


def _check_compiled(model: mujoco.MjModel, source: str, joints, cyls) -> list[tuple[str, str]]:
    """Each cylinder must be a straight two-pivot spatial tendon with a plain force motor;
    returns each cylinder's (base site, eye site).

    hydrocascade writes the load force f_L (N) into ``ctrl`` and reads the stroke from
    ``actuator_length``: anything that scales, limits or filters that force, or bends the
    tendon, would silently change the physics.
    """
    problems = []
    J = mujoco.mjtJoint
    for j in joints:
        if int(model.joint(j).type[0]) not in (int(J.mjJNT_HINGE), int(J.mjJNT_SLIDE)):
            problems.append(f"joint '{j}' must be a hinge or a slide")
    sites_of = []
    for c in cyls:
        a = model.actuator(c)
        if a.trntype[0] != mujoco.mjtTrn.mjTRN_TENDON:
            problems.append(f"actuator '{c}' must act on a spatial tendon (<motor tendon=...>)")
            sites_of.append(("", ""))
            continue
        tid = int(a.trnid[0])
        t = model.tendon(tid)
        adr, num = int(model.tendon_adr[tid]), int(model.tendon_num[tid])
        kinds = [int(model.wrap_type[k]) for k in range(adr, adr + num)]
        sites = [model.site(int(model.wrap_objid[k])).name
                 if model.wrap_type[k] == mujoco.mjtWrap.mjWRAP_SITE else None
                 for k in range(adr, adr + num)]
        if len(sites) != 2 or None in sites or any(k != int(mujoco.mjtWrap.mjWRAP_SITE)
                                                   for k in kinds):
            problems.append(f"tendon '{t.name}' of cylinder '{c}' must be spatial and run "
                            f"straight between two sites, base pivot then rod eye (found "
                            f"path {sites})")
            sites_of.append(("", ""))
        else:
            sites_of.append((sites[0], sites[1]))
        if not model.tendon_limited[tid]:
            problems.append(f"tendon '{t.name}' of cylinder '{c}' needs its end stops: "
                            "limited=\"true\" range=\"l_min l_max\" (pin-to-pin lengths, m)")
        if (a.gear[0] != 1.0 or a.gaintype[0] != mujoco.mjtGain.mjGAIN_FIXED or
                a.gainprm[0] != 1.0 or a.biastype[0] != mujoco.mjtBias.mjBIAS_NONE or
                a.dyntype[0] != mujoco.mjtDyn.mjDYN_NONE):
            problems.append(f"actuator '{c}' must be a plain motor with gear 1 "
                            f"(<motor tendon=\"{t.name}\" gear=\"1\"/>)")
        if a.ctrllimited[0] or a.forcelimited[0]:
            problems.append(f"actuator '{c}' must not limit ctrl or force "
                            f"(ctrllimited=\"false\" forcelimited=\"false\")")
    if problems:
        raise ConfigError(f"arm.model = {source}: the MJCF does not fit the rig: "
                          + "; ".join(problems))
    return sites_of


def check_reference_in_stroke(arm: ArmModel, cfg: Config, trajectory,
                              samples: int = 401) -> None:
    """Every pose of the reference keeps each cylinder inside its stroke.

    The reference of every joint is sampled over the run and its whole motion (and at its
    waypoints, even past the run's end), the
    model posed there (:func:`cylinder_kinematics`), and each cylinder's stroke y compared
    with [0, stroke]: a reference beyond an end stop cannot be tracked. Open-loop runs have
    no reference and are not checked, nor are the cylinder_* references (config checks
    those against the stroke).
    """
    if cfg.controller.kind != "cascade" or cfg.trajectory.kind in ("cylinder_velocity",
                                                                   "cylinder_sine"):
        return
    knots = trajectory.knots()
    t_end = max([cfg.simulation.duration, *knots]) if cfg.trajectory.kind in (
        "paper", "waypoints", "csv") else cfg.simulation.duration
    times = np.union1d(np.linspace(0.0, t_end, samples), knots)
    q = trajectory.evaluate_many(times)[:, 0]
    y = cylinder_kinematics(arm, q).y
    bad = (y < -1e-9) | (y > arm.stroke + 1e-9)
    if np.any(bad):
        k = int(np.argmax(np.any(bad, axis=1)))  # the first sample out of the stroke
        i = int(np.argmax(bad[k]))
        t, qk, tr = times[k], q[k], cfg.trajectory
        where = (f"joint 1 at {qk[0]:.4g} rad (between trajectory.q_start = {tr.q_start} "
                 f"and trajectory.q_end = {tr.q_end} rad)" if tr.kind == "paper" else
                 f"the reference (trajectory.kind = {tr.kind!r}) at t = {t:.4g} s, q = "
                 f"{np.array2string(qk, precision=4)}")
        raise ConfigError(
            f"the reference trajectory leaves the stroke: {where} puts "
            f"{arm.cylinder_names[i]} at y = {y[k, i]:.4f} m, outside its stroke "
            f"[0, {arm.stroke[i]:g}] m")


def build_spec(cfg: Config) -> mujoco.MjSpec:
    """The MjSpec of the configured arm (not yet compiled)."""
    arm = cfg.arm
    path = resolve_file(arm.model, "MJCF") if arm.model else bundled_model_path()
    if arm.model:
        if not path.exists():
            raise ConfigError(f"arm.model = {arm.model!r}: file not found (looked for "
                              f"{path.resolve()})")
        if not path.is_file():
            raise ConfigError(f"arm.model = {arm.model!r}: not a file")
        try:
            path.open("rb").close()
        except OSError as e:
            raise ConfigError(f"arm.model = {arm.model!r}: cannot read the file ({e})") from None
    try:
        spec = mujoco.MjSpec.from_file(str(path))
    except FileNotFoundError:
        raise ConfigError(f"arm.model = {arm.model!r}: file not found") from None
    except Exception as e:  # mujoco raises ValueError with the parser's message
        raise ConfigError(f"arm.model = {str(path)!r}: not a valid MJCF ({e})") from None
    if arm.geometry == "lasship":
        _required(spec, repr(arm.model or str(path)), 2)
    # asset files (meshes, textures) resolve against the model file's directory: make that
    # absolute, so that the MJCF written into the logs (spec.to_xml) compiles from a string
    if any(len(getattr(spec, kind, ())) for kind in ("meshes", "textures", "hfields", "skins")):
        base = path.resolve().parent
        for attr in ("meshdir", "texturedir"):
            d = getattr(spec, attr, "") or ""
            if not Path(d).is_absolute():
                setattr(spec, attr, str(base / d))

    spec.option.timestep = cfg.simulation.timestep
    # a NaN in the state must stop the run as diverged, not reset it silently to t = 0
    spec.option.disableflags |= int(mujoco.mjtDisableBit.mjDSBL_AUTORESET)
    spec.option.integrator = INTEGRATORS[cfg.simulation.integrator]
    spec.option.gravity = [0.0, 0.0, -arm.gravity]
    if arm.geometry == "lasship":
        _edit_lasship(spec, cfg)
    return spec


def _edit_lasship(spec: mujoco.MjSpec, cfg: Config) -> None:
    """The paper arm's links, pivots, end stops and elbow lock from ``arm.*``."""
    arm = cfg.arm
    for name, link in (("link1", arm.link1), ("link2", arm.link2)):
        if not link.com <= link.length:
            raise ConfigError(f"arm.{name}.com = {link.com} m must lie on the link "
                              f"(<= arm.{name}.length = {link.length} m)")
        body = spec.body(name)
        body.mass = link.mass
        body.ipos = [link.com, 0.0, 0.0]
        i_c = link.mass * link.length**2 / 12.0
        body.inertia = [1e-4 * i_c, i_c, i_c]
        body.explicitinertial = True
        spec.geom(name).fromto = [0.0, 0.0, 0.0, link.length, 0.0, 0.0]
    spec.body("link2").pos = [arm.link1.length, 0.0, 0.0]
    if spec.site("tool") is not None:
        spec.site("tool").pos = [arm.link2.length, 0.0, 0.0]

    m1, m2 = arm.mount1, arm.mount2
    spec.site("cylinder1_base").pos = [m1.base_distance * math.cos(m1.base_angle), 0.0,
                                       m1.base_distance * math.sin(m1.base_angle)]
    if not m1.eye_distance <= arm.link1.length:
        raise ConfigError(f"arm.mount1.eye_distance = {m1.eye_distance} m must lie on link 1 "
                          f"(<= {arm.link1.length} m)")
    spec.site("cylinder1_eye").pos = [m1.eye_distance, 0.0, 0.0]
    if not m2.a <= arm.link1.length:
        raise ConfigError(f"arm.mount2.a = {m2.a} m must lie on link 1 (<= {arm.link1.length} m)")
    spec.site("cylinder2_base").pos = [arm.link1.length - m2.a, 0.0, 0.0]
    phi = m2.offset - math.pi
    spec.site("cylinder2_eye").pos = [m2.b * math.cos(phi), 0.0, m2.b * math.sin(phi)]

    for i, l_min in ((1, m1.l_min), (2, m2.l_min)):
        t = spec.tendon(f"cylinder{i}")
        t.range = [l_min, l_min + cylinder_sections(cfg, f"cylinder{i}")[0].stroke]
        t.limited = mujoco.mjtLimited.mjLIMITED_TRUE

    if arm.elbow_locked:
        th = arm.elbow_angle
        spec.delete(spec.joint("elbow"))
        # rotation about -y by th (wxyz): link 2 points along (cos th, 0, sin th) in link 1
        spec.body("link2").quat = [math.cos(th / 2), 0.0, -math.sin(th / 2), 0.0]
        spec.delete(spec.actuator("cylinder2"))
        t2 = spec.tendon("cylinder2")
        t2.limited = mujoco.mjtLimited.mjLIMITED_FALSE
        t2.rgba = [0.45, 0.5, 0.6, 1.0]  # drawn, but inert: both pivots on one rigid body


@dataclass(frozen=True)
class ArmModel:
    """A compiled arm with the indices hydrocascade needs (no simulation state)."""

    model: mujoco.MjModel
    #: the MjSpec it was compiled from (its MJCF, :attr:`xml`, is written when first asked
    #: for: a run without logs never needs it)
    spec: mujoco.MjSpec = field(repr=False, compare=False)
    joint_names: tuple[str, ...]
    cylinder_names: tuple[str, ...]
    qpos_adr: np.ndarray  # (n_joints,) int
    dof_adr: np.ndarray  # (n_joints,) int
    actuator_ids: np.ndarray  # (n_cyl,) int
    l_min: np.ndarray  # (n_cyl,) m
    stroke: np.ndarray  # (n_cyl,) m
    sites: tuple[tuple[str, str], ...] = ()  # (base pivot, rod eye) site of each cylinder
    joint_kinds: tuple[str, ...] = ()  # "hinge" (rad) or "slide" (m) per joint

    @cached_property
    def xml(self) -> str:
        """The compiled arm's MJCF (``MjSpec.to_xml``), as the logs attach it."""
        return self.spec.to_xml()

    @property
    def n_joints(self) -> int:
        return len(self.joint_names)

    @property
    def n_cylinders(self) -> int:
        return len(self.cylinder_names)

    def body_names(self) -> list[str]:
        return [self.model.body(i).name for i in range(self.model.nbody)]

    def site_names(self) -> list[str]:
        return [self.model.site(i).name for i in range(self.model.nsite)]

    def cylinder_sites(self) -> list[tuple[str, str]]:
        return [tuple(s) for s in self.sites]

    # ---------------------------------------------------------------- accessors
    def y(self, d: mujoco.MjData) -> np.ndarray:
        """Stroke y = pin length - l_min (m); valid after mj_step1 / mj_forward."""
        return d.actuator_length[self.actuator_ids] - self.l_min

    def ydot(self, d: mujoco.MjData) -> np.ndarray:
        """Piston velocity dy/dt (m/s)."""
        return d.actuator_velocity[self.actuator_ids].copy()

    def jbar(self, d: mujoco.MjData, out: np.ndarray | None = None) -> np.ndarray:
        """J-bar = dy/dq, (n_cyl, n_joints) in m/rad (dense copy of the sparse moment)."""
        out = np.zeros((self.n_cylinders, self.n_joints)) if out is None else out
        for r, a in enumerate(self.actuator_ids):
            out[r] = d.actuator(int(a)).moment[self.dof_adr]
        return out


def build_model(cfg: Config) -> ArmModel:
    """Compile the configured arm: its joints and cylinders, each cylinder's end stops at
    [l_min, l_min + stroke] (l_min: the tendon's lower range in the MJCF, or arm.mount*
    on the lasship arm; the stroke from the cylinder's section)."""
    spec = build_spec(cfg)
    source = repr(cfg.arm.model or str(bundled_model_path()))
    model = _compile(spec)
    joints, cyls = _select(model, cfg, source)
    sites = _check_compiled(model, source, joints, cyls)
    strokes = np.array([cylinder_sections(cfg, c)[0].stroke for c in cyls])
    if cfg.arm.geometry != "lasship":
        for c, stroke in zip(cyls, strokes, strict=True):
            t = spec.tendon(model.tendon(int(model.actuator(c).trnid[0])).name)
            t.range = [float(t.range[0]), float(t.range[0]) + float(stroke)]
        model = _compile(spec)
    qpos_adr = np.array([model.joint(j).qposadr[0] for j in joints], dtype=np.int64)
    dof_adr = np.array([model.joint(j).dofadr[0] for j in joints], dtype=np.int64)
    act = np.array([model.actuator(c).id for c in cyls], dtype=np.int64)
    l_min = np.array([model.tendon_range[int(model.actuator(c).trnid[0]), 0] for c in cyls])
    slide = int(mujoco.mjtJoint.mjJNT_SLIDE)
    kinds = tuple("slide" if int(model.joint(j).type[0]) == slide else "hinge" for j in joints)
    return ArmModel(model=model, spec=spec, joint_names=joints, cylinder_names=cyls,
                    qpos_adr=qpos_adr, dof_adr=dof_adr, actuator_ids=act, l_min=l_min,
                    stroke=strokes, sites=tuple(sites), joint_kinds=kinds)


def _compile(spec: mujoco.MjSpec) -> mujoco.MjModel:
    try:
        return spec.compile()
    except Exception as e:
        raise ConfigError(f"the configured arm does not compile in MuJoCo: {e}") from None


# ------------------------------------------------ the model as kernels see it
class ModelRecord(NamedTuple):
    """An arm's MuJoCo model as compiled kernels evaluate it: struct addresses
    (:mod:`hydrocascade._mjc`), views of its MjData, the indices of its joints and
    cylinders, and work arrays (``rne``, ``M``, ``J``: mj_rne's result, the dense inertia
    and J-bar; ``lu``: the scratch of the controller's solve)."""

    fns: np.ndarray
    m: int
    d: int
    qpos: np.ndarray
    qvel: np.ndarray
    act_len: np.ndarray
    moment: np.ndarray
    rownnz: np.ndarray
    rowadr: np.ndarray
    colind: np.ndarray
    qadr: np.ndarray
    dadr: np.ndarray
    ids: np.ndarray
    l_min: np.ndarray
    rne: np.ndarray
    M: np.ndarray
    J: np.ndarray
    lu: np.ndarray


def model_record(arm: ArmModel, d: mujoco.MjData) -> ModelRecord:
    """The :class:`ModelRecord` of ``arm`` with its data ``d`` (which it views)."""
    nv = arm.model.nv
    return ModelRecord(FNS, arm.model._address, d._address, d.qpos, d.qvel, d.actuator_length,
                       d.actuator_moment, d.moment_rownnz, d.moment_rowadr, d.moment_colind,
                       arm.qpos_adr, arm.dof_adr, arm.actuator_ids, arm.l_min, np.zeros(nv),
                       np.zeros((nv, nv)), np.zeros((arm.n_cylinders, arm.n_joints)),
                       np.zeros((arm.n_joints, arm.n_joints + 1)))


@jit_inline
def pose_at(rec, q):
    """The arm of ``rec`` (a :class:`ModelRecord`) at joint positions q (rad or m; its other
    coordinates as they are): MuJoCo's position stages that y and J-bar depend on
    (kinematics, centres of mass, tendons, transmissions), not camlight, collision,
    constraints or the inertia."""
    for j in range(q.shape[0]):
        rec.qpos[rec.qadr[j]] = q[j]
    call_md(rec.fns[F_KINEMATICS], rec.m, rec.d)
    call_md(rec.fns[F_COMPOS], rec.m, rec.d)
    call_md(rec.fns[F_TENDON], rec.m, rec.d)
    call_md(rec.fns[F_TRANSMISSION], rec.m, rec.d)


@jit_inline
def cylinder_rows(rec, qdot, J, y, ydot):
    """After :func:`pose_at`: each cylinder r's row of J-bar = dy/dq (m/rad, the dense row
    of the sparse actuator moment) into ``J[r]``, its stroke y = actuator_length - l_min (m)
    and ydot = J-bar qdot (m/s) at joint velocities ``qdot``."""
    nj = J.shape[1]
    for r in range(J.shape[0]):
        a = rec.ids[r]
        for j in range(nj):
            J[r, j] = 0.0
        v_sum = 0.0
        for k in range(rec.rowadr[a], rec.rowadr[a] + rec.rownnz[a]):
            v = 0.0
            for j in range(nj):
                if rec.colind[k] == rec.dadr[j]:
                    J[r, j] = rec.moment[k]
                    v = qdot[j]
            v_sum += rec.moment[k] * v
        y[r] = rec.act_len[a] - rec.l_min[r]
        ydot[r] = v_sum


@jit_hot
def _cylinders_along(rec, qpos0, q, qdot, J, y, ydot):
    """:func:`pose_at` and :func:`cylinder_rows` at each row k of q and qdot (the other
    coordinates at qpos0), into J[k], y[k], ydot[k]."""
    for k in range(q.shape[0]):
        for i in range(qpos0.shape[0]):
            rec.qpos[i] = qpos0[i]
        pose_at(rec, q[k])
        cylinder_rows(rec, qdot[k], J[k], y[k], ydot[k])


@dataclass(frozen=True)
class CylinderKinematics:
    """The cylinders of an arm at K poses: stroke ``y`` (K, n_cyl) in m, ``jbar`` = dy/dq
    (K, n_cyl, n_joints) in m/rad, piston speed ``ydot`` = J-bar qdot (K, n_cyl) in m/s."""

    y: np.ndarray
    jbar: np.ndarray
    ydot: np.ndarray


def cylinder_kinematics(arm: ArmModel, q, qdot=None) -> CylinderKinematics:
    """y, J-bar and ydot of every cylinder at each row of ``q`` (K, n_joints) and ``qdot``
    (default zero), the arm's other coordinates at qpos0: :meth:`ArmModel.y` and
    :meth:`ArmModel.jbar` at K poses in one compiled call (about 1 us a pose)."""
    q = np.ascontiguousarray(q, dtype=float).reshape(-1, arm.n_joints)
    qdot = (np.zeros_like(q) if qdot is None else
            np.ascontiguousarray(qdot, dtype=float).reshape(q.shape))
    n, nc = q.shape[0], arm.n_cylinders
    J, y, ydot = np.zeros((n, nc, arm.n_joints)), np.zeros((n, nc)), np.zeros((n, nc))
    d = mujoco.MjData(arm.model)
    _cylinders_along(model_record(arm, d), arm.model.qpos0.copy(), q, qdot, J, y, ydot)
    return CylinderKinematics(y, J, ydot)


# ------------------------------------------------------- rigid-body dynamics
class Dynamics:
    """H(q), C(q, qdot) v and G(q) of an arm from its own MjData (controller side).

    ``C(q, qdot) v`` uses the Christoffel-symbol form of C (the one for which
    dH/dt - 2C is skew-symmetric, as the paper's proof assumes). With
    c(w) = C(q, w) w the velocity-product torque (MuJoCo's bias minus gravity),
    C(q, qdot) v = Gamma(qdot, v) is the symmetric bilinear form of c, so the
    polarisation identity gives C(q, qdot) v = [c(qdot + v) - c(qdot - v)] / 4.
    """

    def __init__(self, arm: ArmModel):
        self.arm = arm
        self.m = arm.model
        self.d = mujoco.MjData(self.m)
        nv = self.m.nv
        self._rne = np.zeros(nv)
        self._M = np.zeros((nv, nv))
        self._jbar = np.zeros((arm.n_cylinders, arm.n_joints))

    def set_state(self, q: np.ndarray, qdot: np.ndarray) -> None:
        """Position-dependent quantities (H, J-bar, y) at q; velocity for ydot."""
        d, a = self.d, self.arm
        d.qpos[a.qpos_adr] = q
        d.qvel[:] = 0.0
        d.qvel[a.dof_adr] = qdot
        mujoco.mj_fwdPosition(self.m, d)
        mujoco.mj_fwdVelocity(self.m, d)  # actuator_velocity, cvel

    def _bias(self, v: np.ndarray) -> np.ndarray:
        """C(q, v) v + G(q) at the current position."""
        d = self.d
        d.qvel[self.arm.dof_adr] = v
        mujoco.mj_comVel(self.m, d)
        mujoco.mj_rne(self.m, d, 0, self._rne)
        return self._rne[self.arm.dof_adr].copy()

    def gravity(self) -> np.ndarray:
        return self._bias(np.zeros(self.arm.n_joints))

    def coriolis_times(self, qdot: np.ndarray, v: np.ndarray) -> np.ndarray:
        """C(q, qdot) v (Christoffel form) by polarisation of the bias."""
        if self.arm.n_joints == 1 or not np.any(v) and not np.any(qdot):
            return np.zeros(self.arm.n_joints)
        return 0.25 * (self._bias(qdot + v) - self._bias(qdot - v))

    def inertia(self) -> np.ndarray:
        mujoco.mj_fullM(self.m, self.d, self._M)
        idx = self.arm.dof_adr
        return self._M[np.ix_(idx, idx)].copy()

    def jbar(self) -> np.ndarray:
        return self.arm.jbar(self.d, self._jbar)

    def y(self) -> np.ndarray:
        return self.arm.y(self.d)

    def ydot(self) -> np.ndarray:
        return self.arm.ydot(self.d)
