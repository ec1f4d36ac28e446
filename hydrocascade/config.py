"""The configuration of one run: nested dataclasses, TOML in and out, dotted overrides.

Every parameter of a run lives here, with its SI unit and allowed range in the
field's metadata. The defaults are the benchmark rig of ``docs/rig.md``
("lasship-2dof") running the paper's experiment, so ``Config()`` *is* the
default run. A run is a pure function of its ``Config``:

    cfg = load_config("my.toml", overrides=["controller.gains.K_D=250"])
    text = to_toml(cfg)              # the fully resolved configuration
    assert load_config_text(text) == cfg

Invalid input raises :class:`ConfigError`, whose message names the dotted key,
the value given and what is allowed (with the nearest valid key for typos).
"""

from __future__ import annotations

import dataclasses
import difflib
import functools
import math
import re
import textwrap
import tomllib
from dataclasses import dataclass, field, fields, is_dataclass
from pathlib import Path
from typing import Any, get_args, get_origin, get_type_hints

import tomli_w


class ConfigError(ValueError):
    """A configuration value, key or file that cannot be used. The message says why."""


def _p(default, unit: str, doc: str, *, gt=None, ge=None, lt=None, le=None, choices=None,
       integer=False, items="number"):
    """A parameter field: default, unit, one-line meaning and its allowed range.

    ``items`` says what a list holds: ``"number"`` (finite numbers), ``"str"`` (names) or
    ``"rows"`` (a list of equally long lists of finite numbers, a matrix).
    """
    meta = {"unit": unit, "doc": doc, "gt": gt, "ge": ge, "lt": lt, "le": le, "choices": choices,
            "items": items}
    if isinstance(default, (list, dict)):
        return field(default_factory=lambda d=default: type(d)(d), metadata=meta)
    return field(default=default, metadata=meta)


def _sub(cls, **kw):
    return field(default_factory=lambda: cls(**kw))


# --------------------------------------------------------------------------- arm
@dataclass
class LinkConfig:
    """A uniform link (rod inertia m L^2/12 about its centre of mass)."""

    length: float = _p(0.6, "m", "pivot-to-pivot length", gt=0.0, le=10.0)
    mass: float = _p(15.0, "kg", "mass (with payload)", gt=0.0, le=1e4)
    com: float = _p(0.3, "m", "centre of mass along the link from its proximal joint", ge=0.0)


@dataclass
class Mount1Config:
    """Cylinder 1: base pivot on the world, rod eye on link 1."""

    base_distance: float = _p(0.45, "m", "base pivot distance from joint 1", gt=0.0)
    base_angle: float = _p(-1.0108, "rad", "base pivot direction from +x", ge=-math.pi, le=math.pi)
    eye_distance: float = _p(0.15, "m", "rod eye distance from joint 1 along link 1", gt=0.0)
    l_min: float = _p(0.35, "m", "pin-to-pin length fully retracted (y = 0)", gt=0.0)


@dataclass
class Mount2Config:
    """Cylinder 2 between link 1 and link 2: l^2 = a^2 + b^2 - 2 a b cos(q2 + offset)."""

    a: float = _p(0.35, "m", "base pivot on link 1, distance back from the elbow", gt=0.0)
    b: float = _p(0.12, "m", "rod eye on link 2, distance from the elbow", gt=0.0)
    offset: float = _p(1.266, "rad", "offset angle in the law of cosines", ge=0.0, le=math.pi)
    l_min: float = _p(0.2499425109704118, "m",
                      "pin-to-pin length fully retracted; default puts full extension at q2 = 1.2",
                      gt=0.0)


@dataclass
class ArmConfig:
    """The rigid arm of docs/rig.md (planar, vertical x-z plane, gravity -z)."""

    gravity: float = _p(9.81, "m/s^2", "gravitational acceleration (acts along -z)", ge=0.0, le=100)
    link1: LinkConfig = _sub(LinkConfig, length=0.6, mass=15.0, com=0.3)
    link2: LinkConfig = _sub(LinkConfig, length=0.5, mass=10.0, com=0.25)
    elbow_locked: bool = _p(True, "-", "weld joint 2 at elbow_angle (the paper's experiment)")
    elbow_angle: float = _p(1.2, "rad", "joint 2 angle when locked / its hold reference",
                            ge=-math.pi, le=math.pi)
    mount1: Mount1Config = _sub(Mount1Config)
    mount2: Mount2Config = _sub(Mount2Config)
    model: str = _p("", "path", "MJCF file of the arm (relative: to the rig or configuration "
                    "file that names it, else the bundled models); empty: the bundled "
                    "lasship-2dof model")
    geometry: str = _p("lasship", "-", "lasship: link1/link2, mount1/mount2 and the elbow lock "
                       "edit the lasship-2dof MJCF (the paper's arm); mjcf: the MJCF keeps its "
                       "own geometry (any rig, docs/rigs.md)", choices=["lasship", "mjcf"])
    cylinders: list = _p([], "-", "mjcf: the cylinders, by actuator name (each a plain motor on "
                         "a straight two-site spatial tendon); []: every such actuator, in "
                         "actuator order", items="str")
    joints: list = _p([], "-", "mjcf: the joints the controller drives, by name; []: every "
                      "hinge and slide joint, in model order", items="str")


# --------------------------------------------------------------------- cylinder
@dataclass
class CylinderConfig:
    """Bosch Rexroth CDT3MP5/25/18/200 (both cylinders are the same part)."""

    bore: float = _p(0.025, "m", "piston diameter", gt=0.0, le=1.0)
    rod: float = _p(0.018, "m", "rod diameter (must be smaller than the bore)", gt=0.0, le=1.0)
    area_a: float = _p(0.0, "m^2", "cap-side piston area, given directly (0: pi bore^2 / 4)",
                       ge=0.0, le=1.0)
    area_b: float = _p(0.0, "m^2", "rod-side annulus area, given directly (0: pi (bore^2 - "
                       "rod^2) / 4; equal to area_a for a double-rod cylinder)", ge=0.0, le=1.0)
    stroke: float = _p(0.200, "m", "stroke", gt=0.0, le=5.0)
    dead_volume_a: float = _p(3.0e-5, "m^3", "cap-side dead volume (ports, hose)", gt=0.0)
    dead_volume_b: float = _p(3.0e-5, "m^3", "rod-side dead volume (ports, hose)", gt=0.0)
    bulk_modulus: float = _p(1.0e9, "Pa", "effective bulk modulus of oil and hoses",
                             gt=0.0, le=1e11)
    leakage: float = _p(1.0e-13, "m^3/(s Pa)", "cross-piston leakage coefficient C_li", ge=0.0)
    cavitation_pressure: float = _p(-0.95e5, "Pa", "floor of the chamber pressures (gauge)",
                                    ge=-1.01325e5, le=0.0)


