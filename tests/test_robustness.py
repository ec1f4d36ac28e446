"""Robustness: every bad input gets a clear error, nothing is half-written,
a diverging run ends cleanly, and random configurations never end in a traceback.

* ``BAD_INPUTS``: a table of bad inputs, each with its exit code and the words its
  message must contain, run through ``hydrocascade.cli.main`` in-process; after each
  the output directory must not exist (or, for the "already holds a run" case, be
  untouched) and the working directory must be empty (no MUJOCO_LOG.TXT & co.).
* a few of them again through a real subprocess (exit status, no traceback);
* divergence: the paper's gains raised tenfold and sampled at 10 Hz destabilise the
  loop; the run ends in exit 3 with status and reason in summary.json and in the
  MCAP's final status record; a NaN injected into the state is reported, never
  reset silently;
* events that are not errors (end-stop contact, valve saturation, cavitation) are
  counted in summary.json;
* a hypothesis property: random perturbations of the configuration end only in
  exit 0, 2 or 3.
"""

from __future__ import annotations

import json
import math
import re
import signal
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from hydrocascade.cli import main
from hydrocascade.config import Config, describe, load_config, to_dict
from hydrocascade.logs import load_run
from hydrocascade.model import bundled_model_path
from hydrocascade.runner import run_to_directory
from hydrocascade.sim import Simulation

HYDROCASCADE = str(Path(sys.executable).with_name("hydrocascade"))
SHORT = ["--duration", "0.05", "--no-rerun"]
#: the rig's clock of the first convergence study (the property test runs hundreds of
#: configurations; the perturbations may change these too)
FAST = ["--set", "simulation.timestep=5e-4", "--set", "simulation.hydraulic_substeps=1"]

#: the paper's gains x10 (K_D, K_P1 x150) sampled at 10 Hz: the sampled loop oscillates
#: with growing amplitude until the cap-side pressure passes 2 p_s + 1 MPa (about 1 s)
DIVERGENT = ["controller.rate=10", "controller.gains.K_D=3000", "controller.gains.K_P1=30000"]


# ----------------------------------------------------------------- the bad inputs
def sim(*sets: str, extra: tuple[str, ...] = ()):
    """argv builder: ``simulate`` with --set overrides into tmp/run."""
    def build(tmp: Path) -> list[str]:
        argv = ["simulate", *SHORT, "--out", str(tmp / "run"), *extra]
        for s in sets:
            argv += ["--set", s]
        return argv
    return build


def with_file(name: str, content: str | bytes, *sets: str, cmd: str = "simulate"):
    """argv builder: a configuration file (or a directory if content is None)."""
    def build(tmp: Path) -> list[str]:
        p = tmp / "in" / name
        p.parent.mkdir(exist_ok=True)
        if isinstance(content, bytes):
            p.write_bytes(content)
        else:
            p.write_text(content)
        argv = [cmd, str(p)]
        if cmd == "simulate":
            argv += [*SHORT, "--out", str(tmp / "run")]
        for s in sets:
            argv += ["--set", s]
        return argv
    return build


def with_model(edit, *sets: str):
    """argv builder: the bundled MJCF edited by ``edit`` (str -> str) as arm.model."""
    def build(tmp: Path) -> list[str]:
        p = tmp / "in" / "arm.xml"
        p.parent.mkdir(exist_ok=True)
        p.write_text(edit(bundled_model_path().read_text()))
        return sim(f"arm.model='{p}'", *sets)(tmp)
    return build


def existing_run(tmp: Path) -> list[str]:
    run = tmp / "run"
    run.mkdir()
    (run / "summary.json").write_text('{"status": "ok"}\n')
    (run / "config.toml").write_text("# an earlier run\n")
    return ["simulate", *SHORT, "--out", str(run)]


def out_is_file(tmp: Path) -> list[str]:
    (tmp / "run").write_text("not a directory\n")
    return ["simulate", *SHORT, "--out", str(tmp / "run")]


def out_under_file(tmp: Path) -> list[str]:
    (tmp / "blocker").write_text("a file\n")
    return ["simulate", *SHORT, "--out", str(tmp / "blocker" / "run")]


