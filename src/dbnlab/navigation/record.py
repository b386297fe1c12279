"""Rerun recordings of runs, built from a raw log and its world.

Entities: ``world/map`` (walls, obstacles, zones, goal; static), ``world/robot`` (disc, heading,
trail of the last 20 s), ``world/scan`` (the laser returns in the map frame), ``world/people``
(discs and 5 s trails); time series ``params/<name>`` (the five parameters), ``signals/...``
(v, w, path remaining, nearest person, number of valleys, ND situation, adequacy as indices);
``events`` (text log). Timelines ``sim_time`` (s) and ``frame`` (log row). A default blueprint
shows the map beside the series and the events.

Positions are in the map's frame, except on a map far from the origin: rerun keeps positions as
32-bit floats, which resolve 0.25 m at 4,000 km (a UTM northing), so when a bound lies beyond
:data:`FAR_FROM_ORIGIN_M` every position is logged relative to the bounds' lower corner
(:func:`recording_origin`), and the recording says so in ``world/origin`` and ``events``.

``extra`` adds a caller's own timelines: either a callable receiving the open
``rr.RecordingStream`` (log anything, e.g. with ``rec.set_time("sim_time", duration=t)``) or a
mapping ``name -> pandas.Series`` indexed by simulated time (s): numeric series become
``extra/<name>`` scalar series, string series ``extra/<name>`` text logs (empty strings are
skipped).
"""

from __future__ import annotations

import os
from collections.abc import Callable, Mapping
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from dbnlab import rawlog
from dbnlab.navigation.params import PARAMETER_NAMES, ROBOT_RADIUS_M
from dbnlab.navigation.world import World

APPLICATION_ID = "dbnlab"
TRAIL_S = 20.0
FAR_FROM_ORIGIN_M = 10_000.0
"""Beyond this (a bound's coordinate), positions are recorded relative to the bounds' lower
corner: a 32-bit float resolves 1 mm at 10 km."""
PEOPLE_TRAIL_S = 5.0

Extra = Callable[[Any], None] | Mapping[str, pd.Series] | None


def _blueprint():
    import rerun.blueprint as rrb

    return rrb.Blueprint(
        rrb.Horizontal(
            rrb.Spatial2DView(origin="/world", name="map"),
            rrb.Vertical(
                rrb.TimeSeriesView(origin="/params", name="parameters"),
                rrb.TimeSeriesView(origin="/signals", name="signals"),
                rrb.TextLogView(origin="/events", name="events"),
            ),
            column_shares=[3, 2],
        ),
        collapse_panels=True,
    )


def _series(rec, path: str, t: np.ndarray, values: np.ndarray, name: str | None = None) -> None:
    import rerun as rr

    rec.log(path, rr.SeriesLines(names=[name or path.rsplit("/", 1)[-1]]), static=True)
    rec.send_columns(
        path,
        indexes=[rr.TimeColumn("sim_time", duration=np.asarray(t, dtype=float))],
        columns=rr.Scalars.columns(scalars=np.asarray(values, dtype=float)),
    )


def recording_origin(world: World) -> np.ndarray:
    """``(2,)``: the point of the map recorded as (0, 0): the origin, or the bounds' lower
    corner when a bound lies beyond :data:`FAR_FROM_ORIGIN_M` of it."""
    x0, y0, x1, y1 = world.bounds
    if max(abs(x0), abs(y0), abs(x1), abs(y1)) > FAR_FROM_ORIGIN_M:
        return np.array([x0, y0], dtype=float)
    return np.zeros(2)


def record_run(
    log: pd.DataFrame,
    world: World,
    path: str | os.PathLike,
    extra: Extra = None,
    *,
    recording_id: str | None = None,
) -> Path:
    """Write a rerun recording (``.rrd``) of one run's raw log (with its ``truth_*``
    columns) over its world; returns the path. Written atomically."""
    path = Path(path)
    run_id = str(log["run_id"].iloc[0]) if len(log) else "run"

    def write(rec: Any) -> None:
        origin = recording_origin(world)
        _log_static(rec, world, origin)
        _log_frames(rec, log, origin)
        _log_series(rec, log)
        if extra is not None:
            if callable(extra):
                extra(rec)
            else:
                for name, series in extra.items():
                    _log_extra(rec, name, series)

    return write_recording(path, path.with_name(f".{path.name}.tmp"), APPLICATION_ID,
                           recording_id or run_id, write, default_blueprint=_blueprint())