@dataclass
class ValveConfig:
    """Bosch Rexroth 4WRE6E1-08-2X: overlapped (dead zone), asymmetric edges, spool lag."""

    supply_pressure: float = _p(50e5, "Pa", "supply pressure p_s (gauge)", gt=0.0, le=1e9)
    tank_pressure: float = _p(0.0, "Pa", "return pressure p_r (gauge), below supply", ge=-1e5)
    k_a: float = _p(1.886e-7, "m^3/(s sqrt(Pa))", "A-edge flow coefficient (8 L/min at 5 bar)",
                    gt=0.0)
    k_b: float = _p(0.943e-7, "m^3/(s sqrt(Pa))", "B-edge flow coefficient (half of k_a)", gt=0.0)
    spool_time_constant: float = _p(5e-3, "s", "first-order lag from command to spool", ge=0.0,
                                    le=10.0)
    deadzone_lower: float = _p(-0.9, "V", "lower edge of the overlap band", le=0.0)
    deadzone_upper: float = _p(1.1, "V", "upper edge of the overlap band", ge=0.0)
    command_limit: float = _p(10.0, "V", "command saturation (full opening)", gt=0.0, le=1e3)
    dp_regularisation: float = _p(1e5, "Pa", "dp_e of the regularised orifice root (0: the "
                                  "plain square root, no regularisation)", ge=0.0)


# --------------------------------------------------------------------- friction
@dataclass
class FrictionSetConfig:
    """LuGre-Dupont parameters for one direction of motion."""

    sigma0: float = _p(0.5e6, "N/m", "bristle stiffness", gt=0.0)
    sigma1: float = _p(127.2, "N s/m", "bristle damping", ge=0.0)
    sigma2: float = _p(105.15, "N s/m", "viscous friction", ge=0.0)
    F_c: float = _p(110.0, "N", "Coulomb friction", gt=0.0)
    F_s: float = _p(150.0, "N", "static friction (>= F_c)", ge=0.0)
    v_s: float = _p(0.005, "m/s", "Stribeck velocity", gt=0.0)
    breakaway_ratio: float = _p(0.5, "-", "z_ba = breakaway_ratio * F_c / sigma0 (Dupont)",
                                ge=0.0, lt=1.0)


@dataclass
class PressureFrictionConfig:
    """Optional pressure dependence of sigma0, sigma1 and F_c (paper 2.3, 3.4).

    Each scales as 1 + k (p_mean - p_ref), p_mean = (p_a + p_b)/2, floored at 0.05.
    F_s moves with F_c by the same amount.
    """

    enabled: bool = _p(False, "-", "make sigma0, sigma1, F_c depend on chamber pressure")
    p_ref: float = _p(24.65e5, "Pa", "mean chamber pressure at which the nominal values hold")
    k_sigma0: float = _p(2e-7, "1/Pa", "relative change of sigma0 per Pa")
    k_sigma1: float = _p(2e-7, "1/Pa", "relative change of sigma1 per Pa")
    k_F_c: float = _p(2e-7, "1/Pa", "relative change of F_c per Pa")


@dataclass
class FrictionConfig:
    """Friction in each cylinder: '+' set for dy/dt >= 0, '-' set for dy/dt < 0."""

    enabled: bool = _p(True, "-", "friction in the plant (off: frictionless cylinders)")
    model: str = _p("lugre_dupont", "-", "friction model of the cylinder: LuGre with Dupont's "
                    "stiction (no drift below break-away), plain LuGre, viscous only "
                    "(sigma2 v), or none", choices=["lugre_dupont", "lugre", "viscous", "none"])
    plus: FrictionSetConfig = _sub(FrictionSetConfig, sigma1=127.2, sigma2=105.15, F_c=110.0,
                                   F_s=150.0)
    minus: FrictionSetConfig = _sub(FrictionSetConfig, sigma1=49.6, sigma2=125.41, F_c=90.0,
                                    F_s=140.0)
    pressure: PressureFrictionConfig = _sub(PressureFrictionConfig)


# ------------------------------------------------------------------- controller
@dataclass
class GainsConfig:
    """The paper's gains (section 4), equal for every joint/cylinder."""

    Lambda: float = _p(40.0, "1/s", "lambda of Eq. 16", gt=0.0)
    K_P1: float = _p(20.0, "N m/rad", "position gain of Eq. 14", ge=0.0)
    K_D: float = _p(300.0, "N m s/rad", "s0 gain of Eq. 14", ge=0.0)
    K_P: float = _p(300.0, "1/s", "force-tracking gain of Eq. 18", ge=0.0)
    K_obs: float = _p(0.01, "-", "friction observer gain of Eq. 12", ge=0.0)
    k_v: float = _p(1.0e4, "s/m", "sign smoothing m(v) = 2/pi atan(k_v v) (Eq. A1)", gt=0.0)


@dataclass
class OpenLoopConfig:
    """A valve-command profile played open loop (identification work)."""

    profile: str = _p("constant", "-", "shape of u(t)",
                      choices=["constant", "steps", "sine", "chirp", "file"])
    offset: float = _p(0.0, "V", "constant part of u")
    amplitude: float = _p(0.0, "V", "amplitude of sine/chirp")
    frequency: float = _p(1.0, "Hz", "sine frequency / chirp start frequency", gt=0.0)
    frequency_end: float = _p(10.0, "Hz", "chirp end frequency (at the end of the run)", gt=0.0)
    step_times: list = _p([], "s", "steps: times at which the command changes (ascending)")
    step_values: list = _p([], "V", "steps: command from each step time on")
    file: str = _p("", "path", "file: CSV with columns t [s], u_1 [V], ... (linear interpolation)")
    cylinder: int = _p(-1, "-", "apply to this cylinder only (-1: all)", ge=-1, integer=True)