def missing_dir(tmp: Path) -> list[str]:
    return ["simulate", str(tmp / "nowhere" / "my.toml"), *SHORT, "--out", str(tmp / "run")]


def config_is_dir(tmp: Path) -> list[str]:
    (tmp / "in" / "cfg.toml").mkdir(parents=True)
    return ["simulate", str(tmp / "in" / "cfg.toml"), *SHORT, "--out", str(tmp / "run")]


MOTOR1 = '<motor name="cylinder1" tendon="cylinder1" gear="1" ctrllimited="false"/>'

BAD_INPUTS = [
    # unknown keys, with the nearest valid key
    ("unknown key", sim("controller.gains.KD=3"), 2,
     ["unknown key", "controller.gains.KD", "did you mean", "controller.gains.K_D"]),
    ("unknown section in a file", with_file("c.toml", "[controler.gains]\nK_D = 250.0\n"), 2,
     ["unknown key 'controler'", "did you mean 'controller'"]),
    ("unknown key deep in a file", with_file("c.toml", "[cylinder]\nbulk_modulos = 1e9\n"), 2,
     ["cylinder.bulk_modulos", "did you mean 'cylinder.bulk_modulus'"]),
    # wrong types
    ("string for a number", sim('controller.gains.K_D="abc"'), 2,
     ["controller.gains.K_D", "expected a number", "'abc'"]),
    ("number for a bool", sim("arm.elbow_locked=1"), 2,
     ["arm.elbow_locked", "expected true or false"]),
    ("fraction for an integer", sim("sensors.seed=1.5"), 2,
     ["sensors.seed", "expected an integer", "1.5"]),
    ("value for a table", sim("arm.link1=3"), 2, ["arm.link1", "expected a table"]),
    ("scalar for a list", sim("controller.open_loop.step_times=3"), 2,
     ["controller.open_loop.step_times", "expected a list"]),
    # non-finite numbers
    ("nan", sim("controller.gains.K_P=nan"), 2,
     ["controller.gains.K_P", "expected a finite number", "nan"]),
    ("inf in a file", with_file("c.toml", "[cylinder]\nbulk_modulus = inf\n"), 2,
     ["cylinder.bulk_modulus", "finite", "inf"]),
    # physical ranges
    ("zero mass", sim("arm.link1.mass=0"), 2, ["arm.link1.mass = 0.0", "out of range", "> 0"]),
    ("negative bore", sim("cylinder.bore=-0.025"), 2, ["cylinder.bore = -0.025", "> 0"]),
    ("rod not below bore", sim("cylinder.rod=0.03"), 2,
     ["cylinder.rod", "smaller than cylinder.bore"]),
    ("zero dead volume", sim("cylinder.dead_volume_b=0"), 2, ["cylinder.dead_volume_b", "> 0"]),
    ("negative bulk modulus", sim("cylinder.bulk_modulus=-1e9"), 2,
     ["cylinder.bulk_modulus", "out of range"]),
    ("supply not above tank", sim("valve.tank_pressure=6e6"), 2,
     ["valve.supply_pressure", "must be above", "valve.tank_pressure"]),
    ("dead-zone edge on the wrong side", sim("valve.deadzone_lower=0.5"), 2,
     ["valve.deadzone_lower = 0.5", "<= 0"]),
    ("dead-zone edges past the command limit", sim("valve.deadzone_upper=12"), 2,
     ["dead zone", "deadzone_upper < command_limit"]),
    ("static below Coulomb friction", sim("friction.plus.F_s=50"), 2,
     ["friction.plus.F_s", "friction.plus.F_c"]),
    # geometry: strokes and poses
    ("stroke out of reach", sim("arm.mount1.l_min=5"), 2,
     ["arm.mount1", "no joint angle can reach the stroke", "[5, 5.2]"]),
    ("elbow stroke out of reach", sim("arm.elbow_locked=false", "arm.mount2.l_min=1.0"), 2,
     ["arm.mount2", "no joint angle can reach the stroke"]),
    ("initial pose outside the stroke", sim("trajectory.q_start=1.5"), 2,
     ["initial pose", "cylinder1", "outside its stroke"]),
    ("elbow pose outside the stroke", sim("arm.elbow_locked=false", "arm.elbow_angle=-1.5"), 2,
     ["initial pose", "cylinder2", "outside its stroke"]),
    ("reference leaves the stroke", sim("trajectory.q_end=1.5"), 2,
     ["reference trajectory leaves the stroke", "trajectory.q_end = 1.5", "cylinder1"]),
    # clock
    ("zero timestep", sim("simulation.timestep=0"), 2,
     ["simulation.timestep = 0.0", "out of range"]),
    ("negative timestep", sim("simulation.timestep=-5e-4"), 2, ["simulation.timestep"]),
    ("zero control rate", sim("controller.rate=0"), 2, ["controller.rate = 0.0", "> 0"]),
    ("negative duration", sim(extra=("--duration", "-1")), 2,
     ["simulation.duration = -1.0", "> 0"]),
    ("control rate not a divisor", sim("simulation.timestep=5e-4", "controller.rate=700"), 2,
     ["controller.rate = 700 Hz", "whole multiple", "simulation.timestep"]),
    ("control rate above physics", sim("simulation.timestep=5e-4", "controller.rate=4000"), 2,
     ["controller.rate = 4000 Hz", "whole multiple"]),
    ("log rate not a divisor", sim("simulation.timestep=5e-4", "logging.rate=3000"), 2,
     ["logging.rate = 3000 Hz", "simulation.timestep = 0.0005 s"]),
    ("zero-length return", sim("trajectory.t_hold=18"), 2,
     ["t_move <= t_hold < t_return", "t_hold = 18.0"]),
    ("hold before the move ends", sim("trajectory.t_move=13"), 2, ["t_move = 13.0"]),
    ("no hydraulic sub-step", sim("simulation.hydraulic_substeps=0"), 2,
     ["simulation.hydraulic_substeps = 0", ">= 1"]),
    ("unknown integrator", sim("simulation.integrator='RK4'"), 2,
     ["simulation.integrator", "'RK4'", "one of", "implicitfast"]),
    # files
    ("malformed TOML", with_file("c.toml", "[controller\nrate = 1000\n"), 2,
     ["c.toml", "not valid TOML"]),
    ("missing configuration", missing_dir, 2, ["my.toml", "not found"]),
    ("configuration is a directory", config_is_dir, 2, ["cfg.toml", "cannot read"]),
    ("configuration not UTF-8", with_file("c.toml", b"scenario = '\xff\xfe'\n"), 2,
     ["c.toml", "cannot read"]),
    ("output holds a run", existing_run, 2, ["already holds a run", "--force"]),
    ("output is a file", out_is_file, 2, ["--out", "not a directory"]),
    ("output cannot be created", out_under_file, 2, ["--out", "cannot create"]),
    ("model file missing", sim("arm.model='/nonexistent/arm.xml'"), 2,
     ["arm.model", "/nonexistent/arm.xml", "not found"]),
    ("model not XML", with_model(lambda s: s[:700]), 2, ["arm.model", "not a valid MJCF"]),
    ("open-loop file missing",
     sim("controller.kind='open_loop'", "controller.open_loop.profile='file'",
         "controller.open_loop.file='/nonexistent/u.csv'"), 2,
     ["controller.open_loop.file", "/nonexistent/u.csv"]),
    # model files that lack what the rig needs
    ("model lacks a site",
     with_model(lambda s: s.replace('<site name="cylinder1_eye" pos="0.15 0 0"/>', "")), 2,
     ["arm.model", "lacks", "site 'cylinder1_eye'"]),
    ("model lacks a tendon",
     with_model(lambda s: re.sub(r'<spatial name="cylinder1".*?</spatial>', "", s,
                                 flags=re.S).replace(MOTOR1, "")), 2,
     ["lacks", "spatial tendon 'cylinder1'", "motor actuator 'cylinder1'"]),
    ("model lacks an actuator", with_model(lambda s: s.replace(MOTOR1, "")), 2,
     ["lacks", "motor actuator 'cylinder1'"]),
    ("model lacks a joint",
     with_model(lambda s: s.replace('<joint name="elbow"/>', "")), 2, ["lacks", "joint 'elbow'"]),
    ("actuator on a joint",
     with_model(lambda s: s.replace('tendon="cylinder1" gear="1"', 'joint="shoulder" gear="1"')),
     2, ["actuator 'cylinder1' must act on a spatial tendon"]),
    ("actuator with a gear",
     with_model(lambda s: s.replace('tendon="cylinder1" gear="1"', 'tendon="cylinder1" gear="2"')),
     2, ["actuator 'cylinder1'", "gear 1"]),
    ("actuator force clipped",
     with_model(lambda s: s.replace(MOTOR1, '<motor name="cylinder1" tendon="cylinder1" '
                                    'ctrlrange="-100 100"/>')), 2,
     ["actuator 'cylinder1' must not limit ctrl or force"]),
    # the controller's model
    ("model error, unknown key", sim("controller.model_error.arm.link1.mas=20"), 2,
     ["controller.model_error", "arm.link1.mas", "did you mean 'arm.link1.mass'"]),
    ("model error, not a plant key", sim("controller.model_error.simulation.timestep=1e-3"), 2,
     ["controller.model_error.simulation.timestep", "only plant keys"]),
    ("model error, bad value", sim("controller.model_error.arm.link1.mass=-3"), 2,
     ["controller.model_error", "arm.link1.mass = -3.0", "out of range"]),
    # the command line itself
    ("--set without =", sim("controller.gains.K_D"), 2, ["expected KEY=VALUE"]),
    ("scenario is a path", sim("scenario='../../elsewhere'"), 2,
     ["scenario = '../../elsewhere'", "plain name"]),
    ("--strict with a failing gain condition", sim(extra=("--strict",)), 2,
     ["--strict", "Eq. 20 does not hold", "value/bound"]),
    ("unknown option", sim(extra=("--frobnicate",)), 2, ["unrecognized arguments"]),
    ("config command, bad value", lambda tmp: ["config", "--set", "cylinder.stroke=0"], 2,
     ["cylinder.stroke = 0.0"]),
    ("check-gains command, malformed file", with_file("c.toml", "K_D = = 3\n", cmd="check-gains"),
     2, ["not valid TOML"]),
]


