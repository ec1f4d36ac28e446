"""rerun recording (``run.rrd``), as docs/logs.md describes it for users.

What the recording holds (application id ``hydrocascade``, timeline
``sim_time``, a duration):

* ``/world``: the arm's geometry from the MJCF, z up. Each body's geoms are
  static children ``/world/<body>/<geom>`` (capsules, cylinders, boxes,
  planes, spheres, ellipsoids as rerun primitives, in the geom's frame); the
  body transform ``/world/<body>`` is logged over time from the poses. Geoms of
  MuJoCo's world body are static under ``/world/fixed/<geom>``. Each cylinder is
  drawn between its pivot sites: ``/world/cylinders/<cyl>/barrel`` (from the
  base pivot), ``.../rod`` (from the rod eye) and ``.../pivots``. The 3D data is
  downsampled to ``geometry_rate_hz`` (50 Hz by default). The geometry comes from
  :mod:`hydrocascade.recorders.geometry`, which the Foxglove scene in ``run.mcap``
  shares.
* a time series per field element at the full log rate:
  ``/<topic>/<field>/<joint or cylinder name>`` (for example
  ``/arm/state/q/shoulder``, ``/cylinder/state/p_a/cylinder1``) and
  ``/<topic>/<field>`` for scalars (``/controller/state/lyapunov_V``), named
  and coloured by static ``SeriesLines``.
* ``/run/status`` (TextLog: run start, final status and reason),
  ``/run/config`` (static TextDocument: the resolved configuration).
* a default blueprint: the 3D view beside plots of the tracking error,
  pressures (true and measured), hydraulic force (f_H, f_Hd), friction force
  (true, estimated), valve command and spool, valve opening; for the cascade a
  second tab, "Stability monitor": V's parts (scaled and in joules), dV/dt,
  alpha, D-bar and |rho|, the residual set with the error (docs/stability.md).

Everything per sample is sent in batches (``batch_seconds`` of simulated time), never one
``log`` call per sample: the series as one Arrow record batch, a column per series tagged
with its entity path (rerun cuts it into one chunk per entity, as one ``send_columns`` per
series would, for a third of the calling thread's time), the 3D data with one
``send_columns`` per entity.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pyarrow as pa
import rerun as rr
import rerun.blueprint as rrb

from .base import LogBlock, RunInfo, row_layout
from .geometry import (
    BARREL_RADIUS,
    BARREL_RGBA,
    GEOMETRY_RATE_HZ,
    PIVOT_RADIUS,
    PIVOT_RGBA,
    ROD_RADIUS,
    ROD_RGBA,
    CylinderDraw,
    Geom,
    SceneGeometry,
    cylinder_segments,
    quat_z_to,
    sample_rows,
    xyzw,
)

__all__ = ["RerunRecorder", "APPLICATION_ID", "TIMELINE", "series_path", "make_blueprint",
           "PLOTS", "MONITOR_PLOTS", "plots_for", "monitor_plots_for"]

APPLICATION_ID = "hydrocascade"
TIMELINE = "sim_time"

#: the plots of the blueprint: (title, [(topic, field), ...]); the first field of a
#: pair ("true") is drawn dark and wide, the second ("measured/desired/estimate") light.
PLOTS: list[tuple[str, list[tuple[str, str]]]] = [
    ("Tracking error q - q_d [rad]", [("/arm/state", "q_error")]),
    ("Pressures [Pa] (true, measured)", [
        ("/cylinder/state", "p_a"), ("/controller/state", "measured_p_a"),
        ("/cylinder/state", "p_b"), ("/controller/state", "measured_p_b")]),
    ("Hydraulic force [N] (f_H, f_Hd)", [
        ("/cylinder/state", "f_hydraulic"), ("/controller/state", "f_hydraulic_desired")]),
    ("Friction force [N] (true, estimated)", [
        ("/cylinder/state", "f_friction"), ("/controller/state", "f_friction_estimate")]),
    ("Valve command and spool [V]", [
        ("/cylinder/state", "valve_command"), ("/cylinder/state", "spool")]),
    ("Valve opening [1] (after the dead zone)", [("/cylinder/state", "opening")]),
]

_C = "/controller/state"
#: the plots of the blueprint's "Stability monitor" tab (:mod:`hydrocascade.stability`,
#: docs/stability.md), for a run whose controller logs the monitor (the cascade)
MONITOR_PLOTS: list[tuple[str, list[tuple[str, str]]]] = [
    ("V's parts, scaled [1] (1: one static friction force's worth of error)", [
        (_C, "lyapunov_V_mechanical_scaled"), (_C, "lyapunov_V_observer_scaled"),
        (_C, "lyapunov_V_force_scaled")]),
    ("V (Eq. A11) and its parts [J]", [
        (_C, "lyapunov_V"), (_C, "lyapunov_V_mechanical"), (_C, "lyapunov_V_observer"),
        (_C, "lyapunov_V_force")]),
    ("dV/dt [W] (backward difference)", [(_C, "lyapunov_V_rate")]),
    ("alpha = lambda_min(N_2) [SI] (Eq. A22)", [(_C, "stability_alpha")]),
    ("D-bar (Eq. A16) and |rho| (Eq. A12) [SI]", [
        (_C, "stability_D_bar"), (_C, "stability_rho_norm")]),
    ("Residual set D-bar/alpha (-1: none) and the error q - q_d [rad]", [
        (_C, "stability_residual_bound"), ("/arm/state", "q_error")]),
]

# tab20: pairs of (dark, light)
_TAB20 = [
    (31, 119, 180), (174, 199, 232), (255, 127, 14), (255, 187, 120), (44, 160, 44),
    (152, 223, 138), (214, 39, 40), (255, 152, 150), (148, 103, 189), (197, 176, 213),
    (140, 86, 75), (196, 156, 148), (227, 119, 194), (247, 182, 210), (127, 127, 127),
    (199, 199, 199), (188, 189, 34), (219, 219, 141), (23, 190, 207), (158, 218, 229),
]

def _part(name: str) -> str:
    return rr.escape_entity_path_part(name)


def series_path(topic: str, field: str, element: str | None = None) -> str:
    """Entity path of one series: ``/arm/state/q/shoulder``, ``/controller/state/lyapunov_V``."""
    base = f"{topic.rstrip('/')}/{_part(field)}"
    return base if element is None else f"{base}/{_part(element)}"


def _elements(field: str, info: RunInfo) -> list[str] | None:
    table = info.fields
    if field in table.scalar_fields:
        return None
    return list(info.joint_names) if field in table.joint_fields else list(info.cylinder_names)


def _available(plots, info: RunInfo) -> list[tuple[str, list[tuple[str, str]]]]:
    topics = info.fields.topics
    out = []
    for title, fields in plots:
        have = [(t, f) for t, f in fields if f in topics.get(t, {})]
        if have:
            out.append((title, have))
    return out


def monitor_plots_for(info: RunInfo) -> list[tuple[str, list[tuple[str, str]]]]:
    """The "Stability monitor" tab's plots (:data:`MONITOR_PLOTS`) with the fields the run
    has (none for a controller without the monitor)."""
    plots = _available(MONITOR_PLOTS, info)
    monitored = {f for _t, fields in plots for _tt, f in fields} - {"q_error", "lyapunov_V"}
    return plots if monitored else []


def plots_for(info: RunInfo) -> list[tuple[str, list[tuple[str, str]]]]:
    """The blueprint's plots for this run: those of :data:`PLOTS` with the fields the run
    has, then one plot of the controller's other telemetry (its declared fields, except
    those of the "Stability monitor" tab, :func:`monitor_plots_for`)."""
    out = _available(PLOTS, info)
    shown = {pair for _t, fields in out + monitor_plots_for(info) for pair in fields}
    rest = [("/controller/state", f.name) for f in info.fields.telemetry
            if ("/controller/state", f.name) not in shown]
    if rest:
        out.append(("Controller telemetry", rest))
    return out


def _series_styles(info: RunInfo) -> dict[str, tuple[str, tuple[int, int, int], float]]:
    """entity path -> (name, colour, width) for every series."""
    styles: dict[str, tuple[str, tuple[int, int, int], float]] = {}
    for _title, fields in plots_for(info) + monitor_plots_for(info):
        pair = 0
        for idx, (topic, field) in enumerate(fields):
            light = (len(fields) > 1) and (idx % 2 == 1)
            if idx % 2 == 0 and idx > 0:
                pair += len(_elements(field, info) or [None])
            for j, el in enumerate(_elements(field, info) or [None]):
                colour = _TAB20[(2 * (pair + j)) % 20 + (1 if light else 0)]
                name = field if el is None else f"{field}[{el}]"
                styles.setdefault(series_path(topic, field, el),
                                  (name, colour, 1.5 if light else 2.0))
    for topic, fields in info.fields.topics.items():
        for fi, field in enumerate(fields):
            for j, el in enumerate(_elements(field, info) or [None]):
                path = series_path(topic, field, el)
                if path not in styles:
                    name = field if el is None else f"{field}[{el}]"
                    styles[path] = (name, _TAB20[(2 * (fi + j)) % 20], 1.5)
    return styles


def _views(plots, info: RunInfo) -> list:
    views = []
    for title, fields in plots:
        contents = []
        for topic, field in fields:
            els = _elements(field, info)
            contents.append(f"+ {series_path(topic, field)}" + ("" if els is None else "/**"))
        views.append(rrb.TimeSeriesView(origin="/", contents=contents, name=title,
                                        plot_legend=rrb.PlotLegend(visible=True)))
    return views


def make_blueprint(info: RunInfo, geometry=None) -> rrb.Blueprint:
    """The default blueprint: the 3D view (framing ``geometry.view``, the machine's
    :func:`~hydrocascade.recorders.geometry.view_box`) beside the plots of
    :func:`plots_for`, and, for a run with the stability monitor, a second tab "Stability
    monitor" with the plots of :func:`monitor_plots_for`."""
    grid = rrb.Grid(*_views(plots_for(info), info), grid_columns=2, name="Run")
    monitor = monitor_plots_for(info)
    if monitor:
        plots_area = rrb.Tabs(grid, rrb.Grid(*_views(monitor, info), grid_columns=2,
                                             name="Stability monitor"), active_tab=0)
    else:
        plots_area = grid
    # look at the machine from the side (-y), framed by its size
    centre, size = geometry.view if geometry is not None else ((0.35, 0.0, -0.15), 1.2)
    centre = np.asarray(centre, dtype=float)
    dist = 1.8 * size
    spatial = rrb.Spatial3DView(
        origin="/world", name="Arm",
        eye_controls=rrb.EyeControls3D(position=tuple(centre + (0.0, -dist, 0.12 * dist)),
                                       look_target=tuple(centre), eye_up=(0.0, 0.0, 1.0)),
    )
    left = rrb.Vertical(spatial, rrb.TextLogView(origin="/run", name="Run"),
                        row_shares=[0.85, 0.15])
    return rrb.Blueprint(
        rrb.Horizontal(left, plots_area, column_shares=[0.4, 0.6]),
        rrb.BlueprintPanel(state="collapsed"),
        rrb.SelectionPanel(state="collapsed"),
        rrb.TimePanel(timeline=TIMELINE, state="collapsed"),
    )


