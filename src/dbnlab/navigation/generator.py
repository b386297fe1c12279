"""Procedural missions: zones chained along x in random order, joined by doors.

Zone types (each once, in a random order, unless ``zones`` is given):

- ``room``: an open room, 6–8 m high, a pillar or two, one or two people crossing it;
- ``corridor``: 2.6–3.2 m wide, 6–10 m long, walkers keeping to their right;
- ``clutter``: furniture (circles and boxes) with gaps of 0.6–1.3 m, people standing in it;
- ``crowd``: a hall with 5–9 people walking, pausing and standing in groups, some inattentive.

Doors 1.0–1.6 m wide join consecutive zones. People never stand in doorways; every person starts
more than 2.5 m from the robot, except that a person standing on the robot's static path is
moved at least 1 m off it without that check, which can leave them nearer (1.5 m at the closest
in 6 of 150 generated maps). The start lies in the first zone, the goal near the end of the
last. The result is a map document (``dbnlab-map/1``, with zone annotations) that
:func:`dbnlab.navigation.world.parse_map` validates; a layout whose goal is unreachable is drawn
again.
"""

from __future__ import annotations

import json
import math
import os
from pathlib import Path
from typing import Any

import numpy as np

from dbnlab.errors import MapError, ParameterError
from dbnlab.navigation.world import box_edges, parse_map, static_clearance

ZONE_KINDS = ("room", "corridor", "clutter", "crowd")
DOOR_WIDTH_M = (1.0, 1.6)
CLUTTER_SPACING_M = 1.5
"""Grid spacing of clutter furniture (m)."""
INATTENTIVE_SHARE = 0.25
"""Share of crowd walkers who are distracted: they notice the robot late."""
DISTRACTED_NOTICE_M = 0.7
MIN_GAP_M = 0.72
"""Smallest gap between two pieces of furniture or furniture and a wall (m): narrower gaps,
passable for ND with a small size growing but not for the planner, would be traps."""


def _r(x: float) -> float:
    return round(float(x), 3)


def generate_map(
    *,
    rng: np.random.Generator,
    name: str = "generated",
    zones: tuple[str, ...] | None = None,
    people_scale: float = 1.0,
    max_tries: int = 50,
) -> dict[str, Any]:
    """A random mission as a map document (a dict ready for ``json.dump``).

    ``zones``: the zone types in order (default: the four kinds in a random order);
    ``people_scale`` multiplies the number of people per zone.
    """
    kinds = list(zones) if zones is not None else [ZONE_KINDS[i] for i in rng.permutation(len(ZONE_KINDS))]
    for k in kinds:
        if k not in ZONE_KINDS:
            raise ParameterError(f"zone type {k!r} unknown; known: {list(ZONE_KINDS)}")
    for _ in range(max_tries):
        doc = _layout(kinds, rng=rng, name=name, people_scale=people_scale)
        try:
            world = parse_map(doc, where=f"generated map {name!r}")
        except MapError:
            continue
        _clear_path_of_standers(doc, world, rng=rng)
        return doc
    raise MapError(f"generated map {name!r}: no valid layout in {max_tries} tries")


STANDER_PATH_CLEARANCE_M = 1.0
"""People standing still keep their centre this far from the static shortest path."""


def _clear_path_of_standers(doc: dict[str, Any], world, *, rng: np.random.Generator) -> None:
    """Move people who stand (one waypoint) off the static shortest path: they narrow it but
    never close it. People who cannot be placed are removed."""
    pl = world.planner
    path = pl.path_from(world.start[:2], 1e6)
    boxes = [z.box for z in world.zones if z.type != "door"]
    keep = []
    for p in doc["people"]:
        if len(p["waypoints"]) != 1:
            keep.append(p)
            continue
        pt = np.asarray(p["waypoints"][0], float)
        if np.hypot(*(path - pt).T).min() >= STANDER_PATH_CLEARANCE_M:
            keep.append(p)
            continue
        box = next((b for b in boxes if b[0] <= pt[0] <= b[2] and b[1] <= pt[1] <= b[3]), None)
        if box is None:
            continue
        for _ in range(30):
            q = np.array([rng.uniform(box[0] + 0.6, box[2] - 0.6), rng.uniform(box[1] + 0.6, box[3] - 0.6)])
            if np.hypot(*(path - q).T).min() < STANDER_PATH_CLEARANCE_M:
                continue
            if static_clearance(q, world.segments, world.circles, world.boxes) < 0.5:
                continue
            p["waypoints"] = [[_r(q[0]), _r(q[1])]]
            keep.append(p)
            break
    doc["people"] = keep