@pytest.fixture
def cwd(tmp_path, monkeypatch):
    """An empty working directory: nothing may appear in it (MUJOCO_LOG.TXT, runs/)."""
    d = tmp_path / "cwd"
    d.mkdir()
    monkeypatch.chdir(d)
    return d


def _snapshot(p: Path) -> dict:
    if not p.exists():
        return {}
    if p.is_file():
        return {p.name: p.read_bytes()}
    return {f.name: f.read_bytes() for f in sorted(p.iterdir())}


def test_the_table_is_large_enough():
    assert len(BAD_INPUTS) >= 25
    assert len({name for name, *_ in BAD_INPUTS}) == len(BAD_INPUTS)


@pytest.mark.parametrize("build, code, words", [pytest.param(*c[1:], id=c[0])
                                                for c in BAD_INPUTS])
def test_bad_input(build, code, words, tmp_path, cwd, capsys):
    argv = build(tmp_path)
    out = tmp_path / "run"
    before = _snapshot(out)
    rc = main(argv)
    err = capsys.readouterr().err
    assert rc == code, err
    assert "Traceback" not in err
    errors = [ln for ln in err.splitlines() if ln.startswith("error:") or "usage" in ln
              or "unrecognized" in ln]
    assert errors, err
    for w in words:
        assert w in err, f"{w!r} not in the message:\n{err}"
    # nothing written: the output is as it was (absent, or the earlier run untouched)
    assert _snapshot(out) == before
    assert not (tmp_path / "blocker" / "run").exists()
    assert list(cwd.iterdir()) == []


