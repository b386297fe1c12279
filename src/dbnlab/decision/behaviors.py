"""Table 2: the behaviours compared on the same maps and the same worlds (paper §5.2).

Behaviours:

- ``random``: the training schedule (uniform over all combinations, redrawn every U(2, 10) s);
- ``hand-tuned``: the simulator's static hand-tuned set (tuned on the train maps only, see
  :mod:`dbnlab.navigation.params`);
- ``best-static``: the best static combination found by exhaustive search over all 576 on the
  train maps (highest success, then lowest mean time; :func:`best_static_search`);
- ``efficient``, ``friendly``, ``mixed``: the learned model as a DDN
  (:class:`dbnlab.decision.controller.DDNSchedule`, rewards of :mod:`dbnlab.decision.rewards`);
- ``efficient-no-confidence``: efficient choosing by utility alone (ablation of §4.3).

:func:`run_behaviors` runs every behaviour on every map x run, in parallel (joblib), with a
progress bar. Run ``r`` on map ``m`` draws its world (people, sensor noise, operator) from the same
spawned seed for every behaviour, so the behaviours meet the same situations; the decisions draw
from another child of it. The behaviours that do not decide (:data:`STATIC_BEHAVIORS`) cost a
simulation only, so ``static_runs`` can give them more runs per map than the model's behaviours
(tighter intervals for the rows they are compared with); their first ``runs`` runs are the
worlds the other behaviours meet, the others are drawn from further children of the seed.
Results do not depend on ``n_jobs``. Written into ``out``:
``runs.csv`` (one row per navigation), ``table2.csv`` / ``table2.md`` (:func:`table2`),
``tracks.parquet`` (every navigation's trajectory and signals, :data:`TRACK_COLUMNS`),
``decisions.parquet`` (every decision of the DDN behaviours), and
``recordings/<behavior>/<run_id>.rrd`` (the simulator's recording with the decision timelines:
the chosen candidate's utility, confidence, class, failure probability and parameters, and
every candidate's utility, confidence and failure probability at every decision as bar charts,
:func:`dbnlab.decision.recording.decisions_logger`).

:func:`decision_spread` repeats a behaviour's decisions on one log with other random numbers
(how much of a decision is Monte Carlo noise; :func:`decision_spread_summary`).

This module is the runner: it is the only part of :mod:`dbnlab.decision` that imports the
simulator; the controller itself sees only raw-log rows.
"""

from __future__ import annotations

import dataclasses
import json
import math
import os
import tempfile
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from dbnlab.checks import require_generator, require_int
from dbnlab.decision.controller import TWINS, DDNSchedule, DecisionSettings
from dbnlab.errors import DataError, ParameterError
from dbnlab.fileio import atomic_write, atomic_write_text
from dbnlab.paths import PROJECT_DIR
from dbnlab.rawlog import TICK_S

DDN_BEHAVIORS: tuple[str, ...] = ("efficient", "friendly", "mixed", "efficient-no-confidence")
STATIC_BEHAVIORS: tuple[str, ...] = ("random", "hand-tuned", "best-static")
BEHAVIORS: tuple[str, ...] = ("random", "hand-tuned", "best-static", "efficient", "friendly", "mixed",
                              "efficient-no-confidence")

PAPER_TABLE2: dict[str, dict[str, float]] = {
    "random": {"success_pct": 40.0, "mean_time_s": 74.5, "std_time_s": 23.0},
    "hand-tuned": {"success_pct": 98.0, "mean_time_s": 32.3, "std_time_s": 1.1},
    "efficient": {"success_pct": 98.0, "mean_time_s": 25.4, "std_time_s": 2.6},
    "friendly": {"success_pct": 90.0, "mean_time_s": 30.0, "std_time_s": 6.5},
    "mixed": {"success_pct": 98.0, "mean_time_s": 30.0, "std_time_s": 5.4},
}
"""The paper's Table 2 (about 30 navigations per behaviour)."""


def parse_behaviors(text: str | Sequence[str] | None) -> tuple[str, ...]:
    """``"a,b"`` or a sequence of names (default: all of :data:`BEHAVIORS`), validated."""
    if text is None:
        return BEHAVIORS
    names = [s.strip() for s in (text.split(",") if isinstance(text, str) else text) if s.strip()]
    if not names:
        raise ParameterError(f"no behaviour named; choose among {list(BEHAVIORS)}")
    bad = [n for n in names if n not in BEHAVIORS]
    if bad:
        raise ParameterError(f"unknown behaviour(s) {bad}; choose among {list(BEHAVIORS)}")
    return tuple(dict.fromkeys(names))


