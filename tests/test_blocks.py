"""A run is the same however its log is cut into blocks: the checks go by check blocks of
0.1 s simulated, and a block holds one or a whole number of them."""

from __future__ import annotations

import pytest
from same_run import assert_same_run  # tests/same_run.py (pytest puts tests/ on sys.path)

from hydrocascade.config import load_config
from hydrocascade.sim import CHECKS_PER_BLOCK, Simulation, check_block_rows

# one case per way a run ends: ok, and diverged by each check (at a time inside a check
# block, so that where the run stops depends on the checks, not on the blocks)
CASES = {
    "ok": ["simulation.duration=1.3"],
    "pressure beyond supply": ["controller.rate=10", "controller.gains.K_D=3000",
                               "controller.gains.K_P1=30000", "simulation.duration=2.0"],
    "driven hard into an end stop": ["simulation.duration=1.0",
                                     "controller.model_error.arm.mount1.base_angle=2.0"],
}


def _run(overrides, block_size, pipeline=False, warn_at=None):
    sim = Simulation(load_config(None, overrides))
    if warn_at is not None:
        # MuJoCo warns at the sample warn_at (the samples go through Python: a run with
        # sensors that are not ideal): the run must stop at the end of that check block
        sim.sensors.ideal = False
        real, calls = sim.sensors.measure, [0]

        def measure(*a):
            calls[0] += 1
            if calls[0] == warn_at:
                sim.d.warning.number[0] += 1
            return real(*a)

        sim.sensors.measure = measure
    return sim.run(pipeline=pipeline, keep_history=True, block_size=block_size)


@pytest.mark.parametrize("case", list(CASES))
def test_the_run_is_the_same_for_every_whole_number_of_check_blocks(case):
    rows = check_block_rows(load_config(None, CASES[case]))
    assert rows == 100  # 0.1 s at the default 1 kHz log
    ref = _run(CASES[case], rows)
    if case == "ok":
        assert ref.status == "ok"
    else:
        assert ref.status == "diverged"
        # it stopped at the end of the check block where it left the envelope
        assert round(ref.t_end * 1000) % rows == rows - 1
    for size, pipeline in ((3 * rows, False), (CHECKS_PER_BLOCK * rows, True), (None, False)):
        assert_same_run(ref, _run(CASES[case], size, pipeline))


def test_a_run_stopped_by_mujoco_warnings_stops_at_that_check_block():
    ov = ["simulation.duration=1.0"]
    ref = _run(ov, 100, warn_at=551)  # the sample at t = 0.55 s
    assert ref.status == "diverged" and "MuJoCo reported 1 warning" in ref.reason
    assert ref.t_end == pytest.approx(0.599) and ref.history["time"][-1] == pytest.approx(0.599)
    assert ref.events["mujoco_warnings"] == 1
    for size in (1000, 300):
        assert_same_run(ref, _run(ov, size, warn_at=551))


def test_a_block_size_that_is_no_whole_number_of_check_blocks_checks_each_block():
    ov = CASES["pressure beyond supply"]
    a = _run(ov, 30)
    assert a.status == "diverged" and round(a.t_end * 1000) % 30 == 29
    assert_same_run(a, _run(ov, 30, pipeline=True))


def test_the_default_block_holds_several_check_blocks_with_and_without_recorders(monkeypatch):
    import hydrocascade.sim as sim_mod

    sizes = []
    real = sim_mod._LogBuffer

    class Sized(real):
        def __init__(self, size, *a, **kw):
            sizes.append(size)
            super().__init__(size, *a, **kw)

    monkeypatch.setattr(sim_mod, "_LogBuffer", Sized)
    cfg = load_config(None, ["simulation.duration=2.5"])
    rows = check_block_rows(cfg)
    written = []

    class Lengths:
        def write(self, block):
            written.append(len(block))

    recorded = Simulation(cfg).run([Lengths()], keep_history=True, progress=lambda *a: None)
    assert set(sizes) == {CHECKS_PER_BLOCK * rows}
    assert written == [CHECKS_PER_BLOCK * rows, CHECKS_PER_BLOCK * rows, 5 * rows]  # 2.5 s
    sizes.clear()
    quiet = Simulation(cfg).run(keep_history=True)
    assert set(sizes) == {CHECKS_PER_BLOCK * rows}
    assert_same_run(recorded, quiet)
    assert_same_run(recorded, Simulation(cfg).run(keep_history=True, block_size=rows))


def test_the_mcap_file_is_the_same_record_for_record_whatever_the_blocks(tmp_path):
    """Chunks of at most 0.1 s, closed where the rows say, not where the blocks end: blocks
    of one check block, the default blocks of ten and blocks that end inside a chunk give
    the same file."""
    import dataclasses

    from mcap.reader import make_reader

    from hydrocascade.recorders.mcap_log import McapRecorder

    cfg = load_config(None, ["simulation.duration=2.35"])
    rows = check_block_rows(cfg)
    files = []
    for size in (rows, None, 5 * rows // 2):
        sim = Simulation(cfg)
        path = tmp_path / f"run-{size}.mcap"
        rec = McapRecorder(path)
        # the wall clock is the file's only non-deterministic content: the same for all
        rec.open(dataclasses.replace(sim.run_info(), created_utc="2026-12-24T00:00:00+00:00"))
        res = sim.run([rec], block_size=size)
        rec.close(res.status, res.reason)
        files.append(path.read_bytes())
    assert files[0] == files[1] == files[2]
    with open(tmp_path / f"run-{rows}.mcap", "rb") as f:
        chunks = make_reader(f).get_summary().chunk_indexes
    assert len(chunks) == 24  # 2.35 s in chunks of 0.1 s
