"""A newcomer's first run: the compile notice, kernels compiled once for a pool of workers,
``python -m hydrocascade``, the progress line of ``experiment paper``.

The cold-cache tests point numba's cache at an empty directory (``NUMBA_CACHE_DIR``, which
the package's cache locators honour) in fresh processes, so they compile the kernels once
(15-35 s on 2 shared cores) and never touch the cache of the checkout.
"""

from __future__ import annotations

import io
import json
import os
import shutil
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import pytest

from hydrocascade._jit import COMPILE_NOTICE, HAVE_NUMBA

ROOT = Path(__file__).resolve().parents[1]

POOL_SCRIPT = textwrap.dedent('''
    """Two pool workers run 50 ms each; which kernels did each process compile?"""
    import json
    import sys


    def compiled():
        """Kernels of the package this process compiled (cache misses), by name."""
        from numba.core.dispatcher import Dispatcher

        out = {}
        for name, mod in list(sys.modules.items()):
            if name.split(".")[0] != "hydrocascade":
                continue
            for k, v in vars(mod).items():
                if isinstance(v, Dispatcher) and sum(v.stats.cache_misses.values()):
                    out[f"{name}.{k}"] = sum(v.stats.cache_misses.values())
        return out


    def worker(toml):
        """What this worker compiled for its run, written to a run directory with its MCAP
        log as a pool's runs are (a forked worker starts with the counts of its parent)."""
        import tempfile
        from pathlib import Path

        from hydrocascade.config import load_config_text
        from hydrocascade.runner import run_to_directory

        before = compiled()
        out = Path(tempfile.mkdtemp(prefix="hc-pool-check-")) / "run"
        run_to_directory(load_config_text(toml), out, rerun=False, handle_signals=False)
        return {k: n - before.get(k, 0) for k, n in compiled().items()
                if n > before.get(k, 0)}


    if __name__ == "__main__":
        from hydrocascade.batch import default_context, process_pool
        from hydrocascade.config import load_config, to_toml

        cfg = load_config(None, ["simulation.duration=0.05"])
        ctx = default_context(sys.argv[1] if len(sys.argv) > 1 else None)
        with process_pool(2, cfg, mp_context=ctx) as pool:
            workers = list(pool.map(worker, [to_toml(cfg)] * 2))
        import hydrocascade

        print(json.dumps({"workers": workers, "parent": compiled(),
                          "start_method": ctx.get_start_method(),
                          "package": hydrocascade.__file__}))
''')


PLANT_SCRIPT = textwrap.dedent('''
    """What the helper beside a cold warm-up compiles first: the loop's plant side."""
    import json
    import sys

    from hydrocascade import _jit
    from hydrocascade.config import load_config

    from pool_check import compiled

    assert _jit.warm_up_plant([load_config(None, ["simulation.duration=0.05"])]) == 1
    print(json.dumps(compiled()))
''')

#: what a real run compiles again after the helper's warm-up of the plant side: its loop
#: (the helper's is the loop for a controller called from Python) and the metrics' kernel,
#: which take the controller's kernels and telemetry, and the reference for the cascade's
#: own call (on a view of its work array, another array layout)
NOT_SHARED = {"hydrocascade._loop.run_steps", "hydrocascade.sim.run_steps",
              "hydrocascade.analysis.accumulate_block", "hydrocascade.sim.accumulate_block",
              "hydrocascade.trajectory.reference_at_kernel",
              "hydrocascade.trajectory._waypoints_at_k",
              "hydrocascade._loop.reference_at_kernel",
              "hydrocascade.controller.reference_at_kernel"}


def _run(args, cache: Path, **env) -> subprocess.CompletedProcess:
    e = dict(os.environ, NUMBA_CACHE_DIR=str(cache))
    e.pop("NUMBA_DISABLE_JIT", None)
    e.update(env)
    return subprocess.run([sys.executable, *args], env=e, capture_output=True, text=True,
                          timeout=300, cwd=cache.parent)


def test_python_m_hydrocascade(tmp_path):
    r = subprocess.run([sys.executable, "-m", "hydrocascade", "--help"], capture_output=True,
                       text=True, timeout=120, cwd=tmp_path)
    assert r.returncode == 0, r.stderr
    assert r.stdout.startswith("usage: hydrocascade ") and "simulate" in r.stdout
    r = subprocess.run([sys.executable, "-m", "hydrocascade", "config", "--set",
                        "controller.gains.K_D=123"], capture_output=True, text=True,
                       timeout=120, cwd=tmp_path)
    assert r.returncode == 0, r.stderr
    assert "K_D = 123" in r.stdout
    r = subprocess.run([sys.executable, "-m", "hydrocascade", "simulate", "--set", "nope=1"],
                       capture_output=True, text=True, timeout=120, cwd=tmp_path)
    assert r.returncode == 2 and r.stderr.startswith("error: ")


