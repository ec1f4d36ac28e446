"""Settings of the test run.

The suite runs on the machine's cores: ``-n auto`` (pytest-xdist, in pyproject.toml)
starts one test process per core the process may use, at most :data:`MAX_WORKERS`
(several tests start pools of their own); ``python -m pytest -n 0`` runs it in one process.
"""

from __future__ import annotations

import os

#: test processes at most, whatever the machine
MAX_WORKERS = 4


def pytest_xdist_auto_num_workers(config) -> int:
    try:
        cores = len(os.sched_getaffinity(0))
    except AttributeError:  # not Linux
        cores = os.cpu_count() or 1
    return max(1, min(MAX_WORKERS, cores))
