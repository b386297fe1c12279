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

# %% [markdown]
# ## Where persistence can be beaten at all: a screen of single extra parents
#
# Table 1 scores one-step predictions against "same as before", which is beaten only where, in
# some context, a change is more likely than no change. Before any hidden variable or EM, the
# data say where such contexts exist: each variable predicted by cross-validated counting
# (5 folds over runs) from its previous value and one more parent — any other observed variable
# at t-1, or a controller parameter at t (`dbnlab.experiments.screen`). The best links of the
# robot and mission variables are those the `cause-links` variant adds; where even the best
# link gains nothing, a model can beat persistence only through longer memory.

# %%
from dbnlab.experiments.screen import parent_screen

screen = parent_screen(data, model, n_folds=min(5, data["run"].nunique()), seed=seed)
write_table(screen, "03_parent_screen", reports_dir, float_format="%.1f")
flat_gain = screen[screen["gain"] <= 0.5]["variable"].tolist()
print(f"no single link gains more than 0.5 points over persistence for: {', '.join(flat_gain) or 'none'}")
print("links of cause-links:", ", ".join(f"{c} <- {p}[{'t' if lag == 0 else 't-1'}]"
                                        for c, p, lag in structure.VARIANTS["cause-links"].links))
screen.round(1)

# %%
flat = sizes.set_index("variant").loc["flat"]
write_metrics("03-structure", {
    "variants": list(structure.VARIANTS),
    "default_variant": structure.DEFAULT_VARIANT,
    "joint_hidden_states": n_env * n_state,
    "cpd_entries": {r["variant"]: int(r["cpd_entries"]) for _, r in sizes.iterrows()},
    "flat_float64_gib": float(flat["float64_bytes"]) / 2**30,
    "default_free_parameters": int(model.n_parameters),
    "screen_gain_points": {r["variable"]: round(float(r["gain"]), 2) for _, r in screen.iterrows()},
}, reports_dir)
