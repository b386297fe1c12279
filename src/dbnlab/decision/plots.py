"""Figures of Table 2 and of DDN navigations (used by notebooks 06 and 07)."""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np
import pandas as pd

ADEQUACY_COLOURS = {"good": "tab:green", "aggressive": "tab:red", "shy": "tab:blue"}


def plot_table2(table: pd.DataFrame) -> Any:
    """Success rate (Wilson 95 % interval) and mean time of successful runs (± one standard
    deviation) per behaviour, the paper's values as black diamonds."""
    import matplotlib.pyplot as plt

    fig, (a1, a2, a3) = plt.subplots(1, 3, figsize=(15, 4.2))
    x = np.arange(len(table))
    names = list(table["behavior"])
    s = table["success_pct"].to_numpy(float)
    err = np.clip(np.vstack([s - table["success_lo"].to_numpy(float),
                             table["success_hi"].to_numpy(float) - s]), 0.0, None)
    a1.bar(x, s, color="tab:gray", alpha=0.7)
    a1.errorbar(x, s, yerr=err, fmt="none", ecolor="k", capsize=4)
    a1.plot(x, table["paper_success_pct"], "kD", label="paper")
    a1.set_ylabel("success (%)")
    a1.set_ylim(0, 105)
    a1.set_title("success rate (Wilson 95 % interval)")
    m = table["mean_time_s"].to_numpy(float)
    sd = np.nan_to_num(table["std_time_s"].to_numpy(float))
    a2.bar(x, m, color="tab:olive", alpha=0.7)
    a2.errorbar(x, m, yerr=sd, fmt="none", ecolor="k", capsize=4)
    a2.plot(x, table["paper_mean_time_s"], "kD", label="paper")
    a2.set_ylabel("time of successful runs (s)")
    a2.set_title("mean time ± std")
    a3.bar(x - 0.2, table["aggressive_s"], width=0.4, color="tab:red", label="aggressive")
    a3.bar(x + 0.2, table["shy_s"], width=0.4, color="tab:blue", label="shy")
    a3.set_ylabel("seconds per navigation")
    a3.set_title("time the operator labelled aggressive / shy")
    for ax in (a1, a2, a3):
        ax.set_xticks(x)
        ax.set_xticklabels(names, rotation=30, ha="right")
        ax.legend(loc="best", fontsize=8)
    fig.tight_layout()
    return fig


def plot_side_by_side(tracks: pd.DataFrame, decisions: pd.DataFrame | None, run_id: str,
                      behaviors: Sequence[str], world: Any = None) -> Any:
    """For one navigation ``run_id`` under each of ``behaviors``: the trajectory coloured by the
    operator's label (top), the speed and the chosen maximum speed (middle), and the expected
    utility and confidence of each decision (bottom)."""
    import matplotlib.pyplot as plt

    n = len(behaviors)
    fig, axes = plt.subplots(3, n, figsize=(6.5 * n, 11), squeeze=False)
    for j, b in enumerate(behaviors):
        tr = tracks[(tracks["behavior"] == b) & (tracks["run_id"] == run_id)]
        ax = axes[0, j]
        if world is not None:
            for seg in np.asarray(world.segments):
                ax.plot(seg[[0, 2]], seg[[1, 3]], "k-", lw=1)
            ax.plot(*world.goal, "g*", ms=14)
        for lab, col in ADEQUACY_COLOURS.items():
            sel = tr["adequacy"] == lab
            ax.scatter(tr.loc[sel, "truth_x"], tr.loc[sel, "truth_y"], s=8, c=col, label=lab)
        status = tr["status"].iloc[-1] if len(tr) else "?"
        ax.set_title(f"{b}: {run_id} ({status}, {tr['t'].iloc[-1] if len(tr) else 0:.1f} s)")
        ax.set_aspect("equal")
        ax.set_xlabel("x (m)")
        ax.set_ylabel("y (m)")
        ax.legend(title="operator's label", title_fontsize=8, fontsize=8, loc="best")
        ax = axes[1, j]
        ax.plot(tr["t"], tr["v"], label="v, odometry (m/s)")
        ax.step(tr["t"], tr["max_v"], where="post", label="max_v in force (m/s)")
        ax.step(tr["t"], tr["size_growing"], where="post", label="size_growing in force (m)")
        ax.set_xlabel("t (s)")
        ax.set_ylabel("m/s (speeds), m (size growing)")
        ax.legend(fontsize=8)
        ax = axes[2, j]
        ax2 = None
        if decisions is not None and len(decisions):
            d = decisions[(decisions["behavior"] == b) & (decisions["run_id"] == run_id)]
            if len(d):
                ax.plot(d["t"], d["confidence"], "o-", label="confidence of the choice (left axis)")
                ax.plot(d["t"], d["p_fail"], "s-", label="projected P(fail) of the choice (left axis)")
                ax2 = ax.twinx()
                ax2.plot(d["t"], d["utility"], "k.-", label="expected utility of the choice (right axis)")
                ax2.set_ylabel("expected utility")
                avoid = d["rule"] == "avoid-failure"
                ax.scatter(d.loc[avoid, "t"], np.zeros(int(avoid.sum())), marker="|", c="tab:red",
                           label="decision by the avoid-failure rule")
        ax.set_xlabel("t (s) of each decision")
        ax.set_ylabel("confidence, P(fail)")
        ax.set_ylim(-0.05, 1.05)
        handles, labels = ax.get_legend_handles_labels()
        if ax2 is not None:
            h2, l2 = ax2.get_legend_handles_labels()
            handles, labels = handles + h2, labels + l2
        ax.legend(handles, labels, fontsize=7, loc="center left")
    fig.tight_layout()
    return fig