@pytest.mark.skipif(not HAVE_NUMBA, reason="numba is not installed: nothing is compiled")
def test_compile_notice_once_when_cold_and_workers_load_the_cache(tmp_path):
    cache = tmp_path / "numba-cache"
    script = tmp_path / "pool_check.py"
    script.write_text(POOL_SCRIPT)
    (tmp_path / "plant_first.py").write_text(PLANT_SCRIPT)

    # what the helper beside a cold warm-up compiles first (hydrocascade.batch.start_beside):
    # the plant's step, the sensors' sample, the log row, for the very argument types of a
    # real run, so that the warm-up's process finds them in the cache
    plant = _run([str(tmp_path / "plant_first.py")], cache)
    assert plant.returncode == 0, plant.stderr
    helper = json.loads(plant.stdout.strip().splitlines()[-1])
    for kernel in ("hydrocascade.actuators.plant_step", "hydrocascade._loop.write_row",
                   "hydrocascade._loop.sample_state", "hydrocascade._loop.arm_mobility"):
        assert kernel in helper, (kernel, sorted(helper))

    # cold: the parent compiles once (and says so, once) while the workers start as fresh
    # processes; the workers compile nothing; the parent compiles again none of what the
    # helper compiled but its own loop and the metrics' kernel
    cold = _run([str(script), "forkserver"], cache)
    assert cold.returncode == 0, cold.stderr
    assert cold.stderr.count(COMPILE_NOTICE) == 1, cold.stderr
    got = json.loads(cold.stdout)
    assert got["workers"] == [{}, {}], got["workers"]
    assert "hydrocascade._loop.run_steps" in got["parent"]
    assert set(got["parent"]) & set(helper) <= NOT_SHARED, sorted(set(got["parent"]) & set(helper))
    assert any(p.name.startswith("hydrocascade-warm-") for p in cache.rglob("*"))

    # warm: nothing compiled, no notice, in the parent (which loads the kernels before it
    # forks, the default on Linux) or in the workers (forked, or fresh processes)
    for method in ([None, "forkserver"] if sys.platform.startswith("linux") else [None]):
        warm = _run([str(script)] + ([method] if method else []), cache)
        assert warm.returncode == 0, warm.stderr
        assert COMPILE_NOTICE not in warm.stderr
        got = json.loads(warm.stdout)
        assert (got["workers"], got["parent"]) == ([{}, {}], {}), got
        assert method is not None or got["start_method"] == "fork"
    run = _run(["-m", "hydrocascade", "simulate", "--duration", "0.05", "--no-rerun",
                "--out", str(tmp_path / "run")], cache)
    assert run.returncode == 0, run.stderr
    assert COMPILE_NOTICE not in run.stderr
    assert "compiling" not in run.stderr

    # another copy of the same sources (as a checkout beside the installed package) loads
    # the same compiled kernels: the cache is keyed by the sources, not by where they are
    copy = tmp_path / "copy"
    shutil.copytree(ROOT / "hydrocascade", copy / "hydrocascade",
                    ignore=shutil.ignore_patterns("__pycache__"))
    shutil.copytree(ROOT / "models", copy / "models")
    script_copy = copy / "pool_check.py"
    script_copy.write_text(POOL_SCRIPT)
    other = _run([str(script_copy)], cache, PYTHONPATH=str(copy))
    assert other.returncode == 0, other.stderr
    assert COMPILE_NOTICE not in other.stderr
    got = json.loads(other.stdout)
    assert Path(got["package"]).resolve().parent == (copy / "hydrocascade").resolve()
    assert (got["workers"], got["parent"]) == ([{}, {}], {}), got
    assert not list((copy / "hydrocascade").rglob("*.nbi"))  # nothing cached in the copy
    versions = list((cache / "hydrocascade" / "kernels").iterdir())
    assert len(versions) == 1, versions

    # a copy whose recorders differ (their kernels are not in the package's stamp) keeps
    # its recorder kernels beside the original's: neither recompiles the other's
    with open(copy / "hydrocascade" / "recorders" / "mcap_log.py", "a") as f:
        f.write("\n# an edit of the recorders alone\n")

    def logged(root, name):
        r = _run(["-m", "hydrocascade", "simulate", "--duration", "0.05", "--no-rerun",
                  "--out", str(tmp_path / name)], cache, PYTHONPATH=str(root),
                 NUMBA_DEBUG_CACHE="1")
        assert r.returncode == 0, r.stderr
        return r.stdout + r.stderr

    assert "data saved" in logged(copy, "edited")  # its own recorder kernels
    assert "data saved" not in logged(ROOT, "original")  # the original's, as they were
    assert "data saved" not in logged(copy, "edited-again")
    assert len(list(versions[0].glob("recorders-*"))) == 2


