"""Parameter schedules.

A schedule is any callable ``schedule(log_so_far: pandas.DataFrame, t: float) -> dict[str,
float]`` returning the five parameters; the simulator calls it at t = 0 and then every
:data:`CALL_PERIOD_S` of simulated time and snaps the answer to the parameter levels.
``log_so_far`` holds the raw-log rows so far (the schema of :mod:`dbnlab.rawlog`, truth columns
included: a decision layer must drop them with :func:`dbnlab.rawlog.observable_columns`).

Building that frame costs time, so a schedule may declare how many trailing rows it needs in an
attribute ``log_rows`` (``None`` or absent: all rows; ``0``: none, it receives an empty frame
with the schema's columns; ``k``: the last k rows). An optional ``name`` attribute names it in
``runs.csv``.

A *schedule factory* ``factory(world, rng) -> schedule`` makes a fresh schedule for each run
(:func:`dbnlab.navigation.sim.simulate_many`); :func:`schedule_factory` turns the command
line's names into one.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping

import numpy as np
import pandas as pd

from dbnlab.errors import ParameterError
from dbnlab.navigation.params import (
    HAND_TUNED,
    PARAMETER_NAMES,
    all_combinations,
    parse_static,
    snap,
)
from dbnlab.navigation.world import World

CALL_PERIOD_S = 1.0
RANDOM_PERIOD_S = (2.0, 10.0)

Schedule = Callable[[pd.DataFrame, float], Mapping[str, float]]
ScheduleFactory = Callable[[World, np.random.Generator], Schedule]


class StaticSchedule:
    """The same parameter set for the whole run."""

    log_rows = 0

    def __init__(self, params: Mapping[str, float], name: str = "static"):
        self.params = snap(params, where=f"{name} schedule")
        self.name = name

    def __call__(self, log_so_far: pd.DataFrame, t: float) -> dict[str, float]:
        return self.params


class RandomSchedule:
    """Uniform over all combinations, redrawn after a U(2, 10) s hold (a new hold each time)."""

    log_rows = 0
    name = "random"

    def __init__(self, *, rng: np.random.Generator):
        self.rng = rng
        self.combos = all_combinations()
        self.next_change = -1.0
        self.params: dict[str, float] = {}

    def __call__(self, log_so_far: pd.DataFrame, t: float) -> dict[str, float]:
        if t >= self.next_change:
            row = self.combos[int(self.rng.integers(len(self.combos)))]
            self.params = dict(zip(PARAMETER_NAMES, map(float, row)))
            self.next_change = t + float(self.rng.uniform(*RANDOM_PERIOD_S))
        return self.params


ORACLE_TABLE: dict[str, dict[str, float]] = {
    # from the train-map sweep (docs/sweep.md): the fast set that is safe in open zones, and
    # slower sets where the fast one e-stopped (doors, clutter)
    "room": {"size_growing": 0.0, "security_distance": 0.6, "max_v": 0.9, "max_w": 1.4, "linearity": 2.5},
    "corridor": {"size_growing": 0.0, "security_distance": 0.6, "max_v": 0.9, "max_w": 1.4, "linearity": 2.5},
    "crowd": {"size_growing": 0.0, "security_distance": 0.6, "max_v": 0.9, "max_w": 1.4, "linearity": 2.5},
    "door": {"size_growing": 0.0, "security_distance": 0.6, "max_v": 0.55, "max_w": 0.9, "linearity": 1.0},
    "clutter": {"size_growing": 0.0, "security_distance": 0.35, "max_v": 0.55, "max_w": 0.9, "linearity": 1.0},
    "": dict(HAND_TUNED),
}
"""Parameters the zone oracle uses in each zone type ("" = unannotated)."""


LOOKAHEAD_M = 0.7


class ZoneOracle:
    """Switches parameters by the zone the robot is in (it knows the map's zone annotations and
    the true pose: an upper reference for adaptation, not a controller). It looks
    ``lookahead_m`` ahead along the heading and, when that point lies in another zone, uses the
    slower of the two sets."""

    log_rows = 1
    name = "oracle"

    def __init__(self, world: World, table: Mapping[str, Mapping[str, float]] | None = None, lookahead_m: float = LOOKAHEAD_M):
        self.world = world
        self.table = {k: snap(v, where=f"oracle zone {k!r}") for k, v in (table or ORACLE_TABLE).items()}
        self.lookahead = lookahead_m

    def _params(self, zone: str) -> dict[str, float]:
        return self.table.get(zone, self.table.get("", dict(HAND_TUNED)))

    def __call__(self, log_so_far: pd.DataFrame, t: float) -> dict[str, float]:
        if len(log_so_far) == 0:
            x, y, th = self.world.start
        else:
            last = log_so_far.iloc[-1]
            x, y, th = float(last["truth_x"]), float(last["truth_y"]), float(last["truth_theta"])
        here = self._params(self.world.zone_at(np.array([x, y])))
        ahead = self._params(
            self.world.zone_at(np.array([x + self.lookahead * np.cos(th), y + self.lookahead * np.sin(th)]))
        )
        return here if here["max_v"] <= ahead["max_v"] else ahead


class _Static:
    def __init__(self, params: Mapping[str, float], name: str):
        self.params = dict(params)
        self.name = name

    def __call__(self, world: World, rng: np.random.Generator) -> StaticSchedule:
        return StaticSchedule(self.params, name=self.name)


class _Random:
    name = "random"

    def __call__(self, world: World, rng: np.random.Generator) -> RandomSchedule:
        return RandomSchedule(rng=rng)


class _RandomStatic:
    """One combination drawn uniformly for each run and held for the whole of it."""

    name = "random-static"

    def __call__(self, world: World, rng: np.random.Generator) -> StaticSchedule:
        combos = all_combinations()
        row = combos[int(rng.integers(len(combos)))]
        return StaticSchedule(dict(zip(PARAMETER_NAMES, map(float, row))), name=self.name)


class _Oracle:
    name = "oracle"

    def __call__(self, world: World, rng: np.random.Generator) -> ZoneOracle:
        return ZoneOracle(world)


def schedule_factory(spec: str) -> ScheduleFactory:
    """``random`` | ``random-static`` | ``hand-tuned`` | ``oracle`` | ``static:<v1,...,v5>``
    (or ``static:name=value,...``) as a schedule factory with a ``name`` attribute.
    ``random-static`` draws one combination uniformly per run and holds it for the whole run."""
    if spec == "random":
        return _Random()
    if spec == "random-static":
        return _RandomStatic()
    if spec == "hand-tuned":
        return _Static(HAND_TUNED, "hand-tuned")
    if spec == "oracle":
        return _Oracle()
    if spec.startswith("static:"):
        params = parse_static(spec[len("static:"):])
        label = "static:" + ",".join(f"{params[n]:g}" for n in PARAMETER_NAMES)
        return _Static(params, label)
    raise ParameterError(f"--schedule {spec!r}: expected random, random-static, hand-tuned, oracle or "
                         "static:<v1,..,v5>")


def static_factory(params: Mapping[str, float], name: str | None = None) -> ScheduleFactory:
    """A factory of static schedules for ``params``."""
    p = snap(params)
    return _Static(p, name or "static:" + ",".join(f"{p[n]:g}" for n in PARAMETER_NAMES))
