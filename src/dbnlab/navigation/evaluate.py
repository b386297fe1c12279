"""The simulator's evidence: the static sweep and the comparison of schedules.

``python -m dbnlab.navigation.evaluate sweep --maps data/maps/train --out docs`` runs every
parameter combination (:data:`dbnlab.navigation.params.N_COMBINATIONS`) on every train map and
writes ``docs/sweep.csv`` (one row per combination), ``docs/sweep_zones.csv`` (per combination
and zone type: progress rate, failures, aggressive share) and ``docs/figures/sweep.png``.

``python -m dbnlab.navigation.evaluate compare --maps data/maps/test --runs 10 --out docs``
runs the random, hand-tuned and zone-oracle schedules with the same seeds and writes
``docs/compare.csv``. ``report`` writes ``docs/sweep.md`` from the CSV files.

Per-zone statistics come from the ``truth_*`` columns (analysis only): the progress rate in a
zone type is the decrease of the path length to the goal while the robot is in it, divided by
the time spent there.
"""

from __future__ import annotations

import argparse
import json
import os
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from dbnlab import rawlog
from dbnlab.navigation.params import HAND_TUNED, PARAMETER_NAMES, all_combinations
from dbnlab.navigation.schedules import LOOKAHEAD_M, StaticSchedule, schedule_factory
from dbnlab.navigation.sim import simulate_many, simulate_run, summarize
from dbnlab.navigation.world import World, load_maps

ZONES = ("room", "corridor", "door", "clutter", "crowd")


def _zone_stats(log: pd.DataFrame) -> dict[str, Any]:
    zone = log["truth_zone"].astype(str).to_numpy()
    rem = log["path_remaining_m"].to_numpy(float)
    progress = np.r_[0.0, -np.diff(rem)]
    agg = (log["adequacy"].astype(str) == "aggressive").to_numpy()
    out: dict[str, Any] = {}
    for z in ZONES:
        m = zone == z
        out[f"{z}_time_s"] = float(m.sum() * rawlog.TICK_S)
        out[f"{z}_progress_m"] = float(progress[m].sum())
        out[f"{z}_aggressive_rows"] = int(agg[m].sum())
        out[f"{z}_rows"] = int(m.sum())
    out["end_zone"] = str(zone[-1])
    return out


def _sweep_task(world: World, combo_index: int, params: dict[str, float], seed_seq: np.random.SeedSequence) -> dict[str, Any]:
    rng = np.random.default_rng(seed_seq)
    log, summary = simulate_run(world, StaticSchedule(params), rng=rng)
    row = {"combo": combo_index, "map": world.name, **params, **{k: summary[k] for k in ("status", "fail_cause", "duration_s", "aggressive_pct", "shy_pct")}}
    row.update(_zone_stats(log))
    return row


def sweep(maps: str | os.PathLike, *, seed: int = 0, n_jobs: int = 1, runs: int = 1, n_maps: int | None = None,
          skip: set[tuple[float, ...]] | None = None, progress: bool = True) -> pd.DataFrame:
    """Every combination on every map (``runs`` each): one row per run with per-zone stats.

    The run of map m, combination c, repetition r uses the same seed for every combination
    (common random numbers: the world's people and noise differ only through the robot).
    ``n_maps`` keeps the first maps (in file order) only; combinations in ``skip`` (tuples in
    :data:`PARAMETER_NAMES` order) are not run (a sweep extended after adding a level: the
    seeds depend on the map only, so old and new results are comparable)."""
    from joblib import Parallel, delayed
    from tqdm.auto import tqdm

    worlds = load_maps(maps)[:n_maps]
    combos = all_combinations()
    seeds = np.random.SeedSequence(seed).spawn(len(worlds) * runs)
    tasks = []
    for ci, row in enumerate(combos):
        if skip and tuple(map(float, row)) in skip:
            continue
        params = dict(zip(PARAMETER_NAMES, map(float, row)))
        for wi, w in enumerate(worlds):
            for r in range(runs):
                tasks.append(delayed(_sweep_task)(w, ci, params, seeds[wi * runs + r]))
    gen = Parallel(n_jobs=n_jobs, return_as="generator", batch_size=8)(tasks)
    rows = list(tqdm(gen, total=len(tasks), desc="sweep", disable=not progress))
    return pd.DataFrame(rows)


