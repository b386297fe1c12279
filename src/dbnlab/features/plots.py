"""Figures of the simulation, features and structure notebooks (01-03).

Each function returns a matplotlib ``Figure``; the notebooks save them with
:func:`dbnlab.report.save_figure`. Map drawings take any object with the array attributes of
:class:`dbnlab.navigation.world.World` (``bounds``, ``segments``, ``circles``, ``boxes``,
``start``, ``goal``, optional ``people`` and ``zones``); trajectories are the raw logs' poses
(``truth_x``/``truth_y`` when present -- plots may read ground truth -- else odometry).
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np
import pandas as pd

from dbnlab.features import variables as V

GROUP_COLOURS: dict[str, str] = {
    "parameters": "#4c72b0",
    "environment": "#55a868",
    "robot": "#dd8452",
    "mission": "#c44e52",
    "hidden": "#8c8c8c",
}
STATUS_COLOURS = {"end": "#2a9d8f", "fail": "#e76f51"}
ZONE_COLOURS = {"room": "#f1faee", "corridor": "#e9f5db", "clutter": "#fff3b0", "crowd": "#ffd6e0",
                "door": "#cde7f0"}


def _figure(nrows: int, ncols: int, size: tuple[float, float]):
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(nrows, ncols, figsize=size, squeeze=False)
    return fig, axes


def draw_map(ax: Any, world: Any) -> None:
    """Walls, boxes, circles, zones, people's routes, start and goal of one map on ``ax``."""
    from matplotlib.patches import Circle, Rectangle

    for z in getattr(world, "zones", ()):
        x0, y0, x1, y1 = z.box
        ax.add_patch(Rectangle((x0, y0), x1 - x0, y1 - y0, color=ZONE_COLOURS.get(z.type, "#eeeeee"),
                               zorder=0, lw=0))
    for x0, y0, x1, y1 in np.asarray(world.segments).reshape(-1, 4):
        ax.plot([x0, x1], [y0, y1], color="black", lw=1.2, zorder=2)
    for x0, y0, x1, y1 in np.asarray(world.boxes).reshape(-1, 4):
        ax.add_patch(Rectangle((x0, y0), x1 - x0, y1 - y0, color="#555555", zorder=2))
    for x, y, r in np.asarray(world.circles).reshape(-1, 3):
        ax.add_patch(Circle((x, y), r, color="#555555", zorder=2))
    for p in getattr(world, "people", ()):
        wp = np.asarray(p.waypoints)
        ax.plot(wp[:, 0], wp[:, 1], ls=":", color="#9b5de5", lw=1, zorder=1)
    sx, sy = world.start[0], world.start[1]
    ax.plot(sx, sy, marker="o", color="#264653", ms=6, zorder=4)
    ax.plot(world.goal[0], world.goal[1], marker="*", color="#e9c46a", ms=12, mec="black", zorder=4)
    b = world.bounds
    ax.set_xlim(b[0], b[2])
    ax.set_ylim(b[1], b[3])
    ax.set_aspect("equal")
    ax.set_xticks([])
    ax.set_yticks([])


def plot_maps(worlds: Sequence[Any], logs: Mapping[str, Sequence[pd.DataFrame]] | None = None,
              *, ncols: int = 3):
    """One panel per map, with the trajectories of ``logs[map name]`` coloured by outcome."""
    n = len(worlds)
    ncols = max(1, min(ncols, n))
    nrows = math.ceil(n / ncols)
    fig, axes = _figure(nrows, ncols, (5.0 * ncols, 2.6 * nrows))
    for ax in axes.flat[n:]:
        ax.axis("off")
    for ax, world in zip(axes.flat, worlds):
        draw_map(ax, world)
        for log in (logs or {}).get(world.name, ()):
            xc, yc = ("truth_x", "truth_y") if "truth_x" in log.columns else ("x", "y")
            status = str(log["status"].iloc[-1])
            ax.plot(log[xc], log[yc], color=STATUS_COLOURS.get(status, "grey"), lw=1.3, zorder=3)
        ax.set_title(world.name, fontsize=9)
        _scale_bar(ax, world.bounds)
    fig.legend(handles=_map_legend(with_trajectories=bool(logs)), loc="lower center",
               ncol=6, fontsize=8, frameon=False, bbox_to_anchor=(0.5, -0.01))
    fig.tight_layout(rect=(0, 0.07 if nrows > 1 else 0.14, 1, 1))
    return fig