# ------------------------------------------------------------------------------ statistics
def wilson_interval(successes: int, n: int, z: float = 1.959963984540054) -> tuple[float, float]:
    """Wilson score interval of a proportion, in percent."""
    if n == 0:
        return (float("nan"), float("nan"))
    p = successes / n
    den = 1 + z * z / n
    center = (p + z * z / (2 * n)) / den
    half = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / den
    # the interval always holds p (rounding could leave 30/30 a hair below 100 %)
    return (100 * min(p, max(0.0, center - half)), 100 * max(p, min(1.0, center + half)))


def _behavior_order(names: Any) -> list[str]:
    """The behaviours among ``names``: those of :data:`BEHAVIORS` in its order, then any other
    in alphabetical order."""
    present = {str(b) for b in names}
    return [b for b in BEHAVIORS if b in present] + sorted(present - set(BEHAVIORS))


def table2(runs: pd.DataFrame) -> pd.DataFrame:
    """One row per behaviour (in :data:`BEHAVIORS` order) from ``runs.csv`` rows.

    Columns: ``behavior, runs, successes, success_pct, success_lo, success_hi`` (Wilson 95 %),
    ``mean_time_s, std_time_s`` (successful runs), ``aggressive_s, shy_s`` (mean seconds per run
    labelled so), ``min_person_distance_m`` (mean over runs of the closest approach),
    ``fail_causes`` (``cause:count;...``), and the paper's numbers where it has them.
    """
    rows = []
    for b in _behavior_order(runs["behavior"]):
        g = runs[runs["behavior"] == b]
        ok = g["status"] == "end"
        n, k = len(g), int(ok.sum())
        lo, hi = wilson_interval(k, n)
        times = g.loc[ok, "duration_s"].astype(float)
        causes = g.loc[~ok, "fail_cause"].fillna("").astype(str).value_counts()
        paper = PAPER_TABLE2.get(b, {})
        rows.append({
            "behavior": b,
            "runs": n,
            "successes": k,
            "success_pct": 100.0 * k / n if n else float("nan"),
            "success_lo": lo,
            "success_hi": hi,
            "mean_time_s": float(times.mean()) if k else float("nan"),
            "std_time_s": float(times.std(ddof=1)) if k > 1 else float("nan"),
            "aggressive_s": float(g["aggressive_s"].mean()),
            "shy_s": float(g["shy_s"].mean()),
            "min_person_distance_m": float(g["min_person_distance_m"].mean()),
            "fail_causes": ";".join(f"{c}:{int(v)}" for c, v in causes.items()),
            "paper_success_pct": paper.get("success_pct", float("nan")),
            "paper_mean_time_s": paper.get("mean_time_s", float("nan")),
            "paper_std_time_s": paper.get("std_time_s", float("nan")),
        })
    return pd.DataFrame(rows)


def paired_comparison(runs: pd.DataFrame, reference: str = "hand-tuned", *, n_boot: int = 10000,
                      level: float = 0.95, rng: np.random.Generator) -> pd.DataFrame:
    """Every other behaviour against ``reference`` on the worlds both met (the same map and run
    index: the same people, sensor noise and operator; see the module docstring).

    One row per behaviour that shares worlds with ``reference``, in :func:`table2`'s order:
    ``worlds`` (shared), ``both_succeeded``, ``only_behavior`` and ``only_reference`` (the
    worlds where only one of the two succeeded), ``mcnemar_p`` (the exact two-sided McNemar test
    of equal success: a binomial test of the discordant worlds at one half; 1 without any),
    ``time_gain_pct`` (``100 (1 - mean time / reference's mean time)`` over the worlds both
    succeeded in: positive means faster) and ``time_gain_lo`` / ``time_gain_hi``, its
    percentile bootstrap interval at ``level`` over those worlds, resampled in pairs. Every
    behaviour's resampling starts from the same seed drawn once from ``rng``, so two behaviours
    with the same navigations (efficient and its ablation, when they chose alike) get the same
    interval.
    The reference's runs beyond the other's (``static_runs``) are worlds it met alone and are
    left out. Raises :class:`ParameterError` when ``reference`` did not run or a column is
    missing.
    """
    from scipy.stats import binomtest

    need = {"behavior", "map", "run", "status", "duration_s"}
    missing = sorted(need - set(runs.columns))
    if missing:
        raise ParameterError(f"paired comparison: runs have no column(s) {missing}")
    if not 0 < level < 1:
        raise ParameterError(f"paired comparison: level must be in (0, 1), got {level!r}")
    if int(n_boot) < 1:
        raise ParameterError(f"paired comparison: n_boot must be >= 1, got {n_boot!r}")
    behaviors = _behavior_order(runs["behavior"])
    if reference not in behaviors:
        raise ParameterError(f"paired comparison: no run of the reference {reference!r}; ran {behaviors}")
    boot_seed = int(rng.integers(2**63))
    key = ["map", "run"]
    ref = runs.loc[runs["behavior"] == reference, [*key, "status", "duration_s"]]
    rows = []
    for b in behaviors:
        if b == reference:
            continue
        other = runs.loc[runs["behavior"] == b, [*key, "status", "duration_s"]]
        pair = other.merge(ref, on=key, suffixes=("", "_ref"), validate="one_to_one")
        if not len(pair):
            continue
        ok, ok_ref = pair["status"].eq("end").to_numpy(), pair["status_ref"].eq("end").to_numpy()
        only_b, only_ref = int((ok & ~ok_ref).sum()), int((~ok & ok_ref).sum())
        p = binomtest(only_b, only_b + only_ref, 0.5).pvalue if only_b + only_ref else 1.0
        both = ok & ok_ref
        t = pair.loc[both, "duration_s"].to_numpy(float)
        t_ref = pair.loc[both, "duration_s_ref"].to_numpy(float)
        gain = lo = hi = float("nan")
        if both.any():
            gain = 100 * (1 - t.mean() / t_ref.mean())
            draw = np.random.default_rng(boot_seed).integers(0, len(t), size=(int(n_boot), len(t)))
            boot = 100 * (1 - t[draw].mean(axis=1) / t_ref[draw].mean(axis=1))
            lo, hi = (float(x) for x in np.quantile(boot, [(1 - level) / 2, (1 + level) / 2]))
        rows.append({"behavior": b, "reference": reference, "worlds": len(pair),
                     "both_succeeded": int(both.sum()), "only_behavior": only_b,
                     "only_reference": only_ref, "mcnemar_p": float(min(1.0, p)),
                     "time_gain_pct": float(gain), "time_gain_lo": lo, "time_gain_hi": hi})
    return pd.DataFrame(rows, columns=["behavior", "reference", "worlds", "both_succeeded", "only_behavior",
                                       "only_reference", "mcnemar_p", "time_gain_pct", "time_gain_lo",
                                       "time_gain_hi"])