@pytest.mark.parametrize("name", ["unknown key", "malformed TOML", "output holds a run",
                                  "model lacks a site"])
def test_bad_input_subprocess(name, tmp_path):
    """The real process: exit status 2, one clear line, no traceback, nothing written."""
    _, build, code, words = next(c for c in BAD_INPUTS if c[0] == name)
    argv = build(tmp_path)
    before = _snapshot(tmp_path / "run")
    cwd = tmp_path / "cwd"
    cwd.mkdir()
    p = subprocess.run([HYDROCASCADE, *argv], capture_output=True, text=True, timeout=120,
                       cwd=cwd)
    assert p.returncode == code, p.stderr
    assert "Traceback" not in p.stderr
    for w in words:
        assert w in p.stderr
    assert _snapshot(tmp_path / "run") == before
    assert list(cwd.iterdir()) == []


def test_force_replaces_the_earlier_run(tmp_path, cwd, capsys):
    argv = existing_run(tmp_path) + ["--force"]
    assert main(argv) == 0, capsys.readouterr().err
    run = tmp_path / "run"
    assert sorted(f.name for f in run.iterdir()) == ["config.toml", "run.mcap", "summary.json"]
    assert json.loads((run / "summary.json").read_text())["status"] == "ok"
    assert "an earlier run" not in (run / "config.toml").read_text()


