"""Interruption: SIGINT and SIGTERM end a run within a second, logs closed.

Each test starts ``hydrocascade simulate`` (or a small library driver) as a
subprocess with a long duration, waits until ``run.mcap`` exists and grows, sends
the signal, and checks the exit status, the time to exit, the MCAP (complete and
readable by ``hydrocascade.logs.load_run`` and by the plain ``mcap`` reader, final
status record ``interrupted``) and ``summary.json``. A SIGKILL leaves a log without
its summary section: ``load_run`` recovers every closed chunk (complete=False), up to
within one chunk (0.1 s simulated) of where the run was.
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import numpy as np
import pytest
from mcap.reader import make_reader

from hydrocascade.logs import load_run

HYDROCASCADE = str(Path(sys.executable).with_name("hydrocascade"))
LONG = "100000"  # simulated seconds: the run never ends by itself here


def _wait_growing(path: Path, proc: subprocess.Popen, timeout: float = 60.0) -> None:
    """Until ``path`` exists and has grown twice (the run is logging)."""
    t0 = time.monotonic()
    sizes = []
    while time.monotonic() - t0 < timeout:
        if proc.poll() is not None:
            raise AssertionError(f"the run ended early: {proc.returncode}\n"
                                 f"{proc.stderr.read() if proc.stderr else ''}")
        if path.exists():
            s = path.stat().st_size
            if not sizes or s > sizes[-1]:
                sizes.append(s)
            if len(sizes) >= 3:
                return
        time.sleep(0.02)
    raise AssertionError(f"{path} did not grow within {timeout} s")


def _plain_mcap(path: Path) -> tuple[dict, int, dict]:
    """Read with the plain mcap library: status record, count and topics of the JSON messages."""
    with open(path, "rb") as f:
        reader = make_reader(f)
        summary = reader.get_summary()
        assert summary is not None, "no summary section"
        meta = {m.name: dict(m.metadata) for m in reader.iter_metadata()}
        n = 0
        topics: dict[str, int] = {}
        last = -1
        for _schema, channel, msg in reader.iter_messages(log_time_order=True):
            assert msg.log_time >= last
            last = msg.log_time
            if channel.message_encoding != "json":  # the 3D scene for Foxglove (protobuf)
                continue
            n += 1
            topics[channel.topic] = topics.get(channel.topic, 0) + 1
            json.loads(msg.data)
    return meta, n, topics


@pytest.mark.parametrize("sig, code, rerun", [
    (signal.SIGINT, 130, False),
    (signal.SIGTERM, 143, False),
    (signal.SIGINT, 130, True),
], ids=["SIGINT", "SIGTERM", "SIGINT-with-rerun"])
def test_signal_ends_the_run_cleanly(sig, code, rerun, tmp_path):
    out = tmp_path / "run"
    argv = [HYDROCASCADE, "simulate", "--duration", LONG, "--out", str(out)]
    if not rerun:
        argv.append("--no-rerun")
    proc = subprocess.Popen(argv, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            cwd=tmp_path)
    try:
        _wait_growing(out / "run.mcap", proc)
        time.sleep(0.3)
        t_sig = time.monotonic()
        proc.send_signal(sig)
        rc = proc.wait(timeout=10)
        elapsed = time.monotonic() - t_sig
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    err = proc.stderr.read()
    print(f"{signal.Signals(sig).name} (rerun={rerun}): exit {rc} after {elapsed:.3f} s")
    assert rc == code, err
    assert elapsed < 1.0, f"took {elapsed:.2f} s to stop"
    assert "Traceback" not in err

    summary = json.loads((out / "summary.json").read_text())
    assert summary["status"] == "interrupted"
    assert "stopped at t =" in summary["reason"]

    log = load_run(out / "run.mcap")
    assert log.complete and log.status == "interrupted"
    assert log.reason == summary["reason"]
    assert len(log) > 100
    assert abs(log.time[-1] - summary["t_end"]) < 0.01
    assert np.all(np.diff(log.time) > 0)

    meta, n, topics = _plain_mcap(out / "run.mcap")
    assert meta["hydrocascade.status"]["status"] == "interrupted"
    assert int(meta["hydrocascade.status"]["samples"]) == len(log)
    assert set(topics.values()) == {len(log)} and len(topics) == 3
    assert n == 3 * len(log)
    if rerun:
        assert (out / "run.rrd").stat().st_size > 0
    assert not list(tmp_path.glob("MUJOCO_LOG.TXT"))


_DRIVER = textwrap.dedent("""
    import sys
    from pathlib import Path
    from hydrocascade.config import load_config
    from hydrocascade.runner import run_to_directory

    def progress(t, total):
        print(repr(t), flush=True)   # after each block is handed to the logs

    cfg = load_config(None, ["simulation.duration=100000"])
    run_to_directory(cfg, Path(sys.argv[1]), rerun=False, progress=progress)
""")


def test_sigkill_leaves_a_recoverable_log(tmp_path):
    """Killed hard: no summary section, yet every closed chunk is recovered."""
    out = tmp_path / "run"
    proc = subprocess.Popen([sys.executable, "-c", _DRIVER, str(out)], stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True, cwd=tmp_path)
    try:
        reported = []
        while len(reported) < 30:
            line = proc.stdout.readline()
            if not line:
                raise AssertionError(f"the driver ended: {proc.stderr.read()}")
            reported.append(float(line))
        proc.kill()
        proc.wait(timeout=10)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    reported += [float(x) for x in proc.stdout.read().split()]
    t_last = reported[-1]  # the last block handed to the logs before the kill
    assert proc.returncode == -signal.SIGKILL
    assert not (out / "summary.json").exists()

    with open(out / "run.mcap", "rb") as f, pytest.raises(Exception):  # noqa: B017
        list(make_reader(f).iter_messages())  # the plain indexed reader needs the summary

    log = load_run(out / "run.mcap")
    assert not log.complete and log.status is None
    assert log.joint_names == ["shoulder"] and log.model_xml
    t_end = log.time[-1]
    print(f"SIGKILL: last block reported at t = {t_last:.3f} s, recovered up to "
          f"t = {t_end:.3f} s ({len(log)} samples)")
    # the MCAP thread writes one block (1 s) behind the run, each chunk as soon as it is
    # closed: what was reported is on disk but for at most that block
    assert t_last - 1.0 - 2e-3 <= t_end <= t_last + 1.0 + 2e-3
    assert np.all(np.diff(log.time) > 0)
    dt = np.diff(log.time)
    assert np.allclose(dt, 1e-3)  # no holes: every sample up to the cut
    assert log.time[0] == 0.0
    for topic in log.topics.values():
        for arr in topic.values():
            assert arr.shape[0] == len(log) and np.all(np.isfinite(arr))


def test_sigkill_of_the_cli(tmp_path):
    """The same through ``hydrocascade simulate``: the log left behind is readable."""
    out = tmp_path / "run"
    proc = subprocess.Popen([HYDROCASCADE, "simulate", "--duration", LONG, "--no-rerun",
                             "--out", str(out)], stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                            cwd=tmp_path)
    try:
        _wait_growing(out / "run.mcap", proc)
        time.sleep(0.3)
        proc.kill()
        proc.wait(timeout=10)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    size = os.path.getsize(out / "run.mcap")
    log = load_run(out / "run.mcap")
    assert not log.complete
    assert len(log) > 100 and np.all(np.diff(log.time) > 0)
    assert size > 0
