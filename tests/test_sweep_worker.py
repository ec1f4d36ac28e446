"""A sweep worker runs many samples one after the other: each row is the row of that
sample run alone in a fresh process, bit for bit, whatever ran in the worker before it
(another rig, another controller, a run that diverged), and the same with the kernels
run as plain Python."""

from __future__ import annotations

import json
import multiprocessing as mp
import os
import subprocess
import sys
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

import numpy as np
import pytest

from hydrocascade._blockstats import CLEAN, NOT_CLEAN, block_check, supply_flows
from hydrocascade.config import load_config, to_toml
from hydrocascade.hydraulics import orifice_flow
from hydrocascade.logfields import DEFAULT_TABLE
from hydrocascade.studies.execution import _run_local, run_sample

REPO = Path(__file__).resolve().parents[1]

# the reduced experiment of the sweep tests: every phase 0.1 s, a small motion
SHORT = ["simulation.duration=0.5", "trajectory.t_move=0.1", "trajectory.t_hold=0.2",
         "trajectory.t_return=0.3", "trajectory.q_end=0.45"]
FAST = ["simulation.timestep=0.001", "simulation.hydraulic_substeps=8"]
DIVERGENT = ["simulation.duration=1.5", "controller.rate=10", "controller.gains.K_D=3000",
             "controller.gains.K_P1=30000"]

# in this order through one worker: the paper run, a run that diverges, the paper run
# with other gains, another rig, other controllers, sensor noise (the controller called
# from Python), a run driven into an end stop, and the first run again
SAMPLES = [
    SHORT,
    DIVERGENT,
    SHORT + ["controller.gains.K_D=250"],
    ["rig='single-cylinder'", "simulation.duration=0.5"],
    SHORT + FAST + ["controller.kind='pid'"],
    SHORT + ["controller.kind='backstepping'"],
    SHORT + ["sensors.pressure_noise=1e4", "sensors.seed=3"],
    ["simulation.duration=1.0", "controller.model_error.arm.mount1.base_angle=2.0"],
    SHORT + FAST,
    SHORT,
]


def _tasks() -> list[dict]:
    return [{"index": i, "config_toml": to_toml(load_config(None, s)), "logs": "none",
             "run_dir": None, "gain_conditions": True} for i, s in enumerate(SAMPLES)]


def _key(row: dict) -> str:
    """The row as text, floats exactly (NaN == NaN), without its wall-clock time."""
    return json.dumps({k: v for k, v in row.items() if k != "wall_time"}, sort_keys=True,
                      default=str)


def test_one_worker_gives_the_rows_of_fresh_single_runs():
    tasks = _tasks()
    rows: dict[int, dict] = {}
    _run_local(tasks, 1, lambda r: rows.__setitem__(r["sample"], r), None)
    assert sorted(rows) == list(range(len(tasks)))
    status = [rows[i]["status"] for i in range(len(tasks))]
    assert status[1] == "diverged" and "far beyond supply" in rows[1]["reason"]
    assert status[7] == "diverged" and "end stop" in rows[7]["reason"]
    assert status.count("ok") == len(tasks) - 2, [(r["status"], r["reason"]) for r in
                                                   rows.values()]
    assert rows[3]["cylinders.cylinder.p_a_max"] > 0  # the single-cylinder rig's own names
    # every sample alone, each in a process of its own
    with ProcessPoolExecutor(1, mp_context=mp.get_context("spawn"),
                             max_tasks_per_child=1) as ex:
        alone = list(ex.map(run_sample, tasks))
    for t, a in zip(tasks, alone, strict=True):
        assert _key(rows[t["index"]]) == _key(a), t["index"]
    first, again = ({k: v for k, v in rows[i].items() if k != "sample"} for i in (0, 9))
    assert _key(first) == _key(again)  # the same configuration, first and last


def test_rows_are_the_same_with_the_kernels_as_plain_python():
    """NUMBA_DISABLE_JIT=1: the block checks, the event counts and the valve flows of the
    statistics as plain Python give the compiled rows."""
    tasks = [t | {"config_toml": to_toml(load_config(None, s))} for t, s in zip(
        _tasks()[:2], [["simulation.duration=0.08", "controller.gains.K_P1=1e8"],
                       ["simulation.duration=0.3",
                        "controller.model_error.arm.mount1.base_angle=2.0"]], strict=True)]
    compiled = [run_sample(t) for t in tasks]
    assert compiled[0]["events.valve_saturation_samples"] > 0
    assert compiled[0]["activity.supply_energy"] > 0
    code = ("import json, sys; from hydrocascade.studies.execution import run_sample; "
            "import hydrocascade._blockstats as b; assert not hasattr(b.block_check, "
            "'py_func'); print(json.dumps([run_sample(t) for t in json.loads(sys.stdin.read())],"
            " default=str))")
    env = dict(os.environ, NUMBA_DISABLE_JIT="1",
               PYTHONPATH=os.pathsep.join([str(REPO), os.environ.get("PYTHONPATH", "")]))
    res = subprocess.run([sys.executable, "-c", code], input=json.dumps(tasks), cwd=REPO,
                         env=env, capture_output=True, text=True, timeout=600)
    assert res.returncode == 0, res.stderr[-3000:]
    plain = json.loads(res.stdout)
    for a, b in zip(compiled, plain, strict=True):
        a = json.loads(json.dumps(a, default=str))
        assert _key(a) == _key(b)


