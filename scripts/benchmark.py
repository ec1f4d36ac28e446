#!/usr/bin/env python
"""Benchmark of the physics-in-the-loop step: bare MuJoCo vs the full loop vs logs.

For the paper experiment on the default rig (``--set`` overrides apply to every case),
in one process, ``--repeats`` interleaved repeats of each case (medians, with the spread):

  (a)  the bare MuJoCo loop of the same model at the same timestep (``mj_step`` from
       Python, the arm held by the equilibrium force, no hydraulics): the yardstick, every
       time below is also given as a multiple of it, from the same repeat;
  (a') the same steps from a compiled loop;
  (b)  the full loop without logs (``Simulation(cfg).run()``: hydraulics, friction,
       controller, metrics), on one thread and pipelined (b');
  (c)  the full loop with the MCAP and rerun logs (``run_to_directory``, as
       ``hydrocascade simulate`` runs it), the logs written in line by the simulating
       thread, and (c') in the background (the default: run.rrd by a log-writing
       process, run.mcap on a thread);

then the cost of each part (compiled micro-loops of each kernel at the run's states; the
recorders and their hand-offs on the blocks of a 6 s run, CPU of the calling thread); and,
in fresh processes (skipped by ``--quick``): the start-up, ``hydrocascade simulate
--duration 0.1 --out DIR`` as a user types it (the console script, both logs, a warm numba
cache: a warm-up run, then ``--startup-repeats`` runs; median, min, max, the CPU of the
command and of its log writer, the load average), the whole command with a warm numba
cache interleaved (start-up, the 24 s experiment and a 96 s run, whose difference gives
the marginal cost of a simulated second), the resident memory
of a 24 s and a 600 s logged run (this process and the log writer), the start-up with a
cold cache, 8 logged runs on 1 and 2 worker processes, and the scipy ``solve_ivp`` model
of the same closed loop (``scripts/ivp_reference.py``) at matched accuracy.

    python scripts/benchmark.py --out benchmark.json            # everything (~10 min)
    python scripts/benchmark.py --quick --out benchmark.json    # in-process cases, parts
    python scripts/benchmark.py --startup --out startup.json    # the start-up only (~15 s)
    python scripts/benchmark.py --doc benchmark.json docs/performance.md   # its tables
"""

from __future__ import annotations

import argparse
import hashlib
import json
import os
import platform
import shutil
import statistics
import subprocess
import sys
import tempfile
import textwrap
import time
from pathlib import Path

from numba import njit

from hydrocascade._mjc import F_STEP1, F_STEP2, apply_timer_setting, call_md
from hydrocascade.actuators import plant_step
from hydrocascade.controller import cascade_update

ROOT = Path(__file__).resolve().parents[1]
PY = sys.executable
# the loop's steps compared with solve_ivp (the second-order coupling, the default): today's
# default (1 ms, 8 sub-steps), fewer sub-steps at 1 ms, and two finer steps (docs/timestep.md)
STEPS = [(1e-3, 2), (1e-3, 4), (1e-3, 8), (5e-4, 8), (2.5e-4, 8)]


# compiled micro-loops for the per-part costs (no Python between iterations); not cached on
# disk, so that they never inline a stale copy of the package's kernels
@njit
def _step_loop(fn, m, d, n):
    for _ in range(n):
        call_md(fn, m, d)


@njit
def _mj_loop(fns, m, d, n):
    for _ in range(n):
        call_md(fns[F_STEP1], m, d)
        call_md(fns[F_STEP2], m, d)


@njit
def _plant_loop(y, ydot, u, dt, n, args):
    for _ in range(n):
        plant_step(y, ydot, u, dt, args)


@njit
def _ctrl_loop(q, qd, pa, pb, n, T, args):
    for i in range(n):
        cascade_update(i * T, q, qd, pa, pb, args)


def _median(xs):
    return float(statistics.median(xs))


def _cfg(overrides, extra=()):
    from hydrocascade.config import load_config

    return load_config(None, list(overrides) + list(extra))


# ------------------------------------------------------------------------- (a) (b) (c)
def bare_mujoco(cfg, repeats: int) -> dict:
    """mj_step of the plant's model at its timestep, from Python and from a compiled loop."""
    import mujoco

    from hydrocascade._mjc import F_STEP, FNS
    from hydrocascade.sim import Simulation

    sim = Simulation(cfg)
    m = sim.m
    n = sim.n_steps
    py, nb = [], []
    for _ in range(repeats):
        d = mujoco.MjData(m)
        d.qpos[:] = sim.d.qpos
        d.ctrl[:] = sim.d.ctrl  # the equilibrium force: the arm stays put
        step = mujoco.mj_step
        w0 = time.perf_counter()
        for _k in range(n):
            step(m, d)
        py.append(time.perf_counter() - w0)
        d2 = mujoco.MjData(m)
        d2.qpos[:] = sim.d.qpos
        d2.ctrl[:] = sim.d.ctrl
        _step_loop(FNS[F_STEP], m._address, d2._address, 10)
        w0 = time.perf_counter()
        _step_loop(FNS[F_STEP], m._address, d2._address, n)
        nb.append(time.perf_counter() - w0)
    return {"steps": n, "wall_s": _median(py), "us_per_step": 1e6 * _median(py) / n,
            "compiled_wall_s": _median(nb), "compiled_us_per_step": 1e6 * _median(nb) / n,
            "all_wall_s": py}


def full_loop(cfg, repeats: int, pipeline: bool) -> dict:
    from hydrocascade.sim import Simulation

    walls, cpus, setup = [], [], []
    res = None
    for _ in range(repeats):
        s0 = time.perf_counter()
        sim = Simulation(cfg)
        setup.append(time.perf_counter() - s0)
        c0 = time.process_time()
        w0 = time.perf_counter()
        res = sim.run(pipeline=pipeline)
        walls.append(time.perf_counter() - w0)
        cpus.append(time.process_time() - c0)
    n = sim.n_steps
    j = res.metrics["joints"][res.joint_names[0]]
    return {"pipeline": pipeline, "steps": n, "wall_s": _median(walls),
            "us_per_step": 1e6 * _median(walls) / n, "cpu_s": _median(cpus),
            "cpu_us_per_step": 1e6 * _median(cpus) / n, "setup_s": _median(setup),
            "all_wall_s": walls, "rms_error": j["rms_error"], "max_abs_error": j["max_abs_error"]}