def _renumber(df: pd.DataFrame) -> pd.DataFrame:
    """Set ``combo`` to the index of the row's parameters in :func:`all_combinations`."""
    index = {tuple(map(float, r)): i for i, r in enumerate(all_combinations())}
    df = df.copy()
    df["combo"] = [index[tuple(float(x) for x in r)] for r in df[list(PARAMETER_NAMES)].to_numpy()]
    return df


def sweep_tables(runs: pd.DataFrame) -> tuple[pd.DataFrame, pd.DataFrame]:
    """Per combination (success %, mean time of successes, aggressive and shy shares, fail
    causes) and per combination x zone type (progress rate m/s, failures ending there,
    aggressive share)."""
    g = runs.groupby("combo", sort=True)
    ok = runs["status"] == "end"
    per = g[list(PARAMETER_NAMES)].first()
    per["runs"] = g.size()
    per["success_pct"] = 100 * g["status"].apply(lambda s: (s == "end").mean())
    per["mean_time_s"] = runs[ok].groupby("combo")["duration_s"].mean()
    per["aggressive_pct"] = g["aggressive_pct"].mean()
    per["shy_pct"] = g["shy_pct"].mean()
    for cause in rawlog.FAIL_CAUSES:
        per[f"fail_{cause}"] = g["fail_cause"].apply(lambda s, c=cause: int((s == c).sum()))
    zrows = []
    for z in ZONES:
        t = g[f"{z}_time_s"].sum()
        p = g[f"{z}_progress_m"].sum()
        fails = runs[(runs["status"] == "fail") & (runs["end_zone"] == z)].groupby("combo").size()
        aggr = g[f"{z}_aggressive_rows"].sum() / g[f"{z}_rows"].sum().replace(0, np.nan)
        zr = pd.DataFrame({"zone": z, "progress_rate_mps": p / t.replace(0, np.nan), "fails": fails.reindex(per.index, fill_value=0),
                           "aggressive_pct": 100 * aggr, "time_s": t})
        zrows.append(pd.concat([per[list(PARAMETER_NAMES)], zr], axis=1).reset_index())
    return per.reset_index(), pd.concat(zrows, ignore_index=True)


def best_per_zone(zones: pd.DataFrame, per: pd.DataFrame, *, min_success: float = 75.0) -> pd.DataFrame:
    """For each zone type, the combination with the highest progress rate there among those
    with no failure ending in that zone and a whole-map success of at least ``min_success`` %
    (a combination that fails early never reaches the later zones, which would make it look
    safe there)."""
    good = set(per.loc[per["success_pct"] >= min_success - 1e-9, "combo"])
    out = []
    for _, d in zones.groupby("zone", sort=False):
        safe = d[(d["fails"] == 0) & d["combo"].isin(good)]
        if len(safe) == 0:
            continue
        out.append(safe.sort_values(["progress_rate_mps", "aggressive_pct"], ascending=[False, True]).iloc[0])
    return pd.DataFrame(out).reset_index(drop=True)


def choose_hand_tuned(per: pd.DataFrame) -> pd.Series:
    """The hand-tuned rule: among the combinations with the highest success rate on the train
    maps, the fastest (mean time of successful runs), ties to the lower aggressive share."""
    top = per[per["success_pct"] >= per["success_pct"].max() - 1e-9]
    return top.sort_values(["mean_time_s", "aggressive_pct"]).iloc[0]


def validate_candidates(per: pd.DataFrame, maps: str | os.PathLike, *, k: int = 24, runs: int = 3, seed: int = 1,
                        n_jobs: int = 1, min_success: float = 100.0) -> pd.DataFrame:
    """The second stage of the hand tuning, still on train maps only: the ``k`` fastest
    combinations of the sweep with success >= ``min_success`` are run ``runs`` more times on
    every train map (new seeds); per-candidate success, mean time and aggressive share."""
    cand = per[per["success_pct"] >= min_success - 1e-9].sort_values(["mean_time_s", "aggressive_pct"]).head(k)
    worlds = load_maps(maps)
    rows = []
    for _, c in cand.iterrows():
        params = {n: float(c[n]) for n in PARAMETER_NAMES}
        from dbnlab.navigation.schedules import static_factory

        r, _ = simulate_many(worlds, runs, static_factory(params), seed, n_jobs=n_jobs, progress=False)
        s = summarize(r).iloc[0]
        rows.append({**params, "sweep_success_pct": c["success_pct"], "success_pct": s["success_pct"],
                     "mean_time_s": s["mean_time_s"], "aggressive_pct": s["aggressive_pct"], "runs": int(s["runs"])})
    return pd.DataFrame(rows)


