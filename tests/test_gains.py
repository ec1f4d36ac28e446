"""The gain conditions (hydrocascade.gains, ``hydrocascade check-gains``).

* every bundled rig: every cylinder and direction gets every condition, and the
  command runs;
* a cylinder that does not move is reported "not applicable" (holds trivially), not as
  failing on 0 > 0, and becomes applicable as soon as it moves;
* Eq. 20 from A20 against the printed Eq. 20, by hand;
* pressure-dependent friction: the worst case over [cavitation floor, supply] or over
  the run's mean chamber pressures, by hand, including the floor of the scale factor;
* ``--from RUN_DIR``: the run's own speeds and pressures, on a short run of the paper
  rig and of the paper's arm with the elbow free (reference speed 0, the closed loop
  moves); bad directories exit 2 with a sentence;
* docs/errata.md E12's numbers and E19's unit dependence.
"""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from hydrocascade.cli import main
from hydrocascade.config import load_config
from hydrocascade.gains import (
    CONDITIONS,
    Motion,
    evaluate,
    format_report,
    reference_motion,
    run_motion,
)
from hydrocascade.logs import load_run
from hydrocascade.rigs import bundled_rigs
from hydrocascade.runner import run_to_directory

ELBOW_FREE = ["arm.elbow_locked=false", "arm.elbow_angle=0.8"]
COUPLED = ("Eq. 20", "Eq. 20 from A20", "N_2 block positive definite")


def _by(conds):
    return {(c.name, c.cylinder, c.direction): c for c in conds}


@pytest.mark.parametrize("rig", [r.name for r in bundled_rigs()])
def test_every_bundled_rig(rig, capsys):
    cfg = load_config(overrides=[f"rig={rig}"])
    motion = reference_motion(cfg)
    conds = evaluate(cfg, motion=motion)
    assert len(conds) == len(motion.cylinders) * 2 * len(CONDITIONS)
    for c in conds:
        assert c.status in ("holds", "FAILS", "not applicable")
        assert c.applicable or c.holds
    # every cylinder of the bundled rigs moves in both directions along its reference
    assert np.all(motion.speed_plus > 0) and np.all(motion.speed_minus > 0)
    assert main(["check-gains", "--rig", rig]) == 0
    out = capsys.readouterr().out
    assert out.count("\n") == len(conds)
    assert main(["check-gains", "--rig", rig, "--json"]) == 0
    rows = json.loads(capsys.readouterr().out)
    assert {r["name"] for r in rows} == set(CONDITIONS)


def test_a_cylinder_without_motion_is_not_applicable_not_failing():
    cfg = load_config(overrides=ELBOW_FREE)
    motion = reference_motion(cfg)
    i = motion.cylinders.index("cylinder2")
    assert motion.speed_plus[i] == 0.0 and motion.speed_minus[i] == 0.0  # the elbow holds
    conds = _by(evaluate(cfg, motion=motion))
    for d in "+-":
        for name in COUPLED:
            c = conds[(name, "cylinder2", d)]
            assert not c.applicable and c.holds and c.status == "not applicable"
            assert "does not move" in c.reason and "0 m/s" in c.reason
        # the block condition's two sides are both 0 here: the comparison 0 > 0 it used to fail
        blk = conds[("N_2 block positive definite", "cylinder2", d)]
        assert blk.value == 0.0 and blk.bound == 0.0
        assert conds[("Eq. 19", "cylinder2", d)].applicable
    report = format_report(list(conds.values()))
    assert not [ln for ln in report.splitlines() if "cylinder2" in ln and "FAILS" in ln]
    assert "n/a" in report and "holds trivially" in report
    # the moving cylinder is judged as before: Eq. 20 as printed fails for extension
    assert conds[("Eq. 20", "cylinder1", "+")].status == "FAILS"
    # any speed at all makes the conditions apply again, and the block holds
    moved = _by(evaluate(cfg, ydot_max=1e-3))
    for name in COUPLED:
        assert moved[(name, "cylinder2", "+")].applicable
    assert moved[("N_2 block positive definite", "cylinder2", "+")].holds