def write_recording(
    path: Path,
    tmp: Path,
    application_id: str,
    recording_id: str,
    write: Callable[[Any], None],
    **save: Any,
) -> Path:
    """Write a rerun recording atomically; returns ``path``. A stream of ``application_id`` /
    ``recording_id`` is saved to ``tmp`` (beside ``path``; ``save``: the options of
    ``rr.RecordingStream.save``), ``write(rec)`` logs into it, and once it is flushed and
    disconnected ``tmp`` replaces ``path``. Only this function holds the stream, so the sweep
    of :func:`release_recordings` after it destroys it (:func:`record_run` and
    :func:`dbnlab.decision.recording.record_navigation` write through it)."""
    import rerun as rr

    path.parent.mkdir(parents=True, exist_ok=True)
    rec = rr.RecordingStream(application_id, recording_id=recording_id)
    rec.save(str(tmp), **save)
    try:
        write(rec)
        rec.flush()
    finally:
        rec.disconnect()
        del rec
        release_recordings()
    os.replace(tmp, path)
    return path


def release_recordings() -> None:
    """Destroy the recording streams nothing refers to any more.

    A dropped ``rr.RecordingStream`` is only disconnected: rerun (0.41) keeps its threads and
    buffers until a sweep that ``rr.init`` makes (50 recordings in one process left 100 more
    threads). Called after every recording this module or :mod:`dbnlab.decision.recording`
    writes; it flushes the streams still in use. A process recording random navigations of the
    test maps then grows by about 1 MB per navigation instead of 1.6 MB (40 of them: 35 MB
    against 64 MB). What is left is the in-memory stream rerun builds for each recording's
    default blueprint, which no sweep reaches (two threads per recording)."""
    try:
        import rerun_bindings
    except ImportError:
        return
    sweep = getattr(rerun_bindings, "flush_and_cleanup_orphaned_recordings", None)
    if sweep is not None:
        sweep()


def _log_static(rec, world: World, origin: np.ndarray) -> None:
    import rerun as rr

    o2 = np.tile(origin, 2)
    segs = world.segments - o2
    rec.log("world/map/walls", rr.LineStrips2D(segs.reshape(-1, 2, 2), colors=[60, 60, 60], radii=0.03), static=True)
    if len(world.circles):
        rec.log("world/map/obstacles", rr.Points2D(world.circles[:, :2] - origin, radii=world.circles[:, 2],
                                                   colors=[120, 120, 120]), static=True)
    if len(world.boxes):
        b = world.boxes - o2
        rec.log("world/map/boxes", rr.Boxes2D(mins=b[:, :2], sizes=b[:, 2:] - b[:, :2], colors=[120, 120, 120]), static=True)
    if world.zones:
        zb = np.array([z.box for z in world.zones]) - o2
        rec.log(
            "world/map/zones",
            rr.Boxes2D(mins=zb[:, :2], sizes=zb[:, 2:] - zb[:, :2], labels=[z.type for z in world.zones], colors=[200, 200, 255, 80]),
            static=True,
        )
    rec.log("world/map/goal", rr.Points2D([world.goal - origin], radii=0.2, colors=[220, 30, 30], labels=["goal"]),
            static=True)
    if origin.any():
        text = (f"positions are relative to ({origin[0]:.3f}, {origin[1]:.3f}) m of the map's frame, the "
                "bounds' lower corner (rerun stores positions as 32-bit floats)")
        rec.log("world/origin", rr.TextDocument(text), static=True)
        rec.set_time("sim_time", duration=0.0)
        rec.set_time("frame", sequence=0)
        rec.log("events", rr.TextLog(text))


