"""The simulated robot world: a B21R-like robot running nearness-diagram (ND) navigation among
walls, furniture and people, observed at 2.5 Hz.

Public API
----------
- :func:`load_map` (path) -> :class:`World` — read and validate a ``dbnlab-map/1`` file
  (errors: :class:`dbnlab.errors.MapError` naming the file and key); :func:`load_maps` (a
  folder); :func:`parse_map` (a decoded document).
- :func:`generate_map` (``rng=``, ``name=``, ``zones=``, ``people_scale=``) -> map document:
  a procedural mission chaining room, corridor, clutter and crowd zones joined by doors.
- :func:`simulate_run` (world_or_map, schedule, ``rng=``, ``record_path=None``) ->
  ``(log, summary)``: one navigation; ``log`` follows the raw-log schema of
  :mod:`dbnlab.rawlog` (``docs/raw-log.md``), ``summary`` the ``runs.csv`` fields.
- :func:`simulate_many` (maps, n_runs, schedule_factory, seed, n_jobs, out) -> ``(runs,
  logs)``: runs in parallel (joblib), one spawned seed per run, identical for any ``n_jobs``;
  writes ``out/raw/<run_id>.parquet`` and ``out/runs.csv`` when ``out`` is given.
- :func:`record_run` (log, world, path, extra=None): a rerun recording; ``extra`` is a
  callable receiving the ``rr.RecordingStream`` or a mapping ``name -> pandas.Series``
  indexed by simulated time (numeric: scalar series, strings: text log) — the hook for a
  decision layer's utilities or a model's hidden states.
- Schedules (:mod:`dbnlab.navigation.schedules`): any callable ``schedule(log_so_far, t) ->
  dict`` called every 1 s; :class:`StaticSchedule`, :class:`RandomSchedule`,
  :class:`ZoneOracle`, :func:`schedule_factory` ("random", "random-static", "hand-tuned", "oracle",
  "static:v1,..,v5").
- Parameters (:mod:`dbnlab.navigation.params`): :data:`PARAMETERS` (levels),
  :data:`HAND_TUNED`, :func:`snap`.
- :func:`summarize` (runs) — success rate, times and fail causes per schedule.

Modules: ``world`` (maps, validation, planner grid), ``generator``, ``laser``, ``people``
(social force), ``nd`` (the controller), ``operator`` (human adequacy, fail button, monitor
thresholds), ``schedules``, ``sim`` (the loop), ``record`` (rerun), ``evaluate`` (the static
sweep and the schedule comparison behind ``docs/sweep.md``), ``cli``.
"""

from __future__ import annotations

from dbnlab.navigation.generator import generate_map
from dbnlab.navigation.params import HAND_TUNED, PARAMETERS, snap
from dbnlab.navigation.record import record_run
from dbnlab.navigation.schedules import RandomSchedule, StaticSchedule, ZoneOracle, schedule_factory
from dbnlab.navigation.sim import simulate_many, simulate_run, summarize
from dbnlab.navigation.world import World, load_map, load_maps, parse_map

__all__ = [
    "HAND_TUNED",
    "PARAMETERS",
    "RandomSchedule",
    "StaticSchedule",
    "World",
    "ZoneOracle",
    "generate_map",
    "load_map",
    "load_maps",
    "parse_map",
    "record_run",
    "schedule_factory",
    "simulate_many",
    "simulate_run",
    "snap",
    "summarize",
]