def logged_loop(cfg, repeats: int, background: bool) -> dict:
    """run_to_directory as ``hydrocascade simulate`` runs it, the logs in line (written by
    the simulating thread) or in the background (the default: run.rrd by a log-writing
    process, run.mcap on a thread)."""
    from hydrocascade.runner import run_to_directory

    walls, cpus = [], []
    sizes = {}
    for _ in range(repeats):
        out = Path(tempfile.mkdtemp(prefix="hc-bench-"))
        try:
            c0 = time.process_time()
            w0 = time.perf_counter()
            run_to_directory(cfg, out / "run", handle_signals=False, background_logs=background)
            walls.append(time.perf_counter() - w0)
            cpus.append(time.process_time() - c0)
            sizes = {f: (out / "run" / f).stat().st_size for f in ("run.mcap", "run.rrd")}
        finally:
            shutil.rmtree(out, ignore_errors=True)
    n = int(round(cfg.simulation.duration / cfg.simulation.timestep))
    return {"background": background, "steps": n, "wall_s": _median(walls),
            "us_per_step": 1e6 * _median(walls) / n, "cpu_s": _median(cpus),
            "real_time_factor": cfg.simulation.duration / _median(walls),
            "file_bytes": sizes, "all_wall_s": walls}


# --------------------------------------------------------------------------- the parts
def parts(cfg, repeats: int) -> dict:
    """Per-step cost of each part, from compiled micro-loops at the run's own states.

    The minimum over the repeats (the cost of the code, not of the machine's other jobs).
    """
    import numpy as np

    from hydrocascade._mjc import FNS
    from hydrocascade.recorders.base import BlockList
    from hydrocascade.recorders.mcap_log import McapRecorder
    from hydrocascade.recorders.rerun_log import RerunRecorder
    from hydrocascade.sim import Simulation

    # a run to 1 s, kept: the states and the log blocks the parts see
    sim = Simulation(cfg)
    keep = BlockList()
    res = sim.run([keep], pipeline=False)
    info = sim.run_info()
    n = 20000
    dt = sim.dt
    out = {}
    # MuJoCo: mj_step1 + mj_step2 of the plant from its initial state, the holding force
    # applied (as in case (a))
    import mujoco
    start = Simulation(cfg)
    best = []
    for _ in range(repeats):
        d = mujoco.MjData(start.m)
        d.qpos[:], d.ctrl[:] = start.d.qpos, start.d.ctrl
        _mj_loop(FNS, start.m._address, d._address, 10)
        w0 = time.perf_counter()
        _mj_loop(FNS, start.m._address, d._address, n)
        best.append((time.perf_counter() - w0) / n)
    out["mujoco_us_per_step"] = 1e6 * min(best)
    act = sim.actuators
    y, ydot = sim.arm.y(sim.d), sim.arm.ydot(sim.d)
    u = np.full(sim.n_c, 1.5)  # open: flows, pressures and friction all active
    best = []
    for _ in range(repeats):
        _plant_loop(y, ydot, u, dt, 10, act.record)
        w0 = time.perf_counter()
        _plant_loop(y, ydot, u, dt, n, act.record)
        best.append((time.perf_counter() - w0) / n)
    out["hydraulics_friction_us_per_step"] = 1e6 * min(best)
    c = sim.controller
    q, qd = sim.d.qpos[sim.arm.qpos_adr].copy(), sim.d.qvel[sim.arm.dof_adr].copy()
    best = []
    for _ in range(repeats):
        _ctrl_loop(q, qd, act.p_a.copy(), act.p_b.copy(), 10, c.T, c.record)
        w0 = time.perf_counter()
        _ctrl_loop(q, qd, act.p_a.copy(), act.p_b.copy(), n, c.T, c.record)
        best.append((time.perf_counter() - w0) / n)
    out["controller_us_per_sample"] = 1e6 * min(best)
    out["controller_us_per_step"] = out["controller_us_per_sample"] / sim.ctrl_every
    # logging: the recorders on the run's blocks, per simulated second and per step: the
    # CPU time of the calling thread (what the simulating thread pays), minimum of the
    # repeats; for the background writers, the hand-off (ThreadedRecorder: a copy of the
    # block; ProcessRecorder: the block's arrays into the pipe's queue) and, separately,
    # the work that moved off the simulating thread
    from hydrocascade.recorders.background import ThreadedRecorder
    from hydrocascade.recorders.process import ProcessRecorder, prestart

    prestart("rerun")
    sim_s = res.t_end
    makers = {
        "mcap": lambda p: McapRecorder(p),
        "rerun": lambda p: RerunRecorder(p),
        "mcap_handoff": lambda p: ThreadedRecorder(McapRecorder(p)),
        "rerun_handoff": lambda p: ProcessRecorder("rerun", p),
    }
    for name, make in makers.items():
        best = []
        for _ in range(repeats):
            tmp = Path(tempfile.mkdtemp(prefix="hc-bench-"))
            try:
                r = make(tmp / f"run.{name.split('_')[0]}")
                r.open(info)  # once per run, not per simulated second
                c0 = time.thread_time()
                for b in keep.blocks:
                    r.write(b)
                best.append(time.thread_time() - c0)
                r.close("ok")
            finally:
                shutil.rmtree(tmp, ignore_errors=True)
        out[f"{name}_s_per_sim_s"] = min(best) / sim_s
        out[f"{name}_us_per_step"] = 1e6 * min(best) / sim_s * dt
    # metrics, envelope checks, block hand-over: what the loop's Python does per block
    from hydrocascade.analysis import MetricsAccumulator
    acc = MetricsAccumulator(sim.trajectory.phases(), list(sim.arm.joint_names),
                             list(sim.arm.cylinder_names), cfg.valve.command_limit)
    c0 = time.thread_time()
    for b in keep.blocks:
        acc.update(b)
    out["metrics_us_per_step"] = 1e6 * (time.thread_time() - c0) / sim_s * dt
    out["steps_per_controller_sample"] = sim.ctrl_every
    out["steps_per_log_row"] = sim.log_every
    return out


