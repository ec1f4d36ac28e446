"""The logs written beside the simulation: run.rrd by a log-writing process
(hydrocascade.recorders.process), run.mcap on a thread (hydrocascade.recorders.background).
The same files as written in line, errors where the caller sees them, no child left behind."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import pyarrow as pa
import pytest
import synthetic_run as synth  # tests/synthetic_run.py (pytest puts tests/ on sys.path)
from rerun.chunk import RrdReader

# columns that differ between any two recordings: rerun's row ids and the wall clock
_VOLATILE = {"rerun.controls.RowId", "log_time", "RecordingInfo:start_time"}


def _content(path: Path) -> dict:
    """Every chunk of a recording: (entity, static) -> its chunks' columns (as text, sorted:
    rerun's batcher may emit an entity's chunks in another order)."""
    out: dict = {}
    for c in RrdReader(path).stream().to_chunks():
        rb = c.to_record_batch()
        cols = {}
        for name in rb.schema.names:
            if name in _VOLATILE:
                continue
            col = rb.column(name)
            if pa.types.is_timestamp(col.type) or pa.types.is_duration(col.type):
                col = col.cast(pa.int64())
            cols[name] = col.to_pylist()
        out.setdefault((c.entity_path, c.is_static), []).append(repr(cols))
    return {k: sorted(v) for k, v in out.items()}


def _write(rec, info, blocks, status="ok", reason=None):
    rec.open(info)
    for b in blocks:
        rec.write(b)
    rec.close(status, reason)


def test_the_child_writes_the_recording_the_process_itself_writes(tmp_path):
    from hydrocascade.recorders.process import ProcessRecorder
    from hydrocascade.recorders.rerun_log import RerunRecorder

    info = synth.make_info()
    blocks = synth.make_blocks(info, duration=6.0, block_s=0.1)  # more than one 5 s batch
    _write(RerunRecorder(tmp_path / "here.rrd"), info, blocks, "diverged", "for the test")
    child = ProcessRecorder("rerun", tmp_path / "child.rrd")
    _write(child, info, blocks, "diverged", "for the test")
    assert child.rows_written == sum(len(b) for b in blocks)
    here, there = _content(tmp_path / "here.rrd"), _content(tmp_path / "child.rrd")
    assert here.keys() == there.keys()
    for key in here:
        assert here[key] == there[key], key


def test_blocks_with_their_rows_give_the_same_recording(tmp_path):
    """The simulation's blocks go through the pipe as one row array each (and are cut into
    fields again by the child): the recording is the one written from the fields."""
    from hydrocascade.recorders.process import ProcessRecorder
    from hydrocascade.recorders.rerun_log import RerunRecorder

    info = synth.make_info()
    blocks = synth.make_blocks(info, duration=6.0, block_s=0.1)
    _write(RerunRecorder(tmp_path / "here.rrd"), info, blocks)
    _write(ProcessRecorder("rerun", tmp_path / "child.rrd"), info, synth.with_rows(info, blocks))
    _write(RerunRecorder(tmp_path / "rows.rrd"), info, synth.with_rows(info, blocks))
    here = _content(tmp_path / "here.rrd")
    for other in ("child.rrd", "rows.rrd"):
        there = _content(tmp_path / other)
        assert here.keys() == there.keys()
        for key in here:
            assert here[key] == there[key], (other, key)


def test_one_child_serves_the_runs_of_a_process_one_after_another(tmp_path):
    from hydrocascade.recorders import process

    info = synth.make_info()
    blocks = synth.make_blocks(info, duration=0.3)
    for i in range(3):
        _write(process.ProcessRecorder("rerun", tmp_path / f"r{i}.rrd"), info, blocks)
    mine = [c for c in process._all if c.pid_owner == os.getpid() and c.alive()]
    idle = [c for c in process._idle if c.pid_owner == os.getpid()]
    assert len(idle) >= 1 and len(mine) <= 2, (len(mine), len(idle))
    for i in range(3):
        assert _content(tmp_path / f"r{i}.rrd")


def test_an_error_opening_is_raised_by_open(tmp_path):
    from hydrocascade.recorders.process import ProcessRecorder, RecorderProcessError

    blocker = tmp_path / "file"
    blocker.write_text("not a directory")
    rec = ProcessRecorder("rerun", blocker / "run.rrd")
    with pytest.raises(RecorderProcessError, match="Error"):
        rec.open(synth.make_info())
    rec.close("ok")  # nothing open: nothing to do
    # the child is fine: the next run uses it
    _write(ProcessRecorder("rerun", tmp_path / "ok.rrd"), synth.make_info(),
           synth.make_blocks(synth.make_info(), duration=0.1))
    assert _content(tmp_path / "ok.rrd")


def test_an_open_requested_ahead_is_answered_by_open_or_settled_by_close(tmp_path):
    """request_open() returns at once (the child opens the file meanwhile); open() waits
    for its answer and raises its error; close() without open() still finishes the file."""
    from hydrocascade.recorders.process import ProcessRecorder, RecorderProcessError
    from hydrocascade.recorders.rerun_log import RerunRecorder

    info = synth.make_info()
    blocks = synth.make_blocks(info, duration=0.2)
    rec = ProcessRecorder("rerun", tmp_path / "ahead.rrd")
    rec.request_open(info)
    with pytest.raises(RuntimeError, match="already open"):
        rec.request_open(info)
    _write(rec, info, blocks)  # open() takes the answer of the request
    _write(RerunRecorder(tmp_path / "here.rrd"), info, blocks)
    here, ahead = _content(tmp_path / "here.rrd"), _content(tmp_path / "ahead.rrd")
    assert {k: v for k, v in here.items() if k != ("/__properties", True)} == \
        {k: v for k, v in ahead.items() if k != ("/__properties", True)}

    blocker = tmp_path / "file"
    blocker.write_text("not a directory")
    bad = ProcessRecorder("rerun", blocker / "run.rrd")
    bad.request_open(info)  # the error is the child's answer, raised by open()
    with pytest.raises(RecorderProcessError, match="Error"):
        bad.open(info)
    bad.close("ok")

    never = ProcessRecorder("rerun", tmp_path / "never.rrd")
    never.request_open(info)
    never.close("diverged", "no run after all")
    status = " ".join(_content(tmp_path / "never.rrd").get(("/run/status", False), []))
    assert "no run after all" in status, status


def test_a_bad_block_is_refused_here(tmp_path):
    from hydrocascade.recorders.process import ProcessRecorder

    info = synth.make_info()
    b = synth.make_blocks(info, duration=0.1)[0]
    rec = ProcessRecorder("rerun", tmp_path / "run.rrd")
    rec.open(info)
    del b.topics["/arm/state"]["q"]
    with pytest.raises(KeyError, match="q"):
        rec.write(b)
    rec.close("diverged", "bad block")


def test_an_error_in_the_child_while_writing_reaches_the_caller(tmp_path):
    """A write that fails in the child is raised by a later write() or by close()."""
    from hydrocascade.recorders.process import ProcessRecorder, RecorderProcessError

    info = synth.make_info()
    blocks = synth.make_blocks(info, duration=0.5, block_s=0.1)
    rec = ProcessRecorder("rerun", tmp_path / "run.rrd")
    rec.open(info)
    rec.write(blocks[0])
    bad = synth.LogBlock(time_ns=blocks[1].time_ns, topics=blocks[1].topics,
                         poses={k: v[:, :1] for k, v in blocks[1].poses.items()})  # 1 body
    rec.write(bad)  # sent; the child fails on it (no such body)
    with pytest.raises(RecorderProcessError, match="Error"):
        for b in blocks[2:]:
            rec.write(b)
            time.sleep(0.2)
        rec.close("ok")
    rec.close("diverged", "again")  # safe


_DRIVER = textwrap.dedent("""
    import os, signal, sys
    sys.path.insert(0, sys.argv[2])
    import synthetic_run as synth
    from hydrocascade.recorders.process import ProcessRecorder
    info = synth.make_info()
    rec = ProcessRecorder("rerun", sys.argv[1])
    rec.open(info)
    for b in synth.make_blocks(info, duration=1.0, block_s=0.1):
        rec.write(b)
    rec._child.flush()  # everything in the pipe (frames still queued here die with us)
    print(rec._child.proc.pid, flush=True)
    os.kill(os.getpid(), signal.SIGKILL)