# ------------------------------------------------------------------------------ best static
def best_static_search(
    train_maps: str | os.PathLike | Sequence[Any],
    *,
    runs: int = 1,
    seed: int,
    n_jobs: int = 1,
    progress: bool = True,
) -> tuple[dict[str, float], pd.DataFrame]:
    """Every static combination of parameter levels on the train maps (``runs`` each);
    returns the best (highest success rate, then lowest mean time of the successful runs,
    then the lower aggressive share) and the sweep table (one row per combination)."""
    from dbnlab.navigation.params import PARAMETER_NAMES, all_combinations
    from dbnlab.navigation.schedules import static_factory
    from dbnlab.navigation.sim import simulate_many

    rows = []
    combos = all_combinations()
    from tqdm.auto import tqdm

    for k, combo in enumerate(tqdm(combos, desc="best-static search", disable=not progress)):
        params = dict(zip(PARAMETER_NAMES, (float(x) for x in combo)))
        res, _ = simulate_many(train_maps, runs, static_factory(params), seed, n_jobs=n_jobs,
                               progress=False)
        ok = res["status"] == "end"
        rows.append({"combination": k, **params, "runs": len(res), "success_pct": 100 * ok.mean(),
                     "mean_time_s": float(res.loc[ok, "duration_s"].mean()) if ok.any() else float("inf"),
                     "aggressive_pct": float(res["aggressive_pct"].mean())})
    sweep = pd.DataFrame(rows)
    best = sweep.sort_values(["success_pct", "mean_time_s", "aggressive_pct", "combination"],
                             ascending=[False, True, True, True]).iloc[0]
    return {n: float(best[n]) for n in PARAMETER_NAMES}, sweep


TIME_COLUMNS = ("mean_time_s", "mean_duration_s", "time_s", "duration_s")


def project_sweep_table() -> Path | None:
    """The simulator's committed static sweep of the train maps (``docs/sweep*.csv``), if any."""
    found = sorted((PROJECT_DIR / "docs").glob("sweep*.csv"))
    return found[0] if found else None


def best_static_from_sweep(path: str | os.PathLike) -> dict[str, float] | None:
    """The best combination of a static sweep table (CSV with the five parameter columns, a
    success percentage and a mean time), by the rule of :func:`best_static_search`; ``None``
    when the file lacks those columns."""
    from dbnlab.navigation.params import PARAMETER_NAMES

    sweep = pd.read_csv(path)
    time_col = next((c for c in TIME_COLUMNS if c in sweep.columns), None)
    if time_col is None or "success_pct" not in sweep.columns or not set(PARAMETER_NAMES) <= set(sweep.columns):
        return None
    sweep = sweep.assign(_t=sweep[time_col].astype(float).fillna(np.inf), _i=np.arange(len(sweep)))
    best = sweep.sort_values(["success_pct", "_t", "_i"], ascending=[False, True, True]).iloc[0]
    return {n: float(best[n]) for n in PARAMETER_NAMES}


