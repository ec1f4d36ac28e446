"""The controller API: a user controller from a file, its telemetry in run.mcap and run.rrd,
its compiled form, the loader's errors, and the cached loop of a user kernel."""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from hydrocascade.cli import main
from hydrocascade.config import ConfigError, load_config
from hydrocascade.logfields import FIXED_FIELDS, TelemetryField, fields_for
from hydrocascade.logs import load_run

REPO = Path(__file__).resolve().parents[1]
EXAMPLE = REPO / "examples" / "pd_cylinder.py"


@pytest.fixture(scope="module")
def user_dir(tmp_path_factory) -> Path:
    """A folder with my_ctrl.py (the example): one path for the module's tests, so that the
    loop of its compiled form is compiled once (then read from numba's cache)."""
    d = tmp_path_factory.mktemp("user")
    shutil.copy(EXAMPLE, d / "my_ctrl.py")
    return d


def _config(d: Path, cls: str, duration: float = 0.5, name: str = "my.toml") -> Path:
    """A configuration next to my_ctrl.py naming my_ctrl.py:<cls> (a relative path)."""
    (d / name).write_text(
        f'[controller]\nkind = "my_ctrl.py:{cls}"\n[controller.params]\nK_p = 3000.0\n'
        f"K_d = 20.0\n[simulation]\nduration = {duration}\n")
    return d / name


@pytest.mark.parametrize("cls", ["CylinderPD", "CylinderPDCompiled"])
def test_user_controller_from_a_file_logs_its_telemetry(tmp_path, user_dir, cls, capsys,
                                                       monkeypatch):
    """controller.kind = "my_ctrl.py:<Class>" (relative to the configuration file, run from
    another directory): the run ends ok and the declared telemetry is in run.mcap and
    run.rrd, the cascade's is not."""
    d = user_dir
    cfg = _config(d, cls, name=f"{cls}.toml")
    monkeypatch.chdir(tmp_path)  # not the controller's folder
    out = tmp_path / "run"
    assert main(["simulate", str(cfg), "--out", str(out)]) == 0, capsys.readouterr().err
    log = load_run(out / "run.mcap")
    assert log.status == "ok"
    ctl = log.topics["/controller/state"]
    assert {"length_error", "length_rate_error", "measured_q", "measured_p_a"} <= set(ctl)
    assert "f_friction_estimate" not in ctl and "lyapunov_V" not in ctl
    e = ctl["length_error"]
    assert e.shape == (len(log), 1) and np.all(np.isfinite(e)) and np.max(np.abs(e)) > 0
    # the telemetry is the PD's error: J0 (q_d - q) with J0 > 0 on the paper's arm
    q_err = log.topics["/arm/state"]["q_error"][:, 0]
    assert np.corrcoef(e[:, 0], -q_err)[0, 1] > 0.99
    props = log.schemas["/controller/state"]["properties"]
    assert props["length_error"]["description"].startswith("m; J0 (q_d - q)")
    assert "indexed by cylinders" in props["length_error"]["description"]
    assert log.column_names("/controller/state")[:2] == ["length_error[cylinder1]",
                                                         "length_rate_error[cylinder1]"]
    # the rerun recording has the series
    from rerun.chunk import RrdReader

    paths = {str(p) for p in RrdReader(str(out / "run.rrd")).store().summary().entity_paths} \
        if hasattr(RrdReader(str(out / "run.rrd")).store().summary(), "entity_paths") else None
    if paths is None:
        text = repr(RrdReader(str(out / "run.rrd")).store().summary())
        assert "/controller/state/length_error/cylinder1" in text
    else:
        assert "/controller/state/length_error/cylinder1" in paths
    cfg_text = (out / "config.toml").read_text()
    assert f'my_ctrl.py:{cls}"' in cfg_text and str(d) in cfg_text  # resolved, absolute