def _scale_bar(ax: Any, bounds: Sequence[float], length_m: float = 5.0) -> None:
    """A ``length_m`` bar just below the lower-left corner of a map panel (maps are to scale)."""
    from matplotlib.transforms import blended_transform_factory

    x0, _, x1, _ = (float(b) for b in bounds)
    if x1 - x0 < 2 * length_m:
        return
    tr = blended_transform_factory(ax.transData, ax.transAxes)
    ax.plot([x0, x0 + length_m], [-0.04, -0.04], color="black", lw=2, transform=tr, clip_on=False,
            solid_capstyle="butt")
    ax.text(x0 + length_m + 0.3, -0.04, f"{length_m:g} m", ha="left", va="center", fontsize=6,
            transform=tr, clip_on=False)


def _map_legend(*, with_trajectories: bool) -> list[Any]:
    """Legend handles of :func:`draw_map` (and of the trajectories of :func:`plot_maps`)."""
    from matplotlib.lines import Line2D
    from matplotlib.patches import Patch

    handles: list[Any] = [
        Line2D([], [], marker="o", ls="", color="#264653", ms=6, label="start"),
        Line2D([], [], marker="*", ls="", color="#e9c46a", mec="black", ms=11, label="goal"),
        Patch(color="#555555", label="obstacle"),
        Line2D([], [], ls=":", color="#9b5de5", lw=1.2, label="a person's route"),
    ]
    if with_trajectories:
        handles += [Line2D([], [], color=STATUS_COLOURS["end"], lw=1.5, label="run: goal reached"),
                    Line2D([], [], color=STATUS_COLOURS["fail"], lw=1.5, label="run: failed")]
    handles += [Patch(color=c, label=f"zone: {z}") for z, c in ZONE_COLOURS.items()]
    return handles


def plot_feature_timeline(features: pd.DataFrame, data: pd.DataFrame, discretisers: Any, run: str,
                          *, variables: Sequence[str] | None = None):
    """The features of one run over time, with the discretiser boundaries as horizontal lines
    and, for the categorical variables, their state index as a step line."""
    variables = list(variables or [v for v in V.OBSERVED if v not in V.PARAMETERS])
    f = features[features["run"] == run]
    d = data[data["run"] == run]
    if len(f) == 0:
        raise ValueError(f"no run {run!r} in the features")
    fig, axes = _figure(len(variables), 1, (10.0, 1.15 * len(variables) + 0.8))
    t = f["t"].to_numpy()
    for ax, name in zip(axes[:, 0], variables):
        disc = discretisers[name]
        colour = GROUP_COLOURS[V.BY_NAME[name].group]
        if disc.kind == "categorical":
            ax.step(t, d[name].cat.codes.to_numpy(), where="post", color=colour)
            ax.set_yticks(range(len(disc.states)))
            ax.set_yticklabels(disc.states, fontsize=6)
        else:
            ax.plot(t, f[name].to_numpy(dtype=float), color=colour, lw=1.2)
            for b in disc.boundaries:
                ax.axhline(b, color="grey", lw=0.6, ls="--")
        unit = V.BY_NAME[name].unit
        label = name if disc.kind == "categorical" or unit in ("", "1") else f"{name} ({unit})"
        ax.set_ylabel(label, fontsize=7, rotation=0, ha="right", va="center")
        ax.tick_params(labelsize=6)
    axes[-1, 0].set_xlabel("t (s)")
    fig.suptitle(f"features of run {run} (dashed: the discretiser's state boundaries; "
                 "categorical variables: their state over time)", fontsize=9)
    groups = [g for g in ("environment", "robot", "mission")
              if any(V.BY_NAME[n].group == g for n in variables)]
    _group_legend(fig, groups)
    fig.tight_layout(rect=(0, 0.02, 1, 0.98))
    return fig