@dataclass
class ControllerConfig:
    """The controller in the loop and its own model of the plant."""

    kind: str = _p("cascade", "-", "the controller: a built-in name (cascade: the paper's; "
                   "cascade_static, cascade_lischinsky, cascade_adaptive, pid, backstepping: "
                   "the baselines; open_loop), 'package.module:Class' or "
                   "'path/to/file.py:Class' (docs/controllers.md)")
    rate: float = _p(1000.0, "Hz", "sample rate (zero-order hold on the valve command)", gt=0.0)
    friction_compensation: bool = _p(True, "-", "use the friction observer (off: f_f hat = 0)")
    fhd_derivative: str = _p("difference", "-",
                             "df_Hd/dt in Eq. 18: backward difference over one sample, or zero",
                             choices=["difference", "zero"])
    deadzone_inverse: bool = _p(True, "-", "invert the valve dead zone in the command")
    gains: GainsConfig = _sub(GainsConfig)
    model_error: dict = _p({}, "-",
                           "the controller's model differs from the plant: dotted plant keys "
                           "(arm., cylinder., valve., friction.) -> values it believes")
    open_loop: OpenLoopConfig = _sub(OpenLoopConfig)
    params: dict = _p({}, "-", "the controller's own parameters (its Params: checked and "
                      "completed with their defaults; docs/controllers.md)")


# ------------------------------------------------------------------- trajectory
@dataclass
class TrajectoryConfig:
    """Eq. 22 on joint 1 (rest-to-rest septic: see docs/errata.md); other joints hold."""

    q_start: float = _p(0.43, "rad", "joint 1 start and final angle")
    q_end: float = _p(0.69, "rad", "joint 1 angle of the hold")
    t_move: float = _p(6.0, "s", "end of the outward motion", gt=0.0)
    t_hold: float = _p(12.0, "s", "end of the hold (start of the return)", gt=0.0)
    t_return: float = _p(18.0, "s", "end of the return", gt=0.0)
    kind: str = _p("paper", "-", "reference of joint 1: the paper's Eq. 22 (paper); or joint 1 "
                   "moved so that cylinder 1 runs at the constant speed ydot (cylinder_velocity) "
                   "or oscillates about its start stroke (cylinder_sine), from q_start "
                   "(identification experiments, docs/identification.md)",
                   choices=["paper", "cylinder_velocity", "cylinder_sine", "waypoints",
                            "csv"])
    times: list = _p([], "s", "waypoints: times of the waypoints (ascending, the first 0); "
                     "rest-to-rest septic segments join them")
    points: list = _p([], "rad", "waypoints: one row per time, one value per joint (rad for a "
                      "hinge, m for a slide)", items="rows")
    file: str = _p("", "path", "csv: waypoints file, columns t [s], q_1 ... q_n (a header row "
                   "and # comments allowed)")
    hold: list = _p([], "rad", "paper, cylinder_*: what joints 2..n hold (rad or m); []: "
                    "arm.elbow_angle on the lasship arm")
    ydot: float = _p(0.01, "m/s", "cylinder_velocity: cylinder 1 speed (signed, + extends), "
                     "not 0", ge=-1.0, le=1.0)
    t_ramp: float = _p(0.5, "s", "cylinder_*: smooth (septic) ramp of the speed, or of the "
                       "sine's amplitude, from rest", gt=0.0, le=1e4)
    t_constant: float = _p(5.0, "s", "cylinder_velocity: time at constant speed, then a ramp "
                           "down over t_ramp and a hold", ge=0.0, le=1e6)
    amplitude: float = _p(5e-5, "m", "cylinder_sine: amplitude of the stroke excursion",
                          ge=0.0, le=0.1)
    frequency: float = _p(1.0, "Hz", "cylinder_sine: frequency of the excursion", gt=0.0,
                          le=1e3)


# ---------------------------------------------------------------------- initial
@dataclass
class InitialConfig:
    """The state at t = 0: static equilibrium on the reference (default), or given."""

    mode: str = _p("equilibrium", "-", "equilibrium: at rest at q_d(0) + q_offset, z = 0, "
                   "spool at 0 V, chamber pressures that hold the arm against gravity; "
                   "given: q, qdot, p_a, p_b, z as listed", choices=["equilibrium", "given"])
    q_offset: list = _p([], "rad", "offset of each joint from the reference at t = 0 "
                        "(the paper's result is local); []: none")
    q: list = _p([], "rad", "given: joint positions (rad or m)")
    qdot: list = _p([], "rad/s", "given: joint velocities ([]: at rest)")
    p_a: list = _p([], "Pa", "given: cap-side pressures, one per cylinder ([]: equilibrium)")
    p_b: list = _p([], "Pa", "given: rod-side pressures, one per cylinder ([]: equilibrium)")
    z: list = _p([], "m", "given: bristle deflections, one per cylinder ([]: 0)")


# ---------------------------------------------------------------------- sensors
@dataclass
class SensorConfig:
    """What the controller measures. Defaults: ideal (exact q, qdot, p_a, p_b at samples)."""

    encoder_counts: int = _p(0, "counts/rev", "incremental encoder resolution (0: ideal angle)",
                             ge=0, integer=True)
    velocity_filter: float = _p(0.0, "Hz", "cut-off of the filtered-difference velocity "
                                "(0: exact velocity)", ge=0.0)
    pressure_noise: float = _p(0.0, "Pa", "standard deviation of transducer noise", ge=0.0)
    pressure_offset: float = _p(0.0, "Pa", "transducer offset (same sign on every transducer)")
    pressure_range: float = _p(0.0, "Pa", "transducer full scale, readings clipped to [0, range] "
                               "(0: unlimited; the rig's PSI-420 is 100e5)", ge=0.0)
    delay_samples: int = _p(0, "samples", "computation delay between measurement and command",
                            ge=0, le=100, integer=True)
    seed: int = _p(0, "-", "seed of the sensor noise", ge=0, integer=True)


# ------------------------------------------------------------------ disturbance
@dataclass
class DisturbanceConfig:
    """An external generalised force on the joints over a window of time (a push on the
    arm; none by default)."""

    joint_force: list = _p([], "N m", "generalised force on each joint (N m on a hinge, N on "
                           "a slide), applied for t_start <= t < t_end (as its mean over "
                           "each MuJoCo step, so that edges inside a step keep the push's "
                           "impulse); []: none")
    t_start: float = _p(0.0, "s", "when the force starts", ge=0.0)
    t_end: float = _p(0.0, "s", "when it ends (t_end > t_start)", ge=0.0)


