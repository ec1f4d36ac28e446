"""Every log field, declared once: topic, name, unit, shape, meaning and where its value
comes from.

A run's field table (:class:`FieldTable`, :func:`fields_for`) is the fixed fields
(:data:`FIXED_FIELDS`: the arm, the cylinders and what the controller measured) plus the
telemetry its controller declares (:class:`TelemetryField`), which go into
``/controller/state`` before the measured values. From a run's table follow the columns
of the compiled loop's log rows (:meth:`FieldTable.layout`), the MCAP JSON schemas, the
rerun series, ``load_run`` and the field tables of docs/logs.md. A new fixed field is a
row of :data:`FIXED_FIELDS` and the line of :func:`hydrocascade._loop.write_row` that
fills it (``row[col[Col.NAME] + i]``); a new field of a controller is one entry of its
``telemetry_fields`` (the paper's cascade: :data:`CASCADE_TELEMETRY`) and the line of its
kernel that writes the value.

Shapes: ``joint`` (one value per joint), ``cylinder`` (one per cylinder), ``scalar``.
Values are the state at the row's time t; the friction force is the one the physics step
from t applies (with the second-order coupling its mean over [t - dt, t + dt] weighted as
MuJoCo's step needs it, docs/timestep.md) and the opening its mean over [t, t + dt]; a
controller's telemetry is what it computed at its last sample (or, for fields its probe
fills, at the row's time).
"""

from __future__ import annotations

import re
from collections.abc import Sequence
from enum import IntEnum
from typing import NamedTuple


class LogField(NamedTuple):
    topic: str
    name: str
    unit: str
    shape: str  # "joint", "cylinder" or "scalar"
    meaning: str
    source: str  # where the loop takes the value from


J, C, S = "joint", "cylinder", "scalar"
FIXED_FIELDS: tuple[LogField, ...] = (
    LogField("/arm/state", "q", "rad", J, "joint angles (true plant state)", "MuJoCo qpos"),
    LogField("/arm/state", "qdot", "rad/s", J, "joint velocities (true plant state)",
             "MuJoCo qvel"),
    LogField("/arm/state", "q_desired", "rad", J, "reference joint angles q_d (Eq. 22)",
             "the controller's reference at its last sample"),
    LogField("/arm/state", "qdot_desired", "rad/s", J, "reference joint velocities",
             "the controller's reference"),
    LogField("/arm/state", "qddot_desired", "rad/s^2", J, "reference joint accelerations",
             "the controller's reference"),
    LogField("/arm/state", "q_error", "rad", J, "tracking error q - q_d (Eq. 15)",
             "q - q_desired"),
    LogField("/arm/state", "qdot_error", "rad/s", J, "velocity error qdot - qdot_d",
             "qdot - qdot_desired"),
    LogField("/arm/state", "s0", "rad/s", J,
             "velocity tracking measure s0 = qdot - qdot_r (Eq. 17)",
             "qdot_error + lambda q_error"),
    LogField("/cylinder/state", "y", "m", C, "piston stroke position (0 = fully retracted)",
             "MuJoCo actuator_length - l_min"),
    LogField("/cylinder/state", "ydot", "m/s", C, "piston velocity (positive extends)",
             "MuJoCo actuator_velocity"),
    LogField("/cylinder/state", "p_a", "Pa", C, "cap-side chamber pressure (gauge)",
             "the plant's state"),
    LogField("/cylinder/state", "p_b", "Pa", C, "rod-side chamber pressure (gauge)",
             "the plant's state"),
    LogField("/cylinder/state", "f_hydraulic", "N", C,
             "hydraulic force f_H = A_a p_a - A_b p_b", "hydraulics.hydraulic_force"),
    LogField("/cylinder/state", "f_friction", "N", C,
             "true friction force f_f (the cylinder's friction model)", "the plant step"),
    LogField("/cylinder/state", "z", "m", C, "true bristle deflection", "the plant's state"),
    LogField("/cylinder/state", "valve_command", "V", C,
             "valve command u, held between controller samples", "the controller"),
    LogField("/cylinder/state", "spool", "V", C,
             "spool position u_s after the first-order lag", "the plant's state"),
    LogField("/cylinder/state", "opening", "1", C,
             "normalised valve opening x in [-1, 1] after the dead zone", "the plant step"),
    LogField("/controller/state", "measured_q", "rad", J,
             "joint angles as measured by the controller", "the sensors"),
    LogField("/controller/state", "measured_qdot", "rad/s", J,
             "joint velocities as measured by the controller", "the sensors"),
    LogField("/controller/state", "measured_p_a", "Pa", C,
             "cap-side pressures as measured by the controller", "the sensors"),
    LogField("/controller/state", "measured_p_b", "Pa", C,
             "rod-side pressures as measured by the controller", "the sensors"),
)