def _group_legend(fig: Any, groups: Sequence[str]) -> None:
    """A legend of the functional-set colours along the bottom of ``fig``."""
    from matplotlib.patches import Patch

    fig.legend(handles=[Patch(color=GROUP_COLOURS[g], label=g) for g in groups], loc="lower center",
               ncol=len(groups), fontsize=7, frameon=False, bbox_to_anchor=(0.5, 0.0))


def plot_cluster_boundaries(features: pd.DataFrame, discretisers: Any, *, ncols: int = 4):
    """Histogram of every k-means / levels variable with its state centres and boundaries."""
    names = [n for n in V.OBSERVED if discretisers[n].kind in ("kmeans", "levels", "steps")]
    nrows = math.ceil(len(names) / ncols)
    fig, axes = _figure(nrows, ncols, (3.2 * ncols, 2.2 * nrows))
    for ax in axes.flat[len(names):]:
        ax.axis("off")
    for ax, name in zip(axes.flat, names):
        disc = discretisers[name]
        x = features[name].to_numpy(dtype=float)
        x = x[np.isfinite(x)]
        ax.hist(x, bins=40, color=GROUP_COLOURS[V.BY_NAME[name].group], alpha=0.7)
        for b in disc.boundaries:
            ax.axvline(b, color="black", lw=0.8, ls="--")
        for c in disc.centers:
            ax.axvline(c, color="black", lw=0.5, ymax=0.08)
        k = disc.cardinality
        ax.set_title(f"{name} ({disc.kind}, {k} states)", fontsize=8)
        unit = V.BY_NAME[name].unit
        ax.set_xlabel(name if unit in ("", "1") else f"{name} ({unit})", fontsize=7)
        ax.set_ylabel("steps", fontsize=7)
        ax.tick_params(labelsize=6)
    fig.suptitle("distribution of each feature over the training steps; dashed: state boundaries, "
                 "short ticks at the bottom: state centres (levels, k-means centres or steps)", fontsize=9)
    _group_legend(fig, [g for g in V.GROUPS if any(V.BY_NAME[n].group == g for n in names)])
    fig.tight_layout(rect=(0, 0.03, 1, 0.97))
    return fig