def _layout(kinds: list[str], *, rng: np.random.Generator, name: str, people_scale: float) -> dict[str, Any]:
    H = 8.0
    yc = H / 2
    boxes_z = []  # (kind, x0, y0, x1, y1)
    x = 0.0
    for k in kinds:
        if k == "corridor":
            L = rng.uniform(6.0, 10.0)
            wdt = rng.uniform(2.6, 3.2)
            y0 = yc - wdt / 2 + rng.uniform(-0.3, 0.3)
            boxes_z.append((k, x, y0, x + L, y0 + wdt))
        else:
            L = rng.uniform(5.5, 8.0)
            h = rng.uniform(6.0, 8.0) if k != "clutter" else rng.uniform(5.0, 7.0)
            y0 = (H - h) / 2
            boxes_z.append((k, x, y0, x + L, y0 + h))
        x += L
    width = x
    walls: list[list[float]] = []
    doors = []  # (x, yd, w)
    for i, (_, x0, y0, x1, y1) in enumerate(boxes_z):
        walls.append([x0, y0, x1, y0])
        walls.append([x0, y1, x1, y1])
        if i == 0:
            walls.append([x0, y0, x0, y1])
        if i == len(boxes_z) - 1:
            walls.append([x1, y0, x1, y1])
        else:
            _, _, ny0, _, ny1 = boxes_z[i + 1]
            lo, hi = max(y0, ny0), min(y1, ny1)
            w = rng.uniform(*DOOR_WIDTH_M)
            yd = rng.uniform(lo + 0.3 + w / 2, max(lo + 0.3 + w / 2, hi - 0.3 - w / 2))
            doors.append((x1, yd, w))
            ya, yb = min(y0, ny0), max(y1, ny1)
            walls.append([x1, ya, x1, yd - w / 2])
            walls.append([x1, yd + w / 2, x1, yb])
    _, sx0, sy0, sx1, sy1 = boxes_z[0]
    start_y = (sy0 + sy1) / 2
    start = [sx0 + 0.8, start_y, 0.0]
    _, gx0, gy0, gx1, gy1 = boxes_z[-1]
    goal = [gx1 - 1.0, rng.uniform(gy0 + 1.0, gy1 - 1.0) if gy1 - gy0 > 2.5 else (gy0 + gy1) / 2]
    circles: list[list[float]] = []
    boxes: list[list[float]] = []
    people: list[dict[str, Any]] = []
    door_pts = np.array([[d[0], d[1]] for d in doors]).reshape(-1, 2)
    keep_free = np.vstack([door_pts, [start[:2], goal]])

    def far_from(p, pts, r) -> bool:
        return len(pts) == 0 or bool((np.hypot(*(np.asarray(pts) - p).T) > r).all())

    def clear_point(p, r) -> bool:
        segs = np.concatenate([np.asarray(walls, float), box_edges(np.asarray(boxes, float).reshape(-1, 4))])
        return static_clearance(np.asarray(p), segs, np.asarray(circles, float).reshape(-1, 3), np.asarray(boxes, float).reshape(-1, 4)) > r

    def sample_point(zb, margin, avoid_r, tries=40):
        _, x0, y0, x1, y1 = zb
        for _ in range(tries):
            p = np.array([rng.uniform(x0 + margin, x1 - margin), rng.uniform(y0 + margin, y1 - margin)])
            if far_from(p, door_pts, avoid_r) and clear_point(p, 0.5):
                return p
        return None

    n_people = lambda lo, hi: int(round(rng.integers(lo, hi + 1) * people_scale))  # noqa: E731
    for zb in boxes_z:
        k, x0, y0, x1, y1 = zb
        if k == "room":
            for _ in range(int(rng.integers(0, 3))):
                p = np.array([rng.uniform(x0 + 1.5, x1 - 1.5), rng.uniform(y0 + 1.5, y1 - 1.5)])
                if far_from(p, keep_free, 2.0) and abs(p[1] - start[1]) > 0.8:
                    circles.append([_r(p[0]), _r(p[1]), _r(rng.uniform(0.2, 0.4))])
            for _ in range(n_people(1, 2)):
                a = sample_point(zb, 0.7, 1.2)
                b = sample_point(zb, 0.7, 1.2)
                if a is not None and b is not None:
                    people.append({"waypoints": [[_r(a[0]), _r(a[1])], [_r(b[0]), _r(b[1])]],
                                   "speed": _r(rng.uniform(0.6, 1.2)), "radius": 0.25, "loop": True,
                                   "pause_s": _r(rng.uniform(0, 2))})
        elif k == "corridor":
            ycm = (y0 + y1) / 2
            off = (y1 - y0) / 2 - 0.4  # walkers keep to their right, 0.4 m from the wall
            for _ in range(n_people(1, 2)):
                xa, xb = x0 + 1.0, x1 - 1.0
                people.append({"waypoints": [[_r(xa), _r(ycm - off)], [_r(xb), _r(ycm - off)], [_r(xb), _r(ycm + off)], [_r(xa), _r(ycm + off)]],
                               "speed": _r(rng.uniform(0.7, 1.2)), "radius": 0.25, "loop": True,
                               "pause_s": 0.0})
                # start somewhere along the loop
                if rng.random() < 0.5:
                    people[-1]["waypoints"] = people[-1]["waypoints"][2:] + people[-1]["waypoints"][:2]
        elif k == "clutter":
            # jittered grid of furniture: spacing so that gaps are 0.7-1.4 m
            sp = CLUTTER_SPACING_M
            placed: list[tuple[float, float, float]] = []
            xs = np.arange(x0 + 1.3, x1 - 1.0, sp)
            ys = np.arange(y0 + 0.9, y1 - 0.6, sp)
            xs += (x1 - 1.0 - xs[-1]) / 2 - 0.15
            for gx in xs:
                for gy in ys:
                    p = np.array([gx, gy]) + rng.uniform(-0.2, 0.2, 2)
                    if not far_from(p, keep_free, 1.3):
                        continue
                    if rng.random() < 0.2:
                        continue
                    if rng.random() < 0.6:
                        rad = rng.uniform(0.2, 0.4)
                        cand = ("c", [_r(p[0]), _r(p[1]), _r(rad)])
                    else:
                        hx, hy = rng.uniform(0.2, 0.4, 2)
                        rad = math.hypot(hx, hy)
                        cand = ("b", [_r(p[0] - hx), _r(p[1] - hy), _r(p[0] + hx), _r(p[1] + hy)])
                    # a gap is either wide enough for the planner's robot or none at all
                    if placed and (np.hypot(*(np.array([q[:2] for q in placed]) - p).T) - np.array([q[2] for q in placed]) - rad < MIN_GAP_M).any():
                        continue
                    if not clear_point(p, rad + MIN_GAP_M):
                        continue
                    placed.append((p[0], p[1], rad))
                    (circles if cand[0] == "c" else boxes).append(cand[1])
            for _ in range(n_people(1, 3)):
                p = sample_point(zb, 0.8, 1.8)
                if p is not None and far_from(p, [start[:2]], 3.0):
                    people.append({"waypoints": [[_r(p[0]), _r(p[1])]], "speed": 0.3, "radius": 0.25, "loop": True})
        elif k == "crowd":
            for _ in range(n_people(5, 9)):
                pts = [sample_point(zb, 0.6, 1.2) for _ in range(int(rng.integers(2, 4)))]
                pts = [p for p in pts if p is not None]
                if not pts:
                    continue
                if rng.random() < 0.25:
                    pts = pts[:1]  # standing
                person = {"waypoints": [[_r(p[0]), _r(p[1])] for p in pts], "speed": _r(rng.uniform(0.5, 1.3)),
                          "radius": _r(rng.uniform(0.22, 0.3)), "loop": True, "pause_s": _r(rng.uniform(0, 3))}
                if rng.random() < INATTENTIVE_SHARE:
                    person["notice_m"] = DISTRACTED_NOTICE_M  # a distracted visitor
                    person["speed"] = _r(rng.uniform(0.4, 0.7))
                people.append(person)
    people = [p for p in people if far_from(np.array(p["waypoints"][0]), [start[:2]], 2.5)]
    zones = [{"type": k, "box": [_r(a), _r(b), _r(c), _r(d)]} for k, a, b, c, d in boxes_z]
    zones += [{"type": "door", "box": [_r(dx - 0.6), _r(dy - w / 2 - 0.2), _r(dx + 0.6), _r(dy + w / 2 + 0.2)]} for dx, dy, w in doors]
    length = math.hypot(goal[0] - start[0], goal[1] - start[1])
    return {
        "format": "dbnlab-map/1",
        "name": name,
        "description": "generated: " + " -> ".join(kinds),
        "bounds": [-0.5, -0.5, _r(width + 0.5), H + 0.5],
        "walls": [[_r(v) for v in w] for w in walls],
        "obstacles": [{"circle": c} for c in circles] + [{"box": b} for b in boxes],
        "people": people,
        "start": [_r(start[0]), _r(start[1]), 0.0],
        "goal": [_r(goal[0]), _r(goal[1])],
        "time_limit_s": float(min(300, max(90, round(length / 0.18)))),
        "zones": zones,
    }


def write_map(doc: dict[str, Any], path: str | os.PathLike) -> None:
    """Write a map document as indented JSON, atomically."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_suffix(path.suffix + ".tmp")
    tmp.write_text(json.dumps(doc, indent=1) + "\n", encoding="utf-8")
    os.replace(tmp, path)


def generate_map_set(folder: str | os.PathLike, n: int, *, seed: int, prefix: str) -> list[Path]:
    """``n`` maps ``<prefix>-NN.json`` in ``folder`` from ``SeedSequence(seed)``."""
    paths = []
    for i, ss in enumerate(np.random.SeedSequence(seed).spawn(n)):
        name = f"{prefix}-{i:02d}"
        doc = generate_map(rng=np.random.default_rng(ss), name=name)
        p = Path(folder) / f"{name}.json"
        write_map(doc, p)
        paths.append(p)
    return paths
