"""MuJoCo's C functions called from compiled kernels, without the Python bindings in between.

The simulation loop and the controller run as numba kernels (``hydrocascade._loop``,
``hydrocascade.controller.cascade_update``); they advance MuJoCo by calling the same C
functions the bindings call (``mj_step1``, ``mj_step2``, ``mj_fwdPosition``, ...) on the
same ``mjModel*`` / ``mjData*`` (``MjModel._address``, ``MjData._address``). Arrays of
the ``MjData`` (``d.qpos``, ``d.actuator_length``, ...) are numpy views of MuJoCo's own
memory, so a kernel reads what ``mj_step1`` just computed and writes ``ctrl`` in place.

Function addresses are runtime arguments (the ``FNS`` table, an int64 array), never
constants baked into the compiled code, so the kernels stay cacheable on disk
(``cache=True``). With numba absent or ``NUMBA_DISABLE_JIT=1`` the very same kernels run
as plain Python and these helpers call through ``ctypes`` instead.

Helpers (``fn`` is ``FNS[...]``, ``m``/``d`` the struct addresses as integers):

* ``call_md(fn, m, d)``: ``void f(const mjModel*, mjData*)`` (mj_step1, mj_fwdPosition, ...);
* ``call_md_int_ptr(fn, m, d, flag, ptr)``: ``void f(m, d, int, mjtNum*)`` (mj_rne);
* ``call_md_ptr(fn, m, d, ptr)``: ``void f(m, d, mjtNum*)`` (mj_fullM);
* ``call_md_ptr_ptr_int(fn, m, d, x, y, n)``: ``void f(m, d, mjtNum*, const mjtNum*, int)``
  (mj_solveM).

MuJoCo's profiling timers (``MjData.timer``): the Python bindings install a timer callback
(``mjcb_time``) when they are imported, and every ``mj_step1`` / ``mj_step2`` then reads
the clock at the start and end of each of its internal timers: 34 reads a step of the
paper rig, 1.3 us of its 11 us loop step on the development machine. The timers measure;
they change no number of a run. ``HYDROCASCADE_MUJOCO_TIMERS=0`` in the environment turns
them off in the process (:func:`apply_timer_setting`, at this module's import): the
``hydrocascade`` command and the project's worker processes set it unless it is set, since
nothing in them reads ``MjData.timer``; ``1`` (or unset, in a program of one's own) leaves
them as the bindings have them.
"""

from __future__ import annotations

import ctypes
import glob
import os

import mujoco
import numpy as np

from ._jit import HAVE_NUMBA

__all__ = ["FNS", "F_STEP1", "F_STEP2", "F_FWDPOSITION", "F_FWDVELOCITY", "F_COMVEL", "F_RNE",
           "F_FULLM", "F_SOLVEM", "call_md", "call_md_int_ptr", "call_md_ptr",
           "call_md_ptr_ptr_int", "jit_enabled", "apply_timer_setting", "timers_on",
           "timers_off_unless_set"]

_NAMES = ("mj_step1", "mj_step2", "mj_fwdPosition", "mj_fwdVelocity", "mj_comVel", "mj_rne",
          "mj_fullM", "mj_step", "mj_kinematics", "mj_comPos", "mj_tendon", "mj_transmission",
          "mj_crb", "mj_makeM", "mj_solveM")
(F_STEP1, F_STEP2, F_FWDPOSITION, F_FWDVELOCITY, F_COMVEL, F_RNE, F_FULLM, F_STEP,
 F_KINEMATICS, F_COMPOS, F_TENDON, F_TRANSMISSION, F_CRB, F_MAKEM,
 F_SOLVEM) = range(len(_NAMES))


def _library() -> ctypes.CDLL:
    """The libmujoco the bindings loaded (same file, so the same loaded image)."""
    here = os.path.dirname(mujoco.__file__)
    found = sorted(glob.glob(os.path.join(here, "libmujoco.so*")) +
                   glob.glob(os.path.join(here, "libmujoco*.dylib")) +
                   glob.glob(os.path.join(here, "mujoco*.dll")))
    if not found:  # pragma: no cover - depends on the wheel layout
        raise ImportError(f"libmujoco not found next to {mujoco.__file__}")
    return ctypes.CDLL(found[0])


_LIB = _library()
#: addresses of the C functions, indexed by the F_* constants
FNS = np.array([ctypes.cast(getattr(_LIB, n), ctypes.c_void_p).value for n in _NAMES],
               dtype=np.int64)

#: MuJoCo's timer callback (``mjcb_time``, a global of libmujoco); NULL: no timers
_MJCB_TIME = ctypes.c_void_p.in_dll(_LIB, "mjcb_time")
#: the callback the bindings installed, to put back
_BINDINGS_TIMER = _MJCB_TIME.value
TIMERS_ENV = "HYDROCASCADE_MUJOCO_TIMERS"


def timers_on() -> bool:
    """Whether MuJoCo's profiling timers run in this process (``mjcb_time`` is set)."""
    return _MJCB_TIME.value is not None


def apply_timer_setting() -> bool:
    """MuJoCo's profiling timers as ``HYDROCASCADE_MUJOCO_TIMERS`` asks; whether they run.

    ``0``: off (``mjcb_time`` NULL: ``MjData.timer`` stays zero, each step reads no
    clock); ``1``: the bindings' callback; unset or empty: left as it is. Anything else
    is an error naming the variable. The callback is process-wide, so this is for
    processes that run nothing but simulations: the ``hydrocascade`` command and the
    workers of :mod:`hydrocascade.batch` and ``hydrocascade sweep``, which set the
    variable to 0 unless it is set.
    """
    value = os.environ.get(TIMERS_ENV, "").strip()
    if value == "0":
        _MJCB_TIME.value = None
    elif value == "1":
        if _MJCB_TIME.value is None:
            _MJCB_TIME.value = _BINDINGS_TIMER
    elif value:
        raise ValueError(f"{TIMERS_ENV}={value!r}: allowed 0 (MuJoCo's profiling timers "
                         "off), 1 (on) or unset (as the bindings have them)")
    return timers_on()


