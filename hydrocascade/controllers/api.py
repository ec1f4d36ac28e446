"""The controller API: what a controller is given, what it returns, what it may declare.

A controller is a class constructed with one argument, a :class:`Context`, with

    reset(t, meas) -> None           # called once, with the first measurement
    update(t, meas) -> u             # valve commands [V], one per cylinder

sampled at ``controller.rate`` with a zero-order hold on ``u`` (any rate up to the physics
rate). ``meas`` is a :class:`Measurement` (after the sensor models). The class may declare

* ``telemetry_fields``: a sequence of :class:`TelemetryField` (name, unit, shape, meaning),
  logged under ``/controller/state`` in ``run.mcap`` and ``run.rrd``; the controller writes
  the values into ``ctx.telemetry.<name>`` (numpy views the loop copies into each log row);
* ``Params``: a dataclass of its parameters (fields made with
  ``hydrocascade.controllers.param(default, unit, meaning, ge=..., ...)``), which
  ``[controller.params]`` is checked against (unknown keys, types, ranges) and completed
  with the defaults; without one ``ctx.params`` is the table as given;
* ``compiled``: a :class:`Compiled` (an instance attribute set in ``__init__``): a numba
  kernel ``update(t, meas, rec, u)`` and its record ``rec`` (a NamedTuple of arrays and
  numbers), which the compiled loop calls inline at each sample (no return to Python) while
  the sensors are ideal; and optionally ``probe(t, truth, rec)``, called at each log row
  with the plant's true state (:class:`Truth`) to fill telemetry that needs it (the
  cascade's Lyapunov function). :class:`CompiledController` gives such a class its
  ``update`` from the kernel, so both forms compute the same numbers.

docs/controllers.md walks through a controller in a file, its telemetry and its
compiled form.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any, NamedTuple

import numpy as np

from .._jit import Specialised, jit, jit_hot
from ..logfields import TelemetryField

__all__ = ["Context", "Measurement", "Truth", "TelemetryField", "TelemetryBuffer", "Compiled",
           "CompiledController", "kernel", "hot_kernel", "command_limits"]

#: decorator for a controller kernel (numba ``njit`` with an on-disk cache; plain Python
#: under ``NUMBA_DISABLE_JIT=1``). Any ``numba.njit`` function works as well.
kernel = jit
#: as :data:`kernel`, compiled without numba's reference counting: for a kernel that
#: allocates no array (no ``np.empty``, ``copy``, array arithmetic) and returns none, which
#: then only borrows the arrays of its records and skips two atomic operations per array
#: it reads from them at every call; numba refuses to compile one that allocates
hot_kernel = jit_hot


class Measurement(NamedTuple):
    """What the controller reads at a sample (SI), after the sensor models: joint angles
    ``q`` [rad or m] and velocities ``qdot`` (per joint); chamber pressures ``p_a``,
    ``p_b`` [Pa], piston positions ``y`` [m] (0 = retracted) and velocities ``ydot`` [m/s]
    (per cylinder; the sensor models act on q, qdot and the pressures, y and ydot are
    exact). The arrays are overwritten at the next sample: copy what you keep."""

    q: np.ndarray
    qdot: np.ndarray
    p_a: np.ndarray
    p_b: np.ndarray
    y: np.ndarray | None = None
    ydot: np.ndarray | None = None


class Truth(NamedTuple):
    """The plant's true state at a log row, for a compiled controller's ``probe`` (a
    simulation-only monitor: a real controller never sees it). Per joint: ``q``, ``qdot``;
    per cylinder: ``y``, ``ydot``, ``p_a``, ``p_b``, the bristle deflection ``z`` [m],
    (the velocities at the row's time, as ideal sensors measure them at a sample: with
    the second-order coupling not MuJoCo's ``qvel``, the mean over the step before),
    ``f_hydraulic`` = A_a p_a - A_b p_b and ``f_friction`` [N], and the friction model's
    bristle stiffness ``sigma0`` [N/m] (extension set)."""

    q: np.ndarray
    qdot: np.ndarray
    y: np.ndarray
    ydot: np.ndarray
    p_a: np.ndarray
    p_b: np.ndarray
    z: np.ndarray
    f_hydraulic: np.ndarray
    f_friction: np.ndarray
    sigma0: np.ndarray


class TelemetryBuffer:
    """The values of a controller's declared telemetry: one flat array (``buffer``, in
    declared order, what the loop copies into each log row) and a view of it per field,
    by name: ``tel.f_hat`` (n_cylinders,), ``tel.e`` (n_joints,), ``tel.V`` (1,).
    Write into the views (``tel.e[:] = ...``, ``tel.V[0] = ...``); never rebind them."""

    def __init__(self, fields: tuple[TelemetryField, ...], n_joints: int, n_cylinders: int):
        self.fields = tuple(fields)
        sizes = [1 if f.shape == "scalar" else (n_joints if f.shape == "joint" else n_cylinders)
                 for f in self.fields]
        self.buffer = np.zeros(sum(sizes))
        at = 0
        for f, n in zip(self.fields, sizes, strict=True):
            object.__setattr__(self, f.name, self.buffer[at:at + n])
            at += n

    def __setattr__(self, name, value):
        if any(f.name == name for f in getattr(self, "fields", ())):
            raise AttributeError(f"telemetry field {name!r}: write into the view "
                                 f"(tel.{name}[:] = ...), do not replace it")
        object.__setattr__(self, name, value)

    def names(self) -> list[str]:
        return [f.name for f in self.fields]


class Compiled(NamedTuple):
    """A controller's compiled form: ``update(t, meas, rec, u)`` writes the valve commands
    into ``u`` (float64, one per cylinder) from the :class:`Measurement` ``meas`` and the
    controller's record ``rec`` (a NamedTuple of numpy arrays and numbers: parameters,
    state, work arrays and telemetry views, all updated in place); ``probe(t, truth,
    prec)`` (optional) fills telemetry from the plant's :class:`Truth` at each log row,
    with ``prec`` = ``probe_record`` (default: ``record``). Both kernels must be compiled
    (``@hydrocascade.controllers.kernel`` or ``numba.njit``) and allocate nothing. Every
    array of a record is passed at each call: give the probe only what it reads."""

    update: Callable
    record: Any
    probe: Callable | None = None
    probe_record: Any = None


class CompiledController:
    """Base class of a controller with a compiled form: set ``self.compiled`` in
    ``__init__``; :meth:`update` then calls the kernel (the same numbers from Python, for
    the sensor models, as inline in the loop). Override :meth:`reset` to reset the state
    arrays of the record."""

    compiled: Compiled
    n_cylinders: int

    def reset(self, t: float, meas: Measurement) -> None:
        pass

    def update(self, t: float, meas: Measurement) -> np.ndarray:
        c = self.compiled
        u = self.__dict__.get("_u_out")
        m = self.__dict__.get("_meas_rec")
        if u is None:
            n = len(meas.p_a)
            u = self._u_out = np.zeros(n)
            m = self._meas_rec = Measurement(np.zeros(len(meas.q)), np.zeros(len(meas.q)),
                                             np.zeros(n), np.zeros(n), np.zeros(n),
                                             np.zeros(n))
        for dst, src in zip(m, meas, strict=True):
            if src is not None:
                dst[:] = src
        kernel = self.__dict__.get("_kernel")
        if kernel is None or kernel[0] is not c:  # through its entry point
            kernel = self._kernel = (c, Specialised(c.update))
        kernel[1](float(t), m, c.record, u)
        return u


@dataclass
class Context:
    """What a controller is constructed from.

    ``kind``: ``controller.kind`` as configured (names the controller in messages);
    ``config``: the run's configuration; ``joint_names``, ``cylinder_names`` (model order:
    the order of q and of u); ``period`` [s] = 1 / ``rate`` [Hz], the sample period;
    ``reference``: the task's :class:`~hydrocascade.trajectory.Reference`
    (``reference.evaluate(t)`` -> (4, n_joints) rows q_d, qdot_d, qddot_d, qdddot_d;
    ``reference.kernel_params()`` for :func:`hydrocascade.trajectory.reference_at_kernel`
    in a kernel); ``params``: ``[controller.params]`` (the ``Params`` dataclass if the class
    declares one, else the table); ``telemetry``: the :class:`TelemetryBuffer` of its
    declared fields. The controller's own model of the plant (what it believes, with
    ``controller.model_error`` applied): :attr:`model_config`, :meth:`model` (its own MuJoCo
    model), :meth:`actuator_tables`, :attr:`command_limit`.
    """

    kind: str
    config: Any
    joint_names: tuple[str, ...]
    cylinder_names: tuple[str, ...]
    period: float
    reference: Any
    params: Any
    telemetry: TelemetryBuffer
    _model_config: Any = field(default=None, repr=False)

    @property
    def n_joints(self) -> int:
        return len(self.joint_names)

    @property
    def n_cylinders(self) -> int:
        return len(self.cylinder_names)

    @property
    def rate(self) -> float:
        return 1.0 / self.period

    @property
    def model_config(self):
        """The configuration the controller believes: the plant with
        ``controller.model_error`` applied (:func:`hydrocascade.config.controller_model_config`)."""
        if self._model_config is None:
            from ..config import controller_model_config

            self._model_config = controller_model_config(self.config)
        return self._model_config

    def model(self):
        """A new MuJoCo model of the arm as the controller believes it
        (:class:`hydrocascade.model.ArmModel`; :class:`hydrocascade.model.Dynamics` on it
        gives H, C, G, J-bar, y at a state)."""
        from ..model import build_model

        return build_model(self.model_config)

    def actuator_tables(self):
        """The controller's model of the actuators, one row per cylinder:
        ``(cyl, fric, pdep, fmode)`` as :mod:`hydrocascade.actuators` tabulates them
        (areas, volumes, valve, dead zone ...; friction sets; pressure dependence; the
        friction model of each cylinder)."""
        from ..actuators import cylinder_table, friction_modes, friction_table, pressure_table

        b, names = self.model_config, list(self.cylinder_names)
        return (cylinder_table(b, names), friction_table(b, names), pressure_table(b),
                friction_modes(b, names))

    @property
    def command_limit(self) -> np.ndarray:
        """The valve command limit of each cylinder [V]."""
        return command_limits(self.model_config, self.cylinder_names)


def command_limits(cfg, cylinder_names) -> np.ndarray:
    """``valve.command_limit`` of each cylinder [V] (its own table or the rig's)."""
    from ..config import cylinder_sections

    return np.array([cylinder_sections(cfg, c)[1].command_limit for c in cylinder_names])


@jit_hot
def finite_commands(u) -> bool:
    """Whether every valve command is a finite number."""
    for i in range(u.shape[0]):
        if not math.isfinite(u[i]):
            return False
    return True
