"""hydrocascade sweep: specs, seeds, the local and Ray backends, resuming, plots."""

from __future__ import annotations

import json
import os
import random
import signal
import subprocess
import sys
import time
import tomllib
from pathlib import Path

import numpy as np
import pytest

from hydrocascade.cli import main
from hydrocascade.config import ConfigError, load_config, to_toml
from hydrocascade.studies import load_study_text, read_results, run_study

pa = pytest.importorskip("pyarrow", reason="pyarrow is needed for the results table")

# a reduced experiment: every phase 0.1 s, a small motion
SHORT = ('"simulation.duration" = 0.5, "trajectory.t_move" = 0.1, "trajectory.t_hold" = 0.2, '
         '"trajectory.t_return" = 0.3, "trajectory.q_end" = 0.45')

SPEC = f"""
[study]
name = "tiny"
seed = 11
samples = 2

[base]
set = {{ {SHORT} }}

[[parameter]]
key = "controller.friction_compensation"
values = [true, false]

[[parameter]]
name = "friction_factor"
keys = ["friction.plus.F_c", "friction.plus.F_s", "friction.minus.F_c", "friction.minus.F_s"]
target = "plant"
relative = true
range = [0.8, 1.2]
sampling = "lhs"
"""


def _rows(out: Path) -> list[dict]:
    cols, _ = read_results(out / "results.parquet")
    n = len(cols["sample"])
    return [{k: v[i] for k, v in cols.items() if k != "wall_time"} for i in range(n)]


def _same(a: list[dict], b: list[dict]) -> bool:
    def norm(rows):  # NaN == NaN for the comparison
        return json.dumps(rows, sort_keys=True, default=str)
    return norm(a) == norm(b)


@pytest.fixture(scope="module")
def local_run(tmp_path_factory):
    out = tmp_path_factory.mktemp("sweep") / "local"
    study = load_study_text(SPEC)
    res = run_study(study, out, backend="local", jobs=2, progress=False)
    return study, out, res


# ------------------------------------------------------------------------------ specs
def test_spec_design_and_targets():
    study = load_study_text(SPEC)
    assert len(study) == 4 and study.n_grid == 2 and study.n_draws == 2
    samples = study.samples()
    # paired: grid points 0 and 1 share the draws (common random numbers)
    assert samples[0].values["friction_factor"] == samples[2].values["friction_factor"]
    assert samples[0].seed == samples[2].seed != samples[1].seed
    assert [s.values["controller.friction_compensation"] for s in samples] == \
        [True, True, False, False]
    f = samples[1].values["friction_factor"]
    cfg = samples[1].config
    # target plant: the plant changes, the controller keeps believing the base value
    assert cfg.friction.plus.F_c == pytest.approx(110.0 * f)
    assert cfg.controller.model_error["friction.plus.F_c"] == 110.0
    assert cfg.controller.model_error["friction.minus.F_s"] == 140.0
    assert cfg.sensors.seed == samples[1].seed


def test_targets_controller_both_and_relative():
    spec = f"""
[base]
set = {{ {SHORT} }}
[[parameter]]
key = "valve.deadzone_upper"
target = "controller"
relative = true
values = [1.0, 1.2]
[[parameter]]
key = "arm.link2.mass"
values = [12.0]
[[parameter]]
key = "controller.model_error.valve.deadzone_lower"
values = [-1.0]
"""
    study = load_study_text(spec)
    s0, s1 = study.samples()
    base = load_config(None, [f"{k}={v}" for k, v in
                              tomllib.loads(f"x = {{ {SHORT} }}")["x"].items()])
    # factor 1.0 on the controller: no model error for that key
    assert "valve.deadzone_upper" not in s0.config.controller.model_error
    assert s1.config.controller.model_error["valve.deadzone_upper"] == pytest.approx(1.32)
    assert s1.config.valve.deadzone_upper == base.valve.deadzone_upper  # plant unchanged
    # target both (default): plant and belief together
    assert s0.config.arm.link2.mass == 12.0
    assert "arm.link2.mass" not in s0.config.controller.model_error
    assert s0.config.controller.model_error["valve.deadzone_lower"] == -1.0
    assert study.parameters[2].name == "model:valve.deadzone_lower"


