"""The figures of notebooks 01-03 draw from the package's objects (dbnlab.features.plots)."""

from __future__ import annotations

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
import pytest  # noqa: E402

from dbnlab.features import plots  # noqa: E402
from dbnlab.features.dataset import build_dataset  # noqa: E402
from dbnlab.features.structure import VARIANTS, memory_comparison  # noqa: E402


@pytest.fixture(scope="module")
def built(raw_folder, tmp_path_factory):
    return build_dataset(raw_folder, tmp_path_factory.mktemp("out"), seed=0, progress=False)


def test_feature_figures(built):
    run = str(built.data["run"].iloc[0])
    fig = plots.plot_feature_timeline(built.features, built.data, built.discretisers, run)
    assert len(fig.axes) == 14
    fig2 = plots.plot_cluster_boundaries(built.features, built.discretisers)
    assert len([a for a in fig2.axes if a.get_title()]) == 16
    plt.close("all")


@pytest.mark.parametrize("variant", list(VARIANTS))
def test_structure_figures(variant):
    fig = plots.plot_structure(variant)
    assert fig.axes[0].get_title().endswith(repr(variant))
    plots.plot_table_sizes(memory_comparison())
    plt.close("all")


def test_map_figure():
    class World:
        name, bounds = "m", (0, 0, 10, 5)
        segments = np.array([[0, 0, 10, 0], [0, 5, 10, 5]])
        circles, boxes = np.array([[5, 2, 0.3]]), np.array([[7, 1, 8, 2]])
        start, goal = np.array([1, 1, 0]), np.array([9, 4])

    fig = plots.plot_maps([World()])
    assert fig.axes[0].get_title() == "m"
    plt.close("all")
