"""MuJoCo's profiling timers: off in the project's own processes, as the user has them in a
program of their own, and no number of a run depends on them."""

from __future__ import annotations

import os
import subprocess
import sys

import mujoco
from same_run import assert_same_run  # tests/same_run.py (pytest puts tests/ on sys.path)

from hydrocascade import _mjc
from hydrocascade.batch import process_pool
from hydrocascade.config import load_config
from hydrocascade.sim import Simulation

ENV = "HYDROCASCADE_MUJOCO_TIMERS"
_STEP_TIMER = int(mujoco.mjtTimer.mjTIMER_STEP)

# a fresh interpreter: steps a small model, prints whether the timers ran and what they hold
_PROBE = f"""
import mujoco
from hydrocascade import _mjc
m = mujoco.MjModel.from_xml_string(
    '<mujoco><worldbody><body><joint/><geom size=".1"/></body></worldbody></mujoco>')
d = mujoco.MjData(m)
for _ in range(100):
    mujoco.mj_step(m, d)
print(_mjc.timers_on(), d.timer[{_STEP_TIMER}].duration > 0)
"""


def _probe(value: str | None) -> subprocess.CompletedProcess:
    env = {k: v for k, v in os.environ.items() if k != ENV}
    if value is not None:
        env[ENV] = value
    return subprocess.run([sys.executable, "-c", _PROBE], env=env, capture_output=True,
                          text=True, timeout=120)


def test_the_variable_turns_the_timers_off_and_leaves_them_on_unset():
    off, on, unset = _probe("0"), _probe("1"), _probe(None)
    assert off.returncode == on.returncode == unset.returncode == 0, off.stderr + on.stderr
    assert off.stdout.split() == ["False", "False"]  # no callback, MjData.timer stays zero
    assert on.stdout.split() == ["True", "True"]
    assert unset.stdout.split() == ["True", "True"]  # a program of one's own: the bindings'


def test_a_bad_value_names_the_variable_and_what_is_allowed():
    bad = _probe("off")
    assert bad.returncode != 0
    assert f"{ENV}='off'" in bad.stderr and "allowed 0" in bad.stderr


def test_the_command_turns_them_off_unless_the_user_chose():
    code = ("import os, sys; sys.argv = ['hydrocascade', 'config']\n"
            "from hydrocascade.cli import main\n"
            "main()\n"
            "from hydrocascade import _mjc\n"
            f"print('TIMERS', os.environ['{ENV}'], _mjc.timers_on())\n")
    env = {k: v for k, v in os.environ.items() if k != ENV}
    out = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True,
                         text=True, timeout=120)
    assert out.returncode == 0, out.stderr
    assert out.stdout.splitlines()[-1] == "TIMERS 0 False"
    env[ENV] = "1"
    out = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True,
                         text=True, timeout=120)
    assert out.stdout.splitlines()[-1] == "TIMERS 1 True"


def test_pool_workers_turn_them_off_and_the_caller_keeps_its_own(monkeypatch):
    monkeypatch.delenv(ENV, raising=False)
    assert _mjc.apply_timer_setting()  # unset: as the bindings installed them
    ex = process_pool(1)
    try:
        assert ex.submit(_mjc.timers_on).result(timeout=120) is False
    finally:
        ex.shutdown()
    assert _mjc.timers_on()  # the library leaves the calling process as it was


def test_a_run_is_the_same_with_and_without_the_timers(monkeypatch):
    cfg = load_config(None, ["simulation.duration=1.5"])
    monkeypatch.setenv(ENV, "1")
    assert _mjc.apply_timer_setting()
    on = Simulation(cfg).run(pipeline=False, keep_history=True)
    monkeypatch.setenv(ENV, "0")
    try:
        assert not _mjc.apply_timer_setting()
        off = Simulation(cfg).run(pipeline=False, keep_history=True)
    finally:
        monkeypatch.setenv(ENV, "1")
        _mjc.apply_timer_setting()
    assert_same_run(on, off)