def _log_frames(rec, log: pd.DataFrame, origin: np.ndarray) -> None:
    """The moving entities, one row per log row on both timelines, sent as columns (one call
    per entity instead of one per entity and row), at positions relative to ``origin``."""
    import rerun as rr

    n = len(log)
    if n == 0:
        return
    t = log["t"].to_numpy(float)
    x = log["truth_x"].to_numpy(float) - origin[0]
    y = log["truth_y"].to_numpy(float) - origin[1]
    th = log["truth_theta"].to_numpy(float)
    ranges = rawlog.scan_array(log).astype(float)
    angles = rawlog.scan_angles(log)
    rmax = float(log["scan_range_max"].iloc[0])
    pcols = sorted(c[:-2] for c in log.columns if c.startswith("truth_person_") and c.endswith("_x"))
    px = log[[c + "_x" for c in pcols]].to_numpy(float) - origin[0] if pcols else np.zeros((n, 0))
    py = log[[c + "_y" for c in pcols]].to_numpy(float) - origin[1] if pcols else np.zeros((n, 0))
    trail_n = int(TRAIL_S / rawlog.TICK_S)
    ptrail_n = int(PEOPLE_TRAIL_S / rawlog.TICK_S)

    def send(path: str, rows: np.ndarray, columns: Any) -> None:
        rec.send_columns(path, indexes=[rr.TimeColumn("frame", sequence=rows),
                                        rr.TimeColumn("sim_time", duration=t[rows])], columns=columns)

    every = np.arange(n)
    xy = np.column_stack([x, y])
    send("world/robot", every, rr.Points2D.columns(
        positions=xy, radii=np.full(n, ROBOT_RADIUS_M), colors=np.tile([30, 120, 220], (n, 1))))
    send("world/robot/heading", every, rr.Arrows2D.columns(
        origins=xy, vectors=0.5 * np.column_stack([np.cos(th), np.sin(th)])))
    if n > 1:
        later = every[1:]
        strips = [xy[max(0, i - trail_n): i + 1] for i in later]
        send("world/robot/trail", later, rr.LineStrips2D.columns(
            strips=strips, colors=np.tile([30, 120, 220], (len(strips), 1))))
    hit = ranges < rmax - 1e-3
    rows, beams = np.nonzero(hit)
    a = th[rows] + angles[beams]
    r = ranges[rows, beams]
    pts = np.column_stack([x[rows] + r * np.cos(a), y[rows] + r * np.sin(a)])
    # a row's points share one radius and one colour (one value per row, as rr.log would send)
    send("world/scan", every, [
        *rr.Points2D.columns(positions=pts).partition(hit.sum(axis=1)),
        *rr.Points2D.columns(radii=np.full(n, 0.03), colors=np.tile([240, 120, 0], (n, 1))),
    ])
    n_people = px.shape[1]
    if n_people:
        pxy = np.stack([px, py], axis=2)  # (n, people, 2)
        send("world/people", every, [
            *rr.Points2D.columns(positions=pxy.reshape(-1, 2)).partition(np.full(n, n_people)),
            *rr.Points2D.columns(radii=np.full(n, 0.25), colors=np.tile([30, 160, 60], (n, 1))),
        ])
        if n > 1:
            later = every[1:]
            strips = [pxy[max(0, i - ptrail_n): i + 1, j] for i in later for j in range(n_people)]
            send("world/people/trails", later, [
                *rr.LineStrips2D.columns(strips=strips).partition(np.full(len(later), n_people)),
                *rr.LineStrips2D.columns(colors=np.tile([30, 160, 60, 120], (len(later), 1))),
            ])


def _log_series(rec, log: pd.DataFrame) -> None:
    import rerun as rr

    if len(log) == 0:
        return
    t = log["t"].to_numpy(float)
    for name in PARAMETER_NAMES:
        _series(rec, f"params/{name}", t, log[name].to_numpy(float))
    for col in ("v", "w", "path_remaining_m", "nd_valleys"):
        _series(rec, f"signals/{col}", t, log[col].to_numpy(float))
    if "truth_nearest_person_m" in log:
        _series(rec, "signals/nearest_person_m", t, log["truth_nearest_person_m"].to_numpy(float))
    for col, cats in (("nd_situation", rawlog.ND_SITUATIONS), ("adequacy", rawlog.ADEQUACIES)):
        idx = pd.Categorical(log[col].astype(str), categories=list(cats)).codes
        _series(rec, f"signals/{col}", t, idx.astype(float), name=f"{col} ({', '.join(cats)})")
    ev = log["event"].astype(str).to_numpy()
    for i in np.flatnonzero(ev != ""):
        rec.set_time("sim_time", duration=float(t[i]))
        rec.set_time("frame", sequence=int(i))
        level = "WARN" if any(e in ev[i] for e in rawlog.FAIL_CAUSES) else "INFO"
        rec.log("events", rr.TextLog(ev[i], level=level))
    st = log["status"].astype(str).to_numpy()
    if len(st) and st[-1] in ("end", "fail"):
        rec.set_time("sim_time", duration=float(t[-1]))
        rec.log("events", rr.TextLog(f"status {st[-1]}", level="WARN" if st[-1] == "fail" else "INFO"))


def _log_extra(rec, name: str, series: pd.Series) -> None:
    import rerun as rr

    s = pd.Series(series)
    t = np.asarray(s.index, dtype=float)
    if pd.api.types.is_numeric_dtype(s.dtype):
        _series(rec, f"extra/{name}", t, s.to_numpy(dtype=float))
        return
    for ti, text in zip(t, s.astype(str)):
        if text:
            rec.set_time("sim_time", duration=float(ti))
            rec.log(f"extra/{name}", rr.TextLog(text))
