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


@pytest.fixture(scope="module")
def card_folder(tmp_path_factory):
    """Runs of 2, 5, 1, 14, 9 and 6 rows on two maps, with missing speeds and a missing max_v."""
    from rawfactory import make_raw

    from dbnlab.rawlog import write_raw_log, write_runs_table

    root = tmp_path_factory.mktemp("card")
    rng = np.random.default_rng(8)
    rows = []
    for i, (n, status) in enumerate(zip([2, 5, 1, 14, 9, 6], ["end", "fail", "end", "end", "fail", "end"])):
        rid = f"train-{i % 2:02d}-{i:03d}"
        params = {"size_growing": 0.08, "security_distance": float(rng.choice([0.15, 0.35, 0.6])),
                  "max_v": float(rng.choice([0.3, 0.55, 0.9])), "max_w": 0.9, "linearity": float(rng.choice([0.5, 2.5]))}
        raw = make_raw(n, rng=rng, params=params, run_id=rid)
        raw.loc[n - 1, "status"] = status
        path = root / "raw" / f"{rid}.parquet"
        write_raw_log(raw, path)
        if n > 8:  # values the raw-log writer refuses, as another logger could leave them
            raw = pd.read_parquet(path)
            raw.loc[3, "v"] = np.nan
            raw.loc[5, "max_v"] = np.nan
            raw.to_parquet(path)
        rows.append({"map": f"train-{i % 2:02d}", "run": i, "run_id": rid, "seed": 8, "schedule": "random",
                     "status": status, "fail_cause": "" if status == "end" else "timeout",
                     "duration_s": 0.4 * n, "path_length_m": 1.0, "n_rows": n, "aggressive_pct": 0.0,
                     "shy_pct": 0.0, "good_pct": 100.0, "n_param_changes": 0, "min_person_distance_m": np.nan})
    write_runs_table(pd.DataFrame(rows), root / "runs.csv")
    return root


def test_data_card_against_plain_counts(card_folder, seed3, tmp_path):
    # given discretisers bring their window
    built = build_dataset(card_folder, tmp_path / "out", seed=1, window=9, discretisers=seed3.discretisers,
                          progress=False)
    data, ds, card = built.data, built.discretisers, built.card
    raw = pd.read_parquet(card_folder / "raw" / "train-01-003.parquet")
    online = OnlineObserver(ds).update(raw).reset_index(drop=True)
    pd.testing.assert_frame_equal(online, data[data["run"] == "train-01-003"].reset_index(drop=True))
    # the 1-row run is left out, the 2-row run kept
    assert card["dropped_runs"] == [{"run": "train-00-002", "rows": 1, "reason": "fewer than 2 rows"}]
    assert data["run"].unique().tolist() == ["train-00-000", "train-01-001", "train-01-003", "train-00-004",
                                             "train-01-005"]
    assert card["rows"] == len(data) == 2 + 5 + 14 + 9 + 6 and card["runs"] == 5
    assert card["rows_per_run"] == {"min": 2, "median": 6.0, "max": 14}
    # shorter than the 5-tick window: the 2-row run only
    assert card["window_ticks"] == 5 and card["runs_shorter_than_window"] == 1
    assert card["runs_by_map"] == {"train-00": 2, "train-01": 3}
    assert card["runs_by_status"] == {"end": 3, "fail": 2}
    for name in V.OBSERVED:
        entry = card["variables"][name]
        assert entry["missing"] == int(data[name].isna().sum())
        assert entry["counts"] == {s: int((data[name] == s).sum()) for s in ds[name].states}
    assert card["variables"]["max_v"]["missing"] == 2
    complete = [tuple(r) for r in data[list(V.OBSERVED)].astype(object).itertuples(index=False)
                if not any(pd.isna(x) for x in r)]
    assert card["complete_rows"] == len(complete) < len(data)
    assert card["distinct_observations"] == len(set(complete))
    no_params = [k for k, n in enumerate(V.OBSERVED) if n not in V.PARAMETERS]
    assert card["distinct_without_parameters"] == len({tuple(r[k] for k in no_params) for r in complete})
    space_np = int(np.prod([len(ds[V.OBSERVED[k]].states) for k in no_params]))
    assert card["observation_space_without_parameters"] == space_np
    assert card["coverage_without_parameters"] == pytest.approx(card["distinct_without_parameters"] / space_np)
    assert card["coverage"] == pytest.approx(card["distinct_observations"] / card["observation_space"])
    md = built.paths["datacard_md"].read_text()
    assert "- rows: 36, runs: 5 (rows per run: min 2, median 6, max 14)" in md
    assert "runs shorter than a window: 1; runs left out (< 2 rows): 1" in md
    assert "- runs by map: train-00: 2, train-01: 3" in md
    assert f"| max_v | {V.BY_NAME['max_v'].group} |" in md


def test_online_observer_refuses_rows_that_skip_a_tick(raw_folder, seed3):
    raw = pd.read_parquet(raw_folder / "raw" / "train-00-000.parquet")
    obs = OnlineObserver(seed3.discretisers)
    obs.update(raw.iloc[:5])
    # starting one tick after the next row
    with pytest.raises(DataError, match="reach back"):
        obs.update(raw.iloc[6:9])
    # reaching back, but a row missing after the last one seen
    with pytest.raises(DataError, match=r"step from 1\.6 s to 2\.4 s; expected 0\.4 s ticks"):
        obs.update(pd.concat([raw.iloc[3:5], raw.iloc[6:9]]))
    # the rows seen so far are as they were
    assert len(obs.frame()) == 5
    assert len(obs.update(raw.iloc[4:7])) == 7