def test_python_and_compiled_forms_agree(user_dir):
    """The example's two forms are the same law: the same log to rounding."""
    from hydrocascade.sim import Simulation

    d = user_dir
    res = {}
    for cls in ("CylinderPD", "CylinderPDCompiled"):
        cfg = load_config(_config(d, cls, 0.3, f"agree_{cls}.toml"))
        sim = Simulation(cfg)
        assert (sim.loaded.compiled is not None) == (cls == "CylinderPDCompiled")
        res[cls] = sim.run(keep_history=True)
    a, b = res["CylinderPD"].history, res["CylinderPDCompiled"].history
    for topic in ("/arm/state", "/cylinder/state", "/controller/state"):
        for f in a[topic]:
            np.testing.assert_allclose(a[topic][f], b[topic][f], rtol=1e-9, atol=1e-12,
                                       err_msg=f"{topic} {f}")


BAD_FILES = {
    "no_update.py": ("class C:\n    def __init__(self, ctx): pass\n"
                     "    def reset(self, t, m): pass\n"),
    "three.py": ("import numpy as np\nclass C:\n    def __init__(self, ctx): pass\n"
                 "    def reset(self, t, m): pass\n"
                 "    def update(self, t, m): return np.zeros(3)\n"),
    "nan.py": ("import numpy as np\nclass C:\n    def __init__(self, ctx): pass\n"
               "    def reset(self, t, m): pass\n"
               "    def update(self, t, m): return np.full(1, np.nan if t > 0.2 else 0.0)\n"),
    "raises.py": ("class C:\n    def __init__(self, ctx): pass\n    def reset(self, t, m): pass\n"
                  "    def update(self, t, m): raise ZeroDivisionError('my bug')\n"),
    "ctor.py": ("class C:\n    def __init__(self, ctx): raise ValueError('K_x must be > 0')\n"
                "    def reset(self, t, m): pass\n    def update(self, t, m): return [0.0]\n"),
    "syntax.py": "class C(:\n",
    "nan_kernel.py": (
        "import numpy as np\nfrom typing import NamedTuple\n"
        "from hydrocascade.controllers import Compiled, CompiledController, kernel\n"
        "class R(NamedTuple):\n    k: np.ndarray\n"
        "@kernel\ndef upd(t, meas, rec, u):\n    for i in range(u.shape[0]):\n"
        "        u[i] = np.nan if t > 0.25 else 0.0\n"
        "class C(CompiledController):\n    def __init__(self, ctx):\n"
        "        self.compiled = Compiled(upd, R(np.zeros(1)))\n"),
    "typo_kernel.py": (
        "import numpy as np\nfrom typing import NamedTuple\n"
        "from hydrocascade.controllers import Compiled, CompiledController, kernel\n"
        "class R(NamedTuple):\n    k: np.ndarray\n"
        "@kernel\ndef upd(t, meas, rec, u):\n    u[0] = rec.gain\n"
        "class C(CompiledController):\n    def __init__(self, ctx):\n"
        "        self.compiled = Compiled(upd, R(np.zeros(1)))\n"),
    "alloc_hot_kernel.py": (
        "import numpy as np\nfrom typing import NamedTuple\n"
        "from hydrocascade.controllers import Compiled, CompiledController, hot_kernel\n"
        "class R(NamedTuple):\n    k: np.ndarray\n"
        "@hot_kernel\ndef upd(t, meas, rec, u):\n    w = np.zeros(u.shape[0])\n"
        "    u[0] = w[0]\n"
        "class C(CompiledController):\n    def __init__(self, ctx):\n"
        "        self.compiled = Compiled(upd, R(np.zeros(1)))\n"),
    "dict_record.py": (
        "import numpy as np\nfrom typing import NamedTuple\n"
        "from hydrocascade.controllers import Compiled, CompiledController, kernel\n"
        "class R(NamedTuple):\n    k: np.ndarray\n    table: object\n"
        "@kernel\ndef upd(t, meas, rec, u):\n    u[0] = rec.k[0]\n"
        "class C(CompiledController):\n    def __init__(self, ctx):\n"
        "        self.compiled = Compiled(upd, R(np.zeros(1), {'gain': 1.0}))\n"),
}