# ------------------------------------------------------------ in fresh processes
_CASE = textwrap.dedent("""
    import json, resource, sys, time, tempfile, shutil, os, threading
    from pathlib import Path
    from hydrocascade.config import load_config
    case, overrides = sys.argv[1], json.loads(sys.argv[2])
    cfg = load_config(None, overrides)

    def rss_mb(pid="self"):
        try:
            with open(f"/proc/{pid}/statm") as f:
                return int(f.read().split()[1]) * os.sysconf("SC_PAGE_SIZE") / 2**20
        except OSError:
            return 0.0
    # warm: imports, the numba cache, MuJoCo, the log writer (what every run has anyway)
    from hydrocascade.runner import run_to_directory
    from hydrocascade.sim import Simulation
    from hydrocascade.recorders import process
    import mujoco
    Simulation(load_config(None, overrides + ["simulation.duration=0.01"])).run()
    if case == "c":
        out = Path(tempfile.mkdtemp(prefix="hc-bench-"))
        run_to_directory(load_config(None, overrides + ["simulation.duration=0.05"]),
                         out / "warm", handle_signals=False)
        shutil.rmtree(out, ignore_errors=True)

    def children():
        return [c.proc.pid for c in process._all if c.alive()]
    base = rss_mb()
    child_base = sum(rss_mb(c) for c in children())
    peak = [base, child_base]
    done = threading.Event()

    def sample():
        while not done.wait(0.01):
            peak[0] = max(peak[0], rss_mb())
            peak[1] = max(peak[1], sum(rss_mb(c) for c in children()))
    th = threading.Thread(target=sample, daemon=True)
    th.start()
    t0 = time.perf_counter()
    if case == "a":
        sim = Simulation(cfg); d = mujoco.MjData(sim.m); d.qpos[:] = sim.d.qpos
        d.ctrl[:] = sim.d.ctrl
        for _ in range(sim.n_steps):
            mujoco.mj_step(sim.m, d)
    elif case == "b":
        Simulation(cfg).run()
    else:
        out = Path(tempfile.mkdtemp(prefix="hc-bench-"))
        try:
            run_to_directory(cfg, out / "run", handle_signals=False)
        finally:
            shutil.rmtree(out, ignore_errors=True)
    wall = time.perf_counter() - t0
    done.set(); th.join()
    peak[0] = max(peak[0], rss_mb())
    print(json.dumps({"rss_before_mb": base, "rss_peak_mb": peak[0],
                      "run_peak_minus_before_mb": peak[0] - base,
                      "log_process_rss_before_mb": child_base,
                      "log_process_rss_peak_mb": peak[1],
                      "maxrss_mb": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024,
                      "wall_s": wall}))
""")


def in_process(case: str, overrides: list[str]) -> dict:
    p = subprocess.run([PY, "-c", _CASE, case, json.dumps(overrides)], capture_output=True,
                       text=True, cwd=ROOT, timeout=3600)
    if p.returncode:
        raise RuntimeError(f"case {case}: {p.stderr[-2000:]}")
    return json.loads(p.stdout.strip().splitlines()[-1])


def command() -> list[str]:
    """``hydrocascade`` as a user runs it: the console script installed beside this
    interpreter (``python -m hydrocascade`` where there is none)."""
    script = Path(PY).with_name("hydrocascade")
    return [str(script)] if script.is_file() else [PY, "-m", "hydrocascade"]


def _simulate_cmd(overrides: list[str], duration: float, out: Path) -> list[str]:
    """``hydrocascade simulate --duration D --out DIR`` (``DIR`` new: no ``--force``)."""
    return (command() + ["simulate", "--duration", f"{duration:g}", "--out", str(out)] +
            [a for o in overrides for a in ("--set", o)])


def command_env(root: Path | None = None) -> dict:
    """The commands' environment: this one, with ``root`` first on PYTHONPATH (another
    checkout), and without PYTHONDONTWRITEBYTECODE: a user's runs read the bytecode that
    the first one (or pip) wrote, instead of compiling the package every time (0.1-0.2 s).

    Another checkout than this tree gets a kernel cache of its own (``NUMBA_CACHE_DIR``,
    kept between benchmarks under the temporary directory), compiled by its warm-up run:
    neither tree's commands load or write the other's kernels. (Before the recorders'
    kernels had a directory per version of their sources, two trees whose recorders
    differed recompiled each other's at every command: 3-4 s of a start-up.)"""
    env = dict(os.environ)
    env.pop("PYTHONDONTWRITEBYTECODE", None)
    if root is not None:
        env["PYTHONPATH"] = str(root) + (os.pathsep + os.environ["PYTHONPATH"]
                                         if os.environ.get("PYTHONPATH") else "")
        if Path(root).resolve() != ROOT.resolve():
            key = hashlib.sha256(str(Path(root).resolve()).encode()).hexdigest()[:12]
            env["NUMBA_CACHE_DIR"] = str(Path(tempfile.gettempdir()) /
                                         "hydrocascade-benchmark-kernels" / key)
    return env


# runs a command and reports (wall, CPU of the command, CPU of the processes it left
# behind): a subreaper (Linux), so the log writer, which outlives the command by a few
# milliseconds, is reaped here and its CPU time counted
_TIMER = textwrap.dedent("""
    import ctypes, json, os, subprocess, sys, time
    try:
        reaper = ctypes.CDLL(None).prctl(36, 1, 0, 0, 0) == 0  # PR_SET_CHILD_SUBREAPER
    except (AttributeError, OSError):
        reaper = False
    with open(sys.argv[1], "wb") as err:
        w0 = time.perf_counter()
        proc = subprocess.Popen(sys.argv[2:], stdout=subprocess.DEVNULL, stderr=err)
        _pid, status, ru = os.wait4(proc.pid, 0)
        wall = time.perf_counter() - w0
    left = 0.0
    while reaper:
        try:
            _pid, _st, ru2 = os.wait4(-1, 0)
        except ChildProcessError:
            break
        left += ru2.ru_utime + ru2.ru_stime
    print(json.dumps({"exit": os.waitstatus_to_exitcode(status), "wall": wall,
                      "cpu": ru.ru_utime + ru.ru_stime, "writer_cpu": left if reaper else None}))
""")


def _timed(cmd: list[str], env: dict, cwd: Path) -> tuple[float, float]:
    """(wall, CPU) of a whole command: from its start until it exited, as the shell's
    ``time`` sees it (the CPU of the process itself, not of the log writer it starts)."""
    r = _timed_full(cmd, env, cwd)
    return r["wall"], r["cpu"]


def _timed_full(cmd: list[str], env: dict, cwd: Path) -> dict:
    """``exit``, ``wall`` and ``cpu`` of the command (:func:`_timed`) and ``writer_cpu``,
    that of the processes it left behind (its log writer; None where it cannot be
    counted)."""
    with tempfile.NamedTemporaryFile(prefix="hc-bench-err-") as err:
        p = subprocess.run([PY, "-c", _TIMER, err.name, *cmd], env=env, cwd=cwd,
                           capture_output=True, text=True)
        if p.returncode:
            raise RuntimeError(f"timing {' '.join(cmd)}: {p.stderr[-2000:]}")
        r = json.loads(p.stdout.strip().splitlines()[-1])
        if r["exit"]:
            raise RuntimeError(f"{' '.join(cmd)}: exit {r['exit']}: "
                               f"{Path(err.name).read_bytes().decode(errors='replace')[-2000:]}")
    return r