CONTROLLER_TOPIC = "/controller/state"


class TelemetryField(NamedTuple):
    """One value a controller reports at each sample, logged under ``/controller/state``:
    ``name`` (a Python identifier, unique among all log fields), ``unit`` (SI),
    ``shape`` (``"joint"``, ``"cylinder"`` or ``"scalar"``) and what it means."""

    name: str
    unit: str
    shape: str
    meaning: str = ""


#: the telemetry of the paper's cascade controller
#: (:attr:`hydrocascade.controller.CascadeController.telemetry_fields`)
CASCADE_TELEMETRY: tuple[TelemetryField, ...] = (
    TelemetryField("f_hydraulic_desired", "N", C, "desired hydraulic force f_Hd (Eq. 14)"),
    TelemetryField("f_friction_estimate", "N", C, "estimated friction force f_f hat (Eq. 11)"),
    TelemetryField("z_estimate", "m", C, "estimated bristle deflection z hat (Eq. 12)"),
    TelemetryField("lyapunov_V", "J (with unit weight on N^2)", S,
                   "Lyapunov function V (Eq. A11)"),
)

#: the stability monitor of the cascade (:mod:`hydrocascade.stability`, docs/stability.md):
#: V's parts, dV/dt, alpha, D-bar and the residual set of the paper's appendix A
MONITOR_TELEMETRY: tuple[TelemetryField, ...] = (
    TelemetryField("lyapunov_V_mechanical", "J", S,
                   "mechanical part of V: 1/2 s0'H s0 + 1/2 e'K_P1 e (Eq. A6)"),
    TelemetryField("lyapunov_V_observer", "J", S,
                   "observer part of V: 1/2 z~'Sigma0 K_obs^-1 z~, z~ = z - z hat (Eq. A6)"),
    TelemetryField("lyapunov_V_force", "J (with unit weight on N^2)", S,
                   "force part of V: 1/2 f~'f~, f~ = f_H - f_Hd (Eq. A9)"),
    TelemetryField("lyapunov_V_mechanical_scaled", "1", S,
                   "mechanical part over its value at the standing error the static friction "
                   "F_s causes against the mechanical law"),
    TelemetryField("lyapunov_V_observer_scaled", "1", S,
                   "observer part over its value at a bristle error of F_s / sigma0"),
    TelemetryField("lyapunov_V_force_scaled", "1", S,
                   "force part over its value at a force error of F_s: (f~ / F_s)^2"),
    TelemetryField("lyapunov_V_rate", "W", S,
                   "dV/dt: backward difference of V over the log interval (0 at the first row)"),
    TelemetryField("stability_alpha", "SI (mixed)", S,
                   "smallest eigenvalue alpha of N_2 (Eq. A15, A22) at the controller's sample"),
    TelemetryField("stability_D_bar", "SI (mixed)", S,
                   "norm of the disturbance vector D (Eq. A16) at the row's state"),
    TelemetryField("stability_rho_norm", "SI (mixed)", S,
                   "norm of the error state rho = [s0, e, z~, f~] (Eq. A12)"),
    TelemetryField("stability_residual_bound", "SI (rad as a bound on e)", S,
                   "residual-set radius D-bar / alpha (Eq. A26, Eq. 21), a bound on the norm "
                   "of e; -1 where alpha = 0 (no finite set)"),
)
CASCADE_TELEMETRY = CASCADE_TELEMETRY + MONITOR_TELEMETRY

