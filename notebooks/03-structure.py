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
# variant is drawn (slice t-1 left, slice t right; hidden variables grey with a bold outline;
# dark arrows: links within a slice, grey arrows: links from t-1 to t) and its table sizes are
# set against the same links without hidden variables (§5.3's memory argument).

# %%
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
from IPython.display import Image, display

from dbnlab.features import structure
from dbnlab.features.dataset import read_dataset
from dbnlab.features.plots import plot_structure, plot_table_sizes
from dbnlab.paths import project_path
from dbnlab.report import save_figure, write_metrics, write_table

reports_dir, data_dir = project_path(reports_dir), project_path(data_dir)  # from the project root

data, discretisers = read_dataset(Path(data_dir) / "processed")
for name, var in structure.VARIANTS.items():
    print(f"{name:10s} {var.description}")

# %%
for name in structure.VARIANTS:
    fig = plot_structure(name)
    display(Image(filename=str(save_figure(fig, f"03_structure_{name}", reports_dir))))

# %% [markdown]
# ## Table sizes: with and without hidden variables
#
# With `n_env` × `n_state` hidden states (here 4 × 5 = 20 joint hidden states; notebook 04
# chooses the cardinalities): per variant, the number of CPD entries of the two-slice model
# (`cpd_entries`), its largest table and that table's entries, the memory in float64, and the
# share of `flat`, the same links with no hidden variable (every robot and mission variable
# then has the environment and the parameters at t and t-1 as parents).

# %%
sizes = structure.memory_comparison(discretisers, n_env=n_env, n_state=n_state)
write_table(sizes, "03_table_sizes", reports_dir, float_format="%.3g")
display(Image(filename=str(save_figure(plot_table_sizes(sizes), "03_table_sizes", reports_dir))))
print(sizes.to_string(index=False, float_format=lambda x: f"{x:.3g}"))

# %% [markdown]
# The default variant of the structure module, `cause` (the paper's Figure 4 layout), built with
# these cardinalities: each variable with its number of states and its parents (`[t-1]`: at the
# previous step; `*`: hidden).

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
# at t-1, or a controller parameter at t (`dbnlab.experiments.screen`). Where even the best link
# gains nothing, a model can beat persistence only through longer memory.
#
# Columns: `same_as_before_pct` (persistence), `own_previous_pct` (counting from the previous
# value alone: it differs from persistence only where a change is the most frequent outcome),
# `parent_1..3` and their accuracies (the three best extra parents), and `gain`, the best
# accuracy minus same-as-before, in points. Printed before the table: for each robot and mission
# variable, its best single link beside the links the `cause-links` variant gives it (they
# coincide for some variables only).

# %%
from dbnlab.experiments.screen import parent_screen
from dbnlab.features import variables as V

screen = parent_screen(data, model, n_folds=min(5, data["run"].nunique()), seed=seed)
write_table(screen, "03_parent_screen", reports_dir, float_format="%.1f")
flat_gain = screen[screen["gain"] <= 0.5]["variable"].tolist()
print(f"no single link gains more than 0.5 points over persistence for: {', '.join(flat_gain) or 'none'}")
print("links of cause-links:", ", ".join(f"{c} <- {p}[{'t' if lag == 0 else 't-1'}]"
                                        for c, p, lag in structure.VARIANTS["cause-links"].links))
added = {}
for c, p, lag in structure.VARIANTS["cause-links"].links:
    added.setdefault(c, []).append(f"{p}[{'t' if lag == 0 else 't-1'}]")
for _, r in screen.iterrows():
    if r["variable"] in (*V.ROBOT, *V.MISSION):
        links = added.get(r["variable"], [])
        print(f"  {r['variable']:17s} best single link {r['parent_1']} ({r['gain']:+.1f} points); "
              f"cause-links adds {', '.join(links) if links else 'none'}"
              + (" (the best)" if r["parent_1"] in links else ""))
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
