"""What a new user reads: --version and --help, the commented configuration, the note on
Eq. 20, the warnings for runs that end "ok" on a rig that did not work, units in
summary.json, and plain sentences for log files that cannot be analysed."""

from __future__ import annotations

import argparse
import json
import re
import subprocess
import sys
import tomllib
from pathlib import Path

import pytest

from hydrocascade import __version__
from hydrocascade.analysis import (
    SATURATION_FRACTION,
    SUMMARY_UNITS,
    TRACKING_FLOOR,
    TRACKING_FRACTION,
    run_warnings,
)
from hydrocascade.cli import build_parser, gain_findings, main
from hydrocascade.config import Config, describe, load_config, to_toml

REPO = Path(__file__).resolve().parents[1]
HYDROCASCADE = str(Path(sys.executable).with_name("hydrocascade"))
LOW_SUPPLY = "valve.supply_pressure=5e5"  # 5 bar: the valve cannot hold the arm up


@pytest.fixture
def cwd(tmp_path, monkeypatch):
    d = tmp_path / "cwd"
    d.mkdir()
    monkeypatch.chdir(d)
    return d


# ----------------------------------------------------------------- version, help
def test_version_is_the_one_in_pyproject(capsys):
    with open(REPO / "pyproject.toml", "rb") as f:
        version = tomllib.load(f)["project"]["version"]
    assert __version__ == version
    assert main(["--version"]) == 0
    assert capsys.readouterr().out.strip() == f"hydrocascade {version}"


def _parsers(p: argparse.ArgumentParser, path: str = "hydrocascade"):
    yield path, p
    for a in p._actions:
        if isinstance(a, argparse._SubParsersAction):
            for name, sp in a.choices.items():
                yield from _parsers(sp, f"{path} {name}")


def test_every_option_of_every_command_has_help():
    seen = 0
    for path, p in _parsers(build_parser()):
        assert p.description, f"{path}: no description"
        for a in p._actions:
            if isinstance(a, argparse._HelpAction):
                continue
            if isinstance(a, argparse._SubParsersAction):
                for choice in a._choices_actions:
                    assert choice.help and choice.help.strip(), f"{path} {choice.dest}: no help"
                continue
            seen += 1
            assert a.help and a.help.strip() and a.help != argparse.SUPPRESS, \
                f"{path} {'/'.join(a.option_strings) or a.dest}: no help text"
    assert seen > 40


def test_help_shows_how_to_start(capsys):
    assert main(["--help"]) == 0
    out = capsys.readouterr().out
    assert "hydrocascade config > my.toml" in out and "exit status" in out


# ------------------------------------------------------------ commented config
def test_config_prints_units_and_ranges_and_loads_back(tmp_path, capsys):
    assert main(["config", "--set", "valve.supply_pressure=21e6",
                 "--set", "controller.model_error.arm.link1.mass=20"]) == 0
    text = capsys.readouterr().out
    assert "supply_pressure = 21000000.0  # Pa, (0, 1e9]" in text
    cfg = load_config(None, ["valve.supply_pressure=21e6",
                             "controller.model_error.arm.link1.mass=20"])
    p = tmp_path / "my.toml"
    p.write_text(text)
    assert load_config(p) == cfg
    # every key = value line carries a comment, which starts with its unit (if it has one)
    units = {k: u for k, u, _a, _d in describe()}
    table, keyed = "", 0
    for ln in text.splitlines():
        if ln.startswith("["):
            table = ln.strip("[]") + "."
        elif re.match(r"^[A-Za-z_]\w* = ", ln):
            keyed += 1
            key, _, comment = ln.partition("  # ")
            assert comment, ln
            unit = units[table + key.split(" = ")[0]]
            if unit not in ("", "-", "path"):
                assert comment.split(",")[0] == unit, ln
    # all but the free tables controller.model_error, controller.params, cylinders
    assert keyed == len(units) - 3
    # and the plain form is what a run writes as config.toml
    assert main(["config", "--no-comments"]) == 0
    assert capsys.readouterr().out == to_toml(Config())


def test_config_to_file_then_simulate_it(tmp_path):
    """The README's `hydrocascade config > my.toml`, then a run of my.toml."""
    my = tmp_path / "my.toml"
    with open(my, "w") as f:
        p = subprocess.run([HYDROCASCADE, "config"], stdout=f, stderr=subprocess.PIPE,
                           text=True, timeout=120, cwd=tmp_path)
    assert p.returncode == 0, p.stderr
    assert "# Pa" in my.read_text() and "# m/s" in my.read_text()
    p = subprocess.run([HYDROCASCADE, "simulate", str(my), "--duration", "0.1", "--no-rerun",
                        "--out", str(tmp_path / "run")], capture_output=True, text=True,
                       timeout=300, cwd=tmp_path)
    assert p.returncode == 0, p.stderr
    assert (tmp_path / "run" / "summary.json").is_file()
    assert sorted(f.name for f in tmp_path.iterdir()) == ["my.toml", "run"]


