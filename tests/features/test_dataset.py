"""The dataset builder, data card and online path (dbnlab.features.dataset)."""

from __future__ import annotations

import json

import numpy as np
import pandas as pd
import pytest

from dbnlab.errors import DataError
from dbnlab.features import variables as V
from dbnlab.features.dataset import (
    OnlineObserver,
    build_dataset,
    online_observations,
    read_dataset,
)
from dbnlab.features.structure import navigation_model


@pytest.fixture(scope="module")
def seed3(raw_folder, tmp_path_factory):
    """The dataset of the raw folder with discretisers fitted at seed 3."""
    return build_dataset(raw_folder, tmp_path_factory.mktemp("seed3"), seed=3, progress=False)


def test_build_dataset_writes_dataset_card_and_is_deterministic(raw_folder, tmp_path):
    a = build_dataset(raw_folder, tmp_path / "a", seed=3, window=5, progress=False)
    # the features of the runs in two worker processes: the same files, byte for byte
    b = build_dataset(raw_folder, tmp_path / "b", seed=3, window=5, progress=False, n_jobs=2)
    for key, path in a.paths.items():
        assert path.read_bytes() == b.paths[key].read_bytes(), key
    data, ds = read_dataset(tmp_path / "a")
    assert list(data.columns) == ["run", *V.OBSERVED]
    card = json.loads(a.paths["datacard"].read_text())
    assert card["rows"] == len(data) == 40 + 25 + 3 + 33 + 18
    assert card["runs"] == 5 and card["dropped_runs"][0]["rows"] == 1
    assert card["runs_shorter_than_window"] == 1
    assert card["observation_space"] == int(np.prod([len(ds[n].states) for n in V.OBSERVED]))
    assert 0 < card["distinct_observations"] <= card["complete_rows"]
    assert card["coverage"] == card["distinct_observations"] / card["observation_space"]
    for name in V.OBSERVED:
        assert sum(card["variables"][name]["counts"].values()) + card["variables"][name]["missing"] == len(data)
        assert list(data[name].cat.categories) == list(ds[name].states)
    assert "| cluttering |" in a.paths["datacard_md"].read_text()
    # a model over the dataset's states encodes it
    from dbnlab.model.data import encode

    model = navigation_model("cause", states_from=ds)
    enc = encode(model, data)
    assert enc.n_runs == 5
    assert model.metadata["discretisers"]["window"] == ds.window


def test_other_seed_can_change_discretisers_but_not_shape(raw_folder, tmp_path):
    c = build_dataset(raw_folder, tmp_path / "c", seed=4, progress=False)
    assert len(c.data) == 119


def test_given_discretisers_are_applied_not_refitted(raw_folder, seed3, tmp_path):
    a = seed3
    b = build_dataset(raw_folder, tmp_path / "b", seed=99, discretisers=a.discretisers.to_dict(), progress=False)
    assert b.discretisers == a.discretisers
    assert b.card["discretisers"] == "given"
    pd.testing.assert_frame_equal(a.data, b.data)


def test_online_rows_equal_dataset_rows(raw_folder, seed3):
    built = seed3
    rid = "train-00-000"
    raw = pd.read_parquet(raw_folder / "raw" / f"{rid}.parquet")
    expected = built.data[built.data["run"] == rid].reset_index(drop=True)
    obs = OnlineObserver(built.discretisers.to_dict())
    assert len(obs.update(raw.iloc[:0])) == 0
    for k in (1, 3, 4, 9, 10, 23, 40):
        got = obs.update(raw.iloc[:k])
        pd.testing.assert_frame_equal(got.reset_index(drop=True), expected.iloc[:k].reset_index(drop=True))
    fresh = online_observations(raw.iloc[:17], built.discretisers)
    pd.testing.assert_frame_equal(fresh.reset_index(drop=True), expected.iloc[:17])
    with pytest.raises(DataError, match="several runs"):
        online_observations(pd.concat([raw.iloc[:3], raw.iloc[:3].assign(run_id="x")]), built.discretisers)