def plot_structure(variant: str = "cause"):
    """The two-slice DBN of a structure variant: slice t-1 on the left, slice t on the right,
    variables coloured by functional set, hidden ones shaded grey with a bold outline; lag-1
    edges cross between the slices, lag-0 edges stay within a slice."""
    import matplotlib.pyplot as plt
    import networkx as nx
    from matplotlib.lines import Line2D

    from dbnlab.features.structure import parents, structure_graph

    g = structure_graph(variant)
    names = list(parents(variant))
    order = [*V.PARAMETERS, V.HIDDEN_ENV, *V.ENVIRONMENT, V.HIDDEN_STATE, *V.ROBOT, *V.MISSION]
    order = [n for n in order if n in names]
    pos = {}
    for i, n in enumerate(order):
        y = -i
        hidden_shift = 1.6 if n in V.HIDDEN else 0.0
        pos[(n, 0)] = (0.0 + hidden_shift, y)
        pos[(n, 1)] = (4.0 + hidden_shift, y)
    fig, ax = plt.subplots(figsize=(9.5, 0.42 * len(order) + 1.5))
    lag1 = [(u, v) for u, v, d in g.edges(data=True) if d["lag"] == 1]
    lag0 = [(u, v) for u, v, d in g.edges(data=True) if d["lag"] == 0]
    nx.draw_networkx_edges(g, pos, edgelist=lag1, ax=ax, edge_color="#999999", width=0.6, arrowsize=7,
                           connectionstyle="arc3,rad=0.0", node_size=260)
    # A lag-0 edge between two observed variables lies in one column: drawn straight, it would pass
    # through every node between them and read as a chain of links. Such edges bulge towards the
    # other slice instead (less for neighbours, more for longer edges, so they stay apart).
    row = {n: i for i, n in enumerate(order)}
    for u, v in lag0:
        lo, hi = sorted((row[u[0]], row[v[0]]))
        blocked = any(pos[(order[i], u[1])][0] == pos[u][0] for i in range(lo + 1, hi))
        style = "arc3,rad=0.0"
        if pos[u][0] == pos[v][0] and blocked:
            span = hi - lo
            down = pos[v][1] < pos[u][1]
            towards_right = u[1] == 0  # slice t-1 bulges right, slice t bulges left
            rad = min(0.9, (0.5 + 0.04 * span) / (0.4 * span))  # rows are about 0.4 in apart
            rad = -rad if down == towards_right else rad
            style = f"arc3,rad={rad:.3f}"
        nx.draw_networkx_edges(g, pos, edgelist=[(u, v)], ax=ax, edge_color="#333333", width=0.8,
                               arrowsize=8, node_size=260, connectionstyle=style)
    colours = [GROUP_COLOURS[g.nodes[n]["group"]] for n in g.nodes]
    edge = ["black" if g.nodes[n]["hidden"] else "white" for n in g.nodes]
    nx.draw_networkx_nodes(g, pos, ax=ax, node_color=colours, edgecolors=edge, linewidths=2.0, node_size=260)
    for (n, s), (x, y) in pos.items():
        if n in V.HIDDEN:
            ax.text(x, y + 0.42, n, ha="center", va="bottom", fontsize=7, fontstyle="italic", weight="bold")
            continue
        ha, dx = ("right", -0.18) if s == 0 else ("left", 0.18)
        ax.text(x + dx, y, n, ha=ha, va="center", fontsize=7)
    ax.text(0.8, 1.2, "slice t-1", ha="center", fontsize=9, weight="bold")
    ax.text(4.8, 1.2, "slice t", ha="center", fontsize=9, weight="bold")
    handles = [Line2D([], [], marker="o", ls="", color=c, mec="black" if k == "hidden" else c, ms=8, label=k)
               for k, c in GROUP_COLOURS.items()]
    handles += [Line2D([], [], color="#333333", lw=0.8, label="link within a slice (lag 0)"),
                Line2D([], [], color="#999999", lw=0.6, label="link from t-1 to t (lag 1)")]
    ax.legend(handles=handles, loc="lower center", ncol=4, fontsize=7, frameon=False,
              bbox_to_anchor=(0.5, -0.08))
    ax.set_title(f"navigation DBN, variant {variant!r}", fontsize=10)
    ax.set_xlim(-3.0, 8.0)
    ax.axis("off")
    fig.tight_layout()
    return fig


def plot_table_sizes(comparison: pd.DataFrame):
    """CPD entries per variant on a log scale (``memory_comparison`` output)."""
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6.0, 2.8))
    colours = ["#8c8c8c" if not h else "#4c72b0" for h in comparison["hidden"]]
    ax.barh(comparison["variant"], comparison["cpd_entries"].astype(float), color=colours)
    ax.set_xscale("log")
    ax.set_xlabel("CPD entries (transition + initial slice), log scale")
    ax.set_title("table sizes per structure variant (blue: with hidden variables; grey: flat, the\n"
                 "same links without hidden variables); in brackets: float64 memory", fontsize=8)
    for y, (v, b) in enumerate(zip(comparison["cpd_entries"], comparison["float64_bytes"])):
        ax.text(float(v), y, f"  {float(v):.2g} ({float(b) / 2**20:.3g} MiB)", va="center", fontsize=7)
    ax.invert_yaxis()
    fig.tight_layout()
    return fig
