"""Two runs the same to the last bit: what the tests of run identity compare."""

from __future__ import annotations

import numpy as np


def assert_same_run(a, b) -> None:
    """``a`` and ``b`` (:class:`hydrocascade.sim.RunResult`, with their histories) are the
    same run: status, reason, t_end, metrics, events and every logged value."""
    assert (a.status, a.reason, a.t_end) == (b.status, b.reason, b.t_end)
    assert a.metrics == b.metrics and a.events == b.events
    assert a.history.keys() == b.history.keys()
    for topic, fields in a.history.items():
        if isinstance(fields, dict):
            assert fields.keys() == b.history[topic].keys(), topic
            for f, arr in fields.items():
                assert np.array_equal(arr, b.history[topic][f]), (topic, f)
        else:
            assert np.array_equal(fields, b.history[topic]), topic
