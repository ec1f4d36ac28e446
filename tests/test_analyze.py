"""``hydrocascade analyze``: metrics from MCAP logs alone equal the simulation's own.

Two short runs of the paper's experiment (the trajectory compressed so that every
phase appears in 2.5 s), with and without friction compensation, MCAP only.
"""

from __future__ import annotations

import json
import math
import shutil
from pathlib import Path

import numpy as np
import pytest

from hydrocascade.analysis import MetricsAccumulator
from hydrocascade.cli import main
from hydrocascade.config import ConfigError, load_config
from hydrocascade.report import (
    analyze_paths,
    load_log,
    log_blocks,
    log_metrics,
    run_config,
    run_phases,
)
from hydrocascade.runner import run_to_directory

SHORT = ["simulation.duration=2.5", "trajectory.t_move=1.0", "trajectory.t_hold=1.5",
         "trajectory.t_return=2.2"]
PHASES = ("motion", "hold", "return", "rest")


@pytest.fixture(scope="module")
def runs(tmp_path_factory):
    base = tmp_path_factory.mktemp("analyze")
    out = {}
    for name, comp in (("with", "true"), ("without", "false")):
        cfg = load_config(None, SHORT + [f"controller.friction_compensation={comp}"])
        outcome = run_to_directory(cfg, base / name, rerun=False, keep_history=True,
                                   handle_signals=False)
        assert outcome.result.status == "ok", outcome.result.reason
        out[name] = outcome
    return out


def _assert_same(a, b, path="metrics"):
    """Nested dicts equal, floats bit for bit (NaN equal to NaN or null)."""
    if isinstance(a, dict):
        assert isinstance(b, dict) and set(a) == set(b), f"{path}: keys {set(a) ^ set(b)}"
        for k in a:
            _assert_same(a[k], b[k], f"{path}.{k}")
    elif isinstance(a, float) or isinstance(b, float):
        if a is None or b is None:  # summary.json writes NaN as null
            assert (a is None or math.isnan(a)) and (b is None or math.isnan(b)), path
        else:
            assert a == b, f"{path}: {a!r} != {b!r}"
    else:
        assert a == b, f"{path}: {a!r} != {b!r}"


def test_log_metrics_do_not_depend_on_the_block_cut(runs):
    """The accumulator sums row by row: the log cut into blocks of any size (the run's own
    were 100 rows) gives the same metrics, bit for bit."""
    run = load_log(runs["with"].directory)
    cfg = run_config(run)

    def metrics(rows):
        acc = MetricsAccumulator(run_phases(cfg), run.joint_names, run.cylinder_names,
                                 cfg.valve.command_limit)
        for block in log_blocks(run, rows):
            acc.update(block)
        return acc.result()

    whole = metrics(len(run))
    for rows in (2, 7, 100, 999):
        _assert_same(metrics(rows), whole, f"blocks of {rows}")
    _assert_same(whole, runs["with"].result.metrics, "in memory")


def test_log_metrics_equal_in_memory_metrics(runs):
    for name, outcome in runs.items():
        from_log = log_metrics(load_log(outcome.directory))
        _assert_same(from_log, outcome.result.metrics, f"{name}")
        summary = json.loads((outcome.directory / "summary.json").read_text())
        _assert_same(from_log, summary["metrics"], f"{name} (summary.json)")
        # every phase and both holds are there (the test covers all of them)
        jd = from_log["joints"]["shoulder"]
        assert set(jd["phases"]) == set(PHASES)
        assert set(jd["steady_state_error"]) == {"hold", "rest"}