def test_a_log_that_cannot_be_opened_leaves_nothing(tmp_path, monkeypatch):
    """A recorder failing in open(): the files this run created are removed again."""
    from hydrocascade.recorders import mcap_log

    def broken_open(self, info):
        self.path.write_bytes(b"partial")
        raise OSError(28, "No space left on device")

    monkeypatch.setattr(mcap_log.McapRecorder, "open", broken_open)
    cfg = load_config(None, ["simulation.duration=0.05"])
    from hydrocascade.config import ConfigError
    with pytest.raises(ConfigError, match="cannot write the run"):
        run_to_directory(cfg, tmp_path / "a" / "run", rerun=False, handle_signals=False)
    assert not (tmp_path / "a").exists()


# ------------------------------------------------------------------- divergence
def test_divergent_gains_end_in_exit_3_with_a_readable_log(tmp_path, cwd, capsys):
    out = tmp_path / "run"
    argv = ["simulate", "--duration", "3", "--no-rerun", "--out", str(out)]
    for s in DIVERGENT:
        argv += ["--set", s]
    rc = main(argv)
    err = capsys.readouterr().err
    assert rc == 3, err
    assert "reason:" in err and "far beyond supply" in err
    summary = json.loads((out / "summary.json").read_text())
    assert summary["status"] == "diverged"
    assert "p_a" in summary["reason"] and "far beyond supply" in summary["reason"]
    assert 0.1 < summary["t_end"] < 3.0
    log = load_run(out / "run.mcap")
    assert log.complete and log.status == "diverged"
    assert log.reason == summary["reason"]
    assert len(log) > 100
    # every value in the log is finite, up to (about) where the run stopped
    for topic in log.topics.values():
        for arr in topic.values():
            assert np.all(np.isfinite(arr))
    assert log.time[-1] <= summary["t_end"] + 1e-9
    assert summary["t_end"] - log.time[-1] < 0.11
    # the excursion that stopped the run is in the log
    assert np.max(log.topics["/cylinder/state"]["p_a"]) > 2 * 50e5
    assert list(cwd.iterdir()) == []


def test_nan_in_the_state_is_reported_not_reset(cwd, capfd):
    """MuJoCo resets the data on NaN unless told not to: the run must say diverged.

    MuJoCo prints the first warning of each kind and appends it to MUJOCO_LOG.TXT in the
    working directory: a plain ``Simulation.run`` (no runner, no callback) does neither."""
    cfg = load_config(None, ["simulation.duration=2.5"])
    sim_ = Simulation(cfg)
    import mujoco
    assert sim_.m.opt.disableflags & mujoco.mjtDisableBit.mjDSBL_AUTORESET
    poisoned = []

    def progress(t, total):
        if t > 0.3 and not poisoned:
            sim_.d.qvel[:] = np.nan
            poisoned.append(t)

    # without the pipeline: the state is poisoned between blocks (of 1 s), not under a
    # running one
    res = sim_.run(progress=progress, keep_history=True, pipeline=False)
    assert res.status == "diverged", res
    assert "non-finite" in res.reason or "MuJoCo" in res.reason
    assert res.t_end >= poisoned[0]  # the clock never went back to 0
    h = res.history
    assert np.all(np.diff(h["time"]) > 0)
    assert h["time"][-1] <= poisoned[0] + 1e-9 + 0.1
    for topic in ("/arm/state", "/cylinder/state", "/controller/state"):
        for arr in h[topic].values():
            assert np.all(np.isfinite(arr))
    assert res.events["mujoco_warnings"] > 0  # counted
    assert list(cwd.iterdir()) == []  # not logged
    assert "WARNING" not in capfd.readouterr().out  # not printed