# ------------------------------------------------------------------- simulation
@dataclass
class SimulationConfig:
    """The clock: MuJoCo step, hydraulic sub-steps, duration."""

    duration: float = _p(24.0, "s", "simulated time", gt=0.0, le=1e6)
    timestep: float = _p(1e-3, "s", "MuJoCo timestep, a whole divisor of 1/controller.rate "
                         "(docs/timestep.md)",
                         ge=1e-5, le=0.1)
    hydraulic_substeps: int = _p(8, "-", "pressure/spool/bristle sub-steps per MuJoCo step",
                                 ge=1, le=1000, integer=True)
    coupling: str = _p("second_order", "-", "how the plant follows MuJoCo's step: "
                       "second_order (sub-steps on the stroke predicted from the last steps, "
                       "the force as its mean over the step) or first_order (y and dy/dt held "
                       "over the step; docs/timestep.md)",
                       choices=["second_order", "first_order"])
    integrator: str = _p("implicitfast", "-", "MuJoCo integrator",
                         choices=["Euler", "implicit", "implicitfast"])
    max_end_stop_speed: float = _p(
        0.3, "m/s", "a piston arriving at an end stop faster than this ends the run as "
        "diverged (driven hard into the stop: a cylinder without end cushioning would be "
        "damaged); slower arrivals are counted as end-stop contacts", gt=0.0, le=100.0)


@dataclass
class LoggingConfig:
    """Which logs a run writes, and how often it samples them."""

    rate: float = _p(1000.0, "Hz", "log sample rate (a whole divisor of the physics rate; the "
                     "run checks its physical envelope and polls for Ctrl-C once per logged 0.1 s)",
                     ge=10.0)
    mcap: bool = _p(True, "-", "write run.mcap")
    rerun: bool = _p(True, "-", "write run.rrd")


@dataclass
class Config:
    """One run, fully specified."""

    scenario: str = _p("paper", "-", "name of the scenario (run directory prefix)")
    rig: str = _p("paper", "-", "the rig: a bundled rig's name (hydrocascade rigs) or the path "
                  "of a rig TOML; its values are the defaults this configuration overrides")
    arm: ArmConfig = _sub(ArmConfig)
    cylinder: CylinderConfig = _sub(CylinderConfig)
    valve: ValveConfig = _sub(ValveConfig)
    friction: FrictionConfig = _sub(FrictionConfig)
    controller: ControllerConfig = _sub(ControllerConfig)
    trajectory: TrajectoryConfig = _sub(TrajectoryConfig)
    initial: InitialConfig = _sub(InitialConfig)
    sensors: SensorConfig = _sub(SensorConfig)
    disturbance: DisturbanceConfig = _sub(DisturbanceConfig)
    simulation: SimulationConfig = _sub(SimulationConfig)
    logging: LoggingConfig = _sub(LoggingConfig)
    cylinders: dict = _p({}, "-", "per-cylinder overrides of the cylinder, valve and friction "
                         "sections, by cylinder name: [cylinders.NAME.valve] k_a = ...")


PLANT_SECTIONS = ("arm", "cylinder", "valve", "friction", "cylinders")
#: the sections a cylinder's own table ([cylinders.NAME]) may override
CYLINDER_SECTIONS = ("cylinder", "valve", "friction")


# ------------------------------------------------------------------ conversion
def to_dict(obj) -> dict:
    """Plain nested dict of a config dataclass (TOML-ready)."""
    out = {}
    for f in fields(obj):
        v = getattr(obj, f.name)
        out[f.name] = to_dict(v) if is_dataclass(v) else (list(v) if isinstance(v, list) else
                                                          dict(v) if isinstance(v, dict) else v)
    return out


def to_toml(cfg: Config, comments: bool = False) -> str:
    """The fully resolved configuration as TOML (reads back to an equal Config).

    ``comments``: each value followed by a comment with its unit, allowed range and
    meaning (``supply_pressure = 5000000.0  # Pa, (0, 1e9]; supply pressure ...``), each
    table preceded by what it describes (``hydrocascade config``).
    """
    if not comments:
        return tomli_w.dumps(to_dict(cfg))
    lines = ["# hydrocascade configuration, fully resolved (SI units). Edit any value and run",
             "# it: hydrocascade simulate THIS_FILE. Each comment: unit, allowed values; meaning."]
    _commented_table(cfg, "", lines)
    return "\n".join(lines) + "\n"


def _num(x) -> str:
    """A bound as written in a comment: 0, 0.5, 1e9, 1e-5, 3.14159."""
    t = f"{x:g}"
    return t.replace("e+0", "e").replace("e+", "e").replace("e-0", "e-")


def _range(typ, meta) -> str:
    """The allowed values of one field, in interval notation where both ends are bounded."""
    if meta.get("choices"):
        return "one of " + ", ".join(repr(c) for c in meta["choices"])
    if typ is bool:
        return "true or false"
    if typ is str:
        return "a file path, or empty" if meta.get("unit") == "path" else "a string"
    if typ is list:
        return "a list of numbers"
    if typ is dict:
        return "a table"
    lo = ("(", meta["gt"]) if meta.get("gt") is not None else \
        ("[", meta["ge"]) if meta.get("ge") is not None else None
    hi = (")", meta["lt"]) if meta.get("lt") is not None else \
        ("]", meta["le"]) if meta.get("le") is not None else None
    if lo and hi:
        return f"{lo[0]}{_num(lo[1])}, {_num(hi[1])}{hi[0]}" + (", integer" if typ is int else "")
    if lo:
        return f"{'>' if lo[0] == '(' else '>='} {_num(lo[1])}" + (", integer" if typ is int
                                                                    else "")
    if hi:
        return f"{'<' if hi[0] == ')' else '<='} {_num(hi[1])}" + (", integer" if typ is int
                                                                    else "")
    return "any integer" if typ is int else "any number"


def _field_type(hint):
    """bool, int, float, str, list, dict (or the dataclass) of a field's type hint."""
    return get_origin(hint) or hint


def _unit_and_range(typ, meta) -> str:
    unit = meta.get("unit", "")
    return ", ".join(x for x in (unit if unit not in ("", "-", "path") else "",
                                 _range(typ, meta)) if x)


#: ``hydrocascade config``: a key's meaning goes on its line when the line fits, else above
_WIDTH = 100