def test_log_metrics_equal_direct_numpy_from_memory(runs):
    """Independent of MetricsAccumulator: the same numbers straight from the in-memory arrays."""
    outcome = runs["with"]
    h = outcome.result.history
    run = load_log(outcome.directory)
    m = log_metrics(run)
    np.testing.assert_array_equal(run.time_ns * 1e-9, h["time"])
    for topic in ("/arm/state", "/cylinder/state", "/controller/state"):
        for f, arr in h[topic].items():
            np.testing.assert_array_equal(run.topics[topic][f], arr, err_msg=f"{topic} {f}")
    t = h["time"]
    e = h["/arm/state"]["q_error"][:, 0]
    jd = m["joints"]["shoulder"]
    assert jd["rms_error"] == pytest.approx(np.sqrt(np.mean(e**2)), rel=1e-12)
    assert jd["max_abs_error"] == np.max(np.abs(e))
    cfg = load_config(None, SHORT)
    tr = cfg.trajectory
    for ph, a, b in (("motion", 0, tr.t_move), ("hold", tr.t_move, tr.t_hold),
                     ("return", tr.t_hold, tr.t_return), ("rest", tr.t_return, np.inf)):
        sel = (t >= a) & (t < b)
        assert jd["phases"][ph]["rms_error"] == pytest.approx(np.sqrt(np.mean(e[sel]**2)),
                                                              rel=1e-12)
        assert jd["phases"][ph]["max_abs_error"] == np.max(np.abs(e[sel]))
    in_hold = (t >= tr.t_move) & (t < tr.t_hold)
    sel = in_hold & (t >= t[in_hold][-1] - 1.0 + 0.5e-3)  # the last second of the hold
    assert jd["steady_state_error"]["hold"] == pytest.approx(np.mean(e[sel]), rel=1e-9)
    cs = h["/cylinder/state"]
    cm = m["cylinders"]["cylinder1"]
    assert cm["p_a_max"] == np.max(cs["p_a"]) and cm["p_b_min"] == np.min(cs["p_b"])
    assert cm["deadzone_dwell_time"] == pytest.approx(np.sum(cs["opening"] == 0.0) * 1e-3)
    de = h["/controller/state"]["f_friction_estimate"][:, 0] - cs["f_friction"][:, 0]
    assert cm["friction_estimate_max_error"] == np.max(np.abs(de))
    V = h["/controller/state"]["lyapunov_V"]
    assert m["lyapunov"]["max"] == np.max(V) and m["lyapunov"]["final"] == V[-1]


def test_json_output(runs, capsys):
    d_with = str(runs["with"].directory)
    f_without = str(runs["without"].directory / "run.mcap")
    assert main(["analyze", d_with, f_without, "--json"]) == 0
    doc = json.loads(capsys.readouterr().out)
    assert list(doc) == [d_with, f_without]
    for key, comp in ((d_with, True), (f_without, False)):
        r = doc[key]
        assert r["status"] == "ok" and r["friction_compensation"] is comp
        jd = r["metrics"]["joints"]["shoulder"]
        assert {"rms_error", "max_abs_error", "phases", "steady_state_error"} <= set(jd)
        assert set(jd["phases"]) == set(PHASES)
        cm = r["metrics"]["cylinders"]["cylinder1"]
        assert {"p_a_max", "p_b_max", "valve_saturation_time", "deadzone_dwell_time",
                "friction_estimate_rms_error", "friction_estimate_max_error"} <= set(cm)
        assert {"max", "final"} <= set(r["metrics"]["lyapunov"])
    # the JSON numbers are the in-memory ones
    _assert_same(doc[d_with]["metrics"], runs["with"].result.metrics)


def test_side_by_side_text(runs, capsys):
    assert main(["analyze", str(runs["with"].directory), str(runs["without"].directory)]) == 0
    text = capsys.readouterr().out
    lines = text.splitlines()
    head = next(ln for ln in lines if ln.split() == ["with", "without"])
    assert head.index("with") < head.index("without")
    row = next(ln for ln in lines if ln.strip().startswith("RMS |e|, whole run"))
    cells = row.split()[-2:]
    m_with = runs["with"].result.metrics["joints"]["shoulder"]["rms_error"]
    m_without = runs["without"].result.metrics["joints"]["shoulder"]["rms_error"]
    assert [float(c) for c in cells] == [pytest.approx(m_with, rel=1e-3),
                                          pytest.approx(m_without, rel=1e-3)]
    comp = next(ln for ln in lines if ln.startswith("friction compensation"))
    assert comp.split()[-2:] == ["on", "off"]
    for label in ("peak p_a [bar]", "in the dead zone [s]", "friction estimate error RMS [N]",
                  "steady-state e, hold", "RMS |e|, return", "max"):
        assert any(label in ln for ln in lines), label
    # the columns are aligned: every data row is as wide as the header
    width = len(head)
    assert all(len(ln) == width for ln in lines if ln.startswith("  RMS |e|"))