def test_runs_side_by_side_keep_their_own_mujoco_warnings(cwd):
    """A poisoned run and a clean one in two threads: MuJoCo's warnings stay with the run
    that caused them, and no process-wide warning handler is installed meanwhile."""
    import threading

    import mujoco

    handlers = []

    def poisoned_run(out):
        sim_ = Simulation(load_config(None, ["simulation.duration=2.5"]))

        def progress(t, total):
            handlers.append(mujoco.get_mju_user_warning())
            if t > 0.2:
                sim_.d.qvel[:] = np.nan
        out.append(sim_.run(progress=progress, pipeline=False))

    def clean_run(out):
        out.append(Simulation(load_config(None, ["simulation.duration=2.5"])).run(
            progress=lambda t, total: handlers.append(mujoco.get_mju_user_warning())))

    bad, good = [], []
    threads = [threading.Thread(target=poisoned_run, args=(bad,)),
               threading.Thread(target=clean_run, args=(good,))]
    for th in threads:
        th.start()
    for th in threads:
        th.join()
    assert bad[0].status == "diverged" and bad[0].events["mujoco_warnings"] > 0
    assert good[0].status == "ok" and good[0].events["mujoco_warnings"] == 0
    assert handlers and all(h is None for h in handlers)
    assert mujoco.get_mju_user_warning() is None
    assert list(cwd.iterdir()) == []


def test_nan_from_the_plant_is_reported(tmp_path):
    """A NaN appearing in the hydraulic state (not MuJoCo's) ends the run as diverged."""
    cfg = load_config(None, ["simulation.duration=2.5"])
    out = tmp_path / "run"

    import hydrocascade.runner as runner_mod
    real = runner_mod.Simulation

    class Poisoned(real):
        def run(self, *a, progress=None, **kw):
            def prog(t, total):
                if t > 0.2:
                    self.actuators.p_a[:] = np.nan
            return super().run(*a, progress=prog, pipeline=False, **kw)

    runner_mod.Simulation = Poisoned
    try:
        outcome = run_to_directory(cfg, out, rerun=False, handle_signals=False)
    finally:
        runner_mod.Simulation = real
    assert outcome.exit_code == 3
    summary = json.loads((out / "summary.json").read_text())
    assert summary["status"] == "diverged" and "non-finite" in summary["reason"]
    log = load_run(out / "run.mcap")
    assert log.complete and log.status == "diverged" and log.reason == summary["reason"]
    assert all(np.all(np.isfinite(a)) for t in log.topics.values() for a in t.values())


def test_mujoco_warnings_go_into_the_reason_not_into_the_cwd(tmp_path, cwd):
    """MuJoCo's warning text ends up in the diverged reason; no MUJOCO_LOG.TXT appears."""
    import hydrocascade.runner as runner_mod
    real = runner_mod.Simulation

    import mujoco

    handlers = []

    class Poisoned(real):
        def run(self, *a, progress=None, **kw):
            def prog(t, total):
                handlers.append(mujoco.get_mju_user_warning())
                if t > 0.2:
                    self.d.qvel[:] = np.nan
            return super().run(*a, progress=prog, pipeline=False, **kw)

    runner_mod.Simulation = Poisoned
    try:
        outcome = run_to_directory(load_config(None, ["simulation.duration=2.5"]),
                                   tmp_path / "run", rerun=False, handle_signals=False)
    finally:
        runner_mod.Simulation = real
    assert outcome.exit_code == 3
    assert "non-finite" in outcome.result.reason and "(MuJoCo: Nan, Inf" in outcome.result.reason
    assert outcome.result.events["mujoco_warnings"] > 0
    assert load_run(tmp_path / "run" / "run.mcap").reason == outcome.result.reason
    assert list(cwd.iterdir()) == []
    assert handlers and all(h is None for h in handlers)  # no process-wide callback


