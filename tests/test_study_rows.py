"""A study's rows are the rows of single runs: what a worker remembers between samples
(the reference kinematics of the gain conditions) and keeps of a run (the fields the
statistics read) change nothing."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from hydrocascade.analysis import RUN_STATS_FIELDS, HistoryRecorder
from hydrocascade.config import load_config, load_config_text
from hydrocascade.gains import evaluate, kinematics_key, reference_motion
from hydrocascade.sim import Simulation
from hydrocascade.studies import load_study_text, read_results, run_study
from hydrocascade.studies.execution import _kinematics, run_sample
from hydrocascade.studies.results import run_columns

pytest.importorskip("pyarrow", reason="pyarrow is needed for the results table")

SHORT = ('"simulation.duration" = 0.5, "trajectory.t_move" = 0.1, "trajectory.t_hold" = 0.2, '
         '"trajectory.t_return" = 0.3, "trajectory.q_end" = 0.45')

# gains vary (the kinematics are shared), the reference varies (they are not: its speed
# enters Eq. 20's bound), and draws give every sample its own sensor seed
SPEC = f"""
[study]
seed = 3
samples = 2

[base]
set = {{ {SHORT} }}

[[parameter]]
key = "controller.gains.K_obs"
values = [0.01, 10.0]

[[parameter]]
key = "trajectory.q_end"
values = [0.45, 0.5]

[[parameter]]
key = "controller.gains.K_D"
range = [200.0, 400.0]
"""


def _single_run_row(config_toml: str) -> dict:
    """The row of one run made alone, the plain way: the whole history kept, the gain
    conditions evaluated from scratch."""
    cfg = load_config_text(config_toml)
    res = Simulation(cfg).run(keep_history=True)
    return run_columns(cfg, res)


def _same(a, b) -> bool:
    if isinstance(a, float) and isinstance(b, float) and math.isnan(a) and math.isnan(b):
        return True
    return a == b


def test_study_rows_equal_single_runs(tmp_path):
    study = load_study_text(SPEC)
    assert len(study) == 8
    res = run_study(study, tmp_path / "s", jobs=2, progress=False)
    assert res.status_counts == {"ok": 8}
    cols, _ = read_results(tmp_path / "s")
    for s in study.samples():
        alone = _single_run_row(s.config_toml)
        i = cols["sample"].index(s.index)
        assert "gains.eq19.bound" in alone and "ffhat.hold.cylinder1.end" in alone
        for k, v in alone.items():
            assert _same(cols[k][i], v), (s.index, k, cols[k][i], v)
        # and the same again in this process, after the other samples (remembered kinematics)
        row = run_sample({"index": s.index, "config_toml": s.config_toml, "logs": "none",
                          "run_dir": None, "gain_conditions": True})
        assert json.dumps({k: row[k] for k in alone}, default=str) == \
            json.dumps(alone, default=str)


def test_history_recorder_keeps_what_the_statistics_read():
    cfg = load_config(None, ["simulation.duration=0.35"])
    full = Simulation(cfg).run(keep_history=True)
    kept = HistoryRecorder()
    res = Simulation(cfg).run(recorders=[kept])
    h = kept.history()
    assert res.metrics == full.metrics
    np.testing.assert_array_equal(h["time"], full.history["time"])
    for topic, fields in RUN_STATS_FIELDS.items():
        assert set(h[topic]) == set(fields)
        for f in fields:
            np.testing.assert_array_equal(h[topic][f], full.history[topic][f])
    assert HistoryRecorder().history()["time"].size == 0


def test_kinematics_key_and_the_remembered_kinematics():
    a = load_config(None, ["controller.gains.K_obs=10", "sensors.seed=4"])
    b = load_config(None, ["controller.gains.K_D=123", "controller.friction_compensation=false"])
    c = load_config(None, ["arm.elbow_angle=1.0"])
    assert kinematics_key(a) == kinematics_key(b) != kinematics_key(c)
    for cfg in (a, b, c, a):
        got = _kinematics(cfg)
        want = reference_motion(cfg)
        for f in ("jbar", "speed_plus", "speed_minus"):
            np.testing.assert_array_equal(getattr(got, f), getattr(want, f))
        assert [x.as_dict() for x in evaluate(cfg, motion=got)] == \
            [x.as_dict() for x in evaluate(cfg)]