def _rgba(rgba: np.ndarray) -> tuple[int, int, int, int]:
    return tuple(int(round(255 * v)) for v in rgba)  # type: ignore[return-value]


class RerunRecorder:
    """Writes ``run.rrd``; implements :class:`hydrocascade.recorders.base.Recorder`.

    ``geometry_rate_hz``: rate of the 3D data (body transforms, cylinders);
    ``None`` logs it at every sample. The series are always at the full rate.
    ``batch_seconds``: blocks are copied (their rows as one copy, or one copy per field)
    and sent together once this much simulated time is pending (and on close): one chunk
    per entity per batch. The cost is mostly per chunk sent: measured on the paper's run
    (1 kHz rows, 37 series), per simulated 24 s, 1 s batches take 0.07 s of the calling
    thread and 0.16 s of the process (rerun encodes and writes the file on its own
    threads), 5 s batches 0.03 s and 0.09 s (files 20.3 and 19.6 MB; each chunk carries
    an Arrow schema, each row a 16-byte row id). A batch holds about 0.6 MB per simulated
    second. A process killed hard loses the batch in progress (the MCAP log is the one
    that bounds the loss to 0.1 s).
    """

    def __init__(self, path: str | Path, geometry_rate_hz: float | None = GEOMETRY_RATE_HZ,
                 batch_seconds: float = 5.0, geometry: SceneGeometry | None = None) -> None:
        self.path = Path(path)
        self.geometry = geometry  # None: from info.model_xml at open (needs MuJoCo)
        self.geometry_rate_hz = geometry_rate_hz
        self.batch_seconds = batch_seconds
        self._pend_t: list[np.ndarray] = []
        # per block: its rows (one array) or one array per field
        self._pend_fields: list[np.ndarray | list[np.ndarray]] = []
        self._pend_poses: list[dict[str, np.ndarray]] = []
        self._pend_rows = 0
        self._field_keys: list[tuple[str, str]] = []  # (topic, field)
        self._series_cols: list[tuple[str, int, int | None]] = []  # (path, field index, column)
        self._series_rowcol: list[int] = []  # each series' column in the rows of a block
        self._layout: tuple = ()  # the run's row_layout
        self._series_schema: pa.Schema | None = None  # the record batch of all series
        self._rec: rr.RecordingStream | None = None
        self._closed = False
        self._info: RunInfo | None = None
        self._series: list[tuple[str, str, str, int | None]] = []  # (path, topic, field, column)
        self._bodies: list[tuple[int, str]] = []  # (body index, entity path)
        self._cylinders: list[tuple[str, CylinderDraw]] = []  # (entity path, cylinder)
        self._last_bucket: int | None = None
        self._last_time_ns = 0
        self._rows = 0

    # -- Recorder ---------------------------------------------------------------
    def open(self, info: RunInfo) -> None:
        if self._rec is not None or self._closed:
            raise RuntimeError(f"RerunRecorder({self.path}) is already open or closed")
        if self.geometry is None:
            from .geometry import scene_geometry

            self.geometry = scene_geometry(info)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        rec = rr.RecordingStream(APPLICATION_ID)
        rec.save(self.path, default_blueprint=make_blueprint(info, self.geometry))
        self._rec = rec
        self._info = info
        rec.send_recording_name(f"{info.scenario} {info.created_utc}")

        rec.log("/world", rr.ViewCoordinates.RIGHT_HAND_Z_UP, static=True)
        self._log_geometry(rec, self.geometry)
        rec.log("/run/config", rr.TextDocument(
            f"# {info.scenario}\n\nhydrocascade {info.version}, MuJoCo {info.mujoco_version}, "
            f"created {info.created_utc}, log rate {info.log_rate_hz:g} Hz\n\n"
            f"```toml\n{info.config_toml}\n```\n", media_type=rr.MediaType.MARKDOWN), static=True)
        rec.set_time(TIMELINE, duration=np.timedelta64(0, "ns"))
        rec.log("/run/status", rr.TextLog(f"run started: {info.scenario}", level="INFO"))

        # series entities and their static styles
        self._layout = row_layout(info.fields, len(info.joint_names), len(info.cylinder_names))
        scalars = next(iter(rr.Scalars.columns(scalars=np.zeros(1)))).component_descriptor()
        tag = {b"rerun:archetype": scalars.archetype, b"rerun:component": scalars.component,
               b"rerun:component_type": scalars.component_type}
        columns = [pa.field(TIMELINE, pa.duration("ns"))]
        styles = _series_styles(info)
        for topic, fields in info.fields.topics.items():
            for field in fields:
                els = _elements(field, info)
                self._field_keys.append((topic, field))
                for j, el in enumerate(els or [None]):
                    path = series_path(topic, field, el)
                    self._series.append((path, topic, field, None if els is None else j))
                    self._series_cols.append((path, len(self._field_keys) - 1,
                                              None if els is None else j))
                    self._series_rowcol.append(self._layout[len(self._field_keys) - 1][2] + j)
                    columns.append(pa.field(f"series{len(columns)}", pa.float64(), metadata={
                        b"rerun:entity_path": path, **tag}))
                    name, colour, width = styles[path]
                    rec.log(path, rr.SeriesLines(names=[name], colors=[colour], widths=[width]),
                            static=True)
        self._series_schema = pa.schema(columns)

    def _log_geometry(self, rec: rr.RecordingStream, geo: SceneGeometry) -> None:
        frames = geo.frames
        body_path = ["/world/fixed"] + [f"/world/{_part(frames[b])}" for b in range(1, geo.nbody)]
        self._bodies = [(b, body_path[b]) for b in range(1, geo.nbody)]
        for g in geo.geoms:
            gpath = f"{body_path[g.body]}/{_part(g.name)}"
            rec.log(gpath, rr.Transform3D(translation=g.pos, quaternion=xyzw(g.quat)),
                    static=True)
            rec.log(gpath, self._primitive(g), static=True)
        # cylinders: the pivot sites and, from the tendon limits, barrel and rod lengths
        self._cylinders = [(f"/world/cylinders/{_part(c.name)}", c) for c in geo.cylinders]
        for cpath, _c in self._cylinders:
            rec.log(f"{cpath}/barrel", rr.Capsules3D.from_fields(
                radii=[BARREL_RADIUS], colors=[BARREL_RGBA],
                fill_mode=rr.components.FillMode.Solid), static=True)
            rec.log(f"{cpath}/rod", rr.Capsules3D.from_fields(
                radii=[ROD_RADIUS], colors=[ROD_RGBA], fill_mode=rr.components.FillMode.Solid),
                static=True)
            rec.log(f"{cpath}/pivots", rr.Points3D.from_fields(
                radii=[PIVOT_RADIUS], colors=[PIVOT_RGBA]), static=True)

    @staticmethod
    def _primitive(g: Geom):
        """The rerun archetype of one geom, in the geom's frame."""
        size = g.size
        colour = [_rgba(g.rgba)]
        solid = rr.components.FillMode.Solid
        if g.kind == "capsule":  # rerun capsules start at the origin along +z
            return rr.Capsules3D(lengths=[2 * size[1]], radii=[size[0]],
                                 translations=[(0.0, 0.0, -size[1])], colors=colour,
                                 fill_mode=solid)
        if g.kind == "cylinder":  # rerun cylinders are centred, like MuJoCo's
            return rr.Cylinders3D(lengths=[2 * size[1]], radii=[size[0]], colors=colour,
                                  fill_mode=solid)
        if g.kind == "box":
            return rr.Boxes3D(half_sizes=[size], colors=colour, fill_mode=solid)
        if g.kind == "plane":  # size 0 means infinite: draw 2 m square
            hx = size[0] if size[0] > 0 else 1.0
            hy = size[1] if size[1] > 0 else 1.0
            return rr.Boxes3D(half_sizes=[(hx, hy, 0.001)], centers=[(0.0, 0.0, -0.001)],
                              colors=colour, fill_mode=solid)
        if g.kind == "sphere":
            return rr.Ellipsoids3D(half_sizes=[(size[0],) * 3], colors=colour, fill_mode=solid)
        return rr.Ellipsoids3D(half_sizes=[size], colors=colour, fill_mode=solid)  # ellipsoid

    def write(self, block: LogBlock) -> None:
        """Buffers the block (copied) and sends columns once ``batch_seconds`` are pending."""
        if self._rec is None:
            raise RuntimeError(f"RerunRecorder({self.path}) is not open")
        k = len(block)
        if k == 0:
            return
        time_ns = np.array(block.time_ns, dtype=np.int64)  # copies: blocks may be reused
        self._pend_t.append(time_ns)
        # the block's rows as one copy when it has them in the run's layout, else one copy
        # per field; the series (one per element) are cut out when sent
        if block.rows is not None and (block.layout is self._layout or
                                       block.layout == self._layout):
            self._pend_fields.append(np.array(block.rows, dtype=np.float64))
        else:
            self._pend_fields.append([np.array(block.topics[topic][field], dtype=np.float64)
                                      for topic, field in self._field_keys])
        self._pend_poses.append({k_: np.array(v) for k_, v in block.poses.items()}
                                if block.poses else {})
        self._rows += k
        self._last_time_ns = int(time_ns[-1])
        self._pend_rows += k
        if self._pend_rows >= self._batch_rows(time_ns):
            self._send_pending()

    def _field_of(self, rows: np.ndarray, i: int) -> np.ndarray:
        """Field i of ``self._field_keys`` from a block's rows."""
        _topic, _name, c, width = self._layout[i]
        return rows[:, c] if width is None else rows[:, c:c + width]

    def _batch_rows(self, time_ns: np.ndarray) -> int:
        if not self.batch_seconds or len(time_ns) < 2:
            return 1
        dt = max(1, int(time_ns[-1] - time_ns[0]) // (len(time_ns) - 1))
        return max(1, int(self.batch_seconds * 1e9 // dt))

    def _send_pending(self) -> None:
        rec = self._rec
        if rec is None or not self._pend_t:
            return
        time_ns = np.concatenate(self._pend_t)
        times = [rr.TimeColumn(TIMELINE, duration=time_ns.astype("timedelta64[ns]"))]
        pend = self._pend_fields
        if all(isinstance(blk, np.ndarray) for blk in pend):  # rows
            rows = pend[0] if len(pend) == 1 else np.concatenate(pend)
            cols = [np.ascontiguousarray(rows[:, c]) for c in self._series_rowcol]
        else:
            fields = [np.concatenate([blk[i] if isinstance(blk, list) else
                                      self._field_of(blk, i) for blk in pend])
                      for i in range(len(self._field_keys))]
            cols = [fields[f_i] if j is None else np.ascontiguousarray(fields[f_i][:, j])
                    for _path, f_i, j in self._series_cols]
        # every series in one record batch: a column per series, tagged with its entity
        # path and Scalars' component, which rerun cuts into one chunk per entity (what a
        # send_columns per series sends, for a third of its cost)
        batch = pa.RecordBatch.from_arrays(
            [times[0].as_arrow_array(), *(pa.array(c, type=pa.float64()) for c in cols)],
            schema=self._series_schema)
        rr.send_record_batch(batch, recording=rec, index=TIMELINE)
        poses = self._pend_poses
        self._pend_t, self._pend_fields, self._pend_poses = [], [], []
        self._pend_rows = 0
        if poses and all(p for p in poses):
            self._send_geometry(rec, time_ns, {k_: np.concatenate([p[k_] for p in poses])
                                               for k_ in poses[0]})

    def _send_geometry(self, rec: rr.RecordingStream, time_ns: np.ndarray, poses: dict) -> None:
        """Body transforms and cylinders at ``geometry_rate_hz`` (first sample of each period)."""
        idx, self._last_bucket = sample_rows(time_ns, self.geometry_rate_hz, self._last_bucket)
        if idx.size == 0:
            return
        times = [rr.TimeColumn(TIMELINE, duration=time_ns[idx].astype("timedelta64[ns]"))]
        xpos, xquat = poses.get("body_xpos"), poses.get("body_xquat")
        if xpos is not None and xquat is not None:
            xpos, xquat = xpos[idx], xquat[idx]
            for b, path in self._bodies:
                rec.send_columns(path, indexes=times, columns=rr.Transform3D.columns(
                    translation=xpos[:, b, :], quaternion=xyzw(xquat[:, b, :])))
        sites = poses.get("site_xpos")
        if sites is None:
            return
        site_xpos = sites[idx]
        n = site_xpos.shape[0]
        for cpath, c in self._cylinders:
            p0, p1, u, lb, lr = cylinder_segments(site_xpos, c)
            # rerun capsules run from their origin along +z
            rec.send_columns(f"{cpath}/barrel", indexes=times, columns=rr.Capsules3D.columns(
                lengths=lb, translations=p0, quaternions=quat_z_to(u)))
            rec.send_columns(f"{cpath}/rod", indexes=times, columns=rr.Capsules3D.columns(
                lengths=lr, translations=p1, quaternions=quat_z_to(-u)))
            pts = np.stack([p0, p1], axis=1).reshape(2 * n, 3)
            rec.send_columns(f"{cpath}/pivots", indexes=times,
                             columns=rr.Points3D.columns(positions=pts).partition([2] * n))

    def close(self, status: str, reason: str | None = None) -> None:
        """Sends what is pending, logs the final status, flushes and closes the file.

        Safe to call more than once (later calls do nothing).
        """
        if self._closed:
            return
        self._closed = True
        rec = self._rec
        if rec is None:
            return
        try:
            self._send_pending()
            level = {"ok": "INFO", "interrupted": "WARN"}.get(status, "ERROR")
            text = f"run {status}" + ("" if status == "ok" or not reason else f": {reason}")
            text += f" ({self._rows} samples, {self._last_time_ns / 1e9:.3f} s)"
            rec.set_time(TIMELINE, duration=np.timedelta64(self._last_time_ns, "ns"))
            rec.log("/run/status", rr.TextLog(text, level=level))
            rec.log("/run/result", rr.TextDocument(
                f"status: {status}" + (f"\n\nreason: {reason}" if reason else "")), static=True)
            rec.flush()
        finally:
            self._rec = None
            rec.disconnect()

    @property
    def rows_written(self) -> int:
        return self._rows