def _class_doc(cls) -> str:
    doc = cls.__dict__.get("__doc__") or ""
    if doc.startswith(cls.__name__ + "("):  # the signature dataclasses writes: no doc
        return ""
    return doc.strip().splitlines()[0] if doc.strip() else ""


def _commented_table(obj, prefix: str, lines: list[str]) -> None:
    """Append the keys of ``obj`` (values with comments), then its sub-tables."""
    hints = get_type_hints(type(obj))
    later = []
    for f in fields(obj):
        v = getattr(obj, f.name)
        typ = _field_type(hints[f.name])
        if is_dataclass(v) or isinstance(v, dict):
            later.append((f, v))
            continue
        text = tomli_w.dumps({f.name: list(v) if isinstance(v, list) else v}).rstrip("\n")
        head, doc = _unit_and_range(typ, f.metadata), f.metadata.get("doc", "")
        last = text.splitlines()[-1]
        if doc and len(f"{last}  # {head}; {doc}") <= _WIDTH:
            head = f"{head}; {doc}"
        elif doc:
            lines.extend(f"# {ln}" for ln in textwrap.wrap(doc, _WIDTH - 2))
        lines.append(f"{text}  # {head}")
    for f, v in later:
        key = prefix + f.name
        lines.append("")
        if f.name == "params" and isinstance(obj, ControllerConfig):
            # the chosen controller's own parameters, with its Params' units and ranges
            from .controllers import params_object

            try:
                v = params_object(obj.kind, v) if v or obj.kind else v
            except ConfigError:
                pass
        if is_dataclass(v):
            doc = _class_doc(type(v))
            if doc:
                lines.append(f"# {doc}")
            lines.append(f"[{key}]")
            _commented_table(v, key + ".", lines)
        else:  # a table of free keys (controller.model_error, controller.params)
            example = "; e.g. \"arm.link1.mass\" = 20.0" if f.name == "model_error" else ""
            lines.extend(f"# {ln}" for ln in textwrap.wrap(
                f"{f.metadata.get('doc', '')}{example}", _WIDTH - 2))
            nested: dict = dict(v)
            for part in reversed(key.split(".")):
                nested = {part: nested}
            lines.extend(tomli_w.dumps(nested).rstrip("\n").splitlines())


def _allowed(meta) -> str:
    parts = []
    if meta.get("choices"):
        return "one of " + ", ".join(repr(c) for c in meta["choices"])
    for k, sym in (("gt", ">"), ("ge", ">="), ("lt", "<"), ("le", "<=")):
        if meta.get(k) is not None:
            parts.append(f"{sym} {meta[k]:g}")
    return " and ".join(parts) if parts else "any finite value"


def _coerce(key: str, value: Any, typ, meta) -> Any:
    unit = meta.get("unit", "")
    unit_txt = f" [{unit}]" if unit and unit not in ("-", "path") else ""
    if typ is bool:
        if not isinstance(value, bool):
            raise ConfigError(f"{key}: expected true or false, got {value!r}")
        return value
    if typ is int:
        if isinstance(value, bool) or not (isinstance(value, int) or
                                           (isinstance(value, float) and value.is_integer())):
            raise ConfigError(f"{key}: expected an integer{unit_txt}, got {value!r}")
        value = int(value)
    elif typ is float:
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise ConfigError(f"{key}: expected a number{unit_txt}, got {value!r}")
        value = float(value)
        if not math.isfinite(value):
            raise ConfigError(f"{key}: expected a finite number{unit_txt}, got {value!r}")
    elif typ is str:
        if not isinstance(value, str):
            raise ConfigError(f"{key}: expected a string, got {value!r}")
    elif typ is list:
        if not isinstance(value, list):
            raise ConfigError(f"{key}: expected a list, got {value!r}")
        items = meta.get("items", "number")
        if items == "str":
            if not all(isinstance(x, str) and x for x in value):
                raise ConfigError(f"{key}: expected a list of names, got {value!r}")
            return list(value)
        if items == "rows":
            if not all(isinstance(r, list) for r in value) or len({len(r) for r in value}) > 1:
                raise ConfigError(f"{key}: expected a list of equally long rows of numbers, "
                                  f"got {value!r}")
            return [_coerce(f"{key}[{i}]", r, list, {}) for i, r in enumerate(value)]
        for x in value:
            if isinstance(x, bool) or not isinstance(x, (int, float)) or not math.isfinite(x):
                raise ConfigError(f"{key}: expected a list of finite numbers, got {value!r}")
        return [float(x) for x in value]
    elif typ is dict:
        if not isinstance(value, dict):
            raise ConfigError(f"{key}: expected a table, got {value!r}")
        return dict(value)
    if typ in (int, float):
        bad = ((meta.get("gt") is not None and not value > meta["gt"]) or
               (meta.get("ge") is not None and not value >= meta["ge"]) or
               (meta.get("lt") is not None and not value < meta["lt"]) or
               (meta.get("le") is not None and not value <= meta["le"]))
        if bad:
            raise ConfigError(f"{key} = {value!r}{unit_txt} is out of range: allowed "
                              f"{_allowed(meta)}")
    if meta.get("choices") and value not in meta["choices"]:
        raise ConfigError(f"{key} = {value!r} is not allowed: {_allowed(meta)}")
    return value


@functools.cache
def _type_hints(cls) -> dict:
    """``get_type_hints(cls)``, evaluated once per class (it compiles every annotation
    anew on each call; the result is only read)."""
    return get_type_hints(cls)


def _build(cls, data: dict, prefix: str, base=None):
    """An instance of ``cls`` from ``base`` (default: cls()) updated and checked by ``data``."""
    base = cls() if base is None else base
    hints = _type_hints(cls)
    names = {f.name: f for f in fields(cls)}
    for k in data:
        if k not in names:
            guess = difflib.get_close_matches(k, list(names), n=1, cutoff=0.5)
            hint = f"; did you mean '{prefix}{guess[0]}'?" if guess else ""
            raise ConfigError(f"unknown key '{prefix}{k}'{hint} (valid keys in "
                              f"{prefix.rstrip('.') or 'the top level'}: {', '.join(names)})")
    kw = {}
    for name, f in names.items():
        kw[name] = getattr(base, name)
        typ = hints[name]
        key = prefix + name
        if is_dataclass(typ):
            sub = data.get(name, {})
            if not isinstance(sub, dict):
                raise ConfigError(f"{key}: expected a table of keys, got {sub!r}")
            kw[name] = _build(typ, sub, key + ".", getattr(base, name))
        elif name in data:
            if get_origin(typ) is not None:
                typ = get_origin(typ) or typ
            kw[name] = _coerce(key, data[name], typ if typ in (bool, int, float, str, list, dict)
                               else get_args(typ)[0], f.metadata)
            if f.metadata.get("integer") and typ is int:
                kw[name] = int(kw[name])
    return cls(**kw)