BAD = [
    # (kind, files, exit code, fragments of the message)
    ("'fancy'", [], 2, ["controller.kind = 'fancy'", "unknown controller", "cascade", "pid"]),
    ("'casade'", [], 2, ["did you mean 'cascade'"]),
    ("'missing.py:C'", [], 2, ["missing.py:C", "no such file"]),
    ("'three.py:Nope'", ["three.py"], 2, ["three.py:Nope", "no class 'Nope'", "C"]),
    ("'no_update.py:C'", ["no_update.py"], 2, ["no_update.py:C", "no update(t, meas)"]),
    ("'syntax.py:C'", ["syntax.py"], 2, ["syntax.py:C", "could not be loaded", "SyntaxError"]),
    ("'nonexistent_pkg.mod:C'", [], 2, ["cannot import module 'nonexistent_pkg.mod'"]),
    ("'ctor.py:C'", ["ctor.py"], 2, ["controller 'ctor.py:C' could not be constructed",
                                     "K_x must be > 0"]),
    ("'typo_kernel.py:C'", ["typo_kernel.py"], 2,
     ["controller 'typo_kernel.py:C'", "compiled.update does not compile", "gain"]),
    ("'alloc_hot_kernel.py:C'", ["alloc_hot_kernel.py"], 2,
     ["controller 'alloc_hot_kernel.py:C'", "compiled.update allocates an array",
      "@hot_kernel", "@kernel"]),
    ("'dict_record.py:C'", ["dict_record.py"], 2,
     ["controller 'dict_record.py:C'", "compiled.record cannot be passed to a compiled kernel",
      "NamedTuple of numpy arrays"]),
    ("'three.py:C'", ["three.py"], 3, ["controller 'three.py:C'", "3 valve command(s)",
                                       "expected 1", "cylinder1"]),
    ("'nan.py:C'", ["nan.py"], 3, ["controller 'nan.py:C'", "non-finite valve command"]),
    ("'raises.py:C'", ["raises.py"], 3, ["controller 'raises.py:C'", "ZeroDivisionError",
                                         "my bug"]),
    ("'nan_kernel.py:C'", ["nan_kernel.py"], 3, ["controller 'nan_kernel.py:C'",
                                                 "compiled update wrote a non-finite"]),
]


@pytest.mark.parametrize("kind,files,code,fragments", BAD, ids=[b[0] for b in BAD])
def test_bad_controllers(tmp_path, monkeypatch, capsys, kind, files, code, fragments):
    for f in files:
        (tmp_path / f).write_text(BAD_FILES[f])
    monkeypatch.chdir(tmp_path)
    out = tmp_path / "run"
    rc = main(["simulate", "--set", f"controller.kind={kind}", "--set",
               "simulation.duration=0.4", "--out", str(out), "--no-rerun"])
    err = capsys.readouterr().err
    assert rc == code, err
    for frag in fragments:
        assert frag in err, (frag, err)
    if code == 2:
        assert not out.exists()  # nothing written
    else:
        summary = json.loads((out / "summary.json").read_text())
        assert summary["status"] == "diverged"
        assert load_run(out / "run.mcap").status == "diverged"


def test_bad_params_of_a_builtin(capsys):
    assert main(["config", "--set", "controller.kind='pid'", "--set",
                 "controller.params.K_q=3"]) == 2
    err = capsys.readouterr().err
    assert "controller.params.K_q" in err and "did you mean 'controller.params.K_p'" in err
    assert main(["config", "--set", "controller.kind='pid'", "--set",
                 "controller.params.K_p=-1"]) == 2
    assert "controller.params.K_p = -1.0" in capsys.readouterr().err