def test_seeds_are_order_independent():
    spec = f"""
[study]
seed = 5
samples = 6
paired = false
[base]
set = {{ {SHORT} }}
[[parameter]]
key = "controller.gains.K_D"
values = [200.0, 300.0]
[[parameter]]
key = "arm.link2.mass"
target = "plant"
distribution = "lognormal"
median = 10.0
sigma = 0.2
truncate = [7.0, 13.0]
[[parameter]]
key = "valve.deadzone_upper"
distribution = "normal"
mean = 1.1
std = 0.1
"""
    study = load_study_text(spec)
    forward = [study.sample_values(i) for i in range(len(study))]
    order = list(range(len(study)))
    random.Random(3).shuffle(order)
    shuffled = {i: study.sample_values(i) for i in order}
    assert [shuffled[i] for i in range(len(study))] == forward
    # a fresh parse gives the same; unpaired: every sample has its own seed and draws
    again = load_study_text(spec)
    assert [again.sample_values(i) for i in range(len(study))] == forward
    seeds = [s for _, s in forward]
    assert len(set(seeds)) == len(seeds)
    masses = [v["plant:arm.link2.mass"] for v, _ in forward]
    assert all(7.0 <= m <= 13.0 for m in masses)
    # more draws leave the first ones alone (random sampling: a draw is its own child)
    bigger = load_study_text(spec.replace("samples = 6", "samples = 9"))
    assert bigger.sample_values(0) == forward[0]
    # another study seed, other draws
    other = load_study_text(spec.replace("seed = 5", "seed = 6"))
    assert other.sample_values(0) != forward[0]


def test_latin_hypercube_strata():
    spec = f"""
[study]
samples = 10
[base]
set = {{ {SHORT} }}
[[parameter]]
key = "controller.gains.K_obs"
range = [0.0, 1.0]
sampling = "lhs"
"""
    study = load_study_text(spec)
    u = sorted(study.sample_values(i)[0]["controller.gains.K_obs"] for i in range(10))
    assert [int(x * 10) for x in u] == list(range(10))  # one draw in each stratum


BAD = {
    "unknown key": ('key = "friction.plus.Fc"\nvalues = [1.0]',
                    "did you mean 'friction.plus.F_c'"),
    "empty range": ('key = "controller.gains.K_D"\nrange = [300.0, 300.0]\nsteps = 3',
                    "is empty"),
    "unknown distribution": ('key = "arm.link2.mass"\ndistribution = "gaussian"\nmean = 1.0\n'
                             'std = 1.0', "unknown distribution 'gaussian'"),
    "bad target": ('key = "controller.gains.K_D"\ntarget = "plant"\nvalues = [1.0]',
                   "only plant keys"),
    "empty values": ('key = "controller.gains.K_D"\nvalues = []', "empty list"),
    "invalid sample": ('key = "friction.plus.F_s"\ntarget = "plant"\nvalues = [50.0]',
                       "must be >= friction.plus.F_c"),
}


@pytest.mark.parametrize("case", list(BAD))
def test_bad_spec_exit_2_nothing_written(case, tmp_path, capsys):
    body, message = BAD[case]
    spec = tmp_path / "bad.toml"
    spec.write_text(f"[study]\nsamples = 1\n[[parameter]]\n{body}\n")
    out = tmp_path / "out"
    assert main(["sweep", str(spec), "--out", str(out), "--quiet"]) == 2
    err = capsys.readouterr().err
    assert message in err and err.startswith("error: ")
    assert not out.exists()


def test_bad_spec_tables(tmp_path):
    with pytest.raises(ConfigError, match="did you mean 'samples'"):
        load_study_text("[study]\nsample = 3\n")
    with pytest.raises(ConfigError, match="needed for random"):
        load_study_text('[[parameter]]\nkey = "arm.link2.mass"\nrange = [5.0, 10.0]\n')
    with pytest.raises(ConfigError, match="truncate"):
        load_study_text('[study]\nsamples = 2\n[[parameter]]\nkey = "arm.link2.mass"\n'
                        'distribution = "normal"\nmean = 10.0\nstd = 1.0\n'
                        'truncate = [12.0, 11.0]\n')
    with pytest.raises(ConfigError, match="not a number"):
        load_study_text('[[parameter]]\nkey = "controller.kind"\nrelative = true\n'
                        'values = [1.0]\n')