#: the index of each field in :data:`CASCADE_TELEMETRY`: ``CascadeTel.lyapunov_V`` (where
#: the cascade's kernels find a field's values, :func:`hydrocascade.controller.tel_set`)
CascadeTel = IntEnum("CascadeTel", [(f.name, i) for i, f in enumerate(CASCADE_TELEMETRY)],
                     module=__name__)

_IDENT = re.compile(r"[A-Za-z_][A-Za-z0-9_]{0,63}")
_SHAPES = (J, C, S)


class FieldTable:
    """The log fields of one run: the fixed fields plus its controller's telemetry.

    ``fields`` (in topic order, the controller's fields before the measured values),
    ``topics`` (topic -> field -> "unit; meaning", the MCAP schemas' and rerun series'
    descriptions), ``telemetry`` (the controller's fields, in declared order),
    ``joint_fields`` and ``scalar_fields`` (names), ``by_name``.
    """

    def __init__(self, telemetry: Sequence[TelemetryField] = (),
                 source: str = "the controller's telemetry"):
        tel = tuple(telemetry)
        ctl = tuple(LogField(CONTROLLER_TOPIC, f.name, f.unit, f.shape, f.meaning, source)
                    for f in tel)
        fixed_ctl = [f for f in FIXED_FIELDS if f.topic == CONTROLLER_TOPIC]
        others = [f for f in FIXED_FIELDS if f.topic != CONTROLLER_TOPIC]
        self.fields: tuple[LogField, ...] = (*others, *ctl, *fixed_ctl)
        self.telemetry = tel
        self.topics: dict[str, dict[str, str]] = {}
        for f in self.fields:
            self.topics.setdefault(f.topic, {})[f.name] = f"{f.unit}; {f.meaning}"
        self.by_name = {f.name: f for f in self.fields}
        self.joint_fields = frozenset(f.name for f in self.fields if f.shape == J)
        self.scalar_fields = frozenset(f.name for f in self.fields if f.shape == S)

    def field_kind(self, name: str) -> str:
        """``"joint"``, ``"cylinder"`` or ``"scalar"``: what a field's values are indexed by."""
        return self.by_name[name].shape

    def width(self, name: str, n_joints: int, n_cylinders: int) -> int:
        """The number of columns a field takes in a log row."""
        shape = self.by_name[name].shape
        return 1 if shape == S else (n_joints if shape == J else n_cylinders)

    def telemetry_width(self, n_joints: int, n_cylinders: int) -> int:
        """The number of values of the controller's telemetry (its flat buffer)."""
        return sum(self.width(f.name, n_joints, n_cylinders) for f in self.telemetry)

    def layout(self, n_joints: int, n_cylinders: int):
        """The columns of a log row: ``(n_columns, start, col, tel_col)``.

        ``start``: field name -> its first column; ``col``: the first column of each fixed
        field, indexed by :data:`Col` (what :func:`hydrocascade._loop.write_row` uses);
        ``tel_col``: the first column of the controller's telemetry, whose fields follow one
        another in declared order (the loop copies the controller's telemetry buffer there).
        """
        import numpy as np

        start: dict[str, int] = {}
        n = 0
        for f in self.fields:
            start[f.name] = n
            n += self.width(f.name, n_joints, n_cylinders)
        col = np.array([start[f.name] for f in FIXED_FIELDS], dtype=np.int64)
        tel_col = start[self.telemetry[0].name] if self.telemetry else 0
        return n, start, col, tel_col

    def __eq__(self, other) -> bool:
        return isinstance(other, FieldTable) and self.fields == other.fields

    def __hash__(self) -> int:
        return hash(self.fields)

    def __repr__(self) -> str:
        names = [f.name for f in self.telemetry]
        return f"FieldTable({len(self.fields)} fields, telemetry {names})"