""")


def test_when_the_simulating_process_dies_the_child_closes_the_log_and_exits(tmp_path):
    path = tmp_path / "run.rrd"
    proc = subprocess.run([sys.executable, "-c", _DRIVER, str(path),
                           str(Path(__file__).parent)], capture_output=True, text=True,
                          timeout=120)
    assert proc.returncode == -signal.SIGKILL, proc.stderr[-2000:]
    child = int(proc.stdout.split()[0])
    for _ in range(200):  # the child notices the closed pipe, closes the file and exits
        try:
            os.kill(child, 0)
        except ProcessLookupError:
            break
        time.sleep(0.05)
    else:
        os.kill(child, signal.SIGKILL)
        raise AssertionError("the log writer outlived the simulating process by 10 s")
    content = _content(path)
    status = " ".join(content.get(("/run/status", False), []))
    assert "run interrupted: the simulating process ended" in status, status
    reader = RrdReader(path)
    n = sum(c.to_record_batch().num_rows for c in reader.stream().to_chunks()
            if c.entity_path == "/arm/state/q/shoulder" and not c.is_static)
    assert n == 1000  # every row that reached the pipe was written


_FORK_DRIVER = textwrap.dedent("""
    import os, sys, threading, time
    sys.path.insert(0, sys.argv[3])
    from hydrocascade.recorders import process
    if sys.argv[2] == "thread":  # a second thread: a fork is refused
        threading.Thread(target=time.sleep, args=(30,), daemon=True).start()
    elif sys.argv[2] == "imported":  # the recorder's library already here: refused too
        import rerun  # noqa: F401
    elif sys.argv[2] == "fork fails":  # no process to be had by forking: an interpreter
        def no_fork():
            raise BlockingIOError(11, "Resource temporarily unavailable")
        os.fork = no_fork
    process.prestart("rerun", fork=True)
    child = process._idle[0]
    import synthetic_run as synth
    info = synth.make_info()
    rec = process.ProcessRecorder("rerun", sys.argv[1])
    rec.open(info)
    for b in synth.make_blocks(info, duration=0.3, block_s=0.1):
        rec.write(b)
    rec.close("ok")
    assert rec._child is None and child in process._idle  # the prestarted child wrote it
    with open(f"/proc/{child.proc.pid}/maps") as f:  # its native libraries
        maps = f.read()
    print(type(child.proc).__name__, child.proc.pid, os.getsid(child.proc.pid),
          "mujoco" in maps, "llvmlite" in maps, "rerun" in maps, flush=True)