# -------------------------------------------------------------- the Eq. 20 note
def test_eq20_for_the_paper_gains_is_a_note():
    notes, warnings = gain_findings(Config())
    assert warnings == []
    assert len(notes) == 1
    n = notes[0]
    assert "paper's own gains" in n and "Eq. 20" in n and "sufficient condition" in n
    assert "docs/errata.md" in n and "converges" in n and "N_2 block line" not in n
    notes, _ = gain_findings(Config(), converged=False)
    assert "converges" not in notes[0]


def test_failing_eq19_is_a_warning():
    cfg = load_config(None, ["controller.gains.K_obs=1e6"])
    _notes, warnings = gain_findings(cfg)
    assert any(w.startswith("Eq. 19 does not hold") for w in warnings), warnings


@pytest.mark.parametrize("compensation", [True, False], ids=["with", "without"])
def test_the_paper_runs_print_the_note_once_and_no_warning(compensation, tmp_path, cwd,
                                                           capsys):
    """The whole 24 s of the paper's experiment, with and without friction compensation."""
    out = tmp_path / "run"
    argv = ["simulate", "--no-rerun", "--no-mcap", "--out", str(out)]
    assert main(argv + ([] if compensation else ["--no-compensation"])) == 0
    cap = capsys.readouterr()
    lines = cap.err.splitlines()
    assert len(lines) == 1 and lines[0].startswith("note: ") and "Eq. 20" in lines[0], cap.err
    summary = json.loads((out / "summary.json").read_text())
    assert summary["t_end"] == pytest.approx(24.0) and summary["warnings"] == []
    assert list(cwd.iterdir()) == []