def test_online_observer_reads_categorical_states_in_any_order(raw_folder, seed3):
    """Discretisers (e.g. of a model file from elsewhere) that list a categorical variable's
    states in another order give the same values, coded in their own order."""
    built = seed3
    spec = built.discretisers.to_dict()
    for v in spec["variables"]:
        if v["name"] in ("strategy", "mission_status"):
            v["states"] = list(reversed(v["states"]))
    rid = "train-01-001"
    raw = pd.read_parquet(raw_folder / "raw" / f"{rid}.parquet")
    expected = built.data[built.data["run"] == rid].reset_index(drop=True)
    got = OnlineObserver(spec).update(raw).reset_index(drop=True)
    for name in ("strategy", "mission_status"):
        assert list(got[name].cat.categories) == list(reversed(expected[name].cat.categories))
        assert got[name].astype(object).tolist() == expected[name].astype(object).tolist()
    assert expected["strategy"].nunique() > 1 and expected["mission_status"].nunique() > 1


def test_bad_raw_file_names_the_file(raw_folder, tmp_path):
    import shutil

    bad = tmp_path / "bad"
    shutil.copytree(raw_folder, bad)
    rid = "train-01-001"
    raw = pd.read_parquet(bad / "raw" / f"{rid}.parquet").drop(columns=["nd_valleys"])
    raw.to_parquet(bad / "raw" / f"{rid}.parquet")
    for n_jobs in (1, 2):  # a worker's error reaches the caller as it is
        with pytest.raises(DataError, match=rf"{rid}\.parquet: missing column\(s\) \['nd_valleys'\]"):
            build_dataset(bad, tmp_path / "out", seed=0, progress=False, n_jobs=n_jobs)
        assert not (tmp_path / "out").exists()
    with pytest.raises(DataError, match="no runs table"):
        build_dataset(tmp_path / "nowhere", tmp_path / "out", seed=0, progress=False)


def test_cli_dataset(raw_folder, tmp_path, capsys):
    from dbnlab.cli import main

    assert main(["dataset", "--raw", str(raw_folder), "--out", str(tmp_path / "cli"), "--seed", "1"]) == 0
    assert "119 rows, 5 runs" in capsys.readouterr().out
    assert main(["dataset", "--raw", str(tmp_path / "none"), "--out", str(tmp_path / "x")]) == 2


def test_online_observer_accepts_trailing_rows(raw_folder, seed3):
    built = seed3
    rid = "train-00-004"
    raw = pd.read_parquet(raw_folder / "raw" / f"{rid}.parquet")
    expected = built.data[built.data["run"] == rid].reset_index(drop=True)
    obs = OnlineObserver(built.discretisers)
    obs.update(raw.iloc[:5])
    got = obs.update(raw.iloc[3:12])  # only the trailing rows
    pd.testing.assert_frame_equal(got.reset_index(drop=True), expected.iloc[:12])
    with pytest.raises(DataError, match="reach back"):
        obs.update(raw.iloc[20:25])
    again = obs.update(raw.iloc[:4])  # a whole log from t = 0: a new run
    pd.testing.assert_frame_equal(again.reset_index(drop=True), expected.iloc[:4])


def test_online_observer_in_many_small_updates_equals_the_dataset(raw_folder, seed3):
    """Updated one to three rows at a time (only the new rows' windows are computed), the
    observer still gives every row of the run as the dataset has it."""
    built = seed3
    rng = np.random.default_rng(5)
    for rid in ("train-00-000", "train-01-001", "train-00-004"):
        raw = pd.read_parquet(raw_folder / "raw" / f"{rid}.parquet")
        expected = built.data[built.data["run"] == rid].reset_index(drop=True)
        obs = OnlineObserver(built.discretisers)
        k = 0
        while k < len(raw):
            k = min(len(raw), k + int(rng.integers(1, 4)))
            got = obs.update(raw.iloc[max(0, k - 8):k] if k > 8 and k % 2 else raw.iloc[:k])
            pd.testing.assert_frame_equal(got.reset_index(drop=True), expected.iloc[:k].reset_index(drop=True))
