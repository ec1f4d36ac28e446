"""Controllers: the API (:mod:`.api`), the built-in kinds and the loader of ``controller.kind``.

``controller.kind`` names the controller of a run:

* a built-in name (:data:`BUILTIN`): the paper's ``cascade``, the baselines, ``open_loop``;
* ``package.module:Class``: a class importable from the Python path;
* ``path/to/file.py:Class``: a class in a Python file (a relative path is taken relative to
  the configuration file that names it, else to the working directory).

Built-in controllers are loaded exactly as user controllers are (each built-in name is a
``module:Class`` of this package). :func:`build_controller` constructs one for a run with
its :class:`~.api.Context`, checks what it declares (telemetry, parameters, compiled form)
and reports every problem as a :class:`~hydrocascade.config.ConfigError` naming the
controller (exit status 2). docs/controllers.md describes the API and the baselines.
"""

from __future__ import annotations

import dataclasses
import difflib
import hashlib
import importlib
import importlib.util
import os
import sys
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from ..config import ConfigError
from ..config import _p as param  # a field of a controller's Params: param(default, unit, ...)
from ..logfields import FieldTable, TelemetryField, check_telemetry
from .api import (
    Compiled,
    CompiledController,
    Context,
    Measurement,
    TelemetryBuffer,
    Truth,
    command_limits,
    hot_kernel,
    kernel,
)

__all__ = ["BUILTIN", "Context", "Measurement", "Truth", "TelemetryField", "TelemetryBuffer",
           "Compiled", "CompiledController", "kernel", "hot_kernel", "command_limits",
           "LoadedController", "build_controller", "load_class", "resolve_kind",
           "resolve_params", "describe_kind", "param"]

#: the built-in controllers: name -> ``module:Class`` (docs/controllers.md)
BUILTIN: dict[str, str] = {
    "cascade": "hydrocascade.controller:CascadeController",
    "cascade_static": "hydrocascade.controllers.cascade_variants:StaticFrictionCascade",
    "cascade_lischinsky": "hydrocascade.controllers.cascade_variants:LischinskyCascade",
    "cascade_adaptive": "hydrocascade.controllers.cascade_variants:AdaptiveFrictionCascade",
    "pid": "hydrocascade.controllers.pid:JointPID",
    "backstepping": "hydrocascade.controllers.backstepping:Backstepping",
    "open_loop": "hydrocascade.controller:OpenLoopController",
}

_USER_PREFIX = "hydrocascade_user_"


def _is_file_kind(target: str) -> bool:
    return target.endswith(".py") or "/" in target or "\\" in target


def _split(kind: str) -> tuple[str, str]:
    """(module or file, class name) of a ``X:Class`` kind (ConfigError when malformed)."""
    if not isinstance(kind, str) or not kind.strip():
        raise ConfigError(f"controller.kind = {kind!r}: expected a built-in controller's name "
                          f"({', '.join(BUILTIN)}), 'package.module:Class' or "
                          "'path/to/file.py:Class'")
    if ":" not in kind or kind.startswith(":") or kind.endswith(":"):
        guess = difflib.get_close_matches(kind, list(BUILTIN), n=1, cutoff=0.5)
        hint = f"; did you mean {guess[0]!r}?" if guess else ""
        raise ConfigError(f"controller.kind = {kind!r}: unknown controller{hint} (built-in: "
                          f"{', '.join(BUILTIN)}; or 'package.module:Class', or "
                          "'path/to/file.py:Class' for a class in a file)")
    target, _, cls = kind.rpartition(":")
    if len(target) == 1 and target.isalpha():  # a Windows drive letter, no class given
        raise ConfigError(f"controller.kind = {kind!r}: expected 'path/to/file.py:Class'")
    return target, cls


def resolve_kind(kind: str, base_dir: Path | None = None) -> str:
    """``controller.kind`` with a relative file path made absolute: relative to
    ``base_dir`` (the configuration file's folder) if the file is there, else to the
    working directory. Other kinds are returned unchanged."""
    if not isinstance(kind, str) or kind in BUILTIN or ":" not in kind:
        return kind
    target, cls = kind.rsplit(":", 1)
    if not _is_file_kind(target) or Path(target).is_absolute():
        return kind
    if base_dir is not None and (base_dir / target).is_file():
        return f"{(base_dir / target).resolve()}:{cls}"
    if Path(target).is_file():
        return f"{Path(target).resolve()}:{cls}"
    return kind