def load_or_search_best_static(
    cache: str | os.PathLike,
    train_maps: str | os.PathLike,
    *,
    runs: int = 1,
    seed: int,
    n_jobs: int = 1,
    progress: bool = True,
) -> dict[str, float]:
    """The best static set from ``cache`` (JSON written by an earlier search with the same train
    maps, runs and seed), else :func:`best_static_search` and write the cache (and the sweep
    beside it as CSV)."""
    from dbnlab.navigation.world import map_files

    cache = Path(cache)
    key = {"train_maps": sorted(p.name for p in map_files(train_maps)), "runs": int(runs), "seed": int(seed)}
    if cache.is_file():
        data = json.loads(cache.read_text())
        if data.get("key") == key:
            return {k: float(v) for k, v in data["params"].items()}
    params, sweep = best_static_search(train_maps, runs=runs, seed=seed, n_jobs=n_jobs, progress=progress)
    cache.parent.mkdir(parents=True, exist_ok=True)
    atomic_write_text(cache.with_suffix(".csv"), sweep.to_csv(index=False))
    atomic_write_text(cache, json.dumps({"key": key, "params": params}, indent=1, sort_keys=True))
    return params


# ------------------------------------------------------------------------------ one navigation
TRACK_COLUMNS: tuple[str, ...] = (
    "t", "truth_x", "truth_y", "v", "w", "size_growing", "security_distance", "max_v", "max_w",
    "linearity", "nd_situation", "status", "adequacy", "truth_nearest_person_m",
)
"""Columns of ``tracks.parquet``: the trajectory (ground truth, for plots only) and signals."""
WALL_CLOCK_COLUMNS: tuple[str, ...] = ("decision_s_mean", "decision_s_max")
"""Columns of a navigation's row that are measured time, written to ``timings.csv`` only."""
_MODELS: dict[tuple[str, float], Any] = {}
_MAKERS: dict[tuple[str, str], tuple[Any, Any]] = {}
"""``(behaviour, settings) -> (model, decision maker)``: reused only for that very model."""
_WORLDS: dict[tuple[str, int, int], Any] = {}
"""The last map a process loaded, by ``(absolute path, mtime_ns, size)``: the runs of a map
follow one another, and building a world's planner grid is most of a navigation's cost on a
large map (2.8 s for 200 x 200 m bounds, against 0.02 s on the committed maps). One entry, so
that a worker holds one planner at a time."""


def _world_key(path: str | os.PathLike) -> tuple[str, int, int]:
    st = os.stat(path)
    return os.path.abspath(path), st.st_mtime_ns, st.st_size


def _load_world(path: str | os.PathLike) -> Any:
    """The validated world of the map file ``path``, built once per process while the file is
    unchanged (:data:`_WORLDS`). A world is read-only to the simulator."""
    from dbnlab.navigation.world import load_map

    key = _world_key(path)
    world = _WORLDS.get(key)
    if world is None:
        world = load_map(path)
        _WORLDS.clear()
        _WORLDS[key] = world
    return world


def _load_model(path: Any) -> Any:
    from dbnlab.model.dbn import DBN

    if isinstance(path, DBN):
        return path
    if not os.path.isfile(path):
        return DBN.load(path)  # raises the error naming the fault (no such file, a folder)
    key = (os.path.abspath(path), os.path.getmtime(path))
    if key not in _MODELS:
        _MODELS.clear()
        _MAKERS.clear()
        _MODELS[key] = DBN.load(path)
    return _MODELS[key]


@dataclasses.dataclass(frozen=True)
class _Task:
    behavior: str
    map_path: str
    map_name: str
    run: int
    seed_seq: np.random.SeedSequence
    model_path: Any  # a model file, or the DBN itself
    settings: DecisionSettings
    static_params: dict[str, float] | None
    record_dir: str | None
    max_time_s: float | None = None
    twin: bool = False  # also follow the behaviour's twin (controller.TWINS) and hand it over


