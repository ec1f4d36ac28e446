"""The remembered numba types of kernel arguments (hydrocascade._jit.argument_type) are
numba's own: for every kind of value a record holds, after values of other types were
remembered under nearby keys, and for the records of a real run."""

from __future__ import annotations

from typing import NamedTuple

import numpy as np
import pytest

from hydrocascade import _jit

pytestmark = pytest.mark.skipif(not _jit.jit_enabled(), reason="numba types only when compiled")


class Inner(NamedTuple):
    a: np.ndarray
    n: int


class Outer(NamedTuple):
    inner: Inner
    x: float
    flag: bool
    b: np.ndarray


class OtherOuter(NamedTuple):  # the same fields, another class: another numba type
    inner: Inner
    x: float
    flag: bool
    b: np.ndarray


def _unaligned() -> np.ndarray:
    raw = np.zeros(8 * 4 + 1, dtype=np.uint8)
    return raw[1:].view(np.float64)


def _readonly() -> np.ndarray:
    a = np.zeros(3)
    a.flags.writeable = False
    return a


VALUES = {
    "float": 1.5,
    "bool": True,
    "int": 3,
    "int beyond int64": 1 << 63,
    "negative int": -(1 << 62),
    "numpy float32": np.float32(1.0),
    "numpy int8": np.int8(1),
    "C array": np.zeros(3),
    "int32 array": np.zeros(3, dtype=np.int32),
    "big-endian array": np.zeros(3, dtype=">f8"),
    "2-d C array": np.zeros((2, 3)),
    "2-d F array": np.asfortranarray(np.zeros((2, 3))),
    "strided array": np.zeros(6)[::2],
    "2-d strided": np.zeros((4, 6))[:, ::2],
    "0-d array": np.zeros(()),
    "read-only array": _readonly(),
    "unaligned array": _unaligned(),
    "tuple": (np.zeros(2), 1.0, 2),
    "empty tuple": (),
    "named tuple": Outer(Inner(np.zeros(2), 1), 0.5, False, np.zeros((2, 2))),
    "other named tuple": OtherOuter(Inner(np.zeros(2), 1), 0.5, False, np.zeros((2, 2))),
    "named tuple, F array inside": Outer(Inner(np.asfortranarray(np.zeros((2, 2))), 1), 0.5,
                                         False, np.zeros((2, 2))),
    "named tuple, float32 inside": Outer(Inner(np.zeros(2, dtype=np.float32), 1), 0.5, False,
                                         np.zeros((2, 2))),
    "None": None,
    "a dict (not typed as an argument)": {"a": 1.0},
    "a tuple holding a dict": (np.zeros(1), {"a": 1.0}),
}


@pytest.fixture
def fn():
    import numba

    @numba.njit
    def kernel(x):
        return 0

    return kernel


def test_every_kind_of_value_gets_numbas_own_type(fn):
    _jit._TYPES.clear()
    for _ in range(2):  # typed afresh, then remembered
        for name, value in VALUES.items():
            assert _jit.argument_type(fn, value) == fn.typeof_pyval(value), name


def test_values_that_differ_in_one_property_are_never_confused(fn):
    """Remembered in any order, two values share a type exactly when numba types them
    alike (a key coarser than numba's would hand one value the other's type)."""
    names = list(VALUES)
    for order in (names, names[::-1]):
        _jit._TYPES.clear()
        got = {n: _jit.argument_type(fn, VALUES[n]) for n in order}
        for a in names:
            for b in names:
                same = fn.typeof_pyval(VALUES[a]) == fn.typeof_pyval(VALUES[b])
                assert (got[a] == got[b]) == same, (a, b)


def test_a_full_memo_starts_again(fn, monkeypatch):
    monkeypatch.setattr(_jit, "_TYPES_MAX", 3)
    _jit._TYPES.clear()
    for i in range(1, 8):
        value = np.zeros((1,) * i)
        assert _jit.argument_type(fn, value) == fn.typeof_pyval(value)
        assert len(_jit._TYPES) <= 3


def test_the_records_of_a_run(fn):
    from hydrocascade.config import load_config
    from hydrocascade.sim import Simulation

    _jit._TYPES.clear()
    for _ in range(2):
        sim = Simulation(load_config(None))
        c = sim.loaded.compiled
        for value in (c.record, sim.actuators.record):
            assert _jit.argument_type(c.update, value) == c.update.typeof_pyval(value)