def test_eq20_from_a20_beside_the_printed_form():
    K_obs, K_D = 50.0, 2000.0
    cfg = load_config(overrides=[f"controller.gains.K_obs={K_obs}",
                                 f"controller.gains.K_D={K_D}"])
    v = 0.05
    conds = _by(evaluate(cfg, ydot_max=v))
    motion = reference_motion(cfg)
    J = float(motion.jbar[0])
    s0, s1, F_c, F_s, v_s = 0.5e6, 127.2, 110.0, 150.0, 0.005
    gss = F_c + (F_s - F_c) * math.exp(-((v / v_s) ** 2))
    a = s0 * (2 / math.pi * math.atan(1e4 * v)) * v / gss
    printed = conds[("Eq. 20", "cylinder1", "+")]
    a20 = conds[("Eq. 20 from A20", "cylinder1", "+")]
    assert printed.bound == pytest.approx(0.5 * (J * a - J * J * K_obs) * s1, rel=1e-12)
    assert a20.bound == pytest.approx(0.5 * J * s1 * a - J * J * s1 * K_obs, rel=1e-12)
    # the printed form halves the J^2 sigma1 K_obs term: here the two disagree on K_D
    assert printed.bound - a20.bound == pytest.approx(0.5 * J * J * s1 * K_obs, rel=1e-9)
    assert a20.bound < K_D < printed.bound
    assert a20.holds and not printed.holds
    # A20 is the Gershgorin row of the block: where it holds, so does the block (with A18)
    assert conds[("Eq. 19", "cylinder1", "+")].holds
    assert conds[("N_2 block positive definite", "cylinder1", "+")].holds


def _nominal(cfg):
    return {(c.name, c.direction): c for c in evaluate(cfg)}


def test_pressure_dependent_friction_at_its_worst():
    base = load_config()
    nominal = _nominal(base)
    J = float(reference_motion(base).jbar[0])
    p_ref, k = 24.65e5, 4e-7
    # sigma1 rises with pressure, sigma0 does not: Eq. 19's bound is smallest and Eq. 20's
    # largest at the supply pressure (50 bar), the top of [cavitation floor, supply]
    cfg = load_config(overrides=["friction.pressure.enabled=true",
                                 "friction.pressure.k_sigma0=0.0",
                                 f"friction.pressure.k_sigma1={k}",
                                 "friction.pressure.k_F_c=0.0"])
    conds = {(c.name, c.direction): c for c in evaluate(cfg)}
    s1 = 127.2 * (1 + k * (50e5 - p_ref))
    eq19 = conds[("Eq. 19", "+")]
    assert eq19.bound == pytest.approx(2 * 0.5e6 / (s1 * J), rel=1e-12)
    assert eq19.inputs["p_mean"] == 50e5 and eq19.inputs["sigma1"] == pytest.approx(s1)
    eq20 = conds[("Eq. 20", "+")]
    assert eq20.bound == pytest.approx(nominal[("Eq. 20", "+")].bound * s1 / 127.2, rel=1e-9)
    assert "worst at mean chamber pressure 50 bar" in eq20.text
    # passivity is worst where sigma1 is largest, too
    assert conds[("LuGre passivity", "+")].value == pytest.approx(s1)

    # sigma0 falls towards low pressure and reaches the floor 0.05 below
    # p_ref - 0.95 / k = 5.65 bar: Eq. 19 at its worst there (the floor, not a negative stiffness)
    k0 = 5e-7
    cfg = load_config(overrides=["friction.pressure.enabled=true",
                                 f"friction.pressure.k_sigma0={k0}",
                                 "friction.pressure.k_sigma1=0.0",
                                 "friction.pressure.k_F_c=0.0"])
    eq19 = {(c.name, c.direction): c for c in evaluate(cfg)}[("Eq. 19", "+")]
    assert eq19.bound == pytest.approx(2 * 0.05 * 0.5e6 / (127.2 * J), rel=1e-12)
    assert eq19.inputs["p_mean"] <= p_ref - 0.95 / k0 + 1.0

    # with the default factors (all 2e-7 1/Pa) sigma0/sigma1 does not depend on pressure:
    # Eq. 19 keeps its nominal bound; Eq. 20 grows with sigma1 to the supply pressure
    cfg = load_config(overrides=["friction.pressure.enabled=true"])
    conds = {(c.name, c.direction): c for c in evaluate(cfg)}
    assert conds[("Eq. 19", "+")].bound == pytest.approx(nominal[("Eq. 19", "+")].bound,
                                                         rel=1e-9)
    assert conds[("Eq. 20", "+")].bound > 1.4 * nominal[("Eq. 20", "+")].bound
    # without pressure dependence nothing is scaled
    assert all(c.inputs["p_mean"] is None for c in evaluate(base))