def _schedule(task: _Task, world: Any, rng: np.random.Generator) -> Any:
    from dbnlab.navigation.params import HAND_TUNED
    from dbnlab.navigation.schedules import RandomSchedule, StaticSchedule

    if task.behavior == "random":
        return RandomSchedule(rng=rng)
    if task.behavior == "hand-tuned":
        return StaticSchedule(HAND_TUNED, name="hand-tuned")
    if task.behavior == "best-static":
        assert task.static_params is not None
        return StaticSchedule(task.static_params, name="best-static")
    assert task.model_path is not None
    model = _load_model(task.model_path)
    # the compiled projection tables depend on the model, the behaviour and the settings only:
    # build them once per process, not once per navigation (seconds for a large hazard table)
    key = (task.behavior, repr(task.settings))
    cached = _MAKERS.get(key)
    maker = cached[1] if cached is not None and cached[0] is model else None
    schedule = DDNSchedule(model, task.behavior, settings=task.settings, rng=rng, decision_maker=maker,
                           twin=task.twin)
    if maker is None:
        # the belief filter's compiled model is the same for every behaviour: one per process
        other = next((m for owner, m in _MAKERS.values() if owner is model), None)
        if other is not None:
            schedule.maker.share_filter_slices(other)
        _MAKERS[key] = (model, schedule.maker)
    return schedule


def _run_one(task: _Task) -> dict[str, Any]:
    """One navigation: ``{"row", "track", "decisions"}``, and ``"twin"`` (the same for the
    behaviour's twin) when the task follows its twin and the twin's rule chose alike throughout."""
    from dbnlab.navigation.sim import simulate_run

    world = _load_world(task.map_path)
    # a fresh copy: spawning children advances a SeedSequence, and the same (map, run) seed
    # serves every behaviour
    ss = task.seed_seq
    rng = np.random.default_rng(np.random.SeedSequence(ss.entropy, spawn_key=ss.spawn_key,
                                                       pool_size=ss.pool_size))
    r_sched, r_run = rng.spawn(2)
    schedule = _schedule(task, world, r_sched)
    run_id = f"{task.map_name}-{task.run:03d}"
    log, summary = simulate_run(world, schedule, rng=r_run, run_id=run_id, max_time_s=task.max_time_s)
    out = _navigation_result(task, task.behavior, schedule, world, run_id, log, summary)
    view = schedule.twin_view() if isinstance(schedule, DDNSchedule) else None
    if view is not None:
        out["twin"] = _navigation_result(task, view.behavior, view, world, run_id, log, summary)
    return out


def _navigation_result(task: _Task, behavior: str, schedule: Any, world: Any, run_id: str,
                       log: pd.DataFrame, summary: Mapping[str, Any]) -> dict[str, Any]:
    """The ``runs.csv`` row, track and decisions of a navigation (and its recording)."""
    labels = log["adequacy"].astype(str).to_numpy()
    row: dict[str, Any] = {
        "behavior": behavior, "map": task.map_name, "run": task.run, "run_id": run_id,
        "status": summary["status"], "fail_cause": summary["fail_cause"],
        "duration_s": summary["duration_s"], "path_length_m": summary["path_length_m"],
        "aggressive_s": float(np.sum(labels == "aggressive") * TICK_S),
        "shy_s": float(np.sum(labels == "shy") * TICK_S),
        "good_s": float(np.sum(labels == "good") * TICK_S),
        "min_person_distance_m": summary["min_person_distance_m"],
        "n_param_changes": summary["n_param_changes"],
        "n_decisions": 0, "decision_s_mean": float("nan"), "decision_s_max": float("nan"),
        "share_avoid_failure": float("nan"),
    }
    decisions = None
    if isinstance(schedule, DDNSchedule) and schedule.decisions:
        decisions = schedule.decisions_frame()
        decisions.insert(0, "run_id", run_id)
        decisions.insert(0, "behavior", behavior)
        row.update({
            "n_decisions": len(decisions),
            "decision_s_mean": float(decisions["seconds"].mean()),
            "decision_s_max": float(decisions["seconds"].max()),
            "share_avoid_failure": float((decisions["rule"] == "avoid-failure").mean()),
        })
    if task.record_dir is not None:
        folder = Path(task.record_dir) / behavior
        folder.mkdir(parents=True, exist_ok=True)
        from dbnlab.decision.recording import record_navigation

        record_navigation(log, world, folder / f"{run_id}.rrd",
                          schedule if isinstance(schedule, DDNSchedule) else None)
    track = log[[c for c in TRACK_COLUMNS if c in log.columns]].copy()
    track.insert(0, "run_id", run_id)
    track.insert(0, "behavior", behavior)
    return {"row": row, "track": track, "decisions": decisions}


