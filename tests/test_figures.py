"""What the figures show: nothing covers the data, every run readable, labels with units.

Fig. 7 and the ``analyze --plots`` set are drawn from two short logged runs of the
paper's experiment (the trajectory compressed to 5.5 s), the sweep figures from small
synthetic result tables, the presliding figure from a synthetic experiment document.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from hydrocascade.config import describe, load_config
from hydrocascade.recorders.base import TOPICS

COMPRESSED = ["simulation.duration=5.5", "trajectory.t_move=2.0", "trajectory.t_hold=3.0",
              "trajectory.t_return=5.0"]
UNITS = {k: unit for k, unit, _allowed, _doc in describe()}
DOCS = {k: doc for k, _unit, _allowed, doc in describe()}


@pytest.fixture(scope="module")
def logs(tmp_path_factory):
    from hydrocascade.logs import load_run
    from hydrocascade.runner import run_to_directory

    base = tmp_path_factory.mktemp("figures")
    out = {}
    for name, comp in (("with_compensation", "true"), ("without_compensation", "false")):
        cfg = load_config(None, COMPRESSED + [f"controller.friction_compensation={comp}"])
        outcome = run_to_directory(cfg, base / name, rerun=False, handle_signals=False)
        assert outcome.result.status == "ok", outcome.result.reason
        out[name] = (cfg, load_run(base / name / "run.mcap"))
    return out


def _renderer(fig):
    fig.canvas.draw()
    return fig.canvas.get_renderer()


# ------------------------------------------------------------------------- Fig. 7
def test_fig7_parameter_box_and_legend_cover_no_data(logs):
    from matplotlib.transforms import Bbox

    from hydrocascade.figures import static_friction_map_figure

    cfg, w = logs["with_compensation"]
    _, wo = logs["without_compensation"]
    fig = static_friction_map_figure(cfg, w, wo)
    r = _renderer(fig)
    ax = fig.axes[0]
    (box,) = [t for t in ax.texts if t.get_gid() == "parameters"]
    bb = box.get_bbox_patch().get_window_extent(r)
    assert ax.get_window_extent(r).contains(bb.x0, bb.y0)
    assert ax.get_window_extent(r).contains(bb.x1, bb.y1)  # inside the panel
    data = {ln.get_gid(): ln for ln in ax.get_lines() if ln.get_gid()}
    assert set(data) == {"logged", "map", "viscous", "coulomb"}
    x0, x1 = ax.get_xlim()
    y0, y1 = ax.get_ylim()
    for gid, ln in data.items():
        x, y = (np.asarray(a, float) for a in ln.get_data())
        seen = (x >= x0) & (x <= x1) & (y >= y0) & (y <= y1)
        assert seen.sum() > 100, gid
        pts = ax.transData.transform(np.column_stack([x[seen], y[seen]]))
        pad = 0.5 * ln.get_markersize() * fig.dpi / 72 if ln.get_linestyle() == "None" else 0
        inside = ((pts[:, 0] > bb.x0 - pad) & (pts[:, 0] < bb.x1 + pad)
                  & (pts[:, 1] > bb.y0 - pad) & (pts[:, 1] < bb.y1 + pad))
        assert not inside.any(), f"{gid}: {inside.sum()} points under the parameter box"
        if ln.get_linestyle() != "None":  # the segments between the points too
            path = ln.get_transform().transform_path(ln.get_path())
            assert not path.intersects_bbox(Bbox(bb.get_points()), filled=False), gid
    # the legend below the panels covers neither of them
    (legend,) = fig.legends
    lb = legend.get_window_extent(r)
    for a in fig.axes:
        assert not lb.overlaps(a.get_window_extent(r))
    # both directions' parameters, from the configuration
    text = box.get_text()
    for s in (cfg.friction.plus, cfg.friction.minus):
        assert f"F_c = {s.F_c:g} N" in text and f"sigma2 = {s.sigma2:g} N s/m" in text


# ------------------------------------------------------------------ analyze --plots
@pytest.mark.parametrize("name,fields", [
    ("pressures.png", (("/cylinder/state", "p_a", 1e-5), ("/cylinder/state", "p_b", 1e-5))),
    ("valve_command.png", (("/cylinder/state", "valve_command", 1.0),
                           ("/cylinder/state", "spool", 1.0))),
    ("forces.png", (("/cylinder/state", "f_hydraulic", 1.0),
                    ("/controller/state", "f_hydraulic_desired", 1.0),
                    ("/cylinder/state", "f_friction", 1.0),
                    ("/controller/state", "f_friction_estimate", 1.0))),
])
def test_analysis_panels_one_run_each_on_shared_axes(logs, name, fields):
    """Each run's chattering traces on panels of their own: no run hides another."""
    from hydrocascade.figures import analysis_figure_set

    runs = [(label, log) for label, (_cfg, log) in logs.items()]
    cfgs = [cfg for cfg, _log in logs.values()]
    fig = analysis_figure_set(runs, cfgs)[name]
    axes = [a for a in fig.axes if a.get_visible() and a.get_lines()]
    per_run = len(fields) // 2  # columns of panels
    assert len(axes) == len(runs) * per_run
    for i, a in enumerate(axes):
        label, log = runs[i // per_run]
        assert a.get_title(loc="left") == label
        col = i % per_run
        drawn = [ln.get_ydata() for ln in a.get_lines() if len(ln.get_ydata()) == len(log)]
        want = [scale * log.topics[topic][f][:, 0]
                for topic, f, scale in fields[2 * col:2 * col + 2]]
        assert len(drawn) == 2
        for d, wv in zip(drawn, want, strict=True):
            np.testing.assert_array_equal(d, wv)
    for col in range(per_run):  # one y scale for both runs' panels of the cylinder
        first, second = axes[col], axes[per_run + col]
        assert first.get_shared_y_axes().joined(first, second)
        assert first.get_ylim() == second.get_ylim()


# --------------------------------------------------------------------- sweep-plot
def _gain_map_table():
    cols = {"sample": [0, 1, 2, 3], "status": ["ok", "ok", "ok", "diverged"],
            "controller.gains.K_obs": [0.01, 0.01, 1e5, 1e5],
            "controller.gains.K_D": [100.0, 1000.0, 100.0, 1000.0],
            "residual.max_abs_error": [1e-4, 2e-4, 3e-3, None],
            "gains.n2.holds": [True, True, False, False]}
    meta = {"parameters": [{"name": "controller.gains.K_obs",
                            "keys": ["controller.gains.K_obs"], "target": "both"},
                           {"name": "controller.gains.K_D", "keys": ["controller.gains.K_D"],
                            "target": "both"}]}
    return cols, meta


def _flat(text: str) -> str:
    return " ".join(text.split())


def test_gain_map_axes_carry_names_and_units_from_the_configuration():
    from hydrocascade.studies.plot import gain_map_figure

    cols, meta = _gain_map_table()
    fig = gain_map_figure(cols, meta, load_config(), metric="residual.max_abs_error",
                          threshold=5e-4)
    ax = fig.axes[0]
    for label, key in ((ax.get_xlabel(), "controller.gains.K_obs"),
                       (ax.get_ylabel(), "controller.gains.K_D")):
        label = _flat(label)
        unit = UNITS[key]
        assert f"[{unit}]" in label, label
        assert DOCS[key] in label and key.rsplit(".", 1)[1] in label
        assert label != key
    q_unit = TOPICS["/arm/state"]["q_error"].split(";")[0]
    assert _flat(fig.axes[1].get_ylabel()) == f"residual.max_abs_error [{q_unit}]"


def test_eq20_legend_swatch_is_visible():
    """The Eq. 20 boundary's legend handle renders dark pixels on the white figure."""
    from matplotlib.colors import to_rgba

    from hydrocascade.studies.plot import gain_map_figure

    cols, meta = _gain_map_table()
    fig = gain_map_figure(cols, meta, load_config(), metric="residual.max_abs_error")
    r = _renderer(fig)
    legend = fig.axes[0].get_legend()
    texts = [t.get_text() for t in legend.get_texts()]
    (i,) = [k for k, t in enumerate(texts) if t.startswith("Eq. 20")]
    handle = legend.legend_handles[i]
    assert to_rgba(handle.get_color())[3] > 0.5  # not transparent
    bb = handle.get_window_extent(r)
    img = np.asarray(fig.canvas.buffer_rgba(), dtype=float)[..., :3] / 255.0
    h = img.shape[0]
    crop = img[int(h - bb.y1) - 2:int(math.ceil(h - bb.y0)) + 2,
               int(bb.x0):int(math.ceil(bb.x1))]
    lum = crop @ np.array([0.299, 0.587, 0.114])
    background = np.asarray(to_rgba(legend.get_frame().get_facecolor())[:3]) @ \
        np.array([0.299, 0.587, 0.114])
    assert crop.size and background - lum.min() > 0.5, (lum.min(), background)


def test_metric_plot_labels_parameters_and_metrics_with_units():
    from hydrocascade.studies.plot import axis_label, metric_figure, metric_label

    meta = {"parameters": [
        {"name": "payload_factor", "keys": ["arm.link2.mass"], "target": "plant",
         "relative": True},
        {"name": "controller.friction_compensation",
         "keys": ["controller.friction_compensation"], "target": "both", "relative": False},
        {"name": "pressure_noise", "keys": ["sensors.pressure_noise"], "target": "both",
         "relative": False}]}
    n = 6
    cols = {"sample": list(range(n)), "status": ["ok"] * n,
            "payload_factor": [0.5, 1.0, 1.5] * 2,
            "controller.friction_compensation": [True] * 3 + [False] * 3,
            "sensors.pressure_noise": [0.0, 1e3, 2e3] * 2,
            "ffhat.hold.cylinder1.slope": [0.1, 0.2, 0.3, 0.4, 0.5, 0.6],
            "joints.shoulder.phases.hold.rms_error": [1e-4, 2e-4, 3e-4, 1e-3, 2e-3, 3e-3]}
    fig = metric_figure(cols, x="payload_factor", metric="joints.shoulder.phases.hold.rms_error",
                        by="controller.friction_compensation", meta=meta)
    ax = fig.axes[0]
    x_label = _flat(ax.get_xlabel())
    assert x_label.startswith("payload_factor [-]") and "arm.link2.mass" in x_label
    assert DOCS["arm.link2.mass"] in x_label and "plant" in x_label
    q_unit = TOPICS["/arm/state"]["q_error"].split(";")[0]
    assert _flat(ax.get_ylabel()) == f"joints.shoulder.phases.hold.rms_error [{q_unit}]"
    legend = [t.get_text() for t in ax.get_legend().get_texts()]
    assert legend == ["friction_compensation = True", "friction_compensation = False"]
    # a heat map: both parameter axes and the colour bar
    fig = metric_figure(cols, x="payload_factor", y="sensors.pressure_noise",
                        metric="ffhat.hold.cylinder1.slope", meta=meta)
    y_label = _flat(fig.axes[0].get_ylabel())
    assert f"[{UNITS['sensors.pressure_noise']}]" in y_label
    assert DOCS["sensors.pressure_noise"] in y_label
    f_unit = TOPICS["/controller/state"]["f_friction_estimate"].split(";")[0]
    assert _flat(fig.axes[-1].get_ylabel()) == f"ffhat.hold.cylinder1.slope [{f_unit}/s]"
    # several keys under one factor; a column with no known unit keeps its bare name
    label = axis_label("friction_factor", {"parameters": [
        {"name": "friction_factor", "relative": True, "target": "plant",
         "keys": [f"friction.{d}.{p}" for d in ("plus", "minus")
                  for p in ("F_c", "F_s", "sigma2")]}]})
    assert label == ("friction_factor [-]: plant / controller's model of "
                     "friction.{plus,minus}.{F_c,F_s,sigma2}")
    assert metric_label("events.end_stop_samples") == "events.end_stop_samples"
    assert axis_label("controller.gains.Lambda") == (
        f"Lambda: {DOCS['controller.gains.Lambda']} [{UNITS['controller.gains.Lambda']}]")


# ---------------------------------------------------------------- friction-dynamic
def _presliding_doc():
    s0 = 5e5
    runs = []
    for k, amp in enumerate((2e-5, 4e-4)):
        t = np.linspace(0.0, 3.0, 600)
        y = amp * np.sin(2 * np.pi * t)
        f = s0 * y + 20.0 * amp / 4e-4 * np.cos(2 * np.pi * t)
        runs.append({"name": f"exc_{k:02d}", "status": "ok", "amplitude_reference": amp,
                     "frequency": 1.0, "excursion": amp, "sigma0": s0,
                     "sigma0_error_percent": 0.0, "sigma1": {"+": 100.0, "-": 40.0},
                     "peak_friction": float(np.max(np.abs(f))),
                     "trace": {"y": y.tolist(), "f": f.tolist(), "f_true": f.tolist()}})
    return {"runs": runs, "truth": {"sigma0": {"+": s0, "-": s0},
                                    "F_c": {"+": 110.0, "-": 90.0}},
            "combined": {"runs": ["exc_00"]}}


def test_presliding_small_excursions_fill_their_own_panel():
    from hydrocascade.experiments.friction_dynamic import figure

    doc = _presliding_doc()
    fig = figure(doc)
    axes = [a for a in fig.axes if a.get_visible()]
    assert len(axes) == len(doc["runs"])
    for a, r in zip(axes, doc["runs"], strict=True):
        y = 1e6 * np.asarray(r["trace"]["y"])
        f = np.asarray(r["trace"]["f"])
        x0, x1 = a.get_xlim()
        y0, y1 = a.get_ylim()
        assert np.ptp(y) > 0.8 * (x1 - x0), r["name"]  # the loop spans its panel
        assert np.ptp(f) > 0.6 * (y1 - y0), r["name"]
    notes = [t.get_text() for a in axes for t in a.texts]
    assert "not accepted as presliding" not in notes[0]
    assert "not accepted as presliding" in notes[1]