def _parse_value(text: str):
    """A --set value: a TOML value if it parses as one, else a bare string."""
    try:
        return tomllib.loads(f"v = {text}")["v"]
    except tomllib.TOMLDecodeError:
        return text


def apply_overrides(data: dict, overrides: list[str]) -> dict:
    """Apply ``dotted.key=value`` strings to a nested dict (a copy)."""
    import copy

    data = copy.deepcopy(data)
    for item in overrides:
        if "=" not in item:
            raise ConfigError(f"--set {item!r}: expected KEY=VALUE, for example "
                              "controller.gains.K_D=250")
        key, text = item.split("=", 1)
        key = key.strip()
        parts = key.split(".")
        if not all(parts):
            raise ConfigError(f"--set {item!r}: malformed key {key!r}")
        node = data
        # controller.model_error.<dotted plant key> keeps the rest of the key whole
        for i, p in enumerate(parts[:-1]):
            if parts[:i + 1] == ["controller", "model_error"]:
                node = node.setdefault("model_error", {})
                node[".".join(parts[i + 1:])] = _parse_value(text.strip())
                break
            node = node.setdefault(p, {})
            if not isinstance(node, dict):
                raise ConfigError(f"--set {key}: {'.'.join(parts[:i + 1])} is not a table")
        else:
            node[parts[-1]] = _parse_value(text.strip())
    return data


def cylinder_sections(cfg: Config, name: str | None = None
                      ) -> tuple[CylinderConfig, ValveConfig, FrictionConfig]:
    """The cylinder, valve and friction sections of one cylinder: the rig-wide sections with
    that cylinder's own table ``cylinders.NAME`` (if any) applied, checked."""
    own = cfg.cylinders.get(name, {}) if name is not None else {}
    prefix = f"cylinders.{name}." if name in cfg.cylinders else ""
    if not isinstance(own, dict):
        raise ConfigError(f"cylinders.{name}: expected a table of sections "
                          f"({', '.join(CYLINDER_SECTIONS)}), got {own!r}")
    for k in own:
        if k not in CYLINDER_SECTIONS:
            raise ConfigError(f"unknown key 'cylinders.{name}.{k}': a cylinder's own table "
                              f"overrides the sections {', '.join(CYLINDER_SECTIONS)}")
    out = []
    for sec, cls in (("cylinder", CylinderConfig), ("valve", ValveConfig),
                     ("friction", FrictionConfig)):
        sub = own.get(sec, {})
        if not isinstance(sub, dict):
            raise ConfigError(f"{prefix}{sec}: expected a table of keys, got {sub!r}")
        out.append(_build(cls, sub, f"{prefix}{sec}.", getattr(cfg, sec)) if sub
                   else getattr(cfg, sec))
    c, v, f = out
    _check_cylinder_sections(c, v, f, prefix)
    return c, v, f


def piston_areas(c: CylinderConfig) -> tuple[float, float]:
    """(A_a, A_b) in m^2: cap side pi bore^2 / 4 and rod side pi (bore^2 - rod^2) / 4, or
    the areas the cylinder section gives directly (``area_a``, ``area_b`` > 0)."""
    A_a = c.area_a if c.area_a > 0.0 else math.pi / 4.0 * c.bore**2
    A_b = c.area_b if c.area_b > 0.0 else A_a - math.pi / 4.0 * c.rod**2
    return A_a, A_b


def _check_cylinder_sections(c: CylinderConfig, v: ValveConfig, fr: FrictionConfig,
                             prefix: str = "") -> None:
    if c.area_b <= 0.0 and c.area_a <= 0.0 and not c.rod < c.bore:
        raise ConfigError(f"{prefix}cylinder.rod = {c.rod} m must be smaller than "
                          f"{prefix}cylinder.bore = {c.bore} m (the rod-side area would not be "
                          "positive)")
    A_a, A_b = piston_areas(c)
    if not (A_b > 0.0 and A_b <= A_a):
        raise ConfigError(f"{prefix}cylinder: the rod-side area A_b = {A_b:.6g} m^2 must be "
                          f"positive and at most the cap-side area A_a = {A_a:.6g} m^2 "
                          "(area_a, area_b, or bore and rod)")
    if not v.supply_pressure > v.tank_pressure:
        raise ConfigError(f"{prefix}valve.supply_pressure = {v.supply_pressure} Pa must be "
                          f"above {prefix}valve.tank_pressure = {v.tank_pressure} Pa")
    if not (-v.command_limit < v.deadzone_lower <= 0.0 <= v.deadzone_upper < v.command_limit):
        raise ConfigError(
            f"{prefix}valve dead zone [{v.deadzone_lower}, {v.deadzone_upper}] V must satisfy "
            f"-command_limit < deadzone_lower <= 0 <= deadzone_upper < command_limit "
            f"(command_limit = {v.command_limit} V)")
    for name in ("plus", "minus"):
        fs = getattr(fr, name)
        if fs.F_s < fs.F_c:
            raise ConfigError(f"{prefix}friction.{name}.F_s = {fs.F_s} N must be >= "
                              f"{prefix}friction.{name}.F_c = {fs.F_c} N")