# ------------------------------------------------------------------------------ the runner
def run_behaviors(
    maps: str | os.PathLike | Sequence[str | os.PathLike],
    *,
    runs: int,
    seed: int,
    out: str | os.PathLike | None = None,
    behaviors: Sequence[str] | str | None = None,
    model: str | os.PathLike | Any = None,
    settings: DecisionSettings | Mapping[str, Any] | None = None,
    best_static: Mapping[str, float] | None = None,
    sweep: str | os.PathLike | None = None,
    train_maps: str | os.PathLike | None = None,
    best_static_runs: int = 1,
    static_runs: int | None = None,
    n_jobs: int = 1,
    record: bool = True,
    max_time_s: float | None = None,
    reuse: bool = False,
    share_twins: bool = True,
    progress: bool = True,
) -> tuple[pd.DataFrame, pd.DataFrame]:
    """Run the behaviours (module docstring) on ``maps`` (a folder of map files or a list of
    them) and return ``(table2, runs)``; with ``out``, also write ``runs.csv``, ``table2.csv``,
    ``table2.md``, the tracks, the decisions and the recordings.

    ``model``: the saved model file, or a :class:`~dbnlab.model.dbn.DBN` (needed by the DDN
    behaviours). ``best_static``: the static set of the ``best-static`` behaviour; when not
    given, the best row of ``sweep`` (a static sweep table of the train maps, e.g. the
    simulator's), else searched on ``train_maps`` (default ``data/maps/train`` of the project)
    and cached in ``out``. ``static_runs``: runs per map of the :data:`STATIC_BEHAVIORS`
    (default ``runs``). ``max_time_s`` caps every
    navigation below its map's time limit (quick checks). ``reuse``: when ``out`` already
    holds the results of a call with the same maps (file contents), model file (contents),
    behaviours, runs, seed, settings, best-static set and time cap, read them instead of running
    again. The DDN behaviours start from the hand-tuned set unless ``settings`` names a
    ``start`` set. ``share_twins``: when a behaviour and its twin are both run
    (:data:`dbnlab.decision.controller.TWINS`: efficient and its confidence ablation), the twin
    is simulated only on the map x run where its rule chose another candidate at some decision
    of the behaviour's navigation; elsewhere that navigation is the twin's (the same
    parameters reach the simulator at every step, so the results are the same as running it).
    ``behaviors.json`` counts the shared navigations (``shared_navigations``).
    """
    from dbnlab.navigation.world import load_maps, map_files
    from dbnlab.parallel import parallel_map

    names = parse_behaviors(behaviors)
    if runs < 1:
        raise ParameterError(f"runs must be >= 1, got {runs}")
    if static_runs is not None and static_runs < 1:
        raise ParameterError(f"static_runs must be >= 1, got {static_runs}")
    n_static = runs if static_runs is None else int(static_runs)
    if not isinstance(settings, DecisionSettings):
        settings = DecisionSettings.from_mapping(settings)
    if settings.start is None:
        from dbnlab.navigation.params import HAND_TUNED

        # the DDN behaviours start from the robot's configured set, as hand-tuned runs do
        settings = dataclasses.replace(settings, start=dict(HAND_TUNED))
    if isinstance(maps, (list, tuple)):
        from dbnlab.navigation.world import load_map

        paths = [Path(p) for p in maps]
        worlds = [load_map(p) for p in paths]  # validates every map before any run
    else:
        worlds = load_maps(maps)  # validates every map before any run
        paths = map_files(maps)
    # the first navigations run on the first map: in this process (n_jobs=1), without building it again
    if worlds:
        _WORLDS.clear()
        _WORLDS[_world_key(paths[0])] = worlds[0]
    model_path = None
    if any(b in DDN_BEHAVIORS for b in names):
        if model is None:
            raise ParameterError(f"behaviours {[b for b in names if b in DDN_BEHAVIORS]} need --model")
        from dbnlab.features.discretise import Discretisers
        from dbnlab.model.dbn import DBN

        model_path = model if isinstance(model, DBN) else str(model)
        Discretisers.of_model(_load_model(model_path), str(model_path))  # fail early on a bad model file
    static = None
    if "best-static" in names:
        if best_static is not None:
            from dbnlab.navigation.params import snap

            static = snap(best_static, where="best-static")
        elif sweep is not None and best_static_from_sweep(sweep) is not None:
            static = best_static_from_sweep(sweep)
        else:
            from dbnlab.features.dataset import default_maps_dir

            tm = Path(train_maps) if train_maps is not None else default_maps_dir() / "train"
            cache = (Path(out) if out is not None else Path(tempfile.gettempdir())) / "best_static.json"
            static = load_or_search_best_static(cache, tm, runs=best_static_runs, seed=seed,
                                                n_jobs=n_jobs, progress=progress)
    key = run_key(worlds, paths, model_path, names, runs, seed, settings, static, max_time_s, record,
                  static_runs)
    record_dir = None
    if out is not None:
        out = Path(out)
        if reuse and (model_path is None or isinstance(model_path, str)):
            cached = _cached(out, key)
            if cached is not None:
                return table2(cached), cached
        out.mkdir(parents=True, exist_ok=True)
        if record:
            record_dir = str(out / "recordings")
    # run r < runs of map i: child i * runs + r (shared by every behaviour); the static
    # behaviours' further runs: children after those
    extra = max(n_static - runs, 0)
    children = np.random.SeedSequence(seed).spawn(len(worlds) * (runs + extra))

    def child(i: int, r: int) -> np.random.SeedSequence:
        return children[i * runs + r] if r < runs else children[len(worlds) * runs + i * extra + r - runs]

    tasks = []
    for b in names:
        n_b = n_static if b in STATIC_BEHAVIORS else runs
        for i, (w, p) in enumerate(zip(worlds, paths)):
            for r in range(n_b):
                tasks.append(_Task(b, str(p), w.name, r, child(i, r), model_path, settings,
                                   static, record_dir, max_time_s))

    # a behaviour and its twin both asked for (controller.TWINS): the twin's navigations are
    # the behaviour's wherever its rule chose alike at every decision, and run apart elsewhere
    twins = {b: tw for b, tw in TWINS.items() if share_twins and b in names and tw in names}
    where = {(t.behavior, t.map_name, t.run): k for k, t in enumerate(tasks)}
    results: list[dict[str, Any] | None] = [None] * len(tasks)
    # the model's behaviours first: the longest tasks start first (less waiting for the last
    # one), and every worker's first task loads the model and compiles its tables, so that the
    # memory loky measures after a worker's first task (its leak guard restarts a worker that
    # grows by 300 MB from it) already holds them
    first = sorted((k for k, t in enumerate(tasks) if t.behavior not in twins.values()),
                   key=lambda k: tasks[k].behavior not in DDN_BEHAVIORS)
    todo = [dataclasses.replace(tasks[k], twin=True) if tasks[k].behavior in twins else tasks[k] for k in first]
    for k, res in zip(first, parallel_map(_run_one, todo, n_jobs=n_jobs, desc="behaviours",
                                          progress=progress)):
        twin_res = res.pop("twin", None)
        results[k] = res
        if twin_res is not None:
            t = tasks[k]
            results[where[(twins[t.behavior], t.map_name, t.run)]] = twin_res
    shared = {tw: sum(1 for k, t in enumerate(tasks) if t.behavior == tw and results[k] is not None)
              for tw in twins.values()}
    rest = [k for k in range(len(tasks)) if results[k] is None]
    for k, res in zip(rest, parallel_map(_run_one, [tasks[k] for k in rest], n_jobs=n_jobs,
                                         desc="behaviours (twins that chose otherwise)", progress=progress)):
        results[k] = res
    runs_df = pd.DataFrame([r["row"] for r in results])
    runs_df.insert(4, "seed", int(seed))
    table = table2(runs_df)
    if static is not None:
        table.attrs["best_static"] = static
    if out is not None:
        # Measured wall-clock times go to timings.csv, apart: every other file is a function of
        # the seed and the inputs alone (byte-identical across runs and n_jobs).
        atomic_write_text(out / "runs.csv", runs_df.drop(columns=list(WALL_CLOCK_COLUMNS)).to_csv(index=False))
        atomic_write_text(out / "timings.csv",
                     runs_df[["behavior", "run_id", *WALL_CLOCK_COLUMNS]].to_csv(index=False))
        tracks = pd.concat([r["track"] for r in results], ignore_index=True)
        atomic_write(out / "tracks.parquet", lambda tmp: tracks.to_parquet(tmp, index=False))
        decs = [r["decisions"] for r in results if r["decisions"] is not None]
        if decs:
            decisions = pd.concat(decs, ignore_index=True).drop(columns=["seconds"])
            atomic_write(out / "decisions.parquet", lambda tmp: decisions.to_parquet(tmp, index=False))
        from dbnlab.report import write_table

        write_table(table, "table2", out)
        meta = {"seed": int(seed), "runs_per_map": int(runs), "static_runs_per_map": n_static,
                "maps": [w.name for w in worlds],
                "behaviors": list(names), "settings": dataclasses.asdict(settings),
                "best_static": static, "shared_navigations": shared, "model": model_path if model_path is None or isinstance(model_path, str) else "in memory",
                "key": key}
        atomic_write_text(out / "behaviors.json", json.dumps(meta, indent=1, sort_keys=True))
    return table, runs_df