def _load_file_module(path: Path, kind: str):
    """The module of a controller file, loaded once per process (again if the file changed),
    under a name stable across processes (numba's cache and pickling need one)."""
    try:
        data = path.read_bytes()
    except OSError as e:
        raise ConfigError(f"controller.kind = {kind!r}: cannot read {path} ({e.strerror or e})"
                          ) from None
    digest = hashlib.sha256(str(path.resolve()).encode()).hexdigest()[:10]
    stem = "".join(c if c.isalnum() else "_" for c in path.stem)
    name = f"{_USER_PREFIX}{stem}_{digest}"
    content = hashlib.sha256(data).hexdigest()
    mod = sys.modules.get(name)
    if mod is not None and getattr(mod, "__hydrocascade_content__", None) == content:
        return mod
    spec = importlib.util.spec_from_file_location(name, path)
    if spec is None or spec.loader is None:  # pragma: no cover - not a Python file
        raise ConfigError(f"controller.kind = {kind!r}: {path} is not a Python module")
    mod = importlib.util.module_from_spec(spec)
    mod.__hydrocascade_content__ = content
    sys.modules[name] = mod
    try:
        spec.loader.exec_module(mod)
    except BaseException as e:
        sys.modules.pop(name, None)
        if isinstance(e, KeyboardInterrupt):
            raise
        raise ConfigError(f"controller.kind = {kind!r}: {path} could not be loaded "
                          f"({type(e).__name__}: {e})") from None
    return mod


def load_class(kind: str) -> type:
    """The controller class ``controller.kind`` names (ConfigError naming it otherwise)."""
    ref = BUILTIN.get(kind, kind)
    target, cls_name = _split(ref)
    if _is_file_kind(target):
        path = Path(target)
        if not path.is_file():
            raise ConfigError(f"controller.kind = {kind!r}: no such file {path} (a relative "
                              "path is taken relative to the configuration file, else to the "
                              f"working directory {os.getcwd()})")
        mod = _load_file_module(path, kind)
    else:
        try:
            mod = importlib.import_module(target)
        except ModuleNotFoundError as e:
            raise ConfigError(f"controller.kind = {kind!r}: cannot import module {target!r} "
                              f"({e}); for a file write 'path/to/file.py:{cls_name}'") from None
        except Exception as e:  # noqa: BLE001 - the user's module failed to import
            raise ConfigError(f"controller.kind = {kind!r}: importing {target!r} failed "
                              f"({type(e).__name__}: {e})") from None
    cls = getattr(mod, cls_name, None)
    if cls is None:
        classes = sorted(n for n, v in vars(mod).items()
                         if isinstance(v, type) and getattr(v, "__module__", "") == mod.__name__)
        guess = difflib.get_close_matches(cls_name, classes, n=1, cutoff=0.5)
        hint = f"; did you mean {guess[0]!r}?" if guess else ""
        where = target
        raise ConfigError(f"controller.kind = {kind!r}: {where} has no class {cls_name!r}{hint}"
                          f" (classes defined there: {', '.join(classes) or 'none'})")
    if not isinstance(cls, type):
        raise ConfigError(f"controller.kind = {kind!r}: {cls_name!r} is a "
                          f"{type(cls).__name__}, not a class")
    if not callable(getattr(cls, "update", None)):
        raise ConfigError(f"controller.kind = {kind!r}: class {cls_name} has no update(t, meas) "
                          "method (a controller returns its valve commands from update; "
                          "docs/controllers.md)")
    if not callable(getattr(cls, "reset", None)):
        raise ConfigError(f"controller.kind = {kind!r}: class {cls_name} has no reset(t, meas) "
                          "method (it may do nothing: def reset(self, t, meas): pass)")
    return cls


def describe_kind(kind: str) -> str:
    """How a controller is named in messages: ``'pid'``, ``'my_ctrl.py:MyController'``."""
    if kind in BUILTIN or ":" not in kind:
        return repr(kind)
    target, cls = kind.rsplit(":", 1)
    return repr(f"{Path(target).name}:{cls}" if _is_file_kind(target) else kind)


def resolve_params(kind: str, params: dict) -> dict:
    """``[controller.params]`` checked against the class's ``Params`` dataclass (if it
    declares one) and completed with its defaults; the table as given otherwise."""
    cls = load_class(kind)
    schema = getattr(cls, "Params", None)
    if schema is None:
        return dict(params)
    if not dataclasses.is_dataclass(schema):
        raise ConfigError(f"controller.kind = {kind!r}: {cls.__name__}.Params must be a "
                          "dataclass of the controller's parameters")
    from ..config import _build, to_dict

    return to_dict(_build(schema, dict(params), "controller.params."))


def params_object(kind: str, params: dict):
    """``ctx.params``: the class's ``Params`` instance, or the table."""
    cls = load_class(kind)
    schema = getattr(cls, "Params", None)
    if schema is None:
        return dict(params)
    from ..config import _build

    return _build(schema, dict(params), "controller.params.")


@dataclass
class LoadedController:
    """A run's controller and what the loop needs of it: ``controller`` (the instance),
    ``context``, ``name`` (as messages show it), ``table`` (the run's log fields),
    ``telemetry`` (its buffer), ``compiled`` (its checked compiled form, or None)."""

    controller: Any
    context: Context
    name: str
    table: FieldTable
    telemetry: TelemetryBuffer
    compiled: Compiled | None