def test_plots(runs, tmp_path, capsys):
    plots = tmp_path / "plots"
    assert main(["analyze", str(runs["with"].directory), str(runs["without"].directory),
                 "--plots", str(plots)]) == 0
    names = sorted(p.name for p in plots.iterdir())
    assert names == ["forces.png", "pressures.png", "tracking_error.png", "valve_command.png"]
    for p in plots.iterdir():
        data = p.read_bytes()
        assert data[:8] == b"\x89PNG\r\n\x1a\n" and len(data) > 10_000, p


def test_bad_input_exit_2_and_nothing_written(runs, tmp_path, capsys):
    good = str(runs["with"].directory)
    not_mcap = tmp_path / "notes.mcap"
    not_mcap.write_text("not an mcap file\n")
    empty_dir = tmp_path / "empty"
    empty_dir.mkdir()
    foreign = tmp_path / "foreign.mcap"  # a valid MCAP, but not a hydrocascade log
    from mcap.writer import Writer

    with open(foreign, "wb") as f:
        w = Writer(f)
        w.start()
        w.finish()
    for bad in (tmp_path / "missing.mcap", not_mcap, empty_dir, foreign):
        plots = tmp_path / f"plots-{bad.name}"
        assert main(["analyze", good, str(bad), "--plots", str(plots)]) == 2, bad
        captured = capsys.readouterr()
        assert str(bad) in captured.err and captured.out == ""
        assert not plots.exists()
    with pytest.raises(ConfigError, match="not an MCAP log"):
        analyze_paths([not_mcap])
    # --plots onto a file
    f = tmp_path / "a_file"
    f.write_text("x")
    assert main(["analyze", good, "--plots", str(f)]) == 2
    assert f.read_text() == "x"


def test_truncated_log_is_analysed_as_incomplete(runs, tmp_path, capsys):
    src = runs["with"].directory / "run.mcap"
    cut = tmp_path / "cut.mcap"
    data = src.read_bytes()
    cut.write_bytes(data[: len(data) // 2])
    results, _ = analyze_paths([cut])
    r = results[str(cut)]
    assert r["status"] == "incomplete"
    assert 0 < r["metrics"]["samples"] < runs["with"].result.metrics["samples"]
    shutil.copy(src, tmp_path / "whole.mcap")
    assert analyze_paths([tmp_path / "whole.mcap"])[0][str(tmp_path / "whole.mcap")][
        "status"] == "ok"


def test_plain_mcap_script_agrees(runs):
    """scripts/analyze_mcap.py reads the log without hydrocascade and finds the same RMS."""
    import re
    import subprocess
    import sys

    script = Path(__file__).resolve().parents[1] / "scripts" / "analyze_mcap.py"
    src = script.read_text()
    assert not re.search(r"^\s*(import|from)\s+hydrocascade", src, re.M)
    out = subprocess.run([sys.executable, str(script), str(runs["with"].directory / "run.mcap")],
                         capture_output=True, text=True, timeout=60, check=True).stdout
    rms = float(re.search(r"shoulder: RMS \|q - q_d\| = (\S+) rad", out).group(1))
    assert rms == pytest.approx(runs["with"].result.metrics["joints"]["shoulder"]["rms_error"],
                                rel=1e-4)
    assert "status: ok" in out and "attachment model.xml" in out
