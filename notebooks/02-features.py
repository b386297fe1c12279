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
example_run = None  # run drawn over time (None: the longest run)
window = 5  # feature window in 2.5 Hz ticks, causal (5 ticks: 2 s)

# %% [markdown]
# # 02 — Features and the discrete navigation dataset (paper §2.2)
#
# Every raw log of `data_dir/raw/train` becomes one row per 2.5 Hz tick of 19 features over
# causal windows of `window` ticks (`dbnlab.features.extract`); each scalar is discretised by 1-D k-means into
# 3–6 ordered states, the parameters keep their levels, the categorical variables their fixed
# states (`dbnlab.features.discretise`). The result, `data_dir/processed/navigation.parquet`,
# with its discretisers and data card, is what the learning notebooks read.

# %%
import time
from pathlib import Path

import matplotlib

matplotlib.use("Agg")

from dbnlab.features.dataset import build_dataset
from dbnlab.features.plots import plot_cluster_boundaries, plot_feature_timeline
from dbnlab.report import save_figure, write_metrics, write_table

start = time.perf_counter()
built = build_dataset(Path(data_dir) / "raw" / "train", Path(data_dir) / "processed", seed=seed,
                      window=window, n_jobs=n_jobs)
build_s = time.perf_counter() - start
card = built.card
print(f"{card['rows']} rows, {card['runs']} runs in {build_s:.1f} s -> {built.paths['dataset']}")
print(f"joint observation space {card['observation_space']:.3g} (paper: 1.5e10), "
      f"{card['distinct_observations']} distinct observations seen (coverage {card['coverage']:.2g})")

# %% [markdown]
# ## Features of one run over time (dashed: state boundaries)

# %%
lengths = built.features.groupby("run").size()
run = example_run if example_run is not None else str(lengths.idxmax())
fig = plot_feature_timeline(built.features, built.data, built.discretisers, run)
save_figure(fig, "02_features_timeline", reports_dir)

# %% [markdown]
# ## Cluster boundaries per variable (k-means, levels, steps)

# %%
fig = plot_cluster_boundaries(built.features, built.discretisers)
save_figure(fig, "02_cluster_boundaries", reports_dir)
states = built.discretisers.describe()
write_table(states, "02_discretiser_states", reports_dir, float_format="%.3f")
states

# %% [markdown]
# ## Data card

# %%
print(built.paths["datacard_md"].read_text())

# %%
write_metrics("02-features", {
    "rows": card["rows"],
    "runs": card["runs"],
    "window_s": card["window_s"],
    "observation_space": card["observation_space"],
    "distinct_observations": card["distinct_observations"],
    "coverage": card["coverage"],
    "build_dataset_s": round(build_s, 2),
    "cardinalities": built.discretisers.cardinalities,
    "missing_values": {k: v["missing"] for k, v in card["variables"].items() if v["missing"]},
}, reports_dir)