def startup(overrides: list[str], repeats: int = 7, against: Path | None = None) -> dict:
    """The start-up: ``hydrocascade simulate --duration 0.1 --out DIR`` with both logs and
    a warm numba cache, as a user types it (:func:`command`, a new DIR each time), one
    warm-up run, then ``repeats`` runs (interleaved with ``against``'s, another checkout,
    when given). Wall time until the command exited (median, min, max), its CPU and its
    log writer's, and the load average before and after."""
    roots = [ROOT] + ([Path(against).resolve()] if against else [])
    envs = [command_env(r) for r in roots]
    tmp = Path(tempfile.mkdtemp(prefix="hc-bench-startup-"))
    runs: list[list[dict]] = [[] for _ in roots]
    load0, when = os.getloadavg(), time.strftime("%Y-%m-%d %H:%M:%S UTC", time.gmtime())
    try:
        for j, env in enumerate(envs):  # bytecode, the numba cache, the page cache
            _timed_full(_simulate_cmd(overrides, 0.1, tmp / f"warm-{j}"), env, tmp)
        for i in range(repeats):
            for j, env in enumerate(envs):
                out = tmp / f"run-{j}-{i}"
                runs[j].append(_timed_full(_simulate_cmd(overrides, 0.1, out), env, tmp))
                shutil.rmtree(out, ignore_errors=True)
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    load1 = os.getloadavg()

    def figures(rs: list[dict]) -> dict:
        walls = [r["wall"] for r in rs]
        writer = [r["writer_cpu"] for r in rs if r["writer_cpu"] is not None]
        return {"wall_s": _median(walls), "wall_min_s": min(walls), "wall_max_s": max(walls),
                "all_wall_s": walls, "cpu_s": _median([r["cpu"] for r in rs]),
                "writer_cpu_s": _median(writer) if writer else None}

    out = {"command": "hydrocascade simulate --duration 0.1 --out DIR" +
           "".join(f" --set {o}" for o in overrides),
           "when": when,
           "machine": f"{platform.processor() or platform.machine()}, {os.cpu_count()} cores",
           "repeats": repeats, "warm_up_runs": 1, "loadavg_before": load0,
           "loadavg_after": load1, **figures(runs[0])}
    if against:
        out["against"] = {"root": str(roots[1]), **figures(runs[1])}
    return out


def whole_command(overrides: list[str], repeats: int, long_s: float = 96.0,
                  against: Path | None = None) -> dict:
    """``hydrocascade simulate`` as a user runs it, warm numba cache, both logs: start-up
    (``--duration 0.1``), the 24 s experiment and a ``long_s`` run, interleaved repeats.
    The marginal cost of a simulated second is (T(long) - T(24 s)) / (long - 24).

    ``against``: another checkout (its directory holding ``hydrocascade/``), timed the
    same way in the same repeats (each of its commands right after this tree's): the
    result gets its figures under ``"against"``."""
    roots = [ROOT] + ([Path(against).resolve()] if against else [])
    envs = [command_env(r) for r in roots]
    tmp = Path(tempfile.mkdtemp(prefix="hc-bench-cmd-"))
    cases = {"startup": 0.1, "paper_24s": 24.0, "long": long_s}
    runs = [{k: [] for k in cases} for _ in roots]
    try:
        for j, env in enumerate(envs):  # the numba cache of each tree
            _timed(_simulate_cmd(overrides, 0.1, tmp / f"warm-{j}"), env, tmp)
        for i in range(repeats):
            for k, dur in cases.items():
                for j, (r, env) in enumerate(zip(runs, envs, strict=True)):
                    out = tmp / f"{k}-{j}-{i}"
                    r[k].append(_timed(_simulate_cmd(overrides, dur, out), env, tmp))
                    shutil.rmtree(out, ignore_errors=True)
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    out = _command_figures(runs[0], long_s, repeats)
    if against:
        out["against"] = _command_figures(runs[1], long_s, repeats)
        out["against"]["root"] = str(roots[1])
    return out


def _command_figures(runs: dict, long_s: float, repeats: int) -> dict:
    out: dict = {"long_s": long_s, "repeats": repeats}
    for k, rs in runs.items():
        walls = [w for w, _c in rs]
        out[k] = {"wall_s": _median(walls), "wall_min_s": min(walls), "wall_max_s": max(walls),
                  "cpu_s": _median([c for _w, c in rs]), "all_wall_s": walls}
    marg = [(lw - sw) / (long_s - 24.0) for (sw, _), (lw, _) in zip(runs["paper_24s"],
                                                                 runs["long"], strict=True)]
    out["marginal_s_per_sim_s"] = _median(marg)
    out["marginal_min_max"] = [min(marg), max(marg)]
    out["marginal_real_time_factor"] = 1.0 / out["marginal_s_per_sim_s"]
    out["paper_24s_real_time_factor"] = 24.0 / out["paper_24s"]["wall_s"]
    return out


def cold_start(overrides: list[str]) -> dict:
    """The whole ``hydrocascade simulate`` command with a cold numba cache: a copy of the
    package in a fresh directory with an empty cache of its own (``NUMBA_CACHE_DIR``, which
    the package's cache honours), then the same copy warm;
    and the top-level imports of the simulating process (``-X importtime``, with
    ``--no-rerun``: the same imports here, none of the log writer's)."""
    tmp = Path(tempfile.mkdtemp(prefix="hc-bench-start-"))
    try:
        pkg = tmp / "src" / "hydrocascade"
        shutil.copytree(ROOT / "hydrocascade", pkg,
                        ignore=shutil.ignore_patterns("__pycache__", "*.nbi", "*.nbc"))
        shutil.copytree(ROOT / "models", pkg / "models",
                        ignore=shutil.ignore_patterns("__pycache__"))
        env = command_env(tmp / "src")
        env["NUMBA_CACHE_DIR"] = str(tmp / "numba-cache")
        out = {}
        for label in ("cold", "warm"):
            out[f"{label}_startup_s"] = _timed(_simulate_cmd(overrides, 0.1, tmp / label), env,
                                               tmp)[0]
        # the simulating process's imports: without run.rrd, whose log writer (forked from
        # the command) would print its own imports (rerun's) into the same listing
        imports = [PY, "-X", "importtime", "-m", "hydrocascade"] + \
            _simulate_cmd(overrides, 0.1, tmp / "imports")[len(command()):] + ["--no-rerun"]
        p = subprocess.run(imports, env=env, cwd=tmp, capture_output=True, text=True)
        tops = []
        for line in p.stderr.splitlines():
            parts_ = line.split("|")
            if len(parts_) == 3 and parts_[2].strip() and not parts_[2].startswith("  "):
                try:
                    tops.append((int(parts_[1]) / 1e6, parts_[2].strip()))
                except ValueError:
                    pass
        out["import_top_level_s"] = {name: round(s, 3)
                                     for s, name in sorted(tops, reverse=True)[:10]}
        return out
    finally:
        shutil.rmtree(tmp, ignore_errors=True)