def plot_sweep(per: pd.DataFrame, path: str | os.PathLike, hand_tuned: dict[str, float] | None = None) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 3, figsize=(15, 4.5))
    ax = axes[0]
    sc = ax.scatter(per["mean_time_s"], per["success_pct"], c=per["aggressive_pct"], cmap="coolwarm", s=14)
    none = per["mean_time_s"].isna()
    if none.any():
        right = float(np.nanmax(per["mean_time_s"])) + 5
        ax.scatter(np.full(int(none.sum()), right), per.loc[none, "success_pct"], marker="x", c="k", s=14,
                   label=f"no success ({int(none.sum())})")
    if hand_tuned is not None:
        m = np.all([np.isclose(per[k], v) for k, v in hand_tuned.items()], axis=0)
        ax.scatter(per.loc[m, "mean_time_s"], per.loc[m, "success_pct"], marker="*", s=200, c="k", label="hand-tuned")
    ax.legend(loc="lower left")
    fig.colorbar(sc, ax=ax, label="aggressive share (%)")
    ax.set_xlabel("mean time of successful runs (s)")
    ax.set_ylabel("success (%)")
    ax.set_title("every static combination, train maps")
    ax = axes[1]
    for i, name in enumerate(PARAMETER_NAMES):
        levels = sorted(per[name].unique())
        means = [per.loc[per[name] == lv, "success_pct"].mean() for lv in levels]
        xs = i + np.linspace(-0.3, 0.3, len(levels))
        ax.bar(xs, means, width=0.55 / len(levels), color=plt.cm.viridis(np.linspace(0.1, 0.9, len(levels))))
        for x, lv in zip(xs, levels):
            ax.text(x, 1, f"{lv:g}", rotation=90, ha="center", va="bottom", fontsize=7, color="w")
    ax.set_xticks(range(len(PARAMETER_NAMES)), [n.replace("_", "\n") for n in PARAMETER_NAMES], fontsize=8)
    ax.set_ylabel("mean success over the other parameters (%)")
    ax.set_title("success by parameter level")
    ax = axes[2]
    ax.scatter(per["aggressive_pct"], per["mean_time_s"], c=per["success_pct"], cmap="viridis", s=14)
    ax.set_xlabel("aggressive share (%)")
    ax.set_ylabel("mean time (s)")
    ax.set_title("fast vs friendly (colour: success)")
    fig.tight_layout()
    Path(path).parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    plt.close(fig)


def compare(maps: str | os.PathLike, *, runs: int, seed: int, n_jobs: int, schedules=("random", "hand-tuned", "oracle")) -> pd.DataFrame:
    """``runs`` runs per map of each schedule, the same seeds for every schedule; per-run rows."""
    worlds = load_maps(maps)
    out = []
    for name in schedules:
        r, _ = simulate_many(worlds, runs, schedule_factory(name), seed, n_jobs=n_jobs)
        out.append(r)
    return pd.concat(out, ignore_index=True)


def _md_table(df: pd.DataFrame, floatfmt: str = ".1f") -> str:
    cols = list(df.columns)
    lines = ["| " + " | ".join(cols) + " |", "|" + "---|" * len(cols)]
    for _, row in df.iterrows():
        cells = []
        for c in cols:
            v = row[c]
            if isinstance(v, float | np.floating):
                if np.isnan(v):
                    cells.append("")
                elif c in PARAMETER_NAMES or c == "level":
                    cells.append(f"{v:g}")
                elif (c.startswith("fail_") or c in ("runs", "fails")) and float(v).is_integer():
                    cells.append(str(int(v)))
                else:
                    cells.append(format(v, floatfmt))
            else:
                cells.append(str(v))
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines)