def test_pressure_range_from_a_motion():
    """Given the mean chamber pressures a run saw, the worst case lies inside them."""
    cfg = load_config(overrides=["friction.pressure.enabled=true"])
    ref = reference_motion(cfg)
    lo, hi = 20e5, 26e5
    run = Motion("run test", ref.cylinders, ref.jbar, ref.speed_plus, ref.speed_minus,
                 np.array([[lo, hi]]))
    wide = {(c.name, c.direction): c for c in evaluate(cfg, motion=ref)}
    narrow = {(c.name, c.direction): c for c in evaluate(cfg, motion=run)}
    eq20 = narrow[("Eq. 20", "+")]
    assert eq20.inputs["p_mean"] == hi
    s1 = 127.2 * (1 + 2e-7 * (hi - 24.65e5))
    assert eq20.inputs["sigma1"] == pytest.approx(s1)
    assert eq20.bound < wide[("Eq. 20", "+")].bound
    # plain Python values: --json must serialise them, with or without numba
    for c in narrow.values():
        assert type(c.holds) is bool and type(c.bound) is float
        json.dumps(c.as_dict())


@pytest.fixture(scope="module")
def short_runs(tmp_path_factory):
    """3 s runs: the paper rig, and its arm with the elbow free at 0.8 rad."""
    root = tmp_path_factory.mktemp("gainruns")
    out = {}
    for name, over in (("paper", []), ("elbow_free", ELBOW_FREE)):
        cfg = load_config(overrides=over + ["simulation.duration=3.0"])
        run_to_directory(cfg, root / name, rerun=False, handle_signals=False)
        out[name] = root / name
    return out


def test_from_a_run_uses_its_own_speeds_and_pressures(short_runs, capsys):
    for d in short_runs.values():
        cfg = load_config(d / "config.toml")
        log = load_run(d / "run.mcap")
        ydot = log.topics["/cylinder/state"]["ydot"]
        pm = 0.5 * (log.topics["/cylinder/state"]["p_a"] + log.topics["/cylinder/state"]["p_b"])
        m = run_motion(d / "run.mcap", cfg)
        assert m.cylinders == log.cylinder_names
        np.testing.assert_array_equal(m.speed_plus, np.maximum(ydot.max(axis=0), 0.0))
        np.testing.assert_array_equal(m.speed_minus, np.maximum(-ydot.min(axis=0), 0.0))
        np.testing.assert_array_equal(m.p_mean[:, 0], pm.min(axis=0))
        np.testing.assert_array_equal(m.p_mean[:, 1], pm.max(axis=0))
        conds = _by(evaluate(cfg, motion=m))
        for i, cyl in enumerate(m.cylinders):
            assert conds[("Eq. 20", cyl, "+")].inputs["ydot_max"] == m.speed_plus[i]
            assert conds[("Eq. 20", cyl, "-")].inputs["ydot_max"] == m.speed_minus[i]
        assert main(["check-gains", "--from", str(d)]) == 0
        out = capsys.readouterr().out
        assert out.startswith(f"motion from run {d}")
        assert main(["check-gains", "--from", str(d), "--json"]) == 0
        doc = json.loads(capsys.readouterr().out)
        assert set(doc) == {"motion", "reference", "conditions"}
        assert doc["motion"]["samples"] == len(log)
    # the free elbow: its reference stands still, the closed loop does not, so the
    # conditions that the reference leaves not applicable are judged on the run's speed
    d = short_runs["elbow_free"]
    cfg = load_config(d / "config.toml")
    m = run_motion(d / "run.mcap", cfg)
    ref = reference_motion(cfg)
    i = m.cylinders.index("cylinder2")
    assert ref.speed_plus[i] == 0.0 and m.speed_plus[i] > 1e-4  # m/s
    conds = _by(evaluate(cfg, motion=m))
    for name in COUPLED:
        assert conds[(name, "cylinder2", "+")].applicable


