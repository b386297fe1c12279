"""Worlds: map files (``dbnlab-map/1``), their validation, and the static geometry and global
planner grid a run needs.

A map file (units metres and radians)::

    {
      "format": "dbnlab-map/1",
      "name": "corridor-then-room",
      "bounds": [0, 0, 20, 10],
      "walls": [[0, 0, 20, 0], [20, 0, 20, 10]],
      "obstacles": [{"circle": [5.0, 3.0, 0.4]}, {"box": [8, 2, 9, 3]}],
      "people": [{"waypoints": [[2, 8], [15, 8]], "speed": 0.8, "radius": 0.25, "loop": true}],
      "start": [1.0, 1.0, 0.0],
      "goal": [18.0, 8.0],
      "time_limit_s": 120,
      "zones": [{"type": "corridor", "box": [0, 0, 10, 2]}]
    }

``obstacles``, ``people`` and ``zones`` are optional. A person may also carry ``"pause_s"``
(seconds it stands at each waypoint, default 0), ``"attentive"`` (default true: it avoids the
robot; false: it walks its path as if the robot were not there), ``"notice_m"`` (default 3:
it reacts to the robot only within this surface distance; a distracted visitor notices late)
and ``"loop"`` (default true; false walks back and forth). A person with one waypoint, or with speed 0, stands near its first. Zone types: ``room``,
``corridor``, ``clutter``, ``crowd``, ``door``; zones are for analysis and the zone oracle only.

:func:`load_map` validates everything before a run: JSON syntax, format, keys and types, finite
numbers, sizes (at most :data:`MAX_WALLS` walls, ...), bounds within :data:`MAX_COORDINATE_M`
of the origin and walls and obstacles within :data:`MAX_EXTENT_M` of the bounds, positive
radii, start and goal inside the bounds and clear of obstacles, no person's waypoint inside an
obstacle or on a wall, no person starting on the robot nor standing on the goal without making
way (``attentive`` false), and a goal reachable from the start on the planner grid.
Errors are :class:`dbnlab.errors.MapError` naming the file and the offending key.
"""

from __future__ import annotations

import json
import math
import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from scipy import ndimage
from scipy.sparse import csr_matrix
from scipy.sparse.csgraph import dijkstra

from dbnlab.errors import MapError
from dbnlab.fileio import MAX_MAP_NAME_CHARS, listed_files, loads_json, name_problem
from dbnlab.navigation.operator import MONITOR
from dbnlab.navigation.params import ROBOT_RADIUS_M

MAP_FORMAT = "dbnlab-map/1"
ZONE_TYPES = ("room", "corridor", "clutter", "crowd", "door")
MAX_WALLS = 2000
MAX_OBSTACLES = 2000
MAX_PEOPLE = 64
MAX_WAYPOINTS = 64
MAX_EXTENT_M = 200.0
MAX_COORDINATE_M = 1e8
"""Bounds must lie within this of the origin (geographic grids such as UTM, up to 10^7 m, fit).
Far beyond it positions lose the precision the simulator's steps need: at 10^15 m a double
resolves 0.125 m, and every run timed out."""
MAX_TIME_LIMIT_S = 3600.0
GRID_RES_M = 0.1
"""Planner grid resolution (m)."""
PLANNER_INFLATION_M = ROBOT_RADIUS_M + 0.06
"""Obstacles are grown by this for the global path (the robot radius plus a margin). On the
planner grid a door is open from about 0.6 to 0.8 m wide, depending on how it lies on the grid
(measured over 60 placements each: in an axis-aligned wall from 0.70 to 0.80 m, in a wall at
30 or 45 degrees from 0.57 to 0.78 m)."""
LINE_OF_SIGHT_CLEARANCE_M = ROBOT_RADIUS_M + 0.04
"""The local goal must be reachable in a straight line with this clearance."""

_REQUIRED = ("format", "name", "bounds", "walls", "start", "goal", "time_limit_s")
_OPTIONAL = ("obstacles", "people", "zones", "description")
_PERSON_KEYS = {"waypoints", "speed", "radius", "loop", "pause_s", "attentive", "notice_m"}