def test_no_compile_notice_without_jit(tmp_path):
    cache = tmp_path / "numba-cache"  # empty: with the JIT on this would compile
    r = _run(["-m", "hydrocascade", "simulate", "--duration", "0.02", "--no-rerun",
              "--no-mcap", "--out", str(tmp_path / "run")], cache, NUMBA_DISABLE_JIT="1")
    assert r.returncode == 0, r.stderr
    assert "compiling" not in r.stderr
    assert not cache.exists() or not any(cache.rglob("*.nbi"))


class _Terminal(io.StringIO):
    def isatty(self) -> bool:
        return True


def test_experiment_paper_shows_progress_on_a_terminal(tmp_path, monkeypatch):
    from hydrocascade.experiments import paper

    term = _Terminal()
    monkeypatch.setattr(sys, "stderr", term)
    cfgs = paper._configs(["simulation.duration=0.5"])
    runs = paper._run_all(cfgs, tmp_path, force=False, parallel=True)
    assert {r["status"] for r in runs.values()} == {"ok"}
    lines = term.getvalue()
    # the progress line of ``hydrocascade simulate``, redrawn, for the slower of the two runs
    assert "\rexperiment paper, 2 runs [" in lines and "/0.50 s" in lines
    assert "x real time)" in lines and lines.endswith("\n")
    for name in paper.VARIANTS:
        assert (tmp_path / name / "summary.json").is_file()


def test_the_kernel_cache_keeps_the_most_recent_versions(tmp_path):
    from hydrocascade._jit import _prune_versions

    kernels = tmp_path / "kernels"
    for i, name in enumerate(["old1", "old2", "new1", "new2", "current"]):
        (kernels / name).mkdir(parents=True)
        (kernels / name / "x.nbi").write_bytes(b"")
        os.utime(kernels / name, (1000.0 + i, 1000.0 + i))
    os.utime(kernels / "current", (1.0, 1.0))  # in use now, however old its time
    _prune_versions(str(kernels), "current", 3)
    assert sorted(p.name for p in kernels.iterdir()) == ["current", "new1", "new2"]
    assert (kernels / "current").stat().st_mtime > 1e9  # marked as used now
    _prune_versions(str(tmp_path / "missing"), "current", 3)  # nothing there: nothing done


@pytest.mark.skipif(not HAVE_NUMBA, reason="numba is not installed: nothing is cached")
def test_kernels_are_cached_by_version_and_fall_back_when_it_cannot_be_written(tmp_path,
                                                                               monkeypatch):
    """Where a kernel's cache goes: ``<NUMBA_CACHE_DIR or the user's cache>/hydrocascade/
    kernels/<version>/`` (the package's folder structure below it), the same for every
    copy of the sources; a place that cannot be written hands over to numba's own."""
    from numba.core import caching

    from hydrocascade import _jit
    from hydrocascade._loop import run_steps
    from hydrocascade.controllers import pid

    impl = getattr(caching, "CacheImpl", None) or caching._CacheImpl
    shared = impl._locator_classes[0]
    assert shared.__name__ == "PackageSharedCacheLocator"
    py = getattr(run_steps, "py_func", run_steps)
    monkeypatch.setenv("NUMBA_CACHE_DIR", str(tmp_path / "c"))
    loc = shared.from_function(py, py.__code__.co_filename)
    path = Path(loc.get_cache_path())
    assert path.parent == tmp_path / "c" / "hydrocascade" / "kernels"
    assert path.name.startswith(_jit._kernel_sources_digest().hex()[:16] + "-numba")
    assert loc.get_source_stamp() == _jit._kernel_sources_digest()
    # a kernel of the controllers folder: below the same version, in a folder of its own
    sub = shared.from_function(getattr(pid.pid_update, "py_func", pid.pid_update),
                               pid.__file__)
    assert Path(sub.get_cache_path()) == path / "controllers"
    # a recorder's kernel: a folder per version of the recorders' own sources
    from hydrocascade.recorders import mcap_log

    rec = shared.from_function(getattr(mcap_log._chunk_breaks, "py_func",
                                       mcap_log._chunk_breaks), mcap_log.__file__)
    own = _jit._folder_digest(os.path.dirname(os.path.abspath(mcap_log.__file__)))
    assert Path(rec.get_cache_path()) == path / f"recorders-{own.hex()[:12]}"
    # a cache root that cannot be made (below a file): no shared locator, numba's own next
    (tmp_path / "file").write_text("")
    monkeypatch.setenv("NUMBA_CACHE_DIR", str(tmp_path / "file" / "c"))
    assert shared.from_function(py, py.__code__.co_filename) is None
    # a function outside the package is left to numba
    monkeypatch.setenv("NUMBA_CACHE_DIR", str(tmp_path / "c"))
    assert shared.from_function(_run, __file__) is None