def test_the_note_never_comes_with_an_error(tmp_path, cwd, capsys):
    out = tmp_path / "run"
    assert main(["simulate", "--duration", "0.5", "--no-rerun", "--out", str(out)]) == 0
    capsys.readouterr()
    # the same --out again: the error alone, no note before or after it
    assert main(["simulate", "--duration", "0.5", "--no-rerun", "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert err.startswith("error: --out") and "already holds a run" in err
    assert err.splitlines() == [err.strip()]  # one line: the error
    assert "note:" not in err and "Eq. 20" not in err
    # --strict too reports the unusable output first
    assert main(["simulate", "--duration", "0.5", "--strict", "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert "already holds a run" in err and "Eq. 20" not in err
    assert list(cwd.iterdir()) == []


# ------------------------------------------------- physical findings, summary.json
def test_low_supply_pressure_run_ends_ok_with_warnings(tmp_path, cwd, capsys):
    """At 5 bar supply the valve cannot hold the arm up: fully open all the time, the
    piston sinks onto its end stop with the rod side at the cavitation floor, the joint is
    far off the reference. Exit 0 (the run itself is sound), one warning line per finding,
    the same findings in summary.json."""
    out = tmp_path / "run"
    rc = main(["simulate", "--duration", "1", "--no-rerun", "--no-mcap", "--out", str(out),
               "--set", LOW_SUPPLY])
    cap = capsys.readouterr()
    assert rc == 0, cap.err
    assert cap.out.startswith("ok:")
    summary = json.loads((out / "summary.json").read_text())
    found = {w["code"]: w for w in summary["warnings"]}
    assert set(found) == {"valve_saturated", "end_stop", "tracking_error", "cavitation"}, found
    for w in found.values():
        assert set(w) == {"code", "subject", "message", "value", "threshold", "unit"}
        assert w["value"] > w["threshold"]
    assert found["valve_saturated"]["value"] > 0.99
    assert found["valve_saturated"]["threshold"] == SATURATION_FRACTION
    assert found["end_stop"]["value"] == summary["events"]["end_stop_contacts"] > 0
    assert found["tracking_error"]["value"] == summary["metrics"]["joints"]["shoulder"][
        "rms_error"] > 0.1
    warning_lines = [ln for ln in cap.err.splitlines() if ln.startswith("warning:")]
    assert warning_lines == [f"warning: {w['message']}" for w in summary["warnings"]]
    assert cap.err.rstrip().endswith(warning_lines[-1])  # at the end
    assert "converges" not in cap.err  # the Eq. 20 note claims nothing about this run
    assert list(cwd.iterdir()) == []


def test_the_findings_and_their_thresholds():
    ok_metrics = {"duration": 10.0,
                  "joints": {"j": {"rms_error": 0.009, "reference_span": 0.05}},
                  "cylinders": {"c": {"valve_saturation_time": 5.0}}}
    quiet = {"end_stop_contacts": 0, "end_stop_samples": 0, "cavitation_samples": 0}
    assert run_warnings(ok_metrics, quiet) == []
    # the tracking bound: 10 % of the reference's travel, at least 0.01 rad
    m = json.loads(json.dumps(ok_metrics))
    m["joints"]["j"] = {"rms_error": 0.02, "reference_span": 0.26}
    assert run_warnings(m, quiet) == []
    m["joints"]["j"]["rms_error"] = 0.027
    (w,) = run_warnings(m, quiet)
    assert w["code"] == "tracking_error" and w["threshold"] == pytest.approx(
        TRACKING_FRACTION * 0.26)
    m["joints"]["j"] = {"rms_error": 0.011, "reference_span": 0.0}
    assert run_warnings(m, quiet)[0]["threshold"] == TRACKING_FLOOR
    assert run_warnings(m, quiet, closed_loop=False) == []  # open loop: no reference
    m = json.loads(json.dumps(ok_metrics))
    m["cylinders"]["c"]["valve_saturation_time"] = 5.1
    assert [w["code"] for w in run_warnings(m, quiet)] == ["valve_saturated"]
    assert [w["code"] for w in run_warnings(ok_metrics, dict(quiet, cavitation_samples=3))] \
        == ["cavitation"]
    assert [w["code"] for w in run_warnings(ok_metrics, dict(quiet, end_stop_contacts=1,
                                                             end_stop_samples=40))] \
        == ["end_stop"]


def _leaves(d: dict, section: str = ""):
    for k, v in d.items():
        if isinstance(v, dict):
            yield from _leaves(v, k)
        else:
            yield section, k


def test_summary_names_the_unit_of_everything_it_reports(tmp_path, cwd, capsys):
    out = tmp_path / "run"
    assert main(["simulate", "--duration", "1", "--no-rerun", "--no-mcap", "--out",
                 str(out)]) == 0
    s = json.loads((out / "summary.json").read_text())
    assert s["units"] == SUMMARY_UNITS
    for key in ("status", "reason", "scenario", "t_end", "wall_time", "joint_names",
                "cylinder_names", "metrics", "events"):  # what was there before stays
        assert key in s
    names = [("", "t_end"), ("", "wall_time"), *_leaves(s["metrics"]), *_leaves(s["events"])]
    for section, name in names:
        assert name in s["units"] or f"{section}.{name}" in s["units"], (section, name)


# ---------------------------------------------------------------- bad log files
@pytest.fixture
def small_run(tmp_path_factory):
    base = tmp_path_factory.mktemp("small")
    assert main(["simulate", "--duration", "0.3", "--no-rerun", "--out",
                 str(base / "run")]) == 0
    return base / "run" / "run.mcap"


def test_bad_log_files_get_a_plain_sentence(small_run, tmp_path, cwd, capsys):
    capsys.readouterr()
    data = small_run.read_bytes()
    cases = {
        "not an MCAP": (REPO / "README.md", "is not an MCAP log: it is a text file"),
        "missing": (tmp_path / "nothere.mcap", "no such file or directory"),
        "empty": (tmp_path / "empty.mcap", "is an empty file, not an MCAP log"),
        "cut in the magic": (tmp_path / "cut5.mcap", "cut short after 5 bytes"),
        "cut before the configuration": (tmp_path / "cut.mcap", "cut short after 3000 bytes"),
        "binary": (tmp_path / "noise.mcap", "a binary file of another format"),
    }
    (tmp_path / "empty.mcap").write_bytes(b"")
    (tmp_path / "cut5.mcap").write_bytes(data[:5])
    (tmp_path / "cut.mcap").write_bytes(data[:3000])
    (tmp_path / "noise.mcap").write_bytes(bytes(range(256)) * 4)
    for name, (path, words) in cases.items():
        rc = main(["analyze", str(path)])
        cap = capsys.readouterr()
        assert rc == 2, (name, cap.err)
        lines = cap.err.splitlines()
        assert len(lines) == 1 and lines[0].startswith(f"error: {path}"), (name, cap.err)
        assert words in lines[0], (name, lines[0])
        assert not re.search(r"\(\d+, \d+", lines[0]), (name, lines[0])  # no byte tuples
        assert "Traceback" not in cap.err and cap.out == ""
    # a log cut in the middle is still analysed, as incomplete
    (tmp_path / "half.mcap").write_bytes(data[: len(data) // 2])
    assert main(["analyze", str(tmp_path / "half.mcap")]) == 0
    assert "incomplete" in capsys.readouterr().out
    assert list(cwd.iterdir()) == []