# -------------------------------------------------------------------- running, backends
def test_local_sweep_writes_table(local_run):
    study, out, res = local_run
    assert res.exit_code == 0 and res.ran == 4 and res.skipped == 0
    rows = _rows(out)
    assert [r["sample"] for r in rows] == [0, 1, 2, 3]
    assert all(r["status"] == "ok" for r in rows)
    r = rows[0]
    for col in ("seed", "friction_factor", "controller.friction_compensation",
                "joints.shoulder.rms_error", "joints.shoulder.phases.hold.max_abs_error",
                "joints.shoulder.steady_state_error.hold",
                "cylinders.cylinder1.friction_estimate_rms_error", "cylinders.cylinder1.p_a_max",
                "cylinders.cylinder1.valve_saturation_time", "lyapunov.max", "lyapunov.final",
                "ffhat.hold.cylinder1.mean", "ffhat.hold.cylinder1.change",
                "residual.max_abs_error", "gains.eq19.holds", "gains.eq20.bound"):
        assert col in r, col
    assert len({r["code"] for r in rows}) == 1  # one version of hydrocascade
    # without compensation the estimate is zero
    assert rows[2]["ffhat.hold.cylinder1.mean"] == 0.0
    assert (out / "results.csv").read_text().count("\n") == 5
    assert not (out / "runs").exists()  # --logs none: no run directories


def test_resume_skips_finished_samples(local_run, tmp_path):
    study, out0, _ = local_run
    out = tmp_path / "resumed"
    out.mkdir()
    for f in ("study.json", "rows.jsonl"):
        (out / f).write_bytes((out0 / f).read_bytes())
    lines = (out / "rows.jsonl").read_text().splitlines()
    keep = [ln for ln in lines if json.loads(ln)["sample"] in (0, 3)]
    (out / "rows.jsonl").write_text("\n".join(keep) + "\n" + lines[1][:40])  # a torn line
    res = run_study(load_study_text(SPEC), out, jobs=2, progress=False)
    assert (res.skipped, res.ran) == (2, 2)
    assert _same(_rows(out), _rows(out0))
    again = run_study(load_study_text(SPEC), out, jobs=2, progress=False)
    assert (again.skipped, again.ran) == (4, 0)
    # another study in the same directory is refused
    with pytest.raises(ConfigError, match="different study"):
        run_study(load_study_text(SPEC.replace("seed = 11", "seed = 12")), out,
                  progress=False)


def test_interrupted_sweep_resumes(tmp_path):
    """Ctrl-C: exit 130, the finished samples kept; the same command runs the rest."""
    spec = tmp_path / "s.toml"
    spec.write_text(f"""
[study]
name = "ctrlc"
[base]
set = {{ {SHORT.replace('"simulation.duration" = 0.5', '"simulation.duration" = 3.0')} }}
[[parameter]]
key = "controller.gains.K_D"
range = [150.0, 450.0]
steps = 40
""")
    out = tmp_path / "out"
    code = ("import signal, sys\nif __name__ == '__main__':\n"
            "    signal.signal(signal.SIGINT, signal.default_int_handler)\n"
            "    from hydrocascade.cli import main\n"
            f"    sys.exit(main(['sweep', {str(spec)!r}, '--out', {str(out)!r}, '--jobs', '2',"
            " '--quiet']))\n")
    (tmp_path / "drv.py").write_text(code)
    p = subprocess.Popen([sys.executable, str(tmp_path / "drv.py")], stderr=subprocess.PIPE,
                         text=True)
    journal = out / "rows.jsonl"
    t0 = time.time()
    while time.time() - t0 < 60:
        if journal.is_file() and journal.read_text().count("\n") >= 2:
            break
        time.sleep(0.05)
    p.send_signal(signal.SIGINT)
    _, err = p.communicate(timeout=30)
    assert p.returncode == 130, err
    n_done = journal.read_text().count("\n")
    assert 2 <= n_done < 40 and "resumes" in err
    assert len(read_results(out)[0]["sample"]) == n_done  # the table of what is done
    res = run_study(load_study_text(spec.read_text()), out, jobs=2, progress=False)
    assert res.skipped == n_done and res.ran == 40 - n_done
    assert sorted(r["sample"] for r in res.rows) == list(range(40))


def _ray():
    try:
        import ray as _r
    except ImportError:
        pytest.skip("ray is not importable (pip install 'hydrocascade[ray]')")
    return _r