def throughput(overrides: list[str], runs: int = 8) -> dict:
    """8 runs with logs on 1 and 2 worker processes: run_many as is (each worker's start-up
    included), and on workers already started (steady state)."""
    import multiprocessing as mp
    from concurrent.futures import ProcessPoolExecutor

    from hydrocascade import batch
    from hydrocascade.config import to_toml

    cfgs = [_cfg(overrides) for _ in range(runs)]
    out = {"runs": runs}
    for jobs in (1, 2):
        tmp = Path(tempfile.mkdtemp(prefix="hc-bench-batch-"))
        try:
            w0 = time.perf_counter()
            sums = batch.run_many(cfgs, [tmp / f"r{i}" for i in range(runs)], jobs=jobs)
            out[f"run_many_jobs{jobs}_s"] = time.perf_counter() - w0
            assert all(s["status"] == "ok" for s in sums)
        finally:
            shutil.rmtree(tmp, ignore_errors=True)
        tmp = Path(tempfile.mkdtemp(prefix="hc-bench-batch-"))
        import resource
        cpu0 = resource.getrusage(resource.RUSAGE_CHILDREN)
        cpu0 = cpu0.ru_utime + cpu0.ru_stime
        try:
            with ProcessPoolExecutor(jobs, mp_context=mp.get_context("spawn"),
                                     initializer=batch._worker_init) as ex:
                warm = to_toml(_cfg(overrides, ["simulation.duration=0.01"]))
                list(ex.map(batch.run_one, [warm] * jobs, [None] * jobs))
                w0 = time.perf_counter()
                futs = [ex.submit(batch.run_one, to_toml(c), str(tmp / f"r{i}"))
                        for i, c in enumerate(cfgs)]
                assert all(f.result()["status"] == "ok" for f in futs)
                out[f"warm_jobs{jobs}_s"] = time.perf_counter() - w0
            cpu1 = resource.getrusage(resource.RUSAGE_CHILDREN)
            # CPU of the workers (start-up and warm-up included): the work does not grow
            # with the number of workers, so what limits the speed-up is the free cores
            out[f"workers_cpu_jobs{jobs}_s"] = cpu1.ru_utime + cpu1.ru_stime - cpu0
        finally:
            shutil.rmtree(tmp, ignore_errors=True)
    out["speedup"] = out["warm_jobs1_s"] / out["warm_jobs2_s"]
    out["speedup_run_many_with_startup"] = out["run_many_jobs1_s"] / out["run_many_jobs2_s"]
    out["runs_per_minute_jobs2"] = 60.0 * runs / out["warm_jobs2_s"]
    return out


def ivp(overrides: list[str], rtols: list[float], refs: dict | None,
        steps: list[tuple[float, int]]) -> dict:
    """solve_ivp and the loop at ``steps`` (dt, sub-steps), both modes, vs the references."""
    sys.path.insert(0, str(ROOT / "scripts"))
    import ivp_reference

    from hydrocascade.sim import Simulation

    out = {"runs": []}
    for comp in (True, False):
        extra = [f"controller.friction_compensation={str(comp).lower()}"]
        ref = (refs or {}).get("compensation" if comp else "no compensation")
        cases = [("solve_ivp", rtol) for rtol in rtols] + [("hydrocascade", st) for st in steps]
        for kind, arg in cases:
            if kind == "solve_ivp":
                r = ivp_reference.simulate(_cfg(overrides, extra), rtol=arg)
                row = {"solver": f"solve_ivp LSODA rtol={arg:g}", "wall_s": r["wall_s"],
                       "rms": r["rms"], "max": r["max"]}
            else:
                dt, nsub = arg
                cfg = _cfg(overrides, extra)
                # set directly: the fine reference step is below the configuration's bound
                cfg.simulation.timestep, cfg.simulation.hydraulic_substeps = dt, nsub
                sim = Simulation(cfg)
                w0 = time.perf_counter()
                res = sim.run(pipeline=False)
                j = res.metrics["joints"][res.joint_names[0]]
                row = {"solver": f"hydrocascade dt={dt:g} sub={nsub}",
                       "wall_s": time.perf_counter() - w0, "rms": j["rms_error"],
                       "max": j["max_abs_error"]}
            row["compensation"] = comp
            if ref:
                row["rms_rel_to_reference"] = abs(row["rms"] - ref["rms"]) / ref["rms"]
                row["max_rel_to_reference"] = abs(row["max"] - ref["max"]) / ref["max"]
            out["runs"].append(row)
            print(f"  {'comp' if comp else 'nocomp'} {row['solver']}: {row['wall_s']:.2f} s, "
                  f"RMS {row['rms']:.6e} ({100 * row.get('rms_rel_to_reference', 0):.2f} %), "
                  f"max {row['max']:.6e} ({100 * row.get('max_rel_to_reference', 0):.2f} %)",
                  flush=True)
    return out


def load_references(path: Path) -> dict | None:
    """The converged values of the convergence study (docs/convergence.json), per mode."""
    if not path.is_file():
        return None
    d = json.loads(path.read_text())
    return {m: {"rms": r["rms"], "max": r["max"], "method": r["method"]}
            for m, r in d["reference"].items()}


# ------------------------------------------------------------------------------ report
def startup_figures(res: dict) -> dict | None:
    """The start-up (:func:`startup`), or for results without one, the start-up case of the
    whole-command repeats."""
    if "startup" in res:
        return res["startup"]
    return res.get("whole_command", {}).get("startup")


def startup_row(st: dict) -> str:
    """The start-up line of the targets table."""
    load = st.get("loadavg_before")
    where = (f" ({st['repeats']} runs after a warm-up, load average {load[0]:.1f} before and "
             f"{st['loadavg_after'][0]:.1f} after)" if load else "")
    return (f"| start-up within 1.5 s (`--duration 0.1`, both logs, warm cache) | "
            f"{st['wall_s']:.2f} s median, min {st['wall_min_s']:.2f}, max "
            f"{st['wall_max_s']:.2f}{where} | {'yes' if st['wall_s'] <= 1.5 else '**no**'} |")


def startup_text(st: dict) -> str:
    """The start-up measurement as a paragraph (docs/performance.md, "Start-up")."""
    out = (f"Measured {st['when']}, {st['machine']}, load average "
           f"{st['loadavg_before'][0]:.2f} before and {st['loadavg_after'][0]:.2f} after: "
           f"`{st['command']}`, a warm-up run, then {st['repeats']} runs: "
           f"{st['wall_s']:.2f} s median, {st['wall_min_s']:.2f} s min, "
           f"{st['wall_max_s']:.2f} s max (until the command exited); CPU "
           f"{st['cpu_s']:.2f} s in the command")
    if st.get("writer_cpu_s") is not None:
        out += f" and {st['writer_cpu_s']:.2f} s in its log writer"
    out += " (medians)."
    if "against" in st:
        a = st["against"]
        out += (f" Before (the other checkout, interleaved): {a['wall_s']:.2f} s median, "
                f"{a['wall_min_s']:.2f} s min, {a['wall_max_s']:.2f} s max; CPU "
                f"{a['cpu_s']:.2f} s" + (f" and {a['writer_cpu_s']:.2f} s"
                                         if a.get("writer_cpu_s") is not None else "") + ".")
    return out


