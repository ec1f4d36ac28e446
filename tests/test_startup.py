"""What the command line imports: only what the command runs (docs/performance.md,
"Start-up"). Each case runs the real entry point in a fresh interpreter and lists the
modules it holds at the end (for ``simulate`` just before the command leaves)."""

from __future__ import annotations

import json
import subprocess
import sys
import textwrap

import pytest

#: libraries no command below uses (the analysis, study, RL and plotting commands do)
HEAVY = ("scipy.linalg", "scipy.signal", "scipy.optimize", "scipy.integrate", "matplotlib",
         "gymnasium", "ray", "pyarrow", "pandas", "rerun", "control", "PIL")
#: parts of the package a simulate run does not use
NOT_SIMULATE = ("hydrocascade.linearize", "hydrocascade.figures", "hydrocascade.studies",
                "hydrocascade.envs", "hydrocascade.compare", "hydrocascade.report",
                "hydrocascade.identification", "hydrocascade.batch",
                "hydrocascade.experiments", "hydrocascade.replay", "hydrocascade.logs",
                "hydrocascade.recorders.rerun_log")

_RUN = textwrap.dedent("""
    import gc, json, os, sys
    exit_now = os._exit

    def report(code):  # simulate leaves through os._exit once its files are written
        print(json.dumps({"modules": sorted(sys.modules), "gc": gc.isenabled(),
                          "frozen": gc.get_freeze_count()}), flush=True)
        exit_now(code)

    os._exit = report
    sys.argv = ["hydrocascade", *sys.argv[1:]]
    from hydrocascade.cli import main
    code = main()
    report(code)
""")


def _state(args: list[str], cwd) -> dict:
    p = subprocess.run([sys.executable, "-c", _RUN, *args], capture_output=True, text=True,
                       timeout=300, cwd=cwd)
    assert p.returncode == 0, p.stderr[-2000:]
    return json.loads(p.stdout.strip().splitlines()[-1])


def _modules(args: list[str], cwd) -> set[str]:
    return set(_state(args, cwd)["modules"])


def _loaded(mods: set[str], names) -> list[str]:
    return sorted(n for n in names if n in mods)


@pytest.mark.parametrize("args", [["--help"], ["simulate", "--help"]])
def test_help_imports_no_numerical_library(tmp_path, args):
    mods = _modules(args, tmp_path)
    assert _loaded(mods, HEAVY + ("numpy", "numba", "mujoco", "mcap", "foxglove")) == []
    assert _loaded(mods, NOT_SIMULATE + ("hydrocascade.sim", "hydrocascade.runner")) == []


def test_a_simulate_run_imports_only_what_it_uses(tmp_path):
    """Both logs, as a user runs it: rerun only in the log writer, none of the analysis,
    study, RL or plotting modules, and no scipy beyond numba's version check. The cyclic
    garbage collector, off during the start-up, is on again once the run has started,
    with the start-up's objects frozen."""
    out = tmp_path / "run"
    state = _state(["simulate", "--duration", "0.05", "--out", str(out)], tmp_path)
    assert state["gc"] is True and state["frozen"] > 10000, (state["gc"], state["frozen"])
    mods = set(state["modules"])
    assert "hydrocascade.sim" in mods and "hydrocascade.recorders.mcap_log" in mods
    assert _loaded(mods, HEAVY) == []
    assert _loaded(mods, NOT_SIMULATE) == []
    assert sorted(p.name for p in out.iterdir()) == ["config.toml", "run.mcap", "run.rrd",
                                                     "summary.json"]
    assert (out / "run.rrd").stat().st_size > 0
