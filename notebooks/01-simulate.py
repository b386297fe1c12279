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
maps_dir = None  # None: the project's data/maps (train/ and test/)
n_runs = 240  # random-schedule training navigations in total, spread over the train maps
min_rows = 14000  # more runs are simulated until the logs hold at least this many rows
max_maps = None  # use only the first max_maps train maps (None: all)
n_trajectories = 3  # trajectories drawn per map

# %% [markdown]
# # 01 — Simulated navigations: the raw training data (paper §5)
#
# The robot navigates the train maps with the **random** schedule of the paper's learning phase:
# a parameter set drawn uniformly among all level combinations of the five controller parameters
# (576 combinations), held for U(2, 10) s. Each run is logged at 2.5 Hz (`docs/raw-log.md`) into
# `data_dir/raw/train`. The training set has twice the paper's 120 runs (`docs/findings.md`, Table 1).
# This notebook draws the maps with a few trajectories, summarises the runs, and shows the
# simulator's static sweep (every combination held for whole navigations), which notebook 06
# uses.
#
# A run ends with status `end` (goal reached) or `fail`. The fail causes that occur here:
# `estop`, the emergency stop (the robot moves and a laser return lies in the path its body
# sweeps, closer than its braking distance), and `fail_button`, the simulated operator's fail
# button (a person less than 0.5 m away with a time to collision under 0.8 s). The simulator
# also knows `collision`, `timeout` (no progress) and `time_limit`.

# %%
import warnings
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import pandas as pd
from IPython.display import Image

warnings.filterwarnings("ignore", message="IProgress not found")  # tqdm in a notebook without widgets

import dbnlab.navigation
from dbnlab.features.dataset import default_maps_dir, simulate_training_runs
from dbnlab.features.plots import plot_maps
from dbnlab.navigation.world import load_maps
from dbnlab.rawlog import read_raw_log, read_runs_table
from dbnlab.paths import project_path
from dbnlab.report import save_figure, write_metrics, write_table
from dbnlab.stages import run_stage

reports_dir, data_dir = project_path(reports_dir), project_path(data_dir)  # from the project root

maps_root = Path(maps_dir) if maps_dir else default_maps_dir()
train_maps = maps_root / "train"
raw_train = Path(data_dir) / "raw" / "train"
# A stage: rebuilt atomically, and reused while its parameters, the maps and the simulator's
# code are unchanged (the result does not depend on n_jobs).
_, reused = run_stage(
    raw_train,
    lambda folder: simulate_training_runs(train_maps, folder, n_runs=n_runs, seed=seed,
                                          min_rows=min_rows, max_maps=max_maps, n_jobs=n_jobs,
                                          progress=False),
    params={"n_runs": n_runs, "seed": seed, "min_rows": min_rows, "max_maps": max_maps},
    inputs=[train_maps, Path(dbnlab.navigation.__file__).parent],
)
runs = read_runs_table(raw_train / "runs.csv")
print(f"{len(runs)} runs on {runs['map'].nunique()} maps, {int(runs['n_rows'].sum())} rows "
      f"-> {raw_train}{' (reused: inputs unchanged)' if reused else ''}")

# %% [markdown]
# ## The train maps and a few trajectories
#
# The first runs of each map, drawn from the simulator's ground-truth pose: green when the goal
# (star) was reached, red when the run failed. The coloured zones are the map generator's room
# types; dotted lines are the routes people walk.

# %%
worlds = [w for w in load_maps(train_maps) if w.name in set(runs["map"])]
logs = {}
for name, group in runs.groupby("map", sort=True):
    logs[name] = [read_raw_log(raw_train / "raw" / f"{rid}.parquet", validate=False)
                  for rid in group["run_id"].head(n_trajectories)]
fig = plot_maps(worlds, logs)
Image(filename=str(save_figure(fig, "01_maps_trajectories", reports_dir)))

# %% [markdown]
# ## The runs
#
# Per map: the number of runs, the share that reached the goal (`success_pct`), the mean duration
# of all its runs, failed ones included (`mean_duration_s`), and the logged rows (2.5 Hz ticks).
# Then the failed runs by cause. Under the random schedule most runs fail, nearly all by an
# emergency stop: the failures the model learns from are of that kind.

# %%
by_map = runs.groupby("map").agg(
    runs=("run_id", "size"),
    success_pct=("status", lambda s: 100.0 * (s == "end").mean()),
    mean_duration_s=("duration_s", "mean"),
    rows=("n_rows", "sum"),
).reset_index()
causes = runs.loc[runs["status"] == "fail", "fail_cause"].value_counts().rename_axis("fail_cause")
causes = causes.reset_index(name="runs")
write_table(by_map, "01_runs_by_map", reports_dir)
write_table(causes, "01_fail_causes", reports_dir)
print(by_map.to_string(index=False, float_format=lambda x: f"{x:.1f}"))
print(f"all maps: {int((runs['status'] == 'end').sum())} of {len(runs)} runs reached the goal "
      f"({100.0 * (runs['status'] == 'end').mean():.1f} %)\n")
print(causes.to_string(index=False))

# %% [markdown]
# ## The simulator's static sweep (`docs/sweep.csv`, from `dbnlab.navigation.evaluate`)
#
# Every one of the 576 parameter combinations held for a whole navigation on 4 train maps, one
# run each (`runs` = 4). Columns: `success_pct` (of the 4), `mean_time_s` (mean duration of the
# successful runs), `aggressive_pct` and `shy_pct` (share of the time the operator labelled the
# robot so), and the failures by cause (`fail_*`). Printed below: `reports/01_sweep_top.md`, ten
# of the combinations with the highest success (here all at 100 %, not ranked among themselves),
# then the head of `docs/sweep.md`, which names the fastest and the friendliest.

# %%
sweep_files = sorted((maps_root.parents[1] / "docs").glob("sweep*.csv"))
sweep_headline = None
if sweep_files:
    sweep = pd.read_csv(sweep_files[0])
    print(f"{sweep_files[0].name}: {len(sweep)} rows")
    if "success_pct" in sweep.columns:
        sweep_headline = {"combinations": int(len(sweep)),
                          "success_pct_min": float(sweep["success_pct"].min()),
                          "success_pct_max": float(sweep["success_pct"].max())}
        sweep_top = sweep.sort_values("success_pct", ascending=False).head(10)
        write_table(sweep_top, "01_sweep_top", reports_dir)
        print(sweep_top.to_string(index=False))
    else:
        print(sweep.head(10).to_string(index=False))
else:
    print("no committed sweep table (docs/sweep*.csv)")
sweep_doc = maps_root.parents[1] / "docs" / "sweep.md"
if sweep_doc.exists():
    head = sweep_doc.read_text(encoding="utf-8").splitlines()[:40]
    print("\n".join(line for line in head if not line.startswith("![")))  # its figure is in docs/figures/

# %%
write_metrics("01-simulate", {
    "reused": bool(reused),
    "runs": int(len(runs)),
    "maps": int(runs["map"].nunique()),
    "rows": int(runs["n_rows"].sum()),
    "success_pct": float(100.0 * (runs["status"] == "end").mean()),
    "mean_duration_s": float(runs["duration_s"].mean()),
    "fail_causes": {str(k): int(v) for k, v in zip(causes["fail_cause"], causes["runs"])},
    "sweep": sweep_headline,
}, reports_dir)