def _check(cfg: Config) -> None:
    """Cross-field checks that a single range cannot express."""
    s = cfg.simulation
    cylinder_sections(cfg)
    for name in cfg.cylinders:
        cylinder_sections(cfg, name)
    if cfg.arm.geometry == "lasship" and (cfg.arm.cylinders or cfg.arm.joints):
        raise ConfigError("arm.cylinders and arm.joints name the parts of an MJCF with its own "
                          "geometry (arm.geometry = 'mjcf'); the lasship arm has its own")
    if cfg.arm.geometry == "lasship" and cfg.cylinders:
        unknown = set(cfg.cylinders) - {"cylinder1", "cylinder2"}
        if unknown:
            raise ConfigError(f"cylinders.{sorted(unknown)[0]}: the lasship arm's cylinders "
                              "are cylinder1 and cylinder2")
    _check_reference(cfg)
    t = cfg.trajectory
    if not t.t_move <= t.t_hold < t.t_return:
        raise ConfigError(f"trajectory times must satisfy t_move <= t_hold < t_return (a "
                          f"zero-length return would be a step), got t_move = {t.t_move}, "
                          f"t_hold = {t.t_hold}, t_return = {t.t_return} s")
    if cfg.trajectory.kind in ("cylinder_velocity", "cylinder_sine") and \
            cfg.arm.geometry != "lasship":
        raise ConfigError(f"trajectory.kind = {cfg.trajectory.kind!r} moves cylinder 1 of the "
                          "lasship arm (arm.geometry = 'lasship'); use waypoints on other rigs")
    if cfg.arm.geometry == "lasship":
        _check_cylinder_trajectory(cfg)
    for what, length in (("t_move", t.t_move), ("t_return - t_hold", t.t_return - t.t_hold)):
        if length < 1e-3:
            raise ConfigError(f"trajectory: {what} = {length:g} s is too short: a motion of less "
                              "than 1 ms is a step (its derivatives overflow); allowed >= 0.001 s")
    _check_scenario(cfg.scenario)
    if cfg.arm.geometry == "lasship":
        _check_strokes(cfg)
    for key, rate in (("controller.rate", cfg.controller.rate), ("logging.rate", cfg.logging.rate)):
        if not rate * s.timestep >= 1e-12:
            raise ConfigError(f"{key} = {rate:g} Hz is too low: a sample period of more than "
                              f"1e12 physics steps of simulation.timestep = {s.timestep:g} s")
        period = 1.0 / rate
        ratio = period / s.timestep
        if abs(ratio - round(ratio)) > 1e-9 * max(1.0, ratio) or round(ratio) < 1:
            raise ConfigError(
                f"{key} = {1.0 / period:g} Hz: its period {period:g} s must be a whole multiple "
                f"of simulation.timestep = {s.timestep:g} s")
    ol = cfg.controller.open_loop
    if len(ol.step_times) != len(ol.step_values):
        raise ConfigError("controller.open_loop.step_times and step_values must have equal "
                          f"lengths, got {len(ol.step_times)} and {len(ol.step_values)}")
    if any(b < a for a, b in zip(ol.step_times, ol.step_times[1:], strict=False)):
        raise ConfigError("controller.open_loop.step_times must be ascending")
    if cfg.controller.kind == "open_loop" and ol.profile == "file" and not ol.file:
        raise ConfigError("controller.open_loop.file: a CSV path is needed for profile 'file'")
    for key in cfg.controller.model_error:
        if key.split(".")[0] not in PLANT_SECTIONS:
            raise ConfigError(f"controller.model_error.{key}: only plant keys (sections "
                              f"{', '.join(PLANT_SECTIONS)}) can differ in the controller's model")
    if cfg.controller.model_error:
        controller_model_config(cfg)  # validates keys and values
    dist = cfg.disturbance
    if dist.joint_force and not dist.t_end > dist.t_start:
        raise ConfigError(f"disturbance: t_end = {dist.t_end} s must be after t_start = "
                          f"{dist.t_start} s for the force {dist.joint_force} to act")
    _check_controller(cfg)


def _check_controller(cfg: Config) -> None:
    """``controller.kind`` names a loadable controller class, and ``controller.params`` are
    its parameters (completed with the defaults of its ``Params``, if it declares them)."""
    from .controllers import resolve_params

    cfg.controller.params = resolve_params(cfg.controller.kind, cfg.controller.params)


def _check_cylinder_trajectory(cfg: Config) -> None:
    """A cylinder_* reference must keep cylinder 1 inside its stroke, on one branch of y(q1).

    Cylinder 1's pin length is l(q1)^2 = a^2 + b^2 - 2 a b cos(q1 - base_angle) (law of
    cosines of arm.mount1); the reference inverts it, so l must stay strictly between
    |a - b| and a + b (where dy/dq1 = 0) and the stroke l - l_min inside [0, stroke].
    """
    t = cfg.trajectory
    if t.kind == "paper":
        return
    if t.kind == "cylinder_velocity" and t.ydot == 0.0:
        raise ConfigError("trajectory.ydot = 0.0 m/s: a cylinder_velocity reference needs a "
                          "non-zero speed (signed, + extends), allowed -1 .. 1 m/s")
    from .trajectory import pin_length  # trajectory imports this module

    m1, stroke = cfg.arm.mount1, cfg.cylinder.stroke
    a, b = m1.base_distance, m1.eye_distance
    l0 = pin_length(a, b, t.q_start - m1.base_angle)
    y0 = l0 - m1.l_min
    if t.kind == "cylinder_velocity":
        ends = (y0, y0 + t.ydot * (t.t_ramp + t.t_constant))
        what = (f"ydot = {t.ydot} m/s for t_ramp + t_constant = {t.t_ramp + t.t_constant} s "
                f"moves it to y = {ends[1]:.4f} m")
    else:
        ends = (y0 - t.amplitude, y0 + t.amplitude)
        what = f"amplitude = {t.amplitude} m spans y = {ends[0]:.4f} .. {ends[1]:.4f} m"
    lo, hi = min(ends), max(ends)
    l_lo, l_hi = abs(a - b), a + b
    if lo < 0.0 or hi > stroke or lo + m1.l_min <= l_lo or hi + m1.l_min >= l_hi:
        raise ConfigError(
            f"trajectory (kind = {t.kind!r}): q_start = {t.q_start} rad puts cylinder 1 at "
            f"y = {y0:.4f} m and {what}: the reference must stay inside the stroke "
            f"[0, {stroke}] m (and inside the pin lengths ({l_lo:g}, {l_hi:g}) m of arm.mount1)")


_SCENARIO = re.compile(r"[A-Za-z0-9][A-Za-z0-9._-]{0,99}")


def _check_scenario(name: str) -> None:
    """The scenario names the default run directory: a plain file name, nothing more."""
    if not _SCENARIO.fullmatch(name):
        raise ConfigError(f"scenario = {name!r}: expected a plain name of 1-100 letters, digits, "
                          "'.', '_' or '-', starting with a letter or digit (it names the run "
                          "directory runs/<scenario>-<timestamp>)")