def targets(res: dict) -> dict:
    r = res["ratios"]
    t = {"full_loop_vs_bare_mujoco": {"measured": r["b"], "target": "<= 1.3", "ok": r["b"] <= 1.3}}
    if "whole_command" in res:
        w = res["whole_command"]
        t["real_time_factor_with_logs"] = {
            "measured": w["marginal_real_time_factor"], "target": ">= 50 (marginal, both logs)",
            "ok": w["marginal_real_time_factor"] >= 50}
    st = startup_figures(res)
    if st is not None:
        t["startup"] = {"measured_s": st["wall_s"], "min_s": st["wall_min_s"],
                        "target": "<= 1.5 s (--duration 0.1, both logs, warm)",
                        "ok": st["wall_s"] <= 1.5}
    if "memory" in res:
        m = res["memory"]
        dm = (m["c_600s"]["rss_peak_mb"] + m["c_600s"]["log_process_rss_peak_mb"]) - \
            (m["c"]["rss_peak_mb"] + m["c"]["log_process_rss_peak_mb"])
        t["memory_flat"] = {"measured_mb": dm, "target": "<= 50 MB", "ok": dm <= 50}
    if "throughput" in res:
        sp = res["throughput"]["speedup"]
        t["throughput_2_cores"] = {"measured": sp, "target": ">= 1.8", "ok": sp >= 1.8}
    if "ivp" in res and res["ivp"]["runs"]:
        # per mode: the fastest run of each solver within 1 % of the converged values
        t["vs_solve_ivp"] = {"target": "faster than solve_ivp at matched accuracy (1 %)"}
        for comp, mode in ((True, "compensation"), (False, "no compensation")):
            rows = [x for x in res["ivp"]["runs"] if x["compensation"] == comp and
                    max(x.get("rms_rel_to_reference", 1), x.get("max_rel_to_reference", 1)) < 0.01]
            best = {}
            for x in rows:
                k = x["solver"].split()[0]
                if k not in best or x["wall_s"] < best[k]["wall_s"]:
                    best[k] = x
            entry = {k: {"solver": v["solver"], "wall_s": v["wall_s"]} for k, v in best.items()}
            if "solve_ivp" in best and "hydrocascade" in best:
                entry["speed_ratio"] = best["solve_ivp"]["wall_s"] / best["hydrocascade"]["wall_s"]
            t["vs_solve_ivp"][mode] = entry
    return t


CASES = {  # key: (label, what)
    "a": "(a) bare `mj_step` loop (Python)",
    "a_compiled": "(a') bare `mj_step` loop (compiled)",
    "b": "(b) full loop, no logs",
    "b_pipelined": "(b') full loop, no logs, pipelined",
    "c_inline": "(c) with MCAP + rerun, written in line",
    "c_background": "(c') with MCAP + rerun, in the background (default)",
}


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--out", default="benchmark.json")
    p.add_argument("--repeats", type=int, default=5)
    p.add_argument("--quick", action="store_true",
                   help="the in-process cases and the parts only (no fresh processes)")
    p.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE")
    p.add_argument("--ivp-rtol", type=float, nargs="*", default=[1e-5, 1e-6, 1e-7])
    p.add_argument("--no-ivp", action="store_true", help="skip the solve_ivp comparison")
    p.add_argument("--no-throughput", action="store_true", help="skip the 8-run throughput")
    p.add_argument("--against", metavar="DIR",
                   help="another checkout (e.g. the previous release): its whole commands are "
                   "timed in the same repeats, for a before/after comparison")
    p.add_argument("--reference", default=str(ROOT / "docs" / "convergence.json"),
                   help="convergence study JSON (its converged reference run)")
    p.add_argument("--startup", action="store_true",
                   help="only the start-up: `hydrocascade simulate --duration 0.1 --out DIR`, "
                   "a warm-up run, then --startup-repeats runs (with --against, interleaved)")
    p.add_argument("--startup-repeats", type=int, default=7)
    p.add_argument("--mujoco-timers", action="store_true",
                   help="keep MuJoCo's profiling timers on, in this process and in the commands "
                   "it starts (the hydrocascade command turns them off)")
    a = p.parse_args(argv)
    # the timers as the hydrocascade command has them, here and in the commands started
    os.environ["HYDROCASCADE_MUJOCO_TIMERS"] = "1" if a.mujoco_timers else "0"
    apply_timer_setting()
    if a.startup:
        res = {"startup": startup(a.overrides, a.startup_repeats, against=a.against)}
        Path(a.out).write_text(json.dumps(res, indent=2) + "\n", encoding="utf-8")
        print(startup_text(res["startup"]))
        return 0
    cfg = _cfg(a.overrides)
    res = {"meta": {
        "when": time.strftime("%Y-%m-%d %H:%M:%S UTC", time.gmtime()),
        "machine": f"{platform.processor() or platform.machine()}, {os.cpu_count()} cores",
        "python": platform.python_version(), "overrides": a.overrides,
        "timestep": cfg.simulation.timestep,
        "hydraulic_substeps": cfg.simulation.hydraulic_substeps,
        "duration": cfg.simulation.duration, "repeats": a.repeats,
        "mujoco_timers": a.mujoco_timers, "loadavg_before": os.getloadavg()}}
    import mujoco

    import hydrocascade
    res["meta"].update(hydrocascade=hydrocascade.__version__, mujoco=mujoco.__version__)
    print(f"benchmark: dt = {cfg.simulation.timestep:g} s, "
          f"{cfg.simulation.hydraulic_substeps} sub-steps, {cfg.simulation.duration:g} s",
          flush=True)
    # warm the caches (numba, imports, the log writer) before timing
    from hydrocascade.runner import run_to_directory
    from hydrocascade.sim import Simulation
    Simulation(_cfg(a.overrides, ["simulation.duration=0.05"])).run()
    for bg in (False, True):
        tmp = Path(tempfile.mkdtemp(prefix="hc-bench-"))
        run_to_directory(_cfg(a.overrides, ["simulation.duration=0.05"]), tmp / "run",
                         handle_signals=False, background_logs=bg)
        shutil.rmtree(tmp, ignore_errors=True)
    # the repeats interleave the cases, so that a change of the machine's load (other
    # users) falls on all of them; the ratios are the medians of the per-repeat ratios
    runs: dict[str, list[dict]] = {k: [] for k in CASES if k != "a_compiled"}
    for i in range(a.repeats):
        runs["a"].append(bare_mujoco(cfg, 1))
        runs["b"].append(full_loop(cfg, 1, False))
        runs["b_pipelined"].append(full_loop(cfg, 1, True))
        runs["c_inline"].append(logged_loop(cfg, 1, False))
        runs["c_background"].append(logged_loop(cfg, 1, True))
        print(f"  repeat {i + 1}: " + "  ".join(
            f"{k} {runs[k][-1]['wall_s']:.3f} s" for k in runs), flush=True)

    def merged(rs):
        out = {}
        for k, v in rs[0].items():
            if isinstance(v, (int, float)) and not isinstance(v, bool):
                out[k] = _median([r[k] for r in rs])
            else:
                out[k] = v
        out["all_wall_s"] = [r["wall_s"] for r in rs]
        out["wall_min_s"], out["wall_max_s"] = min(out["all_wall_s"]), max(out["all_wall_s"])
        return out
    res["cases"] = {k: merged(v) for k, v in runs.items()}
    ac = res["cases"]["a"]
    res["cases"]["a_compiled"] = {"wall_s": ac["compiled_wall_s"],
                                  "us_per_step": ac["compiled_us_per_step"],
                                  "steps": ac["steps"]}
    bare = [r["wall_s"] for r in runs["a"]]
    res["ratios"] = {k: _median([r["wall_s"] / x for r, x in zip(v, bare, strict=True)])
                     for k, v in runs.items()}
    res["ratios"]["a_compiled"] = _median([r["compiled_wall_s"] / r["wall_s"] for r in runs["a"]])
    res["ratios_min_max"] = {k: [min(r["wall_s"] / x for r, x in zip(v, bare, strict=True)),
                                 max(r["wall_s"] / x for r, x in zip(v, bare, strict=True))]
                             for k, v in runs.items()}
    res["parts"] = parts(_cfg(a.overrides, ["simulation.duration=6.0"]), a.repeats)
    print("  parts:", {k: round(v, 3) for k, v in res["parts"].items()}, flush=True)
    if not a.quick:
        res["startup"] = startup(a.overrides, a.startup_repeats, against=a.against)
        print("  start-up:", startup_text(res["startup"]), flush=True)
        res["whole_command"] = whole_command(a.overrides, a.repeats, against=a.against)
        print("  whole command:", {k: v for k, v in res["whole_command"].items()
                                   if not isinstance(v, dict)}, flush=True)
        res["memory"] = {k: in_process(k, a.overrides) for k in ("a", "b", "c")}
        res["memory"]["c_600s"] = in_process("c", a.overrides + ["simulation.duration=600"])
        print("  memory:", res["memory"], flush=True)
        res["cold"] = cold_start(a.overrides)
        print("  cold start:", res["cold"], flush=True)
        if not a.no_throughput:
            res["throughput"] = throughput(a.overrides)
            print("  throughput:", res["throughput"], flush=True)
        if not a.no_ivp:
            refs = load_references(Path(a.reference))
            res["ivp"] = ivp(a.overrides, a.ivp_rtol, refs, STEPS)
            res["ivp"]["reference"] = refs
    res["meta"]["loadavg_after"] = os.getloadavg()
    res["targets"] = targets(res)
    Path(a.out).write_text(json.dumps(res, indent=2) + "\n", encoding="utf-8")
    print()
    print(figures_table(res))
    print("\ntargets:")
    for k, v in res["targets"].items():
        print(f"  {k}: {v}")
    return 0


