"""run_many: parallel runs give exactly what the same runs give one after the other."""

from __future__ import annotations

import json

import pytest
from same_run import assert_same_run  # tests/same_run.py (pytest puts tests/ on sys.path)

from hydrocascade.batch import run_many
from hydrocascade.config import load_config
from hydrocascade.runner import summary_dict
from hydrocascade.sim import Simulation


def _configs():
    return [load_config(None, ["simulation.duration=0.3", f"controller.gains.K_D={kd}"])
            for kd in (200.0, 300.0)] + \
        [load_config(None, ["simulation.duration=0.3", "controller.friction_compensation=false"])]


def _strip(summary: dict) -> dict:
    return {k: v for k, v in summary.items() if k != "wall_time"}


def test_run_many_equals_sequential_runs(tmp_path):
    cfgs = _configs()
    sequential = [_strip(summary_dict(c, Simulation(c).run(pipeline=False))) for c in cfgs]
    dirs = [tmp_path / f"run{i}" for i in range(len(cfgs))]
    parallel = run_many(cfgs, dirs, jobs=2, logs=True)
    assert [_strip(s) for s in parallel] == sequential  # bit-identical metrics, in order
    for d, s in zip(dirs, parallel, strict=True):
        on_disk = json.loads((d / "summary.json").read_text())
        assert on_disk["metrics"] == json.loads(json.dumps(s["metrics"]))
        assert (d / "run.mcap").is_file() and (d / "run.rrd").is_file()
    # no directories: summaries only, the same numbers
    assert [_strip(s) for s in run_many(cfgs, None, jobs=2)] == sequential


def test_run_many_pipelined_run_is_the_same_run():
    cfg = _configs()[0]
    a = Simulation(cfg).run(pipeline=True, keep_history=True)
    b = Simulation(cfg).run(pipeline=False, keep_history=True)
    assert_same_run(a, b)


def test_run_many_errors(tmp_path):
    cfgs = _configs()[:1]
    with pytest.raises(ValueError):
        run_many(cfgs, [tmp_path / "a", tmp_path / "b"])
    bad = [load_config(None, ["simulation.duration=0.2"])]
    (tmp_path / "taken").mkdir()
    (tmp_path / "taken" / "summary.json").write_text("{}")
    out = run_many(bad, [tmp_path / "taken"], jobs=1, errors="return")
    assert out[0]["status"] == "error" and "already holds a run" in out[0]["reason"]
    assert run_many([], None) == []


def _write_pid(path):
    import os
    from pathlib import Path

    Path(path).write_text(str(os.getpid()))


def _fail(path):
    raise RuntimeError(f"nothing written to {path}")


def test_call_forked_runs_beside_and_says_whether_it_returned(tmp_path):
    """A call in a forked copy (where fork is safe, two cores): it writes from another
    process, wait() says True; a call that raises says False; with another thread in this
    process there is no fork (None: call it here)."""
    import os
    import sys
    import threading

    from hydrocascade.batch import call_forked

    if not sys.platform.startswith("linux") or (os.cpu_count() or 1) < 2:
        pytest.skip("forks only on Linux with two cores")
    path = tmp_path / "pid"
    out = tmp_path / "stdout.txt"
    # what this process had buffered is written once, not twice (multiprocessing flushes the
    # standard streams before it forks)
    with open(out, "w") as fh:
        saved, sys.stdout = sys.stdout, fh
        try:
            print("buffered before the fork")
            f = call_forked(_write_pid, path)
            assert f is not None and f.wait()
        finally:
            sys.stdout = saved
    assert out.read_text() == "buffered before the fork\n"
    assert int(path.read_text()) != os.getpid()
    bad = call_forked(_fail, tmp_path / "x")
    assert bad is not None and not bad.wait()
    bad.stop()  # nothing left to end
    stop = threading.Event()
    th = threading.Thread(target=stop.wait)
    th.start()
    try:
        assert call_forked(_write_pid, path) is None
    finally:
        stop.set()
        th.join()
