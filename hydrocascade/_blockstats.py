"""Compiled checks and counts over a block of log rows, and the valve flows of a run's log.

:func:`block_check` is what :meth:`hydrocascade.sim.Simulation.run` does with every block
of log rows before it hands it on, in one call instead of some forty numpy calls: the
envelope checks of :func:`hydrocascade.sim._check_envelope` (every value finite, the
clock going forward, the chamber pressures within the limit, arrivals at an end stop no
faster than the limit, no overtravel) and the event counts (cavitation, end stop, valve
saturation). It decides only whether the block is clean: for a clean block it updates
the envelope's state and the counts exactly as the Python checks would (comparisons,
counts and maxima, no arithmetic that rounds differently); for any other block it
changes nothing and says so, and the Python checks run on that block to stop the run
with their message. :func:`supply_flows` is the flow loop of
:func:`hydrocascade.analysis.activity_stats`.

Nothing here allocates; with ``NUMBA_DISABLE_JIT=1`` the same code runs as Python.
"""

from __future__ import annotations

import math

from ._jit import jit
from .hydraulics import orifice_flow
from .logfields import Col

#: :func:`block_check`'s verdicts: the block is clean (state and counts updated), or it
#: is not (nothing changed; the Python checks say how)
CLEAN, NOT_CLEAN = 0, 1
#: the slots of the envelope's integer state and of the counts
S_LAST_NS, S_HAS_PREV, S_CONTACTS = 0, 1, 2
N_CAVITATION, N_END_STOP, N_SATURATION = 0, 1, 2


@jit
def block_check(data, time_ns, rows, col, p_max, impact_speed, overtravel, stroke,
                p_min, stroke_events, u_max, state, max_speed, prev_c, prev_v, counts):
    """Check the first ``rows`` rows of a block (``data``: the rows, ``col``: the first
    column of each fixed field, :data:`hydrocascade.logfields.Col`; ``time_ns``: their
    times). Returns :data:`CLEAN` or :data:`NOT_CLEAN`.

    The envelope: ``p_max`` [Pa], ``impact_speed`` [m/s], ``overtravel`` [m], ``stroke``
    [m] per cylinder; its state: ``state`` (int64: last time [ns], whether ``prev_c`` and
    ``prev_v`` hold the previous block's last row, end-stop contacts), ``max_speed``
    (float64[1]: the fastest arrival so far), ``prev_c`` (at a stop) and ``prev_v``
    (dy/dt) of the last row checked. The counts (int64[3], added to when clean):
    cavitation (a chamber pressure <= ``p_min`` + 1 Pa), end stop (y <= 0 or y >=
    ``stroke_events``), saturation (|u| >= ``u_max`` - 1e-12), per row and cylinder.
    """
    if rows == 0:
        return CLEAN
    ncol = data.shape[1]
    for r in range(rows):
        for c in range(ncol):
            if not math.isfinite(data[r, c]):
                return NOT_CLEAN
    if time_ns[0] <= state[S_LAST_NS]:
        return NOT_CLEAN
    for r in range(1, rows):
        if time_ns[r] - time_ns[r - 1] <= 0:
            return NOT_CLEAN
    nc = stroke.shape[0]
    ca, cb, cy, cv, cu = col[Col.p_a], col[Col.p_b], col[Col.y], col[Col.ydot], \
        col[Col.valve_command]
    for r in range(rows):
        for i in range(nc):
            if abs(data[r, ca + i]) > p_max or abs(data[r, cb + i]) > p_max:
                return NOT_CLEAN
    has_prev = state[S_HAS_PREV] != 0
    arrivals = 0
    fastest = max_speed[0]
    for i in range(nc):
        for r in range(rows):
            y = data[r, cy + i]
            v = data[r, cv + i]
            at = y <= 0.0 or y >= stroke[i]
            if r == 0:
                before_c = prev_c[i] != 0 if has_prev else False
                before_v = prev_v[i] if has_prev else v
            else:
                yb = data[r - 1, cy + i]
                before_c = yb <= 0.0 or yb >= stroke[i]
                before_v = data[r - 1, cv + i]
            if at and not before_c:
                toward = -1.0 if y <= 0.0 else 1.0
                a = toward * before_v
                b = toward * v
                s = a if a >= b else b
                if s > impact_speed:
                    return NOT_CLEAN
                arrivals += 1
                if s > fastest:
                    fastest = s
            if y < -overtravel or y > stroke[i] + overtravel:
                return NOT_CLEAN
    # clean: the envelope's state and the counts
    state[S_LAST_NS] = time_ns[rows - 1]
    state[S_HAS_PREV] = 1
    state[S_CONTACTS] += arrivals
    max_speed[0] = fastest
    last = rows - 1
    for i in range(nc):
        y = data[last, cy + i]
        prev_c[i] = 1 if (y <= 0.0 or y >= stroke[i]) else 0
        prev_v[i] = data[last, cv + i]
    n_cav = 0
    n_stop = 0
    n_sat = 0
    for r in range(rows):
        for i in range(nc):
            floor = p_min[i] + 1.0
            if data[r, ca + i] <= floor or data[r, cb + i] <= floor:
                n_cav += 1
            y = data[r, cy + i]
            if y <= 0.0 or y >= stroke_events[i]:
                n_stop += 1
            if abs(data[r, cu + i]) >= u_max[i] - 1e-12:
                n_sat += 1
    counts[N_CAVITATION] += n_cav
    counts[N_END_STOP] += n_stop
    counts[N_SATURATION] += n_sat
    return CLEAN


@jit
def supply_flows(x, p_a, p_b, p_s, k_a, k_b, dp_e, q):
    """The flow through the supply edge [m^3/s] at each logged opening ``x`` and chamber
    pressures ``p_a``, ``p_b`` [Pa] into ``q``: P->A for x > 0, P->B for x < 0 (as an
    outflow of the supply, positive), 0 for a closed valve
    (:func:`hydrocascade.hydraulics.orifice_flow`)."""
    for r in range(x.shape[0]):
        xr = x[r]
        if xr == 0.0:
            q[r] = 0.0
        elif xr > 0.0:
            q[r] = orifice_flow(k_a, xr, p_s - p_a[r], dp_e)
        else:
            q[r] = orifice_flow(k_b, -xr, p_s - p_b[r], dp_e)