def _check_strokes(cfg: Config) -> None:
    """Each active cylinder's stroke must be reachable by some joint angle.

    The pin-to-pin length of cylinder 1 lies in [|d_base - d_eye|, d_base + d_eye] for
    every shoulder angle, that of cylinder 2 in [|a - b|, a + b] for every elbow angle
    (pivots at those distances from the joint); the stroke covers lengths
    [l_min, l_min + stroke]. No overlap: no joint angle puts the piston inside its
    cylinder. (Whether the configured poses lie inside the stroke is checked on the
    compiled model.)
    """
    arm, stroke = cfg.arm, cfg.cylinder.stroke
    m1, m2 = arm.mount1, arm.mount2
    mounts = [("arm.mount1", m1.l_min, m1.base_distance, m1.eye_distance,
               f"base_distance = {m1.base_distance} m, eye_distance = {m1.eye_distance} m")]
    if not arm.elbow_locked:
        mounts.append(("arm.mount2", m2.l_min, m2.a, m2.b, f"a = {m2.a} m, b = {m2.b} m"))
    for key, l_min, d1, d2, geo in mounts:
        lo, hi = abs(d1 - d2), d1 + d2
        if l_min + stroke < lo or l_min > hi:
            raise ConfigError(
                f"{key}: no joint angle can reach the stroke: the pin-to-pin length must lie in "
                f"[{key}.l_min, {key}.l_min + cylinder.stroke] = [{l_min:g}, {l_min + stroke:g}] m,"
                f" but the mount geometry ({geo}) gives lengths in [{lo:g}, {hi:g}] m only")


def _check_reference(cfg: Config) -> None:
    """Waypoint references: times ascending from 0, one row of joint values per time."""
    t = cfg.trajectory
    if t.kind == "csv" and not t.file:
        raise ConfigError("trajectory.file: a CSV path is needed for trajectory.kind = 'csv'")
    if t.kind != "waypoints":
        return
    if not t.times:
        raise ConfigError("trajectory.times: a waypoints reference needs at least one time "
                          "(the first 0 s)")
    if t.times[0] != 0.0:
        raise ConfigError(f"trajectory.times[0] = {t.times[0]} s: the first waypoint is at 0 s")
    if any(b <= a for a, b in zip(t.times, t.times[1:], strict=False)):
        raise ConfigError(f"trajectory.times = {t.times}: must be strictly ascending")
    if len(t.points) != len(t.times):
        raise ConfigError(f"trajectory.points: {len(t.points)} rows for {len(t.times)} times "
                          "(one row of joint values per waypoint time)")
    if not t.points[0]:
        raise ConfigError("trajectory.points: each row needs one value per joint")


def config_from_dict(data: dict, base_dir: Path | None = None) -> Config:
    """Build and validate a Config from nested dicts (unknown keys are errors).

    The values of the rig that ``data["rig"]`` names (default ``"paper"``) come first;
    ``data`` overrides them (:mod:`hydrocascade.rigs`).
    """
    if not isinstance(data, dict):
        raise ConfigError("a configuration must be a table of keys")
    from .rigs import _is_path, deep_merge, load_rig_data, rig_path

    rig = data.get("rig", "paper")
    if not isinstance(rig, str) or not rig:
        raise ConfigError(f"rig: expected a bundled rig's name or a rig file's path, got {rig!r}")
    data = deep_merge(load_rig_data(rig, base_dir), data)
    ctl = data.get("controller")
    if isinstance(ctl, dict) and isinstance(ctl.get("kind"), str):
        # a controller in a file: relative to the configuration file, else the working dir
        from .controllers import resolve_kind

        data["controller"] = dict(ctl, kind=resolve_kind(ctl["kind"], base_dir))
    if _is_path(rig):  # the resolved configuration names the rig file wherever it is run
        data["rig"] = str(rig_path(rig, base_dir).resolve())
    cfg = _build(Config, data, "")
    _check(cfg)
    return cfg


def load_config_text(text: str, overrides: list[str] | None = None, source="<string>",
                     base_dir: Path | None = None) -> Config:
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as e:
        raise ConfigError(f"{source}: not valid TOML: {e}") from None
    return config_from_dict(apply_overrides(data, overrides or []), base_dir)


def read_input_file(path: str | Path, what: str) -> str:
    """The text of an input file; a missing or unreadable one is a ConfigError naming it."""
    p = Path(path)
    try:
        return p.read_text(encoding="utf-8")
    except FileNotFoundError:
        raise ConfigError(f"{p}: {what} not found") from None
    except (OSError, UnicodeDecodeError) as e:
        raise ConfigError(f"{p}: cannot read the {what} ({e})") from None


def load_config(path: str | Path | None = None, overrides: list[str] | None = None) -> Config:
    """The defaults, updated by a TOML file (if given) and ``dotted.key=value`` overrides."""
    if path is None:
        return config_from_dict(apply_overrides({}, overrides or []))
    text = read_input_file(path, "configuration file")
    return load_config_text(text, overrides, source=str(Path(path)),
                            base_dir=Path(path).resolve().parent)


def controller_model_config(cfg: Config) -> Config:
    """The configuration the controller believes: the plant with ``model_error`` applied."""
    if not cfg.controller.model_error:
        return cfg
    data = to_dict(cfg)
    data["controller"]["model_error"] = {}
    over = [f"{k}={v!r}" if isinstance(v, str) else f"{k}={_toml_scalar(v)}"
            for k, v in cfg.controller.model_error.items()]
    try:
        return config_from_dict(apply_overrides(data, over))
    except ConfigError as e:
        raise ConfigError(f"controller.model_error: {e}") from None


def _toml_scalar(v) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    return repr(v)


def replace(cfg: Config, **changes) -> Config:
    """dataclasses.replace at the top level (convenience)."""
    return dataclasses.replace(cfg, **changes)


def describe(cls=Config, prefix: str = "") -> list[tuple[str, str, str, str]]:
    """(key, unit, allowed, meaning) for every parameter: the reference table of the docs."""
    rows = []
    hints = get_type_hints(cls)
    for f in fields(cls):
        typ = hints[f.name]
        if is_dataclass(typ):
            rows += describe(typ, prefix + f.name + ".")
        else:
            ft = _field_type(typ)
            rows.append((prefix + f.name, f.metadata.get("unit", ""),
                         _allowed(f.metadata) if ft in (int, float) else
                         _range(ft, f.metadata), f.metadata.get("doc", "")))
    return rows