# -------------------------------------------------------- the kernels, case by case
def _block(rows: int, n_c: int = 2):
    ncol, start, col, _ = DEFAULT_TABLE.layout(2, n_c)
    data = np.zeros((rows, ncol))
    data[:, start["p_a"]:start["p_a"] + n_c] = 2e6
    data[:, start["p_b"]:start["p_b"] + n_c] = 2e6
    data[:, start["y"]:start["y"] + n_c] = 0.1
    t_ns = np.arange(1, rows + 1, dtype=np.int64) * 1_000_000
    return data, t_ns, col, start


def _check(data, t_ns, col, state=None, max_speed=None, prev_c=None, prev_v=None):
    n_c = 2
    state = np.array([-1, 0, 0], dtype=np.int64) if state is None else state
    max_speed = np.zeros(1) if max_speed is None else max_speed
    prev_c = np.zeros(n_c, dtype=np.uint8) if prev_c is None else prev_c
    prev_v = np.zeros(n_c) if prev_v is None else prev_v
    counts = np.zeros(3, dtype=np.int64)
    stroke = np.full(n_c, 0.2)
    code = block_check(data, t_ns, data.shape[0], col, 1.1e7, 0.3, 0.005, stroke,
                       np.full(n_c, 1e4), stroke, np.full(n_c, 10.0), state, max_speed,
                       prev_c, prev_v, counts)
    return code, state, max_speed, prev_c, prev_v, counts


def test_block_check_clean_and_not_clean():
    data, t_ns, col, start = _block(5)
    code, state, vmax, prev_c, prev_v, counts = _check(data, t_ns, col)
    assert code == CLEAN and state.tolist() == [t_ns[-1], 1, 0] and counts.tolist() == [0, 0, 0]
    # an arrival at the retracted stop at 0.2 m/s: counted, the fastest so far; its rows at
    # the stop counted as end-stop samples
    y, v = start["y"], start["ydot"]
    data[3:, y] = 0.0
    data[2, v], data[3, v] = -0.2, -0.1
    code, state, vmax, prev_c, prev_v, counts = _check(data, t_ns, col)
    assert code == CLEAN and state[2] == 1 and vmax[0] == 0.2 and counts.tolist() == [0, 2, 0]
    assert prev_c.tolist() == [1, 0] and prev_v[0] == 0.0
    # the next block starts at the stop: no new arrival
    nxt, t2, _, _ = _block(3)
    nxt[:, y] = 0.0
    code, state2, *_ = _check(nxt, t2 + t_ns[-1], col, state.copy(), vmax.copy(),
                              prev_c.copy(), prev_v.copy())
    assert code == CLEAN and state2[2] == 1
    # anything the Python checks would stop: not clean, and nothing changed
    for bad in ("nan", "time", "pressure", "impact", "overtravel"):
        d, tt, _, _ = _block(5)
        if bad == "nan":
            d[2, start["z"]] = np.nan
        elif bad == "time":
            tt[3] = tt[2]
        elif bad == "pressure":
            d[1, start["p_b"] + 1] = -2e7
        elif bad == "impact":
            d[2:, y] = 0.2
            d[1, v] = 0.5
        else:
            d[4, y + 1] = 0.21
        s0 = np.array([-1, 0, 0], dtype=np.int64)
        code, s1, vm, pc, pv, cn = _check(d, tt, col, s0.copy())
        assert code == NOT_CLEAN, bad
        assert s1.tolist() == s0.tolist() and vm[0] == 0.0 and cn.tolist() == [0, 0, 0], bad


def test_supply_flows_are_the_orifice_flows():
    x = np.array([0.0, 0.3, -0.4, -0.0, 1.0])
    pa = np.array([1e6, 2e6, 3e6, 4e6, 6e6])
    pb = np.array([4e6, 3e6, 2e6, 1e6, 1e6])
    q = np.full(5, np.nan)
    supply_flows(x, pa, pb, 5e6, 2e-7, 3e-7, 1e4, q)
    want = [0.0, orifice_flow(2e-7, 0.3, 5e6 - 2e6, 1e4),
            orifice_flow(3e-7, 0.4, 5e6 - 2e6, 1e4), 0.0,
            orifice_flow(2e-7, 1.0, 5e6 - 6e6, 1e4)]
    assert q.tolist() == want and q[4] < 0  # a chamber above supply pushes oil back


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="fork: Linux only")
def test_the_pool_forks_only_a_single_threaded_process():
    import threading

    from hydrocascade.batch import default_context

    if threading.active_count() == 1:  # (a test runner may have threads of its own)
        assert default_context().get_start_method() == "fork"
    assert default_context("spawn").get_start_method() == "spawn"
    stop = threading.Event()
    t = threading.Thread(target=stop.wait)
    t.start()
    try:
        assert default_context().get_start_method() in ("forkserver", "spawn")
    finally:
        stop.set()
        t.join()