def test_training_runs_spread_over_the_maps_and_grow_to_min_rows(tmp_path, monkeypatch):
    import shutil

    import dbnlab.navigation.sim as sim
    from dbnlab.errors import ParameterError
    from dbnlab.features.dataset import simulate_training_runs

    maps = tmp_path / "maps"
    maps.mkdir()
    for name in ("a", "b", "c"):
        (maps / f"{name}.json").write_text("{}")
    out = tmp_path / "sim"
    calls = []

    def fake_many(files, per_map, schedule, seed, n_jobs=1, out=None, progress=True):
        assert not (out / "runs.csv").exists() and not (out / "raw").exists()
        (out / "raw").mkdir(parents=True)
        (out / "runs.csv").write_text("old")
        calls.append(([f.name for f in files], per_map, schedule, seed))
        return pd.DataFrame({"n_rows": [10] * (per_map * len(files))}), None

    monkeypatch.setattr(sim, "simulate_many", fake_many)

    def run(**kw):
        calls.clear()
        shutil.rmtree(out, ignore_errors=True)
        return simulate_training_runs(maps, out, seed=4, progress=False, **kw)

    runs = run(n_runs=7)
    assert calls == [(["a.json", "b.json", "c.json"], 3, "random", 4)] and len(runs) == 9
    run(n_runs=7, max_maps=2)
    assert calls == [(["a.json", "b.json"], 4, "random", 4)]
    # 30 rows from one run a map: enough for 30
    run(n_runs=3, min_rows=30)
    assert [c[1] for c in calls] == [1]
    # short of 90: the runs a map raised by 10 % more than the shortfall, ceil(1.1 * 90 / 30) = 4
    run(n_runs=3, min_rows=90)
    assert [c[1] for c in calls] == [1, 4]
    run(n_runs=3, min_rows=90, max_rounds=1)
    assert [c[1] for c in calls] == [1]
    with pytest.raises(ParameterError, match="n_runs"):
        run(n_runs=0)


def test_online_frame_keeps_the_index_of_a_whole_log_and_codes_are_read_only(raw_folder, seed3):
    raw = pd.read_parquet(raw_folder / "raw" / "train-00-004.parquet")
    raw.index = raw.index + 100
    obs = OnlineObserver(seed3.discretisers)
    assert obs.update(raw.iloc[:6]).index.tolist() == list(range(100, 106))
    # trailing rows only: the rows of the run so far, numbered from 0
    assert obs.update(raw.iloc[4:9]).index.tolist() == list(range(9))
    codes = obs.codes(3)
    assert codes.shape == (6, len(seed3.discretisers)) and not codes.flags.writeable
    with pytest.raises(ValueError):
        codes[0, 0] = 0
    expected = seed3.data[seed3.data["run"] == "train-00-004"].reset_index(drop=True)
    assert obs.frame(3).index.tolist() == list(range(3, 9))
    pd.testing.assert_frame_equal(obs.frame(3).reset_index(drop=True), expected.iloc[3:9].reset_index(drop=True))


def test_data_card_counts_observations_differing_in_one_variable_only(seed3):
    from dbnlab.features.dataset import _card

    ds = seed3.discretisers
    row = seed3.data[list(V.OBSERVED)].dropna().iloc[[0]]
    rows = []
    for name in ("cluttering", "adequacy", "linearity"):
        other = row.copy()
        states = list(ds[name].states)
        other[name] = pd.Categorical([states[(states.index(row[name].iloc[0]) + 1) % len(states)]],
                                     dtype=row[name].dtype)
        rows.append(other)
    data = pd.concat([row, *rows], ignore_index=True)
    data.insert(0, "run", ["r1", "r1", "r2", "r2"])
    runs = pd.DataFrame({"run_id": ["r1", "r2"], "map": ["m", "m"], "status": ["end", "fail"]})
    card = _card(data, ds, runs, [], seed=0, source="x", fitted=False)
    assert card["distinct_observations"] == 4
    # without the parameters, the changed linearity is the first row again
    assert card["distinct_without_parameters"] == 3
    assert card["rows_per_run"] == {"min": 2, "median": 2.0, "max": 2}


@pytest.mark.parametrize("damage", [b"", b"PAR1 not really"])
def test_read_dataset_names_a_dataset_file_it_cannot_read(seed3, tmp_path, damage):
    import shutil

    folder = shutil.copytree(seed3.paths["dataset"].parent, tmp_path / "d")
    (folder / "navigation.parquet").write_bytes(damage)
    with pytest.raises(DataError, match=r"d/navigation\.parquet: not a readable parquet file"):
        read_dataset(folder)


def test_read_raw_dir_refuses_a_log_holding_another_run(raw_folder, tmp_path):
    import shutil

    from dbnlab.rawlog import read_raw_dir, read_runs_table

    folder = shutil.copytree(raw_folder, tmp_path / "raw")
    rid = str(read_runs_table(folder / "runs.csv")["run_id"].iloc[1])
    f = folder / "raw" / f"{rid}.parquet"
    pd.read_parquet(f).assign(run_id="other").to_parquet(f)
    with pytest.raises(DataError, match=rf"{rid}\.parquet: column 'run_id' holds \['other'\], expected '{rid}'"):
        read_raw_dir(folder)