def test_own_mjcf_with_mesh_assets(tmp_path, cwd, capsys):
    """A user's MJCF with a mesh file beside it: runs, and the logged MJCF compiles alone."""
    import mujoco
    d = tmp_path / "model"
    d.mkdir()
    (d / "cube.obj").write_text(
        "v -0.02 -0.02 -0.02\nv 0.02 -0.02 -0.02\nv 0.02 0.02 -0.02\nv -0.02 0.02 -0.02\n"
        "v -0.02 -0.02 0.02\nv 0.02 -0.02 0.02\nv 0.02 0.02 0.02\nv -0.02 0.02 0.02\n"
        "f 1 2 3 4\nf 5 6 7 8\nf 1 2 6 5\nf 2 3 7 6\nf 3 4 8 7\nf 4 1 5 8\n")
    xml = bundled_model_path().read_text().replace(
        "<worldbody>", '<asset><mesh name="cube" file="cube.obj"/></asset>\n  <worldbody>')
    xml = xml.replace('<site name="cylinder1_eye" pos="0.15 0 0"/>',
                      '<site name="cylinder1_eye" pos="0.15 0 0"/>'
                      '<geom name="box" type="mesh" mesh="cube" pos="0.3 0 0"/>')
    (d / "arm.xml").write_text(xml)
    out = tmp_path / "run"
    rc = main(["simulate", "--duration", "0.1", "--out", str(out), "--set",
               f"arm.model='{d / 'arm.xml'}'"])
    assert rc == 0, capsys.readouterr().err
    log = load_run(out / "run.mcap")
    assert mujoco.MjModel.from_xml_string(log.model_xml).nmesh == 1
    assert (out / "run.rrd").stat().st_size > 0


# ---------------------------------------------------------------------- events
def test_physical_events_are_counted_not_errors(tmp_path, cwd, capsys):
    """Open loop at a small opening: the piston reaches its end stop gently and stays."""
    out = tmp_path / "run"
    argv = ["simulate", "--duration", "2.0", "--no-rerun", "--out", str(out),
            "--set", "controller.kind='open_loop'", "--set", "controller.open_loop.offset=2.0"]
    assert main(argv) == 0, capsys.readouterr().err
    summary = json.loads((out / "summary.json").read_text())
    ev = summary["events"]
    log = load_run(out / "run.mcap")
    y = log.topics["/cylinder/state"]["y"]
    at_stop = (y <= 0.0) | (y >= 0.2)
    assert ev["end_stop_samples"] == int(at_stop.sum()) > 0
    assert ev["end_stop_contacts"] == 1
    assert 0.0 < ev["end_stop_max_speed"] < 0.3
    assert ev["valve_saturation_samples"] == 0
    assert ev["mujoco_warnings"] == 0
    assert summary["status"] == "ok"


def test_saturation_and_cavitation_are_counted(tmp_path, cwd):
    cfg = load_config(None, ["simulation.duration=1.0", "controller.gains.K_P1=1e8"])
    res = Simulation(cfg).run(keep_history=True)
    h = res.history["/cylinder/state"]
    u, pa, pb = h["valve_command"], h["p_a"], h["p_b"]
    p_min = cfg.cylinder.cavitation_pressure
    assert res.events["valve_saturation_samples"] == int(np.sum(np.abs(u) >= 10.0 - 1e-12)) > 0
    cav = int(np.sum((pa <= p_min + 1.0) | (pb <= p_min + 1.0)))
    assert res.events["cavitation_samples"] == cav


def test_driven_hard_into_an_end_stop_is_diverged():
    """The controller's model has the cylinder on the wrong side (J-bar of the wrong sign):
    positive feedback slams the piston into its end stop at full flow."""
    cfg = load_config(None, ["simulation.duration=1.0",
                             "controller.model_error.arm.mount1.base_angle=2.0"])
    res = Simulation(cfg).run()
    assert res.status == "diverged"
    assert "end stop" in res.reason and "m/s" in res.reason
    assert res.events["end_stop_contacts"] >= 1