def build_controller(cfg, trajectory, arm) -> LoadedController:
    """Construct the controller of ``cfg`` for the plant ``arm`` (ConfigError naming the
    controller for anything that cannot work: exit status 2)."""
    kind = cfg.controller.kind
    name = describe_kind(kind)
    cls = load_class(kind)
    try:
        fields = check_telemetry(getattr(cls, "telemetry_fields", ()), f"controller {name}")
    except ValueError as e:
        raise ConfigError(str(e)) from None
    nj, nc = arm.n_joints, arm.n_cylinders
    tel = TelemetryBuffer(fields, nj, nc)
    ctx = Context(kind=kind, config=cfg, joint_names=tuple(arm.joint_names),
                  cylinder_names=tuple(arm.cylinder_names), period=1.0 / cfg.controller.rate,
                  reference=trajectory, params=params_object(kind, cfg.controller.params),
                  telemetry=tel)
    try:
        ctrl = cls(ctx)
    except ConfigError as e:
        raise ConfigError(f"controller {name}: {e}") from None
    except Exception as e:  # noqa: BLE001 - the controller's own code refused or failed
        raise ConfigError(f"controller {name} could not be constructed: "
                          f"{type(e).__name__}: {e}") from None
    compiled = _check_compiled(ctrl, name, nj, nc)
    table = FieldTable(fields, f"controller {name}")
    return LoadedController(ctrl, ctx, name, table, tel, compiled)


def _check_compiled(ctrl, name: str, nj: int, nc: int) -> Compiled | None:
    """The controller's compiled form, checked and its kernels compiled for their argument
    types now (a type error is bad input, reported before the run starts)."""
    c = getattr(ctrl, "compiled", None)
    if c is None:
        return None
    if not isinstance(c, Compiled):
        if isinstance(c, tuple) and 2 <= len(c) <= 4:
            c = Compiled(*c)
        else:
            raise ConfigError(f"controller {name}: compiled = {c!r}: expected "
                              "Compiled(update, record, probe=None)")
    from .._jit import argument_type, is_compiled_kernel, jit_enabled

    for what in ("update", "probe"):
        fn = getattr(c, what)
        if fn is None and what == "probe":
            continue
        if not callable(fn):
            raise ConfigError(f"controller {name}: compiled.{what} = {fn!r} is not a function")
        if jit_enabled() and not is_compiled_kernel(fn):
            raise ConfigError(f"controller {name}: compiled.{what} must be compiled with numba "
                              "(decorate it with @hydrocascade.controllers.kernel or "
                              "@numba.njit)")
    if c.probe is not None and c.probe_record is None:
        c = c._replace(probe_record=c.record)
    if not jit_enabled():
        return c
    import numba
    from numba.core.errors import NumbaError

    meas = Measurement(np.zeros(nj), np.zeros(nj), np.zeros(nc), np.zeros(nc), np.zeros(nc),
                       np.zeros(nc))
    truth = Truth(*(np.zeros(nj) for _ in range(2)), *(np.zeros(nc) for _ in range(8)))
    types = {}
    for what in ("record", "probe_record"):
        value = getattr(c, what)
        if value is None:
            continue
        ty = argument_type(c.update, value)
        if ty == numba.types.pyobject:  # what numba cannot type: say why
            try:
                numba.typeof(value)
                why = ""
            except ValueError as e:
                why = f" ({e})"
            raise ConfigError(f"controller {name}: compiled.{what} cannot be passed to a "
                              f"compiled kernel{why}; use a NamedTuple of numpy arrays and "
                              "numbers")
        types[what] = ty
    f64 = numba.float64
    sigs = [("update", (f64, argument_type(c.update, meas), types["record"],
                        argument_type(c.update, np.zeros(nc))))]
    if c.probe is not None:
        sigs.append(("probe", (f64, argument_type(c.probe, truth),
                               types.get("probe_record", types["record"]))))
    for what, sig in sigs:
        try:
            getattr(c, what).compile(sig)
        except NumbaError as e:
            # numba's two ways of saying that a function without reference counting made
            # an array
            if any(m in str(e) for m in ("NRT required but not enabled",
                                         "Only accept returning of array passed into")):
                raise ConfigError(f"controller {name}: compiled.{what} allocates an array, "
                                  "which a kernel compiled with @hot_kernel cannot do (no "
                                  "reference counting); decorate it with @kernel, or give "
                                  "it its work arrays in its record") from None
            msg = str(e).strip().splitlines()
            raise ConfigError(f"controller {name}: compiled.{what} does not compile for "
                              f"(t, {'meas, rec, u' if what == 'update' else 'truth, rec'}): "
                              f"{' '.join(msg[:6])}") from None
    return c
