# ---
# jupyter:
#   jupytext:
#     text_representation:
#       extension: .py
#       format_name: percent
#   kernelspec:
#     display_name: Python 3
#     language: python
#     name: python3
# ---

# %% tags=["parameters"]
profile = "paper"
seed = 2024
reports_dir = "reports"
data_dir = "data"
n_jobs = 1
maps_dir = None  # None: the project's data/maps
n_summary = 6  # navigations summarised
pair = ["efficient", "friendly"]  # behaviours shown side by side on the same map and world

# %% [markdown]
# # 07 — Replaying the DDN navigations
#
# Notebook 06 left, in `data_dir/table2/`: `runs.csv`, `tracks.parquet` (trajectory and signals
# of every navigation), `decisions.parquet` (every decision) and `recordings/<behaviour>/`:
#
# `<run_id>.rrd`, the simulator's recording (map, robot, scan, people, parameters, signals on the
# `sim_time` timeline) with, for the DDN behaviours, the decisions on the same timeline:
#
# - `decision/candidates/utility`, `.../confidence`, `.../p_fail`: bar charts over the 576
#   candidates (every combination of parameter levels) at every decision;
# - `decision/chosen/*`, `decision/params/*`: the chosen candidate's utility, confidence, class,
#   projected failure probability and parameter values;
# - `decision/log`: one line per decision with the rule that chose.
#
# Open one with the viewer shipped in the environment (it needs a display):
#
#     .venv/bin/rerun data/table2/recordings/efficient/<run_id>.rrd
#
# or headless in a browser: `.venv/bin/rerun --web-viewer --bind 127.0.0.1 FILE.rrd`.
# The two runs shown below are also copied into `reports/runs/`.

# %%
import shutil
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import pandas as pd
from IPython.display import Image, display

from dbnlab.decision.plots import plot_side_by_side
from dbnlab.features.dataset import default_maps_dir
from dbnlab.navigation.world import load_maps
from dbnlab.paths import project_path
from dbnlab.report import save_figure, write_metrics, write_table

reports_dir, data_dir = project_path(reports_dir), project_path(data_dir)  # from the project root

root = Path(data_dir) / "table2"
runs = pd.read_csv(root / "runs.csv")
tracks = pd.read_parquet(root / "tracks.parquet")
decisions = pd.read_parquet(root / "decisions.parquet") if (root / "decisions.parquet").exists() else None
recordings = sorted((root / "recordings").rglob("*.rrd"))
print(f"{len(runs)} navigations, {len(recordings)} recordings under {root / 'recordings'}")

# %% [markdown]
# ## A few navigations summarised
#
# The first navigations of each DDN behaviour (here two each, on the first test map): outcome, duration,
# seconds labelled aggressive and shy, the closest approach to a person, how many times the
# parameters changed, the decisions taken, and the share of them taken by the avoid-failure rule.

# %%
cols = ["behavior", "run_id", "status", "fail_cause", "duration_s", "aggressive_s", "shy_s",
        "min_person_distance_m", "n_param_changes", "n_decisions", "share_avoid_failure"]
summary = runs[runs["n_decisions"] > 0].groupby("behavior").head(max(1, n_summary // 3))[cols].head(n_summary)
write_table(summary, "07_runs", reports_dir)
print(summary.to_string(index=False, na_rep="", float_format=lambda x: f"{x:.2f}"))

# %% [markdown]
# ## The same navigation, efficient and friendly side by side
#
# The run where both behaviours succeeded in the shortest combined time (if no run has two
# successes, the one with most), same map and world. Top: the trajectory coloured by the
# operator's label; middle: the speed and two of the parameters in force; bottom: each
# decision's confidence, projected failure probability and expected utility.

# %%
have = [b for b in pair if b in set(runs["behavior"])]
pivot = runs[runs["behavior"].isin(have)].pivot_table(index="run_id", columns="behavior",
                                                      values="duration_s", aggfunc="first")
ok = runs[runs["behavior"].isin(have)].pivot_table(index="run_id", columns="behavior",
                                                  values="status", aggfunc=lambda s: (s == "end").all())
score = ok.sum(axis=1) * 1e4 - pivot.sum(axis=1)
chosen = str(score.idxmax()) if len(score) else None
print("run shown:", chosen)

# %%
metrics = {"navigations": int(len(runs)), "recordings": len(recordings), "run_shown": chosen}
if chosen is not None:
    map_name = runs.loc[runs["run_id"] == chosen, "map"].iloc[0]
    maps_root = Path(maps_dir) if maps_dir else default_maps_dir()
    world = next((w for w in load_maps(maps_root / "test") if w.name == map_name), None)
    fig = plot_side_by_side(tracks, decisions, chosen, have, world)
    display(Image(filename=str(save_figure(fig, "07_side_by_side", reports_dir))))
    side = runs[(runs["run_id"] == chosen) & runs["behavior"].isin(have)][cols]
    write_table(side, "07_side_by_side", reports_dir)
    print(side.to_string(index=False, na_rep="", float_format=lambda x: f"{x:.2f}"))
    metrics["side_by_side"] = {r["behavior"]: {"status": r["status"], "duration_s": float(r["duration_s"]),
                                               "aggressive_s": float(r["aggressive_s"])}
                               for r in side.to_dict("records")}
    copied = []
    for b in have:
        for f in sorted((root / "recordings" / b).glob(f"{chosen}*.rrd")):
            dest = Path(reports_dir) / "runs" / f"{b}-{f.name}"
            dest.parent.mkdir(parents=True, exist_ok=True)
            shutil.copyfile(f, dest)
            copied.append(dest.name)
    metrics["copied_recordings"] = copied
    print("copied to reports/runs:", copied)

# %% [markdown]
# ## Reading a recording back
#
# A check that a recording opens with rerun's own reader: the first of the pair's recordings,
# its recording id, application and number of data chunks.

# %%
decision_files = [p for p in recordings if p.parent.name in pair]
if decision_files:
    from rerun.chunk import RrdReader

    reader = RrdReader(str(decision_files[0]))
    entry = reader.recordings()[0]
    n_chunks = sum(1 for _ in reader.store().stream())
    print(f"{decision_files[0].name}: recording {entry.recording_id!r} of {entry.application_id!r}, "
          f"{n_chunks} chunks")
    metrics["recording_chunks"] = int(n_chunks)

# %%
write_metrics("07-replay", metrics, reports_dir)