def test_the_log_kernels_compile_beside_for_the_types_of_a_real_run(tmp_path):
    """What the pool's helper compiles on a cold cache, while the pool's process compiles the
    controller and the loop (hydrocascade._jit.warm_up_logs, with a controller in plain
    Python and blocks of zeros), is the log side's kernels for the very argument types of
    the warm-up and of a real logged run: after it, they add no signature to a log-side
    kernel (so their process finds in the cache what the helper put there), and it adds
    none to any kernel after them (it compiles nothing they do not use)."""
    if not HAVE_NUMBA:
        pytest.skip("numba is not installed")
    script = tmp_path / "sigs.py"
    script.write_text(textwrap.dedent('''
        import json, sys, tempfile
        from pathlib import Path
        from numba.core.dispatcher import Dispatcher
        from hydrocascade import _jit
        from hydrocascade.config import load_config
        from hydrocascade.runner import run_to_directory

        def signatures():
            out = {}
            for name, mod in list(sys.modules.items()):
                if name.split(".")[0] == "hydrocascade":
                    for k, v in vars(mod).items():
                        if isinstance(v, Dispatcher):
                            out[f"{name}.{k}"] = {str(s) for s in v.signatures}
            return out

        def added(before, after, which=lambda k: True):
            return {k: sorted(v - before.get(k, set())) for k, v in after.items()
                    if which(k) and v - before.get(k, set())}

        log_side = lambda k: any(m in k for m in ("mcap_log", "foxglove_scene", "_blockstats"))
        cfg = load_config(None, ["simulation.duration=0.05"])
        if sys.argv[1] == "helper first":
            n = _jit.warm_up_logs([cfg])
            before = signatures()
            _jit.warm_up([cfg], load=True)
            with tempfile.TemporaryDirectory() as d:
                run_to_directory(cfg, Path(d) / "run", rerun=False)
            after = signatures()
            new = added(before, after, log_side)
        else:
            _jit.warm_up([cfg], load=True)
            with tempfile.TemporaryDirectory() as d:
                run_to_directory(cfg, Path(d) / "run", rerun=False)
            before = signatures()
            n = _jit.warm_up_logs([cfg])
            after = signatures()
            new = added(before, after)
        print(json.dumps({"runs": n, "new": new,
                          "used": sorted(k for k, v in after.items() if v and log_side(k))}))
    '''))
    env = {k: v for k, v in os.environ.items() if k != "NUMBA_DISABLE_JIT"}
    for order in ("helper first", "helper last"):
        r = subprocess.run([sys.executable, str(script), order], capture_output=True,
                           text=True, timeout=600, env=env)
        assert r.returncode == 0, r.stderr
        got = json.loads(r.stdout.strip().splitlines()[-1])
        assert got["runs"] == 1, order
        assert got["new"] == {}, (order, got["new"])
        for kernel in ("hydrocascade.recorders.mcap_log._encode_rows",
                       "hydrocascade.recorders.foxglove_scene._encode_samples",
                       "hydrocascade._blockstats.block_check"):
            assert kernel in got["used"], (order, kernel)


