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
# causal windows of `window` ticks (here 5 ticks, 2 s; `dbnlab.features.extract`). Each measured
# scalar is discretised by 1-D k-means into at most 6 ordered states, named `q0` (lowest) to
# `qK` (highest) — 3 to 5 states on these data; the progress `mission_achieved` falls into ten
# fixed steps of 10 %; the five controller parameters keep their levels (3 or 4 each); the
# categorical variables keep their fixed states (`dbnlab.features.discretise`). The result,
# `data_dir/processed/navigation.parquet`, with its discretisers and data card, is what the
# learning notebooks read.
#
# The categorical variables: `mission_status` (`begin` for the first 2 s, `normal`, then `end`
# or `fail`), `adequacy` (the simulated operator's label: `good`, `aggressive`, `shy`) and
# `strategy`, the nearness-diagram (ND) situation in use: `HSGR` (high safety, goal in free
# sight), `HSWR` / `HSNR` (high safety, heading for a wide / narrow free region), `LS1` / `LS2`
# (low safety: obstacles within the security distance on one side / both sides) and `STOP`
# (no free region).
#
# The joint observation space is the number of combinations of the 19 variables' states; its
# coverage is the share of it the training rows visit.

# %%
import time
import warnings
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
from IPython.display import Image, display

from dbnlab.features.dataset import build_dataset
from dbnlab.features.plots import plot_cluster_boundaries, plot_feature_timeline
from dbnlab.paths import project_path
from dbnlab.report import save_figure, write_metrics, write_table

reports_dir, data_dir = project_path(reports_dir), project_path(data_dir)  # from the project root

warnings.filterwarnings("ignore", message="IProgress not found")  # tqdm in a notebook without widgets
start = time.perf_counter()
built = build_dataset(Path(data_dir) / "raw" / "train", Path(data_dir) / "processed", seed=seed,
                      window=window, n_jobs=n_jobs, progress=False)
build_s = time.perf_counter() - start
card = built.card
print(f"{card['rows']} rows, {card['runs']} runs in {build_s:.1f} s -> {built.paths['dataset']}")
print(f"joint observation space {card['observation_space']:.3g} (paper: 1.5e10), "
      f"{card['distinct_observations']} distinct observations seen (coverage {card['coverage']:.2g})")

# %% [markdown]
# ## Features of one run over time
#
# The longest training run: each continuous feature with the boundaries between its states
# (dashed), and the categorical variables' states as step lines.

# %%
lengths = built.features.groupby("run").size()
run = example_run if example_run is not None else str(lengths.idxmax())
fig = plot_feature_timeline(built.features, built.data, built.discretisers, run)
Image(filename=str(save_figure(fig, "02_features_timeline", reports_dir)))

# %% [markdown]
# ## Cluster boundaries per variable (k-means, levels, steps)
#
# Each histogram is a feature over all training steps; the dashed lines are the boundaries
# between its states. Below the figure, the states of the k-means variables: `center` is the
# k-means centre, `low`–`high` the range of feature values mapped to the state (in the unit of
# the feature, as on the figure's axes). Every variable's states, levels and steps included,
# are in `reports/02_discretiser_states.md`.

# %%
fig = plot_cluster_boundaries(built.features, built.discretisers)
display(Image(filename=str(save_figure(fig, "02_cluster_boundaries", reports_dir))))
states = built.discretisers.describe()
write_table(states, "02_discretiser_states", reports_dir, float_format="%.3f")
print(states[states["kind"] == "kmeans"].to_string(index=False, float_format=lambda x: f"{x:.3f}"))

# %% [markdown]
# ## Data card
#
# `counts`: training steps per state; `missing`: steps whose feature could not be computed.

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