def test_from_bad_directories_exit_2(tmp_path, short_runs, capsys):
    empty = tmp_path / "empty"
    empty.mkdir()
    assert main(["check-gains", "--from", str(empty)]) == 2
    err = capsys.readouterr().err
    assert "no run.mcap and no config.toml" in err and str(empty) in err
    nocfg = tmp_path / "nocfg"
    nocfg.mkdir()
    (nocfg / "run.mcap").write_bytes((short_runs["paper"] / "run.mcap").read_bytes())
    assert main(["check-gains", "--from", str(nocfg)]) == 2
    assert "no config.toml" in capsys.readouterr().err
    assert main(["check-gains", "--from", str(tmp_path / "missing")]) == 2
    assert "no such run directory" in capsys.readouterr().err
    bad = tmp_path / "bad"
    bad.mkdir()
    (bad / "config.toml").write_text((short_runs["paper"] / "config.toml").read_text())
    (bad / "run.mcap").write_text("not a log\n")
    assert main(["check-gains", "--from", str(bad)]) == 2
    assert "not a readable run log" in capsys.readouterr().err
    assert main(["check-gains", "x.toml", "--from", str(short_runs["paper"])]) == 2
    assert "not both" in capsys.readouterr().err
    # the run's log and a configuration for another arm
    assert main(["check-gains", "--from", str(short_runs["paper"]),
                 "--set", "arm.elbow_locked=false"]) == 2
    assert "not the configuration's" in capsys.readouterr().err
    assert main(["check-gains", "--ydot-max", "-1"]) == 2
    assert "--ydot-max" in capsys.readouterr().err


def test_errata_e12_numbers():
    """1/m(v) with k_v = 1e4 s/m: the observer's over-estimate with zero correction."""
    def inv_m(v):
        return 1.0 / (2.0 / math.pi * math.atan(1e4 * v))

    assert inv_m(3e-3) == pytest.approx(1.022, abs=5e-4)
    assert inv_m(5e-3) == pytest.approx(1.013, abs=5e-4)
    assert inv_m(0.15e-3) == pytest.approx(1.6, abs=5e-3)
    assert inv_m(0.1e-3) == pytest.approx(2.0, rel=1e-12)


def test_errata_e19_units():
    """Eq. 19's bound depends on the unit of length, the exact block condition does not."""
    from types import SimpleNamespace

    from hydrocascade.gains import _numbers

    J, v = 0.14693, 0.0135
    bounds, ratios = [], []
    for L in (1.0, 1e3):  # lengths in metres, then in millimetres (forces in N)
        g = SimpleNamespace(K_obs=0.01, K_D=300.0 * L, k_v=1e4 / L)
        s = SimpleNamespace(v_s=0.005 * L, sigma2=105.15 / L)
        n = _numbers(g, J * L, v * L, s, 0.5e6 / L, 127.2 / L, 110.0, 150.0)
        bounds.append(n["bound19"])
        ratios.append(n["lhs"] / n["rhs"])
    assert bounds[0] == pytest.approx(5.35e4, rel=1e-3)
    assert bounds[1] == pytest.approx(53.5, rel=1e-3)
    assert ratios[1] == pytest.approx(ratios[0], rel=1e-9)