def write_report(out: str | os.PathLike) -> Path:
    """``docs/sweep.md`` from ``sweep.csv``, ``sweep_zones.csv`` and (if present) ``compare.csv``."""
    out = Path(out)
    per = pd.read_csv(out / "sweep.csv")
    zones = pd.read_csv(out / "sweep_zones.csv")
    meta = json.loads((out / "sweep_meta.json").read_text())
    ht = choose_hand_tuned(per)
    best = best_per_zone(zones, per)
    ok = per[per["success_pct"] >= 95]
    fastest = ok.sort_values("mean_time_s").iloc[0] if len(ok) else None
    friendliest = ok.sort_values("aggressive_pct").iloc[0] if len(ok) else None
    lines = [
        "# The simulator's evidence: static sweep and schedules",
        "",
        "Generated by `python -m dbnlab.navigation.evaluate all` (module `dbnlab.navigation.evaluate`);",
        f"sweep: {meta['command']}.",
        "",
        "## Static sweep over all parameter combinations (train maps)",
        "",
        f"{len(per)} combinations x {meta['maps']} train maps x {meta['runs']} run(s), the same seed per map for every combination.",
        f"Success ranges from **{per['success_pct'].min():.0f} %** to **{per['success_pct'].max():.0f} %**; "
        f"{int((per['success_pct'] >= 95).sum())} combinations reach ≥ 95 %, {int((per['success_pct'] <= 5).sum())} are at ≤ 5 %.",
        "",
        "![sweep](figures/sweep.png)",
        "",
        "Mean success by parameter level (averaged over the other parameters):",
        "",
    ]
    marg = []
    for name in PARAMETER_NAMES:
        for lv, d in per.groupby(name):
            marg.append({"parameter": name, "level": lv, "success_pct": d["success_pct"].mean(), "mean_time_s": d["mean_time_s"].mean(), "aggressive_pct": d["aggressive_pct"].mean()})
    lines += [_md_table(pd.DataFrame(marg)), ""]
    if fastest is not None:
        same = int(fastest["combo"]) == int(friendliest["combo"])
        lines += [
            "Among the combinations with ≥ 95 % success:",
            "",
            f"- fastest: {_params_str(fastest)} — {fastest['mean_time_s']:.1f} s, aggressive {fastest['aggressive_pct']:.1f} %;",
            f"- friendliest: {_params_str(friendliest)} — {friendliest['mean_time_s']:.1f} s, aggressive {friendliest['aggressive_pct']:.1f} %;",
            f"- {'the same combination' if same else 'no static combination is both the fastest and the friendliest'}.",
            "",
        ]
    lines += [
        "Best combination per zone type (highest progress rate towards the goal in that zone among the combinations with no failure",
        "ending there and ≥ 75 % success overall):",
        "",
        _md_table(best[["zone", *PARAMETER_NAMES, "progress_rate_mps", "aggressive_pct", "time_s"]]),
        "",
        f"Fastest of the combinations with the highest sweep success: {_params_str(ht)} "
        f"— success {ht['success_pct']:.1f} %, mean time {ht['mean_time_s']:.1f} s, aggressive {ht['aggressive_pct']:.1f} %.",
        "",
        "Top 15 combinations by success then time:",
        "",
        _md_table(per.sort_values(["success_pct", "mean_time_s"], ascending=[False, True]).head(15)[[*PARAMETER_NAMES, "success_pct", "mean_time_s", "aggressive_pct", "shy_pct"] + [f"fail_{c}" for c in rawlog.FAIL_CAUSES]]),
        "",
        "The full table: `docs/sweep.csv` (per combination) and `docs/sweep_zones.csv` (per combination and zone).",
        "",
    ]
    tpath = out / "tune.csv"
    if tpath.exists():
        tuned = pd.read_csv(tpath)
        lines += [
            "## Hand tuning (train maps only)",
            "",
            "The 24 fastest sweep combinations with 100 % sweep success were run again, 3 runs on every train map with new seeds",
            "(`python -m dbnlab.navigation.evaluate tune`); `params.HAND_TUNED` is the one with the highest success there, the",
            "fastest among equals:",
            "",
            _md_table(tuned),
            "",
            f"`HAND_TUNED` = {_params_str(HAND_TUNED)}.",
            "",
        ]
    cpath = out / "compare.csv"
    if cpath.exists():
        cmp_runs = pd.read_csv(cpath, dtype={"fail_cause": str}).fillna({"fail_cause": ""})
        cmeta = json.loads((out / "compare_meta.json").read_text())
        s = summarize(cmp_runs)
        ht_t = float(s.loc[s["schedule"] == "hand-tuned", "mean_time_s"].iloc[0])
        s["time_vs_hand_tuned_pct"] = 100 * (s["mean_time_s"] / ht_t - 1)
        lines += [
            "## Schedules on the test maps",
            "",
            f"`{cmeta['command']}` — {cmeta['maps']} test maps x {cmeta['runs']} runs, the same seeds for every schedule.",
            "",
            _md_table(s),
            "",
            "`random`: uniform over all combinations, redrawn every U(2, 10) s; `hand-tuned`: the static set above;",
            f"`oracle`: switches by the zone type under (and {LOOKAHEAD_M} m ahead of) the robot using the map's annotations",
            "(`schedules.ORACLE_TABLE`) — an upper reference showing that adaptation has room. Its table was written from the",
            "train-map results: the fastest validated set (size_growing=0, security_distance=0.6, max_v=0.9, linearity=2.5) in",
            "rooms, corridors and crowds, where it never failed, and max_v=0.55 sets at doors and in clutter, where its e-stops",
            "happened in the tuning runs.",
            "",
        ]
    path = out / "sweep.md"
    path.write_text("\n".join(lines), encoding="utf-8")
    return path