def figures_table(res: dict) -> str:
    """The benchmark table: every time also as a multiple of the bare loop's (a)."""
    m, c, r, rr = res["meta"], res["cases"], res["ratios"], res["ratios_min_max"]
    n = int(c["a"]["steps"])
    dur = m["duration"]
    a_per_s = c["a"]["wall_s"] / dur  # the bare loop's seconds per simulated second
    lines = [f"Measured {m['when']}, {m['machine']}, load average "
             f"{m['loadavg_before'][0]:.2f} before and {m['loadavg_after'][0]:.2f} after; "
             f"{m['repeats']} interleaved repeats, dt = {m['timestep']:g} s, "
             f"{m['hydraulic_substeps']} sub-step(s), {n} steps for {dur:g} s.", "",
             "| case | us/step | 24 s run (s), median [min-max] | x bare (a), median [min-max] |",
             "|---|---:|---:|---:|"]
    for k, label in CASES.items():
        x = c[k]
        span = (f" [{x['wall_min_s']:.3f}-{x['wall_max_s']:.3f}]" if "wall_min_s" in x else "")
        ratio = f"{r[k]:.2f}" + (f" [{rr[k][0]:.2f}-{rr[k][1]:.2f}]" if k in rr else "")
        lines.append(f"| {label} | {x['us_per_step']:.2f} | {x['wall_s']:.3f}{span} | {ratio} |")
    w = res.get("whole_command")
    if w:
        lines += ["", "The whole `hydrocascade simulate` command (fresh processes, warm numba "
                  "cache, both logs), median [min-max] of the repeats:", "",
                  "| command | wall (s) | CPU of the process (s) | x bare (a) |",
                  "|---|---:|---:|---:|"]
        trees = [(w, "")] + ([(w["against"], ", before")] if "against" in w else [])
        for v, suffix in trees:
            for k, label in (("startup", "`--duration 0.1`"),
                             ("paper_24s", "the 24 s experiment"),
                             ("long", f"`--duration {w['long_s']:g}`")):
                if k == "startup" and not suffix:
                    label += " (start-up)"
                x = v[k]
                lines.append(f"| {label}{suffix} | {x['wall_s']:.2f} [{x['wall_min_s']:.2f}-"
                             f"{x['wall_max_s']:.2f}] | {x['cpu_s']:.2f} | "
                             f"{x['wall_s'] / c['a']['wall_s']:.2f} |")
        mg = w["marginal_s_per_sim_s"]
        lines += ["", f"Marginal cost of a simulated second with both logs, "
                  f"(T({w['long_s']:g} s) - T(24 s)) / {w['long_s'] - 24:g}: "
                  f"{1e3 * mg:.1f} ms [{1e3 * w['marginal_min_max'][0]:.1f}-"
                  f"{1e3 * w['marginal_min_max'][1]:.1f}], {w['marginal_real_time_factor']:.0f}x "
                  f"real time, {mg / a_per_s:.2f}x the bare loop's "
                  f"{1e3 * a_per_s:.1f} ms; the 24 s command as a whole "
                  f"{w['paper_24s_real_time_factor']:.1f}x real time." +
                  (" Before (the other checkout, same repeats): {:.1f} ms, {:.0f}x real time, "
                   "{:.2f}x the bare loop; the 24 s command {:.1f}x real time.".format(
                       1e3 * w["against"]["marginal_s_per_sim_s"],
                       w["against"]["marginal_real_time_factor"],
                       w["against"]["marginal_s_per_sim_s"] / a_per_s,
                       w["against"]["paper_24s_real_time_factor"]) if "against" in w else "")]
    files = c["c_background"].get("file_bytes", {})
    if files:
        lines += ["", "Files of a {:g} s run: run.mcap {:.1f} MB, run.rrd {:.1f} MB.".format(
            dur, *(files.get(f, 0) / 1e6 for f in ("run.mcap", "run.rrd")))]
    return "\n".join(lines)