def run_key(worlds, paths, model_path, names, runs, seed, settings, static, max_time_s, record,
            static_runs=None) -> dict[str, Any]:
    """What identifies a :func:`run_behaviors` call's results (kept in ``behaviors.json``)."""
    return {
        "maps": [[w.name, _sha256(p)] for w, p in zip(worlds, paths)],
        "model": _sha256(model_path) if isinstance(model_path, str) else None,
        "behaviors": list(names), "runs": int(runs), "seed": int(seed),
        "settings": dataclasses.asdict(settings), "best_static": static,
        "max_time_s": max_time_s, "record": bool(record),
        "static_runs": None if static_runs is None else int(static_runs),
    }


def _sha256(path: str | os.PathLike) -> str:
    import hashlib

    return hashlib.sha256(Path(path).read_bytes()).hexdigest()


def _cached(out: Path, key: Mapping[str, Any]) -> pd.DataFrame | None:
    """``runs.csv`` of ``out`` when its ``behaviors.json`` was written with the same key."""
    meta_path, runs_path = out / "behaviors.json", out / "runs.csv"
    if not (meta_path.is_file() and runs_path.is_file()):
        return None
    try:
        meta = json.loads(meta_path.read_text())
    except json.JSONDecodeError:
        return None
    if meta.get("key") != json.loads(json.dumps(key)):
        return None
    runs = pd.read_csv(runs_path, keep_default_na=False, na_values=[""],
                       dtype={"fail_cause": str, "run_id": str, "map": str})
    timings_path = out / "timings.csv"
    if timings_path.is_file():
        timings = pd.read_csv(timings_path, dtype={"run_id": str})
        runs = runs.merge(timings, on=["behavior", "run_id"], how="left")
    return runs


