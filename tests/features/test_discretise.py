"""Discretiser properties (dbnlab.features.discretise)."""

from __future__ import annotations

import json
import warnings

import numpy as np
import pandas as pd
import pytest
from rawfactory import make_raw

from dbnlab.errors import DataError
from dbnlab.features import variables as V
from dbnlab.features.discretise import Discretiser, Discretisers
from dbnlab.features.extract import compute_features


def _bimodal(n=3000, seed=0):
    rng = np.random.default_rng(seed)
    return np.r_[rng.normal(0.1, 0.03, n), rng.normal(0.5, 0.05, n), rng.normal(0.9, 0.02, n // 3)]


def test_kmeans_states_ordered_low_to_high_and_extremes_clipped():
    x = _bimodal()
    d = Discretiser.fit("v", x, seed=1)
    assert d.kind == "kmeans"
    assert 3 <= d.cardinality <= 6
    assert d.states == tuple(f"q{i}" for i in range(d.cardinality))
    assert np.all(np.diff(d.centers) > 0)
    codes = d.codes(np.sort(x))
    assert np.all(np.diff(codes) >= 0)  # monotone in the value
    assert d.codes([-100.0, 100.0]).tolist() == [0, d.cardinality - 1]
    assert d.codes([np.nan]).tolist() == [-1]
    assert d.criterion["k"][0] == 3 and len(d.criterion["explained_variance"]) == len(d.criterion["k"])
    # nearest centre
    assert d.codes(d.centers).tolist() == list(range(d.cardinality))
    assert Discretiser.from_json(d.to_json()) == d


def test_fit_is_deterministic_given_seed():
    x = np.random.default_rng(5).gamma(2.0, 1.0, 6000)
    a = Discretiser.fit("dv", x, seed=3)
    b = Discretiser.fit("dv", x, seed=3)
    assert a == b


def test_values_too_close_to_separate_merge_into_fewer_states_silently():
    # seven distinct values, six of them a few subnormals apart: k-means finds fewer distinct
    # centres than it was asked for; the states are the distinct centres, and nothing warns
    x = [0.0, 5e-324, 1e-323, 1.5e-323, 2e-323, 2.5e-323, 3e-323, 1.0, 1.0, 2.0]
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        d = Discretiser.fit("cluttering", x, seed=0)
    assert d.kind == "kmeans" and d.cardinality == 3
    assert np.all(np.diff(d.centers) > 0)
    assert d.codes([0.0, 1.0, 2.0]).tolist() == [0, 1, 2]


def test_few_distinct_values_are_kept_as_levels():
    d = Discretiser.fit("max_v", [0.25, 0.45, 0.45, 0.9, 0.65], seed=0)
    assert d.kind == "levels"
    assert d.states == ("0.25", "0.45", "0.65", "0.9")
    assert d.value_of("0.65") == 0.65
    assert d.codes([0.3, 0.5, 2.0, 0.0]).tolist() == [0, 1, 3, 0]  # nearest level
    v = Discretiser.fit("valleys", [1, 2, 2, 3, 5], seed=0)
    assert v.kind == "levels" and v.states == ("1", "2", "3", "5")


def test_categorical_and_steps():
    d = Discretiser.fit("adequacy", ["good", "shy"], seed=0)
    assert d.states == ("good", "aggressive", "shy")
    assert d.codes(["shy", None, "good"]).tolist() == [2, -1, 0]
    with pytest.raises(DataError, match="'bogus' at position 1 is not a state"):
        d.codes(["good", "bogus"])
    m = Discretiser.fit("mission_achieved", [0.0, 1.0], seed=0)
    assert m.states == V.MISSION_STATES
    assert m.codes([0.0, 0.0999, 0.1, 0.65, 1.0]).tolist() == [0, 0, 1, 6, 9]


def test_json_round_trip_of_all_variables():
    rng = np.random.default_rng(2)
    raw = pd.concat([make_raw(60, run_id=f"r{i}", rng=rng, params={
        "size_growing": [0.0, 0.08, 0.16][i % 3], "security_distance": 0.35, "max_v": [0.3, 0.9][i % 2],
        "max_w": 0.9, "linearity": 1.0}) for i in range(4)], ignore_index=True)
    f = compute_features(raw)
    ds = Discretisers.fit(f, seed=11, window=5)
    assert list(ds) == list(V.OBSERVED)
    text = ds.to_json()
    back = Discretisers.from_json(text)
    assert back == ds
    assert Discretisers.from_json(json.loads(text)) == ds
    pd.testing.assert_frame_equal(back.transform(f), ds.transform(f))
    out = ds.transform(f)
    assert list(out.columns) == ["run", *V.OBSERVED]
    for name in V.OBSERVED:
        assert list(out[name].cat.categories) == list(ds[name].states)
    assert ds["size_growing"].states == ("0", "0.08", "0.16")


def test_bad_json_is_a_data_error():
    with pytest.raises(DataError, match="expected format"):
        Discretisers.from_json({"format": "other"})
    with pytest.raises(DataError, match="not JSON"):
        Discretisers.from_json("{nope")
    with pytest.raises(DataError, match="no finite training value"):
        Discretiser.fit("v", [np.nan, np.nan], seed=0)


@pytest.mark.parametrize("name,values", [
    ("obstacle_distance", _bimodal()), ("obstacle_distance", np.random.default_rng(1).gamma(2.0, 1.0, 4000)),
    ("obstacle_distance", [0.25, 0.45, 0.45, 0.9, 0.65, 0.3]),  # levels
    ("mission_achieved", [0.0, 1.0]),  # steps: tenths, each stands for its middle
])
def test_a_value_goes_to_the_state_of_its_nearest_center(name, values):
    d = Discretiser.fit(name, values, seed=2)
    probe = np.random.default_rng(3).uniform(np.min(values) - 1, np.max(values) + 1, 2000)
    nearest = np.argmin(np.abs(probe[:, None] - d.centers[None, :]), axis=1)
    np.testing.assert_array_equal(d.codes(probe), nearest)


def test_at_most_max_levels_distinct_values_are_kept_as_levels():
    values = np.arange(1, V.MAX_LEVELS + 1) * 0.37
    assert Discretiser.fit("cluttering", np.repeat(values, 3), seed=0).kind == "levels"
    more = np.r_[values, 5.0]
    assert Discretiser.fit("cluttering", np.repeat(more, 3), seed=0).kind == "kmeans"


def test_outliers_do_not_claim_a_cluster():
    # 10 values far out among 3000: winsorised at the 1st and 99th percentiles first
    rng = np.random.default_rng(4)
    x = np.r_[rng.normal(0.0, 1.0, 3000), np.full(10, 1000.0)]
    d = Discretiser.fit("dv", x, seed=0)
    lo, hi = np.percentile(x, [1, 99])
    assert d.criterion["winsor"] == pytest.approx([lo, hi])
    assert lo <= d.centers.min() and d.centers.max() <= hi


def test_the_number_of_clusters_is_the_elbow_of_the_explained_variance(monkeypatch):
    from dbnlab.features import discretise

    x = np.random.default_rng(5).uniform(0.0, 1.0, 3000)  # K clusters explain 1 - 1 / K^2

    def chosen(d):
        crit = d.criterion
        return next((k for k, e in zip(crit["k"], crit["explained_variance"]) if e >= discretise.EXPLAINED_VARIANCE),
                    discretise.K_RANGE[1])

    d = Discretiser.fit("v", x, seed=0)
    assert d.criterion["k"] == [3, 4, 5, 6] and d.cardinality == chosen(d) == 4
    # no K explains enough: the largest
    monkeypatch.setattr(discretise, "EXPLAINED_VARIANCE", 0.999)
    d = Discretiser.fit("v", x, seed=0)
    assert d.cardinality == chosen(d) == 6


def test_duplicate_centres_of_the_largest_k_merge_into_one_state(monkeypatch):
    # the values of test_values_too_close_to_separate_merge_into_fewer_states_silently, with no
    # K explaining enough: the largest K is taken, and its centres that coincide are one state
    from dbnlab.features import discretise

    monkeypatch.setattr(discretise, "EXPLAINED_VARIANCE", 1.01)
    x = [0.0, 5e-324, 1e-323, 1.5e-323, 2e-323, 2.5e-323, 3e-323, 1.0, 1.0, 2.0]
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        d = Discretiser.fit("cluttering", x, seed=0)
    assert d.criterion["k"][-1] == 6 and d.cardinality < 6
    assert np.all(np.diff(d.centers) > 0)
    assert d.codes([0.0, 1.0, 1.9]).tolist() == [0, d.cardinality - 2, d.cardinality - 1]


def test_a_kmeans_state_is_labelled_with_its_interval_in_the_features_unit():
    d = Discretiser("obstacle_distance", "kmeans", ("q0", "q1", "q2"), [0.5, 1.0, 2.0], [0.75, 1.5])
    assert [d.label(s) for s in d.states] == ["q0 (< 0.75 m)", "q1 (0.75 to 1.5 m)", "q2 (>= 1.5 m)"]
    # unitless features show no unit; values to three significant digits
    c = Discretiser("cluttering", "kmeans", ("q0", "q1"), [0.1, 0.3], [0.151234])
    assert [c.label(s) for s in c.states] == ["q0 (< 0.151)", "q1 (>= 0.151)"]
    assert Discretiser("dv", "kmeans", ("q0",), [0.2], []).label("q0") == "q0"
    # the other kinds already name their values; an unknown state is returned as it is
    assert Discretiser.fit("max_v", [0.3, 0.55, 0.9], seed=0).label("0.55") == "0.55"
    assert Discretiser.fit("adequacy", ["good", "shy"], seed=0).label("shy") == "shy"
    assert d.label("q7") == "q7"