# ------------------------------------------------------------ property: no traceback
def _flat(d: dict, prefix: str = "") -> dict:
    out = {}
    for k, v in d.items():
        if isinstance(v, dict) and k != "model_error":
            out.update(_flat(v, f"{prefix}{k}."))
        else:
            out[f"{prefix}{k}"] = v
    return out


#: every key but the duration (the test's own), the output switches and the scenario
DEFAULTS = {k: v for k, v in _flat(to_dict(Config())).items()
            if k not in {"simulation.duration", "scenario", "logging.mcap", "logging.rerun"}}
KEYS = sorted(DEFAULTS)
CHOICES = {k: meta for k, _u, meta, _d in describe() if meta.startswith("one of")}

_wild = st.one_of(
    st.floats(allow_nan=True, allow_infinity=True),
    st.sampled_from([0, -1, 1, 2, 1e-300, 1e300, -1e300, 1e-9, 1e9, 0.5, 1000, 3]),
    st.integers(min_value=-10**6, max_value=10**6),
    st.booleans(),
    st.text(alphabet="abc_/.", max_size=6),
    st.lists(st.floats(min_value=-5, max_value=5), max_size=3),
)
_factors = st.sampled_from([0.0, -1.0, 1e-3, 0.1, 0.5, 0.9, 1.1, 2.0, 10.0, 100.0, 1e6])


def _plausible(key: str):
    """A value near the default (scaled, negated, zeroed) or from its choices."""
    d = DEFAULTS[key]
    if isinstance(d, bool):
        return st.booleans()
    if isinstance(d, int):
        return st.sampled_from([d - 1, d + 1, 2 * d + 1, 10 * d + 3, -d - 1, 0])
    if isinstance(d, float):
        return _factors.map(lambda f: d * f if d else f)
    if key in CHOICES:
        return st.sampled_from(re.findall(r"'([^']*)'", CHOICES[key]))
    return _wild


def _change(key: str):
    return st.tuples(st.just(key), st.one_of(_plausible(key), _plausible(key), _wild))


def _toml(v) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, float):
        if math.isnan(v):
            return "nan"
        if math.isinf(v):
            return "inf" if v > 0 else "-inf"
        return repr(v)
    if isinstance(v, str):
        return json.dumps(v)
    if isinstance(v, list):
        return "[" + ", ".join(_toml(x) for x in v) + "]"
    return str(v)


class _Hang(Exception):
    pass


def _alarm(signum, frame):
    raise _Hang("a perturbed configuration took more than 30 s")


@settings(max_examples=300, deadline=None, derandomize=True,
          suppress_health_check=[HealthCheck.function_scoped_fixture, HealthCheck.too_slow])
@given(changes=st.lists(st.sampled_from(KEYS).flatmap(_change), min_size=1, max_size=4))
def test_random_perturbations_end_cleanly(changes, tmp_path_factory):
    tmp = tmp_path_factory.mktemp("prop")
    argv = ["simulate", "--duration", "0.1", "--no-rerun", "--no-mcap", "--out",
            str(tmp / "run"), *FAST]
    for key, value in changes:
        argv += ["--set", f"{key}={_toml(value)}"]
    import contextlib
    import io

    err = io.StringIO()
    previous = signal.signal(signal.SIGALRM, _alarm)
    signal.alarm(30)
    try:
        with contextlib.redirect_stderr(err), contextlib.redirect_stdout(io.StringIO()):
            rc = main(argv)
    finally:
        signal.alarm(0)
        signal.signal(signal.SIGALRM, previous)
    msg = err.getvalue()
    assert rc in (0, 2, 3), f"{argv}\n{msg}"
    assert "Traceback" not in msg and "internal error" not in msg, f"{argv}\n{msg}"
    if rc == 2:
        assert "error:" in msg
        assert not (tmp / "run").exists()
    else:
        summary = json.loads((tmp / "run" / "summary.json").read_text())
        assert summary["status"] == ("ok" if rc == 0 else "diverged")
