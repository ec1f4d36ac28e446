"""The baselines on the paper rig (each tracks the paper's reference to a stated bound,
docs/controllers.md), on every bundled rig (each runs), and ``hydrocascade compare`` on
a tiny grid."""

from __future__ import annotations

import json

import pytest

from hydrocascade.cli import main
from hydrocascade.config import load_config
from hydrocascade.sim import Simulation

#: RMS |q1 - q_d1| over the paper's 24 s experiment (ideal sensors, exact model) that each
#: baseline stays below (docs/controllers.md: measured 0.538, 0.229, 0.0362, 0.00712,
#: 0.260 mrad; the paper's cascade 0.160, without compensation 1.54)
BOUNDS = {"cascade_static": 1.0e-3, "cascade_lischinsky": 0.5e-3, "cascade_adaptive": 0.08e-3,
          "pid": 0.02e-3, "backstepping": 0.5e-3}


@pytest.mark.parametrize("kind", list(BOUNDS))
def test_baseline_tracks_the_paper_reference(kind):
    res = Simulation(load_config(overrides=[f"controller.kind='{kind}'"])).run()
    assert res.status == "ok", res.reason
    j = res.metrics["joints"]["shoulder"]
    assert j["rms_error"] < BOUNDS[kind], (kind, j["rms_error"])
    assert j["rms_error"] < 1.54e-3  # better than the cascade without compensation
    assert res.events["end_stop_contacts"] == 0 and res.events["cavitation_samples"] == 0


@pytest.mark.parametrize("rig", ["paper-2dof", "single-cylinder", "excavator"])
def test_every_baseline_runs_on_every_bundled_rig(rig):
    for kind in ("cascade_static", "cascade_lischinsky", "cascade_adaptive", "pid",
                 "backstepping"):
        cfg = load_config(overrides=[f"rig='{rig}'", f"controller.kind='{kind}'",
                                     "simulation.duration=1.5"])
        res = Simulation(cfg).run()
        assert res.status == "ok", (rig, kind, res.reason)
        assert set(res.metrics["joints"]) == set(res.joint_names)


def test_compare_on_a_tiny_grid(tmp_path, capsys):
    """Two controllers x two conditions (one of them defined in the spec, with model error
    and a push): compare.json, compare.md and the figures, through the sweep machinery."""
    spec = tmp_path / "tiny.toml"
    spec.write_text(
        '[compare]\nname = "tiny"\n'
        '[base]\nset = { "simulation.duration" = 1.0 }\n'
        '[[controller]]\nname = "cascade"\n'
        '[[controller]]\nname = "pid"\n'
        '[[condition]]\nname = "ideal"\n'
        '[[condition]]\nname = "push"\ndescription = "a push and heavier friction"\n'
        'set = { "disturbance.joint_force" = [30.0], "disturbance.t_start" = 0.5, '
        '"disturbance.t_end" = 0.7 }\nplant = { "friction.plus.F_c" = 1.2 }\n')
    out = tmp_path / "cmp"
    assert main(["compare", str(spec), "--jobs", "1", "--out", str(out), "--quiet"]) == 0, \
        capsys.readouterr().err
    rep = json.loads((out / "compare.json").read_text())
    assert list(rep["controllers"]) == ["cascade", "pid"]
    assert list(rep["conditions"]) == ["ideal", "push"]
    assert rep["conditions"]["push"]["plant_factors"] == {"friction.plus.F_c": 1.2}
    for cond in ("ideal", "push"):
        for ctl in ("cascade", "pid"):
            m = rep["results"][cond][ctl]
            assert m["status"] == "ok"
            j = m["joints"]["shoulder"]
            assert 0 < j["rms_error"] <= j["max_abs_error"]
            assert set(j["phases"]) == {"motion"}  # 1 s: inside the first motion
            c = m["cylinders"]["cylinder1"]
            assert c["supply_energy"] > 0 and c["command_travel"] > 0
            assert c["valve_reversals"] >= 0
    assert rep["not_ok"] == []
    # the push moves the arm: the error grows for both controllers
    for ctl in ("cascade", "pid"):
        assert (rep["results"]["push"][ctl]["joints"]["shoulder"]["max_abs_error"] >
                rep["results"]["ideal"][ctl]["joints"]["shoulder"]["max_abs_error"])
    md = (out / "compare.md").read_text()
    assert "| controller | ideal | push |" in md and "## push: a push and heavier friction" in md
    figs = sorted(p.name for p in (out / "figures").iterdir())
    assert figs == sorted(["traces_ideal.png", "traces_push.png", "bars_rms_error.png",
                           "bars_max_abs_error.png", "bars_standing_error.png",
                           "bars_command_travel.png", "bars_supply_energy.png",
                           "bars_valve_reversals.png"])
    # the model error reached the plant and not the controller's model
    cfg = load_config(out / "runs" / "00003" / "config.toml")
    assert cfg.friction.plus.F_c == pytest.approx(1.2 * 110.0)
    assert cfg.controller.model_error == {"friction.plus.F_c": 110.0}
    # the same --out again resumes: nothing to run
    assert main(["compare", str(spec), "--jobs", "1", "--out", str(out), "--quiet"]) == 0
    assert "0 run now, 4 already done" in capsys.readouterr().out


def test_compare_rejects_bad_names(capsys):
    assert main(["compare", "--controllers", "cascade,lqr", "--out", "/nonexistent/x"]) == 2
    assert "unknown controller 'lqr'" in capsys.readouterr().err
    assert main(["compare", "--conditions", "ice", "--out", "/nonexistent/x"]) == 2
    assert "unknown condition 'ice'" in capsys.readouterr().err


def test_baselines_give_the_same_numbers_uncompiled():
    """NUMBA_DISABLE_JIT=1: every baseline's kernel (and the loop) as plain Python gives the
    compiled numbers."""
    import os
    import subprocess
    import sys
    from pathlib import Path

    repo = Path(__file__).resolve().parents[1]
    kinds = ["cascade_static", "cascade_adaptive", "pid", "backstepping"]
    code = ("import json; from hydrocascade.config import load_config; "
            "from hydrocascade.sim import Simulation; "
            "run = lambda k: Simulation(load_config(overrides=[f'controller.kind={k!r}', "
            "'simulation.duration=0.05'])).run().metrics; "
            f"print(json.dumps({{k: run(k) for k in {kinds!r}}}))")
    out = {}
    for flag in ("0", "1"):
        env = dict(os.environ, NUMBA_DISABLE_JIT=flag,
                   PYTHONPATH=os.pathsep.join([str(repo), os.environ.get("PYTHONPATH", "")]))
        res = subprocess.run([sys.executable, "-c", code], cwd=repo, env=env,
                             capture_output=True, text=True, timeout=900)
        assert res.returncode == 0, res.stderr[-3000:]
        out[flag] = json.loads(res.stdout)
    for k in kinds:
        assert out["0"][k]["samples"] > 0
        assert out["1"][k] == out["0"][k], k