def test_the_helper_beside_runs_only_on_a_cold_cache_with_two_cores_and_is_ended(
        monkeypatch, capsys):
    import multiprocessing as mp

    from hydrocascade import _jit, batch
    from hydrocascade.config import load_config

    ctx = mp.get_context("fork" if sys.platform.startswith("linux") else "spawn")
    cfg = load_config(None, ["simulation.duration=0.05"])
    asked = []

    def cold(configs, limit=4, logs=True):
        asked.append(logs)
        return list(configs)

    monkeypatch.setattr(_jit, "cold", lambda configs, limit=4, logs=True: [])
    assert batch.start_beside([cfg], mp_context=ctx).proc is None  # nothing cold
    monkeypatch.setattr(_jit, "cold", cold)
    monkeypatch.setattr(os, "cpu_count", lambda: 1)
    assert batch.start_beside([cfg], mp_context=ctx).proc is None  # one core
    monkeypatch.undo()
    monkeypatch.setattr(_jit, "cold", cold)
    monkeypatch.setattr(_jit._Notice, "said", False)
    capsys.readouterr()
    with batch.compiling_beside([cfg], logs=False, mp_context=ctx) as beside:
        assert asked == [False]  # runs without logs: their own marker
        helper = beside.proc  # loads the kernels: the cache is warm
        assert helper is not None
        helper.join(120)
        assert helper.exitcode == 0
    assert beside.proc is None
    # the compile notice is said once, at the start, by this process alone
    assert capsys.readouterr().err.count(COMPILE_NOTICE) == 1
    batch.start_beside([cfg], mp_context=ctx).stop()
    assert COMPILE_NOTICE not in capsys.readouterr().err
    slow = ctx.Process(target=time.sleep, args=(60,), daemon=True)
    slow.start()
    batch.Beside(slow).stop()  # a helper still at work when the warm-up is done is ended
    assert not slow.is_alive()


def test_a_helper_forked_beside_log_writers_holds_none_of_their_pipes(tmp_path):
    """The helper of hydrocascade.batch.start_beside is forked from a process whose log
    writer may already run (hydrocascade simulate starts it first): it closes its copies
    of the writer's pipes (hydrocascade.recorders.process.release_inherited), so that the
    writer still sees its pipe close when the simulating process dies."""
    if not sys.platform.startswith("linux"):
        pytest.skip("fork and /proc: Linux")
    script = tmp_path / "pipes.py"
    script.write_text(textwrap.dedent('''
        import json, multiprocessing as mp, os, sys
        from hydrocascade.recorders import process

        def inodes():
            out = set()
            for name in os.listdir("/proc/self/fd"):
                try:
                    out.add(os.fstat(int(name)).st_ino)
                except OSError:
                    pass
            return out

        def helper(release, q):
            if release:
                process.release_inherited()
            q.put(sorted(inodes()))

        if __name__ == "__main__":
            process.prestart("rerun")
            (child,) = process._all
            pipes = [os.fstat(child.w).st_ino, os.fstat(child.r).st_ino]
            ctx = mp.get_context("fork")
            got = {}
            for release in (False, True):
                q = ctx.Queue()
                p = ctx.Process(target=helper, args=(release, q))
                p.start()
                held = set(q.get(timeout=60))
                p.join(60)
                got[str(release)] = [i in held for i in pipes]
            print(json.dumps(got))
    '''))
    r = subprocess.run([sys.executable, str(script)], capture_output=True, text=True,
                       timeout=120)
    assert r.returncode == 0, r.stderr
    got = json.loads(r.stdout.strip().splitlines()[-1])
    assert got == {"False": [True, True], "True": [False, False]}, got


def test_a_folder_of_data_leaves_the_warm_up_digest_as_it_is(tmp_path):
    """The installed package carries the bundled models as a folder of its own (data and an
    ``__init__.py``, beside its modules), its source checkout does not:
    both must name the same warm-up markers, or a checkout beside an installation would
    compile beside its runs (and say the compile notice) though every kernel is cached.
    A folder with a kernel changes the digest."""
    copy = tmp_path / "copy"
    shutil.copytree(ROOT / "hydrocascade", copy / "hydrocascade",
                    ignore=shutil.ignore_patterns("__pycache__"))

    def digest() -> str:
        r = subprocess.run([sys.executable, "-c", "from hydrocascade import _jit; "
                            "print(_jit._sources_digest(), _jit.__file__)"],
                           capture_output=True, text=True, timeout=120, cwd=tmp_path,
                           env=dict(os.environ, PYTHONPATH=str(copy)))
        assert r.returncode == 0, r.stderr
        value, where = r.stdout.split()
        assert Path(where).resolve().parent == (copy / "hydrocascade").resolve()
        return value

    before = digest()
    data = copy / "hydrocascade" / "models"
    shutil.copytree(ROOT / "models", data)
    assert digest() == before
    (data / "kernel.py").write_text("from hydrocascade._jit import jit\n\n\n@jit\n"
                                    "def f(x):\n    return x\n")
    assert digest() != before