""")


@pytest.mark.parametrize("mode", ["plain", "thread", "imported", "fork fails"])
def test_the_command_line_forks_its_log_writer_where_it_is_safe(tmp_path, mode):
    """prestart(fork=True), as the command line calls it first thing: in a process with one
    thread (OpenBLAS's own threads count: the command line asks for none) that has not
    imported rerun, the child is forked from it (numpy imported); otherwise a new
    interpreter. Either way the recording is the one written here, and
    the child lives in a session of its own and is gone when the process has exited."""
    from hydrocascade.recorders.rerun_log import RerunRecorder

    path = tmp_path / "run.rrd"
    env = dict(os.environ, OPENBLAS_NUM_THREADS="1")  # as the command line sets it
    p = subprocess.run([sys.executable, "-c", _FORK_DRIVER, str(path), mode,
                        str(Path(__file__).parent)], capture_output=True, text=True,
                       timeout=120, cwd=tmp_path, env=env)
    assert p.returncode == 0, p.stderr[-2000:]
    kind, pid, sid, mujoco, llvm, rerun = p.stdout.split()
    assert kind == ("_Forked" if mode == "plain" else "Popen"), kind
    assert sid == pid  # a session of its own
    # rerun's libraries, and neither MuJoCo's nor numba's (forked before they were loaded)
    assert (mujoco, llvm, rerun) == ("False", "False", "True")
    for _ in range(100):
        try:
            os.kill(int(pid), 0)
        except ProcessLookupError:
            break
        time.sleep(0.05)
    else:
        raise AssertionError("the log writer outlived its process")
    info = synth.make_info()
    _write(RerunRecorder(tmp_path / "here.rrd"), info,
           synth.make_blocks(info, duration=0.3, block_s=0.1))
    here, there = _content(tmp_path / "here.rrd"), _content(path)
    assert here.keys() == there.keys()
    for key in here:
        if key in {("/__properties", True)}:  # the creation time
            continue
        assert here[key] == there[key], key


def test_a_run_directory_through_the_child_and_in_process_hold_the_same_recording(tmp_path):
    from hydrocascade.config import load_config
    from hydrocascade.runner import run_to_directory

    cfg = load_config(overrides=["simulation.duration=0.3"])
    # a warm-up first: with a cold kernel cache the first run's compile stretches its wall
    # time, and rerun cuts a slow stream's chunks by time (the same rows, other chunks)
    run_to_directory(cfg, tmp_path / "warm", handle_signals=False, background_logs=True)
    a = run_to_directory(cfg, tmp_path / "child", handle_signals=False, background_logs=True)
    b = run_to_directory(cfg, tmp_path / "here", handle_signals=False, background_logs=False)
    assert a.exit_code == b.exit_code == 0
    ca, cb = _content(tmp_path / "child" / "run.rrd"), _content(tmp_path / "here" / "run.rrd")
    assert ca.keys() == cb.keys()
    for key in ca:
        if key in {("/run/config", True), ("/__properties", True)}:  # the creation time
            continue
        assert ca[key] == cb[key], key
    # run.mcap on its thread: the same messages (only the metadata's creation time differs)
    from mcap.stream_reader import StreamReader

    def messages(path):
        with open(path, "rb") as f:
            return [(r.channel_id, r.sequence, r.log_time, r.data)
                    for r in StreamReader(f).records if type(r).__name__ == "Message"]
    ma, mb = messages(tmp_path / "child" / "run.mcap"), messages(tmp_path / "here" / "run.mcap")
    assert len(ma) > 300 and ma == mb


def test_the_threaded_mcap_recorder_writes_the_same_file(tmp_path):
    from hydrocascade.recorders.background import ThreadedRecorder
    from hydrocascade.recorders.mcap_log import McapRecorder

    info = synth.make_info()
    blocks = synth.make_blocks(info, duration=1.0, block_s=0.05)
    _write(McapRecorder(tmp_path / "a.mcap"), info, blocks, "diverged", "the same reason")
    rec = ThreadedRecorder(McapRecorder(tmp_path / "b.mcap"))
    _write(rec, info, blocks, "diverged", "the same reason")
    assert rec.rows_written == 1000
    assert (tmp_path / "a.mcap").read_bytes() == (tmp_path / "b.mcap").read_bytes()


def test_an_error_of_the_mcap_thread_reaches_the_caller(tmp_path):
    from hydrocascade.logs import load_run
    from hydrocascade.recorders.background import ThreadedRecorder
    from hydrocascade.recorders.mcap_log import McapRecorder

    info = synth.make_info()
    blocks = synth.make_blocks(info, duration=0.5, block_s=0.1)
    rec = ThreadedRecorder(McapRecorder(tmp_path / "run.mcap"))
    rec.open(info)
    rec.write(blocks[0])
    rec.write(blocks[0])  # not after the last sample: the recorder refuses it, on its thread
    with pytest.raises(ValueError, match="not after the last logged sample"):
        rec.write(blocks[1])
    rec.close("diverged", "stopped by the error")
    log = load_run(tmp_path / "run.mcap")
    assert log.complete and log.status == "diverged" and len(log) == 100


def test_the_simulating_process_imports_neither_rerun_nor_scipy(tmp_path):
    """rerun is imported by the log writer only; numba's BLAS probe does not pull scipy in."""
    code = textwrap.dedent(f"""
        import sys
        from hydrocascade.cli import main
        assert main(["simulate", "--duration", "0.05", "--out", {str(tmp_path / 'r')!r}]) == 0
        print(sorted(m for m in ("rerun", "scipy.linalg", "matplotlib", "pandas", "pyarrow")
                     if m in sys.modules))
    """)
    p = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                       timeout=300, cwd=tmp_path)
    assert p.returncode == 0, p.stderr[-2000:]
    assert p.stdout.strip().splitlines()[-1] == "[]"
    assert (tmp_path / "r" / "run.rrd").stat().st_size > 0


def test_numba_still_finds_blas_for_kernels_that_use_it():
    code = textwrap.dedent("""
        import numpy as np
        import hydrocascade.sim  # noqa: F401  (skips numba's BLAS probe)
        from numba import njit

        @njit
        def f(a, b):
            return np.dot(a, b)

        x = np.arange(3.0)
        print(f(x, x), np.correlate(x, x)[0])
    """)
    p = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                       timeout=300)
    assert p.returncode == 0, p.stderr[-2000:]
    assert p.stdout.split()[0] == "5.0"


def test_background_logs_can_be_switched_off(monkeypatch):
    from hydrocascade.runner import background_logs_default

    monkeypatch.setenv("HYDROCASCADE_BACKGROUND_LOGS", "0")
    assert background_logs_default() is False
    monkeypatch.delenv("HYDROCASCADE_BACKGROUND_LOGS")
    assert background_logs_default() is True