def timers_off_unless_set() -> bool:
    """As the ``hydrocascade`` command has them: ``HYDROCASCADE_MUJOCO_TIMERS`` set to 0
    unless it is set, then applied (:func:`apply_timer_setting`); whether they run."""
    os.environ.setdefault(TIMERS_ENV, "0")
    return apply_timer_setting()


apply_timer_setting()


def jit_enabled() -> bool:
    if not HAVE_NUMBA:
        return False
    from numba.core import config

    return not config.DISABLE_JIT


_VP = ctypes.c_void_p
_PY_MD = ctypes.CFUNCTYPE(None, _VP, _VP)
_PY_MDIP = ctypes.CFUNCTYPE(None, _VP, _VP, ctypes.c_int, _VP)
_PY_MDP = ctypes.CFUNCTYPE(None, _VP, _VP, _VP)
_PY_MDPPI = ctypes.CFUNCTYPE(None, _VP, _VP, _VP, _VP, ctypes.c_int)


def _py_call_md(fn, m, d):
    _PY_MD(int(fn))(int(m), int(d))


def _py_call_md_int_ptr(fn, m, d, flag, ptr):
    _PY_MDIP(int(fn))(int(m), int(d), int(flag), int(ptr))


def _py_call_md_ptr(fn, m, d, ptr):
    _PY_MDP(int(fn))(int(m), int(d), int(ptr))


def _py_call_md_ptr_ptr_int(fn, m, d, x, y, n):
    _PY_MDPPI(int(fn))(int(m), int(d), int(x), int(y), int(n))


if jit_enabled():
    from llvmlite import ir
    from numba import types
    from numba.extending import intrinsic

    def _ints(*tys) -> bool:
        return all(isinstance(t, types.Integer) for t in tys)

    def _as_i64(builder, context, ty, val):
        return context.cast(builder, val, ty, types.int64)

    @intrinsic
    def call_md(typingctx, fn, m, d):
        if not _ints(fn, m, d):
            return None
        sig = types.void(fn, m, d)

        def codegen(context, builder, signature, args):
            vp = ir.IntType(8).as_pointer()
            fnty = ir.FunctionType(ir.VoidType(), [vp, vp])
            a = [_as_i64(builder, context, t, v) for t, v in zip(signature.args, args, strict=True)]
            f = builder.inttoptr(a[0], fnty.as_pointer())
            builder.call(f, [builder.inttoptr(a[1], vp), builder.inttoptr(a[2], vp)])
            return context.get_dummy_value()

        return sig, codegen

    @intrinsic
    def call_md_int_ptr(typingctx, fn, m, d, flag, ptr):
        if not _ints(fn, m, d, flag, ptr):
            return None
        sig = types.void(fn, m, d, flag, ptr)

        def codegen(context, builder, signature, args):
            vp = ir.IntType(8).as_pointer()
            i32 = ir.IntType(32)
            fnty = ir.FunctionType(ir.VoidType(), [vp, vp, i32, vp])
            a = [_as_i64(builder, context, t, v) for t, v in zip(signature.args, args, strict=True)]
            f = builder.inttoptr(a[0], fnty.as_pointer())
            builder.call(f, [builder.inttoptr(a[1], vp), builder.inttoptr(a[2], vp),
                             builder.trunc(a[3], i32), builder.inttoptr(a[4], vp)])
            return context.get_dummy_value()

        return sig, codegen

    @intrinsic
    def call_md_ptr(typingctx, fn, m, d, ptr):
        if not _ints(fn, m, d, ptr):
            return None
        sig = types.void(fn, m, d, ptr)

        def codegen(context, builder, signature, args):
            vp = ir.IntType(8).as_pointer()
            fnty = ir.FunctionType(ir.VoidType(), [vp, vp, vp])
            a = [_as_i64(builder, context, t, v) for t, v in zip(signature.args, args, strict=True)]
            f = builder.inttoptr(a[0], fnty.as_pointer())
            builder.call(f, [builder.inttoptr(a[1], vp), builder.inttoptr(a[2], vp),
                             builder.inttoptr(a[3], vp)])
            return context.get_dummy_value()

        return sig, codegen

    @intrinsic
    def call_md_ptr_ptr_int(typingctx, fn, m, d, x, y, n):
        if not _ints(fn, m, d, x, y, n):
            return None
        sig = types.void(fn, m, d, x, y, n)

        def codegen(context, builder, signature, args):
            vp = ir.IntType(8).as_pointer()
            i32 = ir.IntType(32)
            fnty = ir.FunctionType(ir.VoidType(), [vp, vp, vp, vp, i32])
            a = [_as_i64(builder, context, t, v) for t, v in zip(signature.args, args, strict=True)]
            f = builder.inttoptr(a[0], fnty.as_pointer())
            builder.call(f, [builder.inttoptr(a[1], vp), builder.inttoptr(a[2], vp),
                             builder.inttoptr(a[3], vp), builder.inttoptr(a[4], vp),
                             builder.trunc(a[5], i32)])
            return context.get_dummy_value()

        return sig, codegen
else:
    call_md = _py_call_md
    call_md_int_ptr = _py_call_md_int_ptr
    call_md_ptr = _py_call_md_ptr
    call_md_ptr_ptr_int = _py_call_md_ptr_ptr_int