def test_builtin_params_are_resolved_into_the_configuration():
    cfg = load_config(overrides=["controller.kind='pid'", "controller.params.K_p=12"])
    assert cfg.controller.params["K_p"] == 12.0
    assert set(cfg.controller.params) == {"K_p", "K_i", "K_d", "k_ff", "deadzone_inverse"}


def test_telemetry_declarations_are_checked():
    with pytest.raises(ValueError, match="fixed log field"):
        fields_for([TelemetryField("q", "rad", "joint")], "controller 'x'")
    with pytest.raises(ValueError, match="declared twice"):
        fields_for([TelemetryField("a", "1", "scalar"), TelemetryField("a", "1", "scalar")])
    with pytest.raises(ValueError, match="shape = 'matrix'"):
        fields_for([TelemetryField("a", "1", "matrix")])
    with pytest.raises(ValueError, match="identifier"):
        fields_for([TelemetryField("a b", "1", "scalar")])
    t = fields_for([("x", "m", "cylinder", "an x"), ("V", "J", "scalar")])
    names = [f.name for f in t.fields]
    # the controller's fields come before the measured values, the fixed fields all stay
    assert names.index("x") < names.index("measured_q")
    assert {f.name for f in FIXED_FIELDS} <= set(names)
    n, start, col, tel_col = t.layout(2, 2)
    assert tel_col == start["x"] and start["V"] == tel_col + 2 and t.telemetry_width(2, 2) == 3


def test_bad_kind_in_a_configuration_file_names_it(tmp_path, capsys):
    (tmp_path / "c.toml").write_text('[controller]\nkind = "pid:"\n')
    assert main(["config", str(tmp_path / "c.toml")]) == 2
    assert "controller.kind = 'pid:'" in capsys.readouterr().err
    with pytest.raises(ConfigError, match="unknown controller"):
        load_config(overrides=["controller.kind='PID'"])


def _run_py(code: str, env_extra: dict | None = None, cwd: Path = REPO) -> str:
    env = dict(os.environ, PYTHONPATH=os.pathsep.join([str(REPO),
                                                       os.environ.get("PYTHONPATH", "")]))
    env.update(env_extra or {})
    res = subprocess.run([sys.executable, "-c", code], cwd=cwd, env=env, capture_output=True,
                         text=True, timeout=600)
    assert res.returncode == 0, res.stderr[-3000:]
    return res.stdout


def test_the_loop_of_a_user_kernel_is_cached_across_processes(user_dir):
    """A compiled controller in a file gets a loop of its own, compiled once and read from
    numba's cache by the next process (not compiled again)."""
    cfg = _config(user_dir, "CylinderPDCompiled", 0.05, "cached.toml")
    code = ("from hydrocascade.config import load_config; from hydrocascade.sim import "
            "Simulation; from hydrocascade._loop import loop_for; "
            f"s = Simulation(load_config({str(cfg)!r})); r = s.run(); "
            "f = loop_for(s.loaded.compiled.update); "
            "print(r.status, sum(f.stats.cache_hits.values()), sum(f.stats.cache_misses.values()))")
    _run_py(code)  # compiles (or finds it already)
    status, hits, misses = _run_py(code).split()
    assert status == "ok" and int(hits) >= 1 and int(misses) == 0


def test_a_user_kernel_gives_the_same_numbers_uncompiled(user_dir):
    """NUMBA_DISABLE_JIT=1: the compiled controller's kernel and the loop as plain Python."""
    cfg = _config(user_dir, "CylinderPDCompiled", 0.05, "plain.toml")
    code = ("import json; from hydrocascade.config import load_config; "
            "from hydrocascade.sim import Simulation; "
            f"r = Simulation(load_config({str(cfg)!r})).run(); "
            "print(json.dumps(r.metrics))")
    compiled = _run_py(code)
    plain = _run_py(code, {"NUMBA_DISABLE_JIT": "1"})
    assert json.loads(plain) == json.loads(compiled)
