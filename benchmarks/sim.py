"""Simulation speed: simulated seconds per wall-clock second on one core.

A generated mission (room, corridor, clutter, crowd) with exactly 8 people, the 181-beam laser,
the hand-tuned parameters, 60 s of simulated time, best of 3. Peer, in the same run: the same
simulation with the laser cast by a per-beam, per-object Python loop (the scalar reference
of the tests), i.e. what the vectorised ray casting buys.

Prints one JSON object: {"benchmark": "sim", "realtime_factor": ..., ...}.
"""

from __future__ import annotations

import json
import math
import os
import time

import numpy as np

os.environ.setdefault("OMP_NUM_THREADS", "1")

from dbnlab.navigation import laser as laser_mod  # noqa: E402
from dbnlab.navigation import sim as sim_mod  # noqa: E402
from dbnlab.navigation.generator import generate_map  # noqa: E402
from dbnlab.navigation.params import HAND_TUNED  # noqa: E402
from dbnlab.navigation.schedules import StaticSchedule  # noqa: E402
from dbnlab.navigation.world import parse_map  # noqa: E402

SIM_S = 60.0
N_PEOPLE = 8


def _scene():
    doc = generate_map(rng=np.random.default_rng(5), name="bench", zones=("room", "crowd", "corridor", "clutter"), people_scale=2.0)
    people = doc["people"]
    assert len(people) >= N_PEOPLE, len(people)
    doc["people"] = people[:N_PEOPLE]
    doc["time_limit_s"] = 300.0
    return parse_map(doc)


def _scalar_cast(origin, angles, segments, circles, range_max):
    out = np.empty(len(angles))
    for i, a in enumerate(angles):
        dx, dy = math.cos(a), math.sin(a)
        best = range_max
        for x0, y0, x1, y1 in segments:
            ex, ey = x1 - x0, y1 - y0
            den = dx * ey - dy * ex
            if abs(den) < 1e-12:
                continue
            t = ((x0 - origin[0]) * ey - (y0 - origin[1]) * ex) / den
            u = ((x0 - origin[0]) * dy - (y0 - origin[1]) * dx) / den
            if t >= 0 and 0 <= u <= 1 and t < best:
                best = t
        for cx, cy, r in circles:
            fx, fy = origin[0] - cx, origin[1] - cy
            c = fx * fx + fy * fy - r * r
            b = dx * fx + dy * fy
            disc = b * b - c
            if c < 0:
                best = 0.0
            elif disc >= 0:
                t = -b - math.sqrt(disc)
                if 0 <= t < best:
                    best = t
        out[i] = best
    return out


def _rtf(world, repeats=3):
    best = np.inf
    sim_s = 0.0
    for _ in range(repeats):
        t0 = time.perf_counter()
        log, _ = sim_mod.simulate_run(world, StaticSchedule(HAND_TUNED), rng=np.random.default_rng(0), max_time_s=SIM_S)
        best = min(best, time.perf_counter() - t0)
        sim_s = float(log["t"].iloc[-1])
    return sim_s / best, sim_s, best


def main() -> None:
    world = _scene()
    rtf, sim_s, wall = _rtf(world)
    orig = laser_mod.cast_rays
    laser_mod.cast_rays = _scalar_cast
    try:
        peer_rtf, _, _ = _rtf(world, repeats=1)
    finally:
        laser_mod.cast_rays = orig
    print(json.dumps({
        "benchmark": "sim",
        "realtime_factor": round(rtf, 1),
        "simulated_s": sim_s,
        "wall_s": round(wall, 3),
        "people": len(world.people),
        "beams": sim_mod.LASER.n_beams,
        "target": 100,
        "peer": "same simulation, scalar-loop ray casting",
        "peer_realtime_factor": round(peer_rtf, 1),
    }))


if __name__ == "__main__":
    main()
