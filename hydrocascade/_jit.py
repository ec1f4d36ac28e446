"""One switch for compiled kernels.

Physics and observer kernels are written once, as plain Python over floats
and numpy arrays, and compiled with numba (``cache=True``) when it is
importable. ``NUMBA_DISABLE_JIT=1`` runs the very same source as plain
Python, which is how the tests compare the two forms.
"""

from __future__ import annotations

try:  # pragma: no cover - exercised implicitly
    from numba import njit as _njit

    HAVE_NUMBA = True
except ImportError:  # pragma: no cover
    HAVE_NUMBA = False


def jit(fn):
    """Compile ``fn`` in nopython mode with an on-disk cache (identity without numba)."""
    if not HAVE_NUMBA:
        return fn
    return _njit(cache=True, nogil=True, fastmath=False)(fn)