def test_ray_equals_local(local_run, tmp_path, monkeypatch):
    r = _ray()
    _, out_local, _ = local_run
    # the cluster's workers start without the variable (as on a cluster of other machines)
    monkeypatch.delenv("HYDROCASCADE_MUJOCO_TIMERS", raising=False)
    r.init(address="local", num_cpus=2, include_dashboard=False, log_to_driver=False,
           _node_ip_address="127.0.0.1")
    try:
        # a sample's Ray worker runs with MuJoCo's timers as the driver has them (default
        # off, as the local pool's workers): what run_sample itself sets from its task
        from hydrocascade.studies.execution import run_sample

        @r.remote
        def timers_after(task):
            from hydrocascade import _mjc

            return run_sample(task)["status"], _mjc.timers_on()

        task = {"index": 0, "config_toml": to_toml(load_config(None, [
            "simulation.duration=0.05"])), "logs": "none", "gain_conditions": False}
        assert r.get(timers_after.remote({**task, "mujoco_timers": "0"})) == ("ok", False)
        assert r.get(timers_after.remote(task)) == ("ok", False)
        out = tmp_path / "ray"
        res = run_study(load_study_text(SPEC), out, backend="ray", jobs=2, progress=False)
        assert res.ran == 4
        assert _same(_rows(out), _rows(out_local))
        # a cluster without a shared disk: the run directories come back as bytes
        out2 = tmp_path / "ray-files"
        run_study(load_study_text(SPEC), out2, backend="ray", address="auto", logs="summary",
                  progress=False)
        assert _same(_rows(out2), _rows(out_local))
        for i in range(4):
            d = out2 / "runs" / f"{i:05d}"
            assert sorted(os.listdir(d)) == ["config.toml", "summary.json"]
            assert json.loads((d / "summary.json").read_text())["status"] == "ok"
    finally:
        r.shutdown()


def test_logs_full_and_plots(local_run, tmp_path):
    _, out0, _ = local_run
    spec = SPEC.replace('name = "tiny"', 'name = "tiny"\ngain_conditions = true') + """
[[plot]]
x = "friction_factor"
by = "controller.friction_compensation"
metric = "ffhat.hold.cylinder1.change"
file = "ffhat.png"
"""
    out = tmp_path / "full"
    run_study(load_study_text(spec), out, jobs=2, logs="full", progress=False)
    assert _same(_rows(out), _rows(out0))  # the logs do not change the results
    for f in ("config.toml", "summary.json", "run.mcap", "run.rrd"):
        assert (out / "runs" / "00001" / f).is_file()
    assert (out / "plots" / "ffhat.png").read_bytes()[:4] == b"\x89PNG"
    png = tmp_path / "x.png"
    assert main(["sweep-plot", str(out), "--x", "friction_factor", "--y",
                 "controller.friction_compensation", "--out", str(png)]) == 0
    assert png.read_bytes()[:4] == b"\x89PNG"
    assert main(["sweep-plot", str(out / "results.csv"), "--x", "nope"]) == 2


def test_gain_map(tmp_path):
    """The gain map over a 2 x 2 (K_obs, K_D) grid with the Eq. 19 / 20 boundaries."""
    from hydrocascade.studies.plot import eq_boundaries, plot_gain_map

    base = load_config()
    b19, b20 = eq_boundaries(base, np.array([0.01, 100.0]))
    assert 5e4 < b19 < 6e4  # 2 sigma0 / (sigma1 |J|) for extension
    assert b20[0] == pytest.approx(570.5, rel=1e-3) and b20[1] < b20[0]
    cols = {"sample": [0, 1, 2, 3], "status": ["ok", "ok", "ok", "diverged"],
            "controller.gains.K_obs": [0.01, 0.01, 1e5, 1e5],
            "controller.gains.K_D": [100.0, 1000.0, 100.0, 1000.0],
            "joints.shoulder.phases.rest.rms_error": [1e-4, 2e-4, 3e-3, None],
            "gains.n2.holds": [True, True, False, False]}
    meta = {"parameters": [{"name": "controller.gains.K_obs",
                            "keys": ["controller.gains.K_obs"], "target": "both"},
                           {"name": "controller.gains.K_D", "keys": ["controller.gains.K_D"],
                            "target": "both"}]}
    p = plot_gain_map(cols, meta, base, tmp_path / "g.png")
    assert p.read_bytes()[:4] == b"\x89PNG"