def _params_str(row) -> str:
    return ", ".join(f"{n}={row[n]:g}" for n in PARAMETER_NAMES)


def main(argv=None) -> int:
    p = argparse.ArgumentParser(prog="python -m dbnlab.navigation.evaluate", description=__doc__.split("\n\n")[0])
    p.add_argument("what", choices=["sweep", "tune", "compare", "report", "all"])
    p.add_argument("--train", default="data/maps/train")
    p.add_argument("--test", default="data/maps/test")
    p.add_argument("--runs", type=int, default=10, help="runs per test map for compare")
    p.add_argument("--sweep-runs", type=int, default=1)
    p.add_argument("--sweep-maps", type=int, default=None, help="sweep the first N train maps only")
    p.add_argument("--extend", action="store_true", help="keep the combinations already in OUT/sweep.csv, run the others")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--n-jobs", type=int, default=2)
    p.add_argument("--out", default="docs")
    a = p.parse_args(argv)
    out = Path(a.out)
    out.mkdir(parents=True, exist_ok=True)
    if a.what in ("sweep", "all"):
        skip = None
        if a.extend and (out / "sweep.csv").exists():
            old_per, old_zones = pd.read_csv(out / "sweep.csv"), pd.read_csv(out / "sweep_zones.csv")
            skip = {tuple(map(float, r)) for r in old_per[list(PARAMETER_NAMES)].to_numpy()}
        runs = sweep(a.train, seed=a.seed, n_jobs=a.n_jobs, runs=a.sweep_runs, n_maps=a.sweep_maps, skip=skip)
        per, zones = sweep_tables(runs)
        if skip:
            per = pd.concat([old_per, per], ignore_index=True)
            zones = pd.concat([old_zones, zones], ignore_index=True)
        per = _renumber(per).sort_values("combo").reset_index(drop=True)
        zones = _renumber(zones).sort_values(["zone", "combo"]).reset_index(drop=True)
        per.to_csv(out / "sweep.csv", index=False, float_format="%.4g")
        zones.to_csv(out / "sweep_zones.csv", index=False, float_format="%.4g")
        cmd = f"python -m dbnlab.navigation.evaluate sweep --train {a.train} --sweep-runs {a.sweep_runs} --seed {a.seed}"
        if a.sweep_maps:
            cmd += f" --sweep-maps {a.sweep_maps}"
        (out / "sweep_meta.json").write_text(json.dumps({"command": cmd, "maps": int(runs["map"].nunique()), "runs": a.sweep_runs}))
    if a.what in ("tune", "all"):
        per = pd.read_csv(out / "sweep.csv")
        tuned = validate_candidates(per, a.train, n_jobs=a.n_jobs, seed=a.seed + 1)
        tuned.to_csv(out / "tune.csv", index=False, float_format="%.4g")
        print(tuned.to_string())
    if a.what in ("compare", "all"):
        runs = compare(a.test, runs=a.runs, seed=a.seed, n_jobs=a.n_jobs)
        runs.to_csv(out / "compare.csv", index=False, float_format="%.4g")
        cmd = f"python -m dbnlab.navigation.evaluate compare --test {a.test} --runs {a.runs} --seed {a.seed}"
        (out / "compare_meta.json").write_text(json.dumps({"command": cmd, "maps": int(runs["map"].nunique()), "runs": a.runs}))
    if (out / "sweep.csv").exists():
        plot_sweep(pd.read_csv(out / "sweep.csv"), out / "figures" / "sweep.png", HAND_TUNED)
        print(write_report(out))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