def decision_spread(model: Any, log: pd.DataFrame, behavior: str, *, times: Sequence[float], repeats: int,
                    rng: np.random.Generator,
                    settings: DecisionSettings | Mapping[str, Any] | None = None) -> pd.DataFrame:
    """How much of a decision is Monte Carlo noise: ``repeats`` schedules of ``behavior``
    (:class:`dbnlab.decision.controller.DDNSchedule`, each with its own random numbers, spawned
    from ``rng``) read the same raw log (one navigation in the raw-log schema) and decide at each
    of ``times`` (seconds from its start, increasing), as they would in a navigation that
    produced that log. The DDN behaviours' start applies (the hand-tuned set unless ``settings``
    gives one). With no noise, every repeat would choose the same set at a given time.

    One row per repeat and time: ``repeat``, ``t``, ``candidate`` (index), the chosen value of
    every control, ``p_fail`` and ``utility`` of the chosen candidate.
    :func:`decision_spread_summary` counts the distinct choices."""
    from dbnlab.navigation.params import HAND_TUNED

    require_generator(rng)
    require_int(repeats, "repeats", minimum=1)
    if not isinstance(log, pd.DataFrame) or "t" not in log.columns:
        raise DataError("decision_spread: the log must be a raw-log data frame with a 't' column")
    if len(log) == 0:
        raise DataError("decision_spread: empty raw log (no rows)")
    ts = np.asarray([float(t) for t in times], dtype=float)
    if ts.size == 0 or not np.all(np.isfinite(ts)) or np.any(np.diff(ts) <= 0) or ts[0] < 0:
        raise ParameterError(f"times must be increasing finite seconds >= 0, got {list(times)!r}")
    if not isinstance(settings, DecisionSettings):
        settings = DecisionSettings.from_mapping(settings)
    if settings.start is None:
        settings = dataclasses.replace(settings, start=dict(HAND_TUNED))
    log_t = log["t"].to_numpy(float)
    rows, maker = [], None
    for r, child in enumerate(rng.spawn(int(repeats))):
        schedule = DDNSchedule(model, behavior, settings=settings, rng=child, decision_maker=maker)
        maker = schedule.maker  # compiled once, shared by the repeats
        for t in ts:
            values = schedule(log.iloc[: int(np.searchsorted(log_t, t, side="right"))], float(t))
            d = schedule.decisions[-1]
            rows.append({"repeat": r, "t": float(t), "candidate": int(d.index), **values,
                         "p_fail": float(d.p_fail[d.index]), "utility": float(d.utility[d.index])})
    return pd.DataFrame(rows)


def decision_spread_summary(spread: pd.DataFrame, *, controls: Sequence[str] | None = None) -> pd.DataFrame:
    """Per time of :func:`decision_spread`: ``repeats``, ``distinct`` (how many different
    parameter sets the repeats chose), ``modal_share`` (the share of the repeats that chose the
    most frequent one) and ``modal`` (that set, as ``name=value`` pairs). ``controls``: the
    parameters that make a set (default: every column between ``candidate`` and ``p_fail``)."""
    cols = list(spread.columns)
    if controls is None:
        controls = cols[cols.index("candidate") + 1 : cols.index("p_fail")]
    controls = list(controls)
    out = []
    for t, g in spread.groupby("t", sort=True):
        sets = g[controls].round(6).apply(tuple, axis=1)
        counts = sets.value_counts()
        modal = counts.index[0]
        out.append({"t": float(t), "repeats": int(len(g)), "distinct": int(counts.size),
                    "modal_share": float(counts.iloc[0] / len(g)),
                    "modal": ", ".join(f"{c}={v:g}" for c, v in zip(controls, modal))})
    return pd.DataFrame(out)