@dataclass(frozen=True)
class PersonSpec:
    """A person of the map: waypoints ``(K, 2)``, preferred speed (m/s), radius (m)."""

    waypoints: np.ndarray
    speed: float
    radius: float
    loop: bool = True
    pause_s: float = 0.0
    attentive: bool = True
    notice_m: float = 3.0

    @property
    def stands(self) -> bool:
        """Whether the person stays put near its first waypoint: it has only one, or speed 0."""
        return len(self.waypoints) == 1 or self.speed == 0


@dataclass(frozen=True)
class Zone:
    type: str
    box: tuple[float, float, float, float]


@dataclass
class Planner:
    """Global planner grid: metric distance to the goal on a grid of obstacles grown by
    :data:`PLANNER_INFLATION_M`, with the predecessor of each cell on a shortest path."""

    origin: np.ndarray  # (2,) x0, y0 of cell (0, 0)
    shape: tuple[int, int]  # (ny, nx)
    res: float
    dist: np.ndarray  # (ny*nx,) metres to goal, inf where blocked/unreachable
    nxt: list[int]  # successor cell towards the goal (-1 at the goal or blocked)
    nearest: np.ndarray  # (ny*nx,) index of the nearest cell with finite dist
    sight: np.ndarray  # (ny, nx) bool, clearance >= LINE_OF_SIGHT_CLEARANCE_M

    def cell(self, xy: np.ndarray) -> int:
        ny, nx = self.shape
        ix = min(max(int((xy[0] - self.origin[0]) / self.res), 0), nx - 1)
        iy = min(max(int((xy[1] - self.origin[1]) / self.res), 0), ny - 1)
        return iy * nx + ix

    def cell_center(self, idx: int | np.ndarray) -> np.ndarray:
        nx = self.shape[1]
        idx = np.asarray(idx)
        return np.stack(
            [self.origin[0] + (idx % nx + 0.5) * self.res, self.origin[1] + (idx // nx + 0.5) * self.res],
            axis=-1,
        )

    def distance_to_goal(self, xy: np.ndarray) -> float:
        """Path length (m) from ``xy`` to the goal (via the nearest reachable cell)."""
        c = int(self.nearest[self.cell(xy)])
        centre = self.cell_center(c)
        return float(self.dist[c] + math.hypot(xy[0] - centre[0], xy[1] - centre[1]))

    def path_from(self, xy: np.ndarray, max_len_m: float) -> np.ndarray:
        """Cell centres of the shortest path from ``xy`` over at most ``max_len_m``, ``(K, 2)``."""
        c = int(self.nearest[self.cell(xy)])
        d0 = self.dist[c]
        cells = [c]
        nxt = self.nxt
        dist = self.dist
        while True:
            n = nxt[c]
            if n < 0 or d0 - dist[n] > max_len_m:
                break
            cells.append(n)
            c = n
        return self.cell_center(np.asarray(cells))

    def line_free(self, a: np.ndarray, pts: np.ndarray) -> np.ndarray:
        """For each point of ``pts (K, 2)``: can the robot's body follow the segment ``a -> pt``
        without touching static obstacles (grid clearance >= LINE_OF_SIGHT_CLEARANCE_M, the
        first 0.3 m ignored)? Returns ``(K,)`` bool."""
        n = 24
        s = np.linspace(0.0, 1.0, n)
        p = a[None, None, :] + (pts[:, None, :] - a[None, None, :]) * s[None, :, None]  # (K, n, 2)
        ny, nx = self.shape
        ix = np.clip(((p[..., 0] - self.origin[0]) / self.res).astype(int), 0, nx - 1)
        iy = np.clip(((p[..., 1] - self.origin[1]) / self.res).astype(int), 0, ny - 1)
        length = np.hypot(pts[:, 0] - a[0], pts[:, 1] - a[1])
        near = s[None, :] * length[:, None] < 0.3
        return (self.sight[iy, ix] | near).all(axis=1)


@dataclass
class World:
    """A validated map with its derived static geometry.

    Arrays: ``segments (S, 4)`` walls and box edges ``x0, y0, x1, y1``; ``circles (C, 3)``
    ``x, y, r``; ``boxes (B, 4)`` ``x0, y0, x1, y1``.
    """

    name: str
    bounds: tuple[float, float, float, float]
    segments: np.ndarray
    circles: np.ndarray
    boxes: np.ndarray
    people: tuple[PersonSpec, ...]
    start: np.ndarray  # (3,) x, y, theta
    goal: np.ndarray  # (2,)
    time_limit_s: float
    zones: tuple[Zone, ...] = ()
    source: str = ""
    planner: Planner | None = field(default=None, repr=False)

    def zone_at(self, xy: np.ndarray) -> str:
        """Zone type at ``xy`` ("" outside all annotated zones); ``door`` wins over others."""
        found = ""
        for z in self.zones:
            x0, y0, x1, y1 = z.box
            if x0 <= xy[0] <= x1 and y0 <= xy[1] <= y1:
                if z.type == "door":
                    return "door"
                found = found or z.type
        return found


# ----------------------------------------------------------------------------- validation


def _err(where: str, msg: str) -> MapError:
    return MapError(f"{where}: {msg}")


def _num(v: Any, where: str, key: str) -> float:
    if isinstance(v, bool) or not isinstance(v, int | float):
        raise _err(where, f"{key} must be a number, got {v!r}")
    try:
        f = float(v)
    except OverflowError:
        raise _err(where, f"{key} is too large to be a number") from None
    if not math.isfinite(f):
        raise _err(where, f"{key} is {v!r} (not finite)")
    return f


def _vec(v: Any, n: int, where: str, key: str) -> list[float]:
    if not isinstance(v, list | tuple) or len(v) != n:
        raise _err(where, f"{key} must be a list of {n} numbers, got {v!r}")
    return [_num(x, where, f"{key}[{i}]") for i, x in enumerate(v)]


def _list(v: Any, where: str, key: str, max_len: int) -> list:
    if not isinstance(v, list):
        raise _err(where, f"{key} must be a list, got {type(v).__name__}")
    if len(v) > max_len:
        raise _err(where, f"{key} has {len(v)} entries, more than the limit of {max_len}")
    return v


def parse_map(data: Any, *, where: str = "map") -> World:
    """Validate a decoded map document and build its :class:`World` (planner included).

    Raises :class:`MapError` naming ``where`` and the key at fault.
    """
    if not isinstance(data, dict):
        raise _err(where, f"a map must be a JSON object, got {type(data).__name__}")
    if "format" not in data:
        raise _err(where, f"missing key 'format' (expected {MAP_FORMAT!r})")
    if data["format"] != MAP_FORMAT:
        raise _err(where, f"unknown format {data['format']!r}, expected {MAP_FORMAT!r}")
    for k in _REQUIRED:
        if k not in data:
            raise _err(where, f"missing key {k!r}")
    unknown = sorted(set(data) - set(_REQUIRED) - set(_OPTIONAL))
    if unknown:
        raise _err(where, f"unknown key(s) {unknown}")
    name = data["name"]
    problem = name_problem(name, MAX_MAP_NAME_CHARS)
    if problem is not None:  # it names the map's runs and their files
        raise _err(where, f"name {name!r} {problem}")
    x0, y0, x1, y1 = _vec(data["bounds"], 4, where, "bounds")
    if not (x1 > x0 and y1 > y0):
        raise _err(where, f"bounds {data['bounds']} must be [x0, y0, x1, y1] with x1 > x0 and y1 > y0")
    if x1 - x0 > MAX_EXTENT_M or y1 - y0 > MAX_EXTENT_M:
        raise _err(where, f"bounds {data['bounds']} larger than {MAX_EXTENT_M} m")
    if max(abs(x0), abs(y0), abs(x1), abs(y1)) > MAX_COORDINATE_M:
        raise _err(where, f"bounds {data['bounds']} more than {MAX_COORDINATE_M:g} m from the origin (shift the map nearer to it)")
    bounds = (x0, y0, x1, y1)

    def near(xy: list[float], key: str) -> None:
        # walls and obstacles may pass the bounds, not by more than a map's extent
        if not (x0 - MAX_EXTENT_M <= xy[0] <= x1 + MAX_EXTENT_M and y0 - MAX_EXTENT_M <= xy[1] <= y1 + MAX_EXTENT_M):
            raise _err(where, f"{key} reaches {xy}, more than {MAX_EXTENT_M} m outside the bounds {list(bounds)}")

    def inside(p: list[float], key: str, margin: float = 0.0) -> None:
        if not (x0 + margin <= p[0] <= x1 - margin and y0 + margin <= p[1] <= y1 - margin):
            raise _err(where, f"{key} {p[:2]} outside the bounds {list(bounds)}")

    walls = _list(data["walls"], where, "walls", MAX_WALLS)
    segs = []
    for i, w in enumerate(walls):
        s = _vec(w, 4, where, f"walls[{i}]")
        if s[0] == s[2] and s[1] == s[3]:
            raise _err(where, f"walls[{i}] has zero length")
        near(s[:2], f"walls[{i}]")
        near(s[2:], f"walls[{i}]")
        segs.append(s)

    circles, boxes = [], []
    for i, ob in enumerate(_list(data.get("obstacles", []), where, "obstacles", MAX_OBSTACLES)):
        key = f"obstacles[{i}]"
        if not isinstance(ob, dict) or len(ob) != 1 or next(iter(ob)) not in ("circle", "box"):
            raise _err(where, f"{key} must be {{'circle': [x, y, r]}} or {{'box': [x0, y0, x1, y1]}}, got {ob!r}")
        if "circle" in ob:
            c = _vec(ob["circle"], 3, where, f"{key}.circle")
            if c[2] <= 0:
                raise _err(where, f"{key}.circle radius {c[2]} must be positive")
            if c[2] > 10:
                raise _err(where, f"{key}.circle radius {c[2]} larger than 10 m")
            near(c[:2], f"{key}.circle")
            circles.append(c)
        else:
            b = _vec(ob["box"], 4, where, f"{key}.box")
            if not (b[2] > b[0] and b[3] > b[1]):
                raise _err(where, f"{key}.box {b} must be [x0, y0, x1, y1] with x1 > x0 and y1 > y0")
            near(b[:2], f"{key}.box")
            near(b[2:], f"{key}.box")
            boxes.append(b)

    people = []
    for i, p in enumerate(_list(data.get("people", []), where, "people", MAX_PEOPLE)):
        key = f"people[{i}]"
        if not isinstance(p, dict):
            raise _err(where, f"{key} must be an object")
        bad = sorted(set(p) - _PERSON_KEYS)
        if bad:
            raise _err(where, f"{key}: unknown key(s) {bad}")
        if "waypoints" not in p:
            raise _err(where, f"{key}: missing key 'waypoints'")
        wps = _list(p["waypoints"], where, f"{key}.waypoints", MAX_WAYPOINTS)
        if not wps:
            raise _err(where, f"{key}.waypoints is empty")
        wp = [_vec(w, 2, where, f"{key}.waypoints[{j}]") for j, w in enumerate(wps)]
        for j, w in enumerate(wp):
            inside(w, f"{key}.waypoints[{j}]")
        speed = _num(p.get("speed", 0.8), where, f"{key}.speed")
        radius = _num(p.get("radius", 0.25), where, f"{key}.radius")
        pause = _num(p.get("pause_s", 0.0), where, f"{key}.pause_s")
        if not 0 <= speed <= 3:
            raise _err(where, f"{key}.speed {speed} outside [0, 3] m/s")
        if not 0 < radius <= 1:
            raise _err(where, f"{key}.radius {radius} must be in (0, 1] m")
        if pause < 0:
            raise _err(where, f"{key}.pause_s {pause} must be >= 0")
        notice = _num(p.get("notice_m", 3.0), where, f"{key}.notice_m")
        if notice < 0:
            raise _err(where, f"{key}.notice_m {notice} must be >= 0")
        for k in ("loop", "attentive"):
            if k in p and not isinstance(p[k], bool):
                raise _err(where, f"{key}.{k} must be true or false")
        people.append(
            PersonSpec(
                np.asarray(wp, dtype=float), speed, radius, bool(p.get("loop", True)), pause,
                bool(p.get("attentive", True)), notice,
            )
        )

    zones = []
    for i, z in enumerate(_list(data.get("zones", []), where, "zones", 500)):
        key = f"zones[{i}]"
        if not isinstance(z, dict):
            raise _err(where, f"{key} must be {{'type': ..., 'box': [x0, y0, x1, y1]}}")
        if set(z) != {"type", "box"}:
            unknown, missing = sorted(set(z) - {"type", "box"}), sorted({"type", "box"} - set(z))
            problem = "; ".join([f"unknown key(s) {unknown}"] * bool(unknown) + [f"missing key(s) {missing}"] * bool(missing))
            raise _err(where, f"{key}: {problem} (a zone is {{'type': ..., 'box': [x0, y0, x1, y1]}})")
        if z["type"] not in ZONE_TYPES:
            raise _err(where, f"{key}.type {z['type']!r} unknown; known: {list(ZONE_TYPES)}")
        b = _vec(z["box"], 4, where, f"{key}.box")
        if not (b[2] > b[0] and b[3] > b[1]):
            raise _err(where, f"{key}.box {b} must have x1 > x0 and y1 > y0")
        zones.append(Zone(z["type"], tuple(b)))

    start = _vec(data["start"], 3, where, "start")
    goal = _vec(data["goal"], 2, where, "goal")
    inside(start, "start", ROBOT_RADIUS_M)
    inside(goal, "goal", 0.0)
    tl = _num(data["time_limit_s"], where, "time_limit_s")
    if not 0 < tl <= MAX_TIME_LIMIT_S:
        raise _err(where, f"time_limit_s {tl} outside (0, {MAX_TIME_LIMIT_S}]")

    segments = np.asarray(segs, dtype=float).reshape(-1, 4)
    circ = np.asarray(circles, dtype=float).reshape(-1, 3)
    bx = np.asarray(boxes, dtype=float).reshape(-1, 4)
    all_segments = np.concatenate([segments, box_edges(bx)], axis=0)
    for key, p, r in (("start", start, ROBOT_RADIUS_M), ("goal", goal, ROBOT_RADIUS_M)):
        d = static_clearance(np.asarray(p[:2]), all_segments, circ, bx)
        if d < r:
            raise _err(where, f"{key} {p[:2]} inside or within the robot radius of an obstacle or wall (clearance {d:.2f} m)")
    for i, person in enumerate(people):
        # a waypoint inside a box or a circle (or on a wall) cannot be reached: the person would
        # stand pressed against the obstacle's surface, or start inside it
        for j, wp in enumerate(person.waypoints):
            if static_clearance(wp, all_segments, circ, bx) <= 0.0:
                raise _err(where, f"people[{i}].waypoints[{j}] {wp.tolist()} inside an obstacle or on a wall")
        # a person starts at its first waypoint: on the robot, every run would fail at t = 0
        gap = float(np.hypot(*(person.waypoints[0] - start[:2])))
        if gap < person.radius + ROBOT_RADIUS_M:
            raise _err(
                where,
                f"people[{i}] starts at {person.waypoints[0].tolist()}, on the robot at the start {start[:2]} "
                f"(centres {gap:.2f} m apart, closer than the {person.radius + ROBOT_RADIUS_M:.2f} m of their radii)",
            )
        # one who stays put (one waypoint or speed 0) and does not make way is an obstacle
        if person.stands and not person.attentive:
            d = float(np.hypot(*(person.waypoints[0] - goal))) - person.radius
            if d < ROBOT_RADIUS_M:
                raise _err(
                    where,
                    f"goal {goal} within the robot radius of people[{i}], who stands at "
                    f"{person.waypoints[0].tolist()} and does not make way (attentive false; clearance {d:.2f} m)",
                )
    world = World(
        name=name, bounds=bounds, segments=all_segments, circles=circ, boxes=bx, people=tuple(people),
        start=np.asarray(start), goal=np.asarray(goal), time_limit_s=tl, zones=tuple(zones), source=where,
    )
    world.planner = build_planner(world)
    pl = world.planner
    s_near = int(pl.nearest[pl.cell(world.start[:2])])
    if not np.isfinite(pl.dist[s_near]) or np.hypot(*(pl.cell_center(s_near) - world.start[:2])) > 0.25:
        raise _err(
            where,
            f"goal {goal} unreachable from start {start[:2]}: no path keeps {PLANNER_INFLATION_M:.2f} m "
            f"from the walls and obstacles (the robot's radius {ROBOT_RADIUS_M} m and a margin; on the "
            f"{GRID_RES_M} m planner grid a door needs 0.6 to 0.8 m, depending on how it lies on the grid)",
        )
    # a goal too near a wall for the planner is planned to from the nearest free cell: the run ends
    # there only if that cell is within the goal tolerance (a goal walled into a pocket, or deep in
    # a passage too narrow for the planner, has it behind the wall or at the passage's mouth)
    g_cell = pl.cell_center(int(np.argmin(pl.dist)))
    g_gap = float(np.hypot(*(g_cell - world.goal)))
    if g_gap >= MONITOR.goal_tolerance_m:
        raise _err(
            where,
            f"goal {goal} unreachable from start {start[:2]}: the nearest space free for the robot, at "
            f"{[round(float(c), 2) for c in g_cell]}, is {g_gap:.2f} m from it, beyond the goal tolerance "
            f"of {MONITOR.goal_tolerance_m} m (the goal is walled in or in a passage too narrow)",
        )
    return world


def load_map(path: str | os.PathLike) -> World:
    """Read and validate a map file; raises :class:`MapError` naming the file."""
    path = Path(path)
    where = str(path)
    try:
        size = path.stat().st_size
    except FileNotFoundError:
        raise _err(where, "no such map file") from None
    if size > 20_000_000:
        raise _err(where, f"map file of {size} bytes is too large")
    try:
        text = path.read_text(encoding="utf-8")
    except UnicodeDecodeError:
        raise _err(where, "not a UTF-8 text file") from None
    try:
        data = loads_json(text)
    except json.JSONDecodeError as err:
        raise _err(where, f"not valid JSON ({err.msg} at line {err.lineno}, column {err.colno})") from None
    return parse_map(data, where=where)


def map_files(path: str | os.PathLike) -> list[Path]:
    """The map files named by ``path``: the file itself or the ``*.json`` of a folder, sorted
    (:func:`dbnlab.fileio.listed_files`: any case of the suffix, hidden files left out)."""
    path = Path(path)
    if path.is_dir():
        files = listed_files(path, ".json")
        if not files:
            raise _err(str(path), "no *.json map files in this folder")
        return files
    if not path.exists():
        raise _err(str(path), "no such map file or folder")
    return [path]


def load_maps(path: str | os.PathLike) -> list[World]:
    """Load and validate every map under ``path`` (all before any run); names must be unique."""
    worlds = [load_map(f) for f in map_files(path)]
    seen: dict[str, str] = {}
    for w in worlds:
        if w.name in seen:
            raise _err(w.source, f"map name {w.name!r} already used by {seen[w.name]}")
        seen[w.name] = w.source
    return worlds


# ----------------------------------------------------------------------------- geometry


def box_edges(boxes: np.ndarray) -> np.ndarray:
    """The 4 edges of each box ``(B, 4)`` as segments ``(4B, 4)``."""
    if len(boxes) == 0:
        return np.zeros((0, 4))
    x0, y0, x1, y1 = boxes.T
    e = np.stack(
        [
            np.stack([x0, y0, x1, y0], 1),
            np.stack([x1, y0, x1, y1], 1),
            np.stack([x1, y1, x0, y1], 1),
            np.stack([x0, y1, x0, y0], 1),
        ],
        axis=1,
    )
    return e.reshape(-1, 4)


def closest_on_segments(p: np.ndarray, a: np.ndarray, ab: np.ndarray) -> np.ndarray:
    """The points nearest to ``p`` on the segments from ``a`` to ``a + ab`` (arrays of shape
    ``(..., 2)`` that broadcast together)."""
    ap = p - a
    denom = np.maximum((ab * ab).sum(-1), 1e-12)
    t = np.clip((ap * ab).sum(-1) / denom, 0.0, 1.0)
    return a + t[..., None] * ab


def point_segment_distance(p: np.ndarray, segs: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Distances from points ``p (N, 2)`` to segments ``(S, 4)``: ``(N, S)`` distances and
    ``(N, S, 2)`` closest points."""
    closest = closest_on_segments(p[:, None, :], segs[None, :, :2], segs[None, :, 2:] - segs[None, :, :2])
    d = np.linalg.norm(p[:, None, :] - closest, axis=-1)
    return d, closest


def box_gap_sq(p: np.ndarray, segs: np.ndarray) -> np.ndarray:
    """Squared distances from points ``p (..., 2)`` to the bounding boxes of segments
    ``(..., 4)``, element by element (numpy broadcasting), each at most the squared distance to
    the segment itself (0 inside the box)."""
    x0 = np.minimum(segs[..., 0], segs[..., 2])
    x1 = np.maximum(segs[..., 0], segs[..., 2])
    y0 = np.minimum(segs[..., 1], segs[..., 3])
    y1 = np.maximum(segs[..., 1], segs[..., 3])
    px, py = p[..., 0], p[..., 1]
    gx = np.maximum(np.maximum(x0 - px, px - x1), 0.0)
    gy = np.maximum(np.maximum(y0 - py, py - y1), 0.0)
    return gx * gx + gy * gy


def segment_box_gap_sq(p: np.ndarray, segs: np.ndarray) -> np.ndarray:
    """:func:`box_gap_sq` of every point ``p (..., 2)`` to every segment ``(S, 4)``: ``(..., S)``."""
    return box_gap_sq(p[..., None, :], segs)


def static_clearance(p: np.ndarray, segs: np.ndarray, circles: np.ndarray, boxes: np.ndarray) -> float:
    """Distance from point ``p (2,)`` to the nearest static obstacle surface (0 inside one)."""
    best = np.inf
    if len(segs):
        best = min(best, float(point_segment_distance(p[None], segs)[0].min()))
    if len(circles):
        best = min(best, float(np.max([0.0, (np.hypot(*(circles[:, :2] - p).T) - circles[:, 2]).min()])))
    if len(boxes):
        inside = (boxes[:, 0] <= p[0]) & (p[0] <= boxes[:, 2]) & (boxes[:, 1] <= p[1]) & (p[1] <= boxes[:, 3])
        if inside.any():
            best = 0.0
    return best


def occupancy(world: World, res: float = GRID_RES_M) -> tuple[np.ndarray, np.ndarray]:
    """Grid of static obstacles: ``(ny, nx)`` bool occupied, and the origin ``(2,)``.
    Cells outside the bounds' interior are occupied."""
    x0, y0, x1, y1 = world.bounds
    nx = int(math.ceil((x1 - x0) / res))
    ny = int(math.ceil((y1 - y0) / res))
    occ = np.zeros((ny, nx), dtype=bool)
    xs = x0 + (np.arange(nx) + 0.5) * res
    ys = y0 + (np.arange(ny) + 0.5) * res
    # segments: rasterise by dense sampling
    for s in world.segments:
        length = math.hypot(s[2] - s[0], s[3] - s[1])
        n = max(2, int(length / (res * 0.5)) + 1)
        t = np.linspace(0, 1, n)
        px = s[0] + t * (s[2] - s[0])
        py = s[1] + t * (s[3] - s[1])
        ix = np.clip(((px - x0) / res).astype(int), 0, nx - 1)
        iy = np.clip(((py - y0) / res).astype(int), 0, ny - 1)
        occ[iy, ix] = True
    X, Y = np.meshgrid(xs, ys)
    for c in world.circles:
        occ |= (X - c[0]) ** 2 + (Y - c[1]) ** 2 <= c[2] ** 2
    for b in world.boxes:
        occ |= (b[0] <= X) & (b[2] >= X) & (b[1] <= Y) & (b[3] >= Y)
    occ[0, :] = occ[-1, :] = True
    occ[:, 0] = occ[:, -1] = True
    return occ, np.array([x0, y0])


def build_planner(world: World, res: float = GRID_RES_M) -> Planner:
    """Shortest-path field to the goal on the inflated occupancy grid (8-connected Dijkstra).

    Building it peaks at about 270 bytes a cell (1.1 GB for a 200 m x 200 m map, the largest,
    in about 6 s); the planner kept takes about 50."""
    occ, origin = occupancy(world, res)
    ny, nx = occ.shape
    if ny * nx > 4_000_000:
        raise _err(world.source, f"planner grid of {ny}x{nx} cells too large")
    clearance = ndimage.distance_transform_edt(~occ) * res
    blocked = clearance < PLANNER_INFLATION_M
    n = ny * nx
    idx = np.arange(n, dtype=np.int32).reshape(ny, nx)  # the graph's own index type: half the memory
    rows, cols, wts = [], [], []
    for dy, dx in ((0, 1), (1, 0), (1, 1), (1, -1)):
        a = idx[max(0, -dy): ny - max(0, dy), max(0, -dx): nx - max(0, dx)]
        b = idx[max(0, dy): ny - max(0, -dy) or None, max(0, dx): nx - max(0, -dx) or None]
        a = a.ravel()
        b = b.ravel()
        ok = ~blocked.ravel()[a] & ~blocked.ravel()[b]
        w = res * math.hypot(dx, dy)
        rows += [a[ok], b[ok]]
        cols += [b[ok], a[ok]]
        wts += [np.full(ok.sum() * 2, w)]
    data, row, col = np.concatenate(wts), np.concatenate(rows), np.concatenate(cols)
    del rows, cols, wts
    graph = csr_matrix((data, (row, col)), shape=(n, n))
    del data, row, col
    gx = min(max(int((world.goal[0] - origin[0]) / res), 0), nx - 1)
    gy = min(max(int((world.goal[1] - origin[1]) / res), 0), ny - 1)
    g = gy * nx + gx
    if blocked.ravel()[g]:
        # the goal cell is too close to a wall for the planner: start from the nearest free cell
        free_cells = np.flatnonzero(~blocked.ravel())
        if len(free_cells) == 0:
            raise _err(world.source, "no free space for the robot on the planner grid")
        cc = np.stack([free_cells % nx, free_cells // nx], 1)
        g = int(free_cells[np.argmin(((cc - [gx, gy]) ** 2).sum(1))])
    dist, pred = dijkstra(graph, directed=False, indices=g, return_predecessors=True)
    pred = np.where(pred < 0, -1, pred)
    finite = np.isfinite(dist)
    _, inds = ndimage.distance_transform_edt(~finite.reshape(ny, nx), return_indices=True)
    nearest = (inds[0] * nx + inds[1]).ravel()
    return Planner(
        origin=origin, shape=(ny, nx), res=res, dist=dist, nxt=pred.astype(int).tolist(),
        nearest=nearest, sight=clearance >= LINE_OF_SIGHT_CLEARANCE_M,
    )