def parts_table(res: dict) -> str:
    pr, c, m = res["parts"], res["cases"], res["meta"]
    a_us = c["a"]["us_per_step"]
    b_us = c["b"]["us_per_step"]
    rows = [("MuJoCo (mj_step1 + mj_step2, compiled)", "mujoco_us_per_step"),
            ("hydraulics + friction (plant_step)", "hydraulics_friction_us_per_step"),
            (f"controller ({pr['controller_us_per_sample']:.2f} us a sample)",
             "controller_us_per_step"),
            ("metrics (per block)", "metrics_us_per_step"),
            ("MCAP recorder, in line", "mcap_us_per_step"),
            ("rerun recorder, in line (calling thread)", "rerun_us_per_step"),
            ("MCAP hand-off to its thread (a copy of the block)", "mcap_handoff_us_per_step"),
            ("rerun hand-off to the log writer (into the pipe)", "rerun_handoff_us_per_step")]
    out = [f"Per step at dt = {m['timestep']:g} s (the controller every "
           f"{pr['steps_per_controller_sample']} steps, a log row every "
           f"{pr['steps_per_log_row']}):", "",
           "| part | us per step | ms per simulated s | x bare (a) | share of (b) |",
           "|---|---:|---:|---:|---:|"]
    for label, key in rows:
        v = pr[key]
        out.append(f"| {label} | {v:.3f} | {1e3 * v / m['timestep'] * 1e-6:.2f} | "
                   f"{v / a_us:.2f} | {100 * v / b_us:.0f} % |")
    return "\n".join(out)


def targets_table(res: dict) -> str:
    t, r, rr = res["targets"], res["ratios"], res["ratios_min_max"]

    def yes(ok):
        return "yes" if ok else "**no**"
    out = ["| target | measured | met |", "|---|---|---|",
           f"| full loop without logs within 1.3x the bare `mj_step` loop | {r['b']:.2f}x "
           f"[{rr['b'][0]:.2f}-{rr['b'][1]:.2f}] | "
           f"{yes(t['full_loop_vs_bare_mujoco']['ok'])} |"]
    if "whole_command" in res:
        w = res["whole_command"]
        out.append(f"| 24 s experiment with both logs at >= 50x real time (marginal) | "
                   f"{w['marginal_real_time_factor']:.0f}x "
                   f"({1e3 * w['marginal_s_per_sim_s']:.1f} ms per simulated s) | "
                   f"{yes(t['real_time_factor_with_logs']['ok'])} |")
    st = startup_figures(res)
    if st is not None:
        out.append(startup_row(st))
    if "memory" in res:
        mm = res["memory"]

        def tot(x):
            return x["rss_peak_mb"] + x["log_process_rss_peak_mb"]
        out.append(f"| memory flat: 600 s within 50 MB of 24 s (this process + the log "
                   f"writer) | {tot(mm['c']):.0f} MB and {tot(mm['c_600s']):.0f} MB: "
                   f"{t['memory_flat']['measured_mb']:+.1f} MB | {yes(t['memory_flat']['ok'])} |")
    if "throughput" in res:
        th = res["throughput"]
        out.append(f"| >= 1.8x throughput on 2 cores, 8 logged runs | {th['speedup']:.2f}x "
                   f"({th['warm_jobs1_s']:.1f} s -> {th['warm_jobs2_s']:.1f} s) | "
                   f"{yes(t['throughput_2_cores']['ok'])} |")
    if "vs_solve_ivp" in t:
        parts_ = []
        for mode in ("compensation", "no compensation"):
            e = t["vs_solve_ivp"].get(mode, {})
            if "speed_ratio" in e:
                h, v = e["hydrocascade"], e["solve_ivp"]
                parts_.append(f"{mode}: {e['speed_ratio']:.1f}x ({h['solver']}, "
                              f"{h['wall_s']:.2f} s, vs {v['solver']}, {v['wall_s']:.2f} s)")
        ok = all(t["vs_solve_ivp"].get(x, {}).get("speed_ratio", 0) > 1
                 for x in ("compensation", "no compensation"))
        out.append(f"| faster than solve_ivp at matched accuracy (1 %) | {'; '.join(parts_)} | "
                   f"{yes(ok)} |")
    return "\n".join(out)


def ivp_table(res: dict) -> str:
    a_s = res["cases"]["a"]["wall_s"]
    iv = ["| mode | solver | wall (s) | x bare (a) | RMS vs converged | max vs converged |",
          "|---|---|---:|---:|---:|---:|"]
    for r in res.get("ivp", {}).get("runs", []):
        iv.append(f"| {'compensation' if r['compensation'] else 'no compensation'} | "
                  f"{r['solver']} | {r['wall_s']:.2f} | {r['wall_s'] / a_s:.1f} | "
                  f"{100 * r.get('rms_rel_to_reference', 0):.2f} % | "
                  f"{100 * r.get('max_rel_to_reference', 0):.2f} % |")
    return "\n".join(iv)


def _replace(page: str, name: str, body: str) -> str:
    b, e = f"<!-- {name}:begin -->", f"<!-- {name}:end -->"
    if b not in page or e not in page:
        return page
    head, rest = page.split(b, 1)
    return f"{head}{b}\n{body.strip()}\n{e}{rest.split(e, 1)[1]}"


def write_doc(res: dict, path: Path, suffix: str = "") -> None:
    """Fill the tables of docs/performance.md (between its markers; ``suffix`` picks a
    second set, e.g. ``-500us``) from a result."""
    page = path.read_text(encoding="utf-8")
    st = startup_figures(res)
    if "cases" not in res:  # a start-up measurement alone (--startup)
        page = _replace(page, "startup" + suffix, startup_text(st))
        b, e = f"<!-- targets{suffix}:begin -->", f"<!-- targets{suffix}:end -->"
        if b in page and e in page:
            head, rest = page.split(b, 1)
            table, tail = rest.split(e, 1)
            lines = [startup_row(st) if ln.startswith("| start-up within") else ln
                     for ln in table.split("\n")]
            page = f"{head}{b}{chr(10).join(lines)}{e}{tail}"
        path.write_text(page, encoding="utf-8")
        return
    tables = {"figures": figures_table(res), "targets": targets_table(res),
              "parts": parts_table(res)}
    if "startup" in res:
        tables["startup"] = startup_text(st)
    if res.get("ivp", {}).get("runs"):
        tables["ivp"] = ivp_table(res)
    for name, body in tables.items():
        page = _replace(page, name + suffix, body)
    path.write_text(page, encoding="utf-8")


if __name__ == "__main__":
    if len(sys.argv) in (4, 5) and sys.argv[1] == "--doc":
        write_doc(json.loads(Path(sys.argv[2]).read_text()), Path(sys.argv[3]),
                  sys.argv[4] if len(sys.argv) == 5 else "")
        sys.exit(0)
    sys.exit(main())
