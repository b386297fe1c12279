"""Raw logs from the simulator through the dataset builder (slow: it simulates)."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from dbnlab.features.discretise import Discretiser


@settings(max_examples=25, deadline=None)
@given(st.lists(st.floats(-50, 50, allow_nan=False), min_size=8, max_size=200),
       st.lists(st.floats(-1e6, 1e6, allow_nan=False), min_size=1, max_size=20))
def test_discretiser_is_monotone_and_total(train, probe):
    d = Discretiser.fit("cluttering", train, seed=0)
    codes = d.codes(np.sort(probe))
    assert ((codes >= 0) & (codes < d.cardinality)).all()
    assert (np.diff(codes) >= 0).all()
    assert d.codes([min(train) - 1e9, max(train) + 1e9]).tolist() == [0, d.cardinality - 1]


@pytest.mark.slow
def test_same_seed_same_files_from_simulation_to_dataset(tmp_path):
    from dbnlab.features.dataset import build_dataset, default_maps_dir, simulate_training_runs

    maps = default_maps_dir() / "train"
    outs = []
    for name in ("a", "b"):
        runs = simulate_training_runs(maps, tmp_path / name / "raw", n_runs=2, seed=5, max_maps=1,
                                      n_jobs=1, progress=False)
        built = build_dataset(tmp_path / name / "raw", tmp_path / name / "processed", seed=5, progress=False)
        outs.append((runs, built))
    (runs_a, a), (runs_b, b) = outs
    assert len(runs_a) == 2 and runs_a.equals(runs_b)
    for key, path in a.paths.items():
        assert path.read_bytes() == b.paths[key].read_bytes(), key
    assert a.card["rows"] == int(runs_a["n_rows"].sum())
