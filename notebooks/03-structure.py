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
n_env = 4  # hidden environment cardinality
n_state = 5  # hidden state cardinality

# %% [markdown]
# # 03 — The structure of the navigation DBN (paper §2.3, §5.3)
#
# The 19 observed variables fall into four functional sets: parameters, environment, robot,
# mission. Figure 2's links (environment and parameters at t and t-1 act on robot and mission;
# each variable depends on its own previous value; the robot acts on the perceived environment)
# are taken over by two hidden variables (Figure 3): `hidden_env` compresses the environment,
# `hidden_state` abstracts robot and mission. Where the paper's text is open, the variants of
# `dbnlab.features.structure` build the alternatives; notebook 04 compares them. Below, each
# variant is drawn (slice t-1 left, slice t right; hidden variables shaded) and its table sizes
# are set against the same links without hidden variables (§5.3's memory argument).

# %%
from pathlib import Path

import matplotlib

matplotlib.use("Agg")

from dbnlab.features import structure
from dbnlab.features.dataset import read_dataset
from dbnlab.features.plots import plot_structure, plot_table_sizes
from dbnlab.report import save_figure, write_metrics, write_table

data, discretisers = read_dataset(Path(data_dir) / "processed")
for name, var in structure.VARIANTS.items():
    print(f"{name:10s} {var.description}")

# %%
for name in structure.VARIANTS:
    fig = plot_structure(name)
    save_figure(fig, f"03_structure_{name}", reports_dir)

# %% [markdown]
# ## Table sizes: with and without hidden variables

# %%
sizes = structure.memory_comparison(discretisers, n_env=n_env, n_state=n_state)
write_table(sizes, "03_table_sizes", reports_dir, float_format="%.3g")
save_figure(plot_table_sizes(sizes), "03_table_sizes", reports_dir)
sizes

# %%
model = structure.navigation_model(structure.DEFAULT_VARIANT, n_env=n_env, n_state=n_state,
                                   states_from=discretisers)
print(model.summary())

# %%
flat = sizes.set_index("variant").loc["flat"]
write_metrics("03-structure", {
    "variants": list(structure.VARIANTS),
    "default_variant": structure.DEFAULT_VARIANT,
    "joint_hidden_states": n_env * n_state,
    "cpd_entries": {r["variant"]: int(r["cpd_entries"]) for _, r in sizes.iterrows()},
    "flat_float64_gib": float(flat["float64_bytes"]) / 2**30,
    "default_free_parameters": int(model.n_parameters),
}, reports_dir)
