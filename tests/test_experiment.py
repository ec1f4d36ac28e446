"""``hydrocascade experiment paper`` on a reduced experiment (4 s, every phase 1 s long)."""

from __future__ import annotations

import json

import pytest

from hydrocascade.cli import main
from hydrocascade.config import ConfigError
from hydrocascade.experiments.paper import run_paper_experiment
from hydrocascade.figures import PAPER_FIGURES
from hydrocascade.report import load_log, log_metrics

REDUCED = ["simulation.duration=4", "trajectory.t_move=1", "trajectory.t_hold=2",
           "trajectory.t_return=3"]


@pytest.fixture(scope="module")
def experiment(tmp_path_factory):
    """The reduced experiment in this process, every figure drawn here (no forked copy:
    ``test_the_stability_figure_drawn_beside_is_the_same`` runs the other way)."""
    out = tmp_path_factory.mktemp("paper") / "exp"
    with pytest.MonkeyPatch.context() as mp:
        mp.setattr("hydrocascade.batch.call_forked", lambda *a, **k: None)
        code = run_paper_experiment(out, REDUCED, force=False)
    return code, out


def test_writes_both_runs_comparison_and_six_figures(experiment):
    code, out = experiment
    assert code == 0
    for name in ("with_compensation", "without_compensation"):
        for f in ("config.toml", "run.mcap", "run.rrd", "summary.json"):
            assert (out / name / f).is_file(), f"{name}/{f}"
    for name in PAPER_FIGURES:
        data = (out / name).read_bytes()
        assert data[:8] == b"\x89PNG\r\n\x1a\n" and len(data) > 10_000, name
    assert len(PAPER_FIGURES) == 6
    assert (out / "comparison.md").read_text().count("|") > 50
    doc = json.loads((out / "comparison.json").read_text())
    assert doc["figures"] == list(PAPER_FIGURES)
    assert set(doc["runs"]) == {"with_compensation", "without_compensation"}
    assert all(r["status"] == "ok" for r in doc["runs"].values())


def test_the_two_runs_differ_only_in_compensation(experiment):
    _, out = experiment
    a = (out / "with_compensation" / "config.toml").read_text().splitlines()
    b = (out / "without_compensation" / "config.toml").read_text().splitlines()
    diff = [(x, y) for x, y in zip(a, b, strict=True) if x != y]
    assert diff == [("friction_compensation = true", "friction_compensation = false")]


def test_comparison_comes_from_the_logs_and_compensation_helps(experiment):
    _, out = experiment
    comp = json.loads((out / "comparison.json").read_text())["comparison"]
    m = {name: log_metrics(load_log(out / name)) for name in
         ("with_compensation", "without_compensation")}
    j_with = m["with_compensation"]["joints"]["shoulder"]
    j_without = m["without_compensation"]["joints"]["shoulder"]
    assert set(comp["phases"]) == {"whole", "motion", "hold", "return", "rest"}
    assert comp["phases"]["whole"]["rms_error"]["with"] == j_with["rms_error"]
    for ph in ("motion", "hold", "return", "rest"):
        for key in ("rms_error", "max_abs_error"):
            c = comp["phases"][ph][key]
            assert c["with"] == j_with["phases"][ph][key]
            assert c["without"] == j_without["phases"][ph][key]
            assert c["ratio"] == pytest.approx(c["without"] / c["with"])
    for ph in ("hold", "rest"):
        assert comp["steady_state_error"][ph]["with"] == j_with["steady_state_error"][ph]
    # on this reduced run (checked: about 0.1 vs 1.2 mrad) the observer cuts the error
    assert comp["phases"]["whole"]["rms_error"]["with"] < \
        0.5 * comp["phases"]["whole"]["rms_error"]["without"]
    for ph in ("hold", "rest"):
        c = comp["steady_state_error"][ph]
        assert abs(c["with"]) < abs(c["without"])


def test_refuses_to_overwrite_and_rejects_bad_input(experiment, tmp_path, capsys):
    _, out = experiment
    before = (out / "comparison.json").read_bytes()
    assert main(["experiment", "paper", "--out", str(out)] +
                [a for s in REDUCED for a in ("--set", s)]) == 2
    assert "already holds" in capsys.readouterr().err
    assert (out / "comparison.json").read_bytes() == before
    fresh = tmp_path / "fresh"
    with pytest.raises(ConfigError, match="friction_compensation"):
        run_paper_experiment(fresh, ["controller.friction_compensation=false"])
    assert main(["experiment", "paper", "--out", str(fresh), "--set",
                 "controller.gains.K_D=-1"]) == 2
    assert "K_D" in capsys.readouterr().err
    assert not fresh.exists()


def test_the_stability_figure_drawn_beside_is_the_same(experiment, tmp_path):
    """The command (one thread: the stability figure drawn by a forked copy while the
    paper's figures are drawn here, on a machine with two cores) writes the same PNG files,
    byte for byte, as the experiment drawn in one process."""
    import subprocess
    import sys

    code, out = experiment
    cmd = [sys.executable, "-m", "hydrocascade", "experiment", "paper", "--out",
           str(tmp_path / "exp")] + [a for o in REDUCED for a in ("--set", o)]
    p = subprocess.run(cmd, capture_output=True, text=True, timeout=600)
    assert p.returncode == 0, p.stderr[-2000:]
    doc = json.loads((tmp_path / "exp" / "comparison.json").read_text())
    assert doc["stability_figure"] == "stability_monitor.png"
    for name in [*PAPER_FIGURES, "stability_monitor.png"]:
        assert (tmp_path / "exp" / name).read_bytes() == (out / name).read_bytes(), name