def check_telemetry(telemetry, owner: str) -> tuple[TelemetryField, ...]:
    """The declared telemetry of ``owner`` (a controller's name) as TelemetryFields, checked:
    a sequence of (name, unit, shape[, meaning]) with identifier names unique among all log
    fields and a known shape. Raises ValueError naming the owner, the field and what is
    allowed."""
    if telemetry is None:
        return ()
    if isinstance(telemetry, (str, bytes)) or not hasattr(telemetry, "__iter__"):
        raise ValueError(f"{owner}: telemetry_fields = {telemetry!r}: expected a sequence of "
                         "TelemetryField(name, unit, shape, meaning)")
    out = []
    seen = {f.name for f in FIXED_FIELDS}
    for i, f in enumerate(telemetry):
        if not isinstance(f, TelemetryField):
            if not isinstance(f, (tuple, list)) or not 3 <= len(f) <= 4:
                raise ValueError(f"{owner}: telemetry field {i} = {f!r}: expected "
                                 "TelemetryField(name, unit, shape, meaning)")
            f = TelemetryField(*f)
        if not isinstance(f.name, str) or not _IDENT.fullmatch(f.name):
            raise ValueError(f"{owner}: telemetry field {i} name = {f.name!r}: expected a "
                             "Python identifier of at most 64 characters")
        if f.name in seen:
            what = "a fixed log field" if f.name in {g.name for g in FIXED_FIELDS} else \
                "declared twice"
            raise ValueError(f"{owner}: telemetry field {f.name!r} is {what} (field names "
                             "are unique across the log's topics)")
        if f.shape not in _SHAPES:
            raise ValueError(f"{owner}: telemetry field {f.name!r} shape = {f.shape!r}: one of "
                             f"{', '.join(repr(s) for s in _SHAPES)}")
        if not isinstance(f.unit, str) or not isinstance(f.meaning, str):
            raise ValueError(f"{owner}: telemetry field {f.name!r}: unit and meaning must be "
                             f"strings, got {f.unit!r}, {f.meaning!r}")
        seen.add(f.name)
        out.append(f)
    return tuple(out)


def fields_for(telemetry: Sequence[TelemetryField] = (),
               source: str = "the controller's telemetry") -> FieldTable:
    """The field table of a run whose controller declares ``telemetry`` (checked)."""
    return FieldTable(check_telemetry(telemetry, source), source)


#: the table of a run of the paper's cascade controller (the default run); the views below
#: are its fields (code that knows its run uses the run's own table)
DEFAULT_TABLE = FieldTable(CASCADE_TELEMETRY, "the controller's telemetry")
FIELDS: tuple[LogField, ...] = DEFAULT_TABLE.fields
#: topic -> field -> "unit; meaning" (the MCAP schemas' and rerun series' descriptions)
TOPICS: dict[str, dict[str, str]] = DEFAULT_TABLE.topics
JOINT_FIELDS = DEFAULT_TABLE.joint_fields
SCALAR_FIELDS = DEFAULT_TABLE.scalar_fields
BY_NAME = DEFAULT_TABLE.by_name
if len({f.name for f in FIXED_FIELDS}) != len(FIXED_FIELDS):  # pragma: no cover
    raise RuntimeError("log field names must be unique across topics")

#: the index of each fixed field in :data:`FIXED_FIELDS`: ``Col.p_a`` (the compiled loop's
#: columns, through :meth:`FieldTable.layout`)
Col = IntEnum("Col", [(f.name, i) for i, f in enumerate(FIXED_FIELDS)], module=__name__)


def field_kind(name: str) -> str:
    """``"joint"``, ``"cylinder"`` or ``"scalar"``: what a field of the default table is
    indexed by."""
    return BY_NAME[name].shape


def width(name: str, n_joints: int, n_cylinders: int) -> int:
    """The number of columns a field of the default table takes in a log row."""
    return DEFAULT_TABLE.width(name, n_joints, n_cylinders)
