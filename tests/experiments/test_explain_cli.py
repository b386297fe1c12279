"""`dbnlab explain`: a learned model explains and predicts raw logs it has never seen.

The whole command-line path on a generated map: simulate -> dataset -> learn -> explain. The
explanation is checked against the model's own inference on the dataset's rows (the batch
feature path), and its scores against counts made here from its own columns.
"""

from __future__ import annotations

import re

import numpy as np
import pandas as pd
import pytest

from dbnlab import cli
from dbnlab.experiments.crossval import target_variables
from dbnlab.model.dbn import DBN


def _steps(out):
    """steps.csv with the state names as written (strings) and the numbers as numbers."""
    steps = pd.read_csv(out / "steps.csv", dtype=str)
    for c in steps.columns:
        if c == "t" or c == "p_fail" or c.endswith("_p") or c.startswith("hit_"):
            steps[c] = steps[c].astype(float)
    return steps


@pytest.fixture(scope="module")
def pipeline(tmp_path_factory):
    """``(root, model)``: a map, 4 training runs, their dataset and a model learned on them,
    and 2 more runs (another seed) for the model to explain."""
    from dbnlab.navigation.generator import generate_map, write_map

    root = tmp_path_factory.mktemp("explain")
    maps = root / "maps"
    write_map(generate_map(rng=np.random.default_rng(5), name="explain-map"), maps / "explain-map.json")
    for args in (
        ["simulate", "--maps", str(maps), "--runs", "4", "--seed", "1", "--out", str(root / "train"),
         "--n-jobs", "1"],
        ["dataset", "--raw", str(root / "train"), "--out", str(root / "processed"), "--seed", "0"],
        ["learn", "--data", str(root), "--out", str(root / "model.dbn"), "--max-iter", "3", "--seed", "2"],
        ["simulate", "--maps", str(maps), "--runs", "2", "--seed", "9", "--out", str(root / "new"),
         "--n-jobs", "1"],
    ):
        assert cli.main(args) == 0, args
    return root, DBN.load(root / "model.dbn")


def test_explain_matches_the_model_on_the_dataset_rows(pipeline, capsys):
    root, model = pipeline
    out = root / "out"
    code = cli.main(["explain", "--model", str(root / "model.dbn"), "--logs", str(root / "train"),
                     "--out", str(out), "--maps", str(root / "maps"), "--plots", "1"])
    assert code == 0
    assert "explained 4 run(s)" in capsys.readouterr().out
    steps = _steps(out)
    data = pd.read_parquet(root / "processed" / "navigation.parquet")
    assert len(steps) == len(data)
    # the online feature path gives the dataset's rows
    for v in model.observed:
        assert (steps[v].astype(str).to_numpy() == data[v].astype(str).to_numpy()).all(), v
    frame = data[["run", *model.observed]]
    path = model.viterbi(frame)
    for h in model.hidden:
        assert (steps[f"viterbi_{h}"].astype(str).to_numpy() == path[h].astype(str).to_numpy()).all()
        np.testing.assert_allclose(steps[f"smoothed_{h}_p"], model.smooth(frame)[h].max(axis=1), rtol=1e-5)
    dist = model.predict_next(frame)
    for v in target_variables(model):
        np.testing.assert_allclose(steps[f"predicted_{v}_p"], dist[v].max(axis=1), rtol=1e-5)
    fail = model.states("mission_status").index("fail")
    np.testing.assert_allclose(steps["p_fail"], dist["mission_status"][:, fail], rtol=1e-5, atol=1e-12)
    assert (out / "figures" / f"{steps['run'].iloc[0]}.png").is_file()
    assert len(list((out / "figures").glob("*.png"))) == 1
    recordings = sorted((out / "recordings").glob("*.rrd"))
    assert len(recordings) == 4 and all(p.stat().st_size > 1000 for p in recordings)
    profiles = pd.read_csv(out / "hidden_states.csv")
    assert set(profiles["hidden"]) == set(model.hidden) and profiles["steps"].sum() == 2 * len(steps)
    # k-means states are shown with the interval they stand for, from the model's discretisers
    likely = " ".join(profiles["likely"].fillna(""))
    assert re.search(r"=q\d \((< |>= |-?[\d.]+ to )", likely)
    assert not re.search(r"=q\d \d", likely)


def test_scores_agree_with_the_steps_and_with_same_as_before(pipeline):
    root, model = pipeline
    out = root / "out-new"
    assert cli.main(["explain", "--model", str(root / "model.dbn"), "--logs", str(root / "new"),
                     "--out", str(out), "--plots", "0"]) == 0
    steps = _steps(out)
    summary = pd.read_csv(out / "summary.csv").set_index("variable")
    first = steps["run"] != steps["run"].shift(1)
    for v in target_variables(model):
        hit = steps[f"hit_{v}"]
        assert hit[first].isna().all() and hit[~first].notna().all()
        right = (steps[f"predicted_{v}"].astype(str) == steps[v].astype(str))[~first]
        assert (hit[~first].astype(int) == right.astype(int)).all()
        assert summary.loc[v, "dbn_pct"] == pytest.approx(100 * right.mean(), abs=0.006)
        same = (steps[v].astype(str) == steps[v].astype(str).shift(1))[~first]
        assert summary.loc[v, "same_as_before_pct"] == pytest.approx(100 * same.mean(), abs=0.006)
        assert summary.loc[v, "scored"] == (~first).sum()
    assert not (out / "figures").exists() and not (out / "recordings").exists()


def test_one_log_file_and_bad_input(pipeline, tmp_path, capsys):
    root, model = pipeline
    log = next((root / "new" / "raw").glob("*.parquet"))
    assert cli.main(["explain", "--model", str(root / "model.dbn"), "--logs", str(log),
                     "--out", str(tmp_path / "one"), "--plots", "0",
                     "--maps", str(root / "maps" / "explain-map.json")]) == 0
    assert len(pd.read_csv(tmp_path / "one" / "steps.csv")) == len(pd.read_parquet(log))
    assert [p.name for p in (tmp_path / "one" / "recordings").iterdir()] == [f"{log.stem}.rrd"]
    # a robot's own log has no ground truth: explained, not recorded
    robot = pd.read_parquet(log)
    robot = robot.drop(columns=[c for c in robot.columns if c.startswith("truth_")])
    robot.to_parquet(tmp_path / "robot.parquet")
    capsys.readouterr()
    assert cli.main(["explain", "--model", str(root / "model.dbn"), "--logs", str(tmp_path / "robot.parquet"),
                     "--out", str(tmp_path / "robot"), "--maps", str(root / "maps")]) == 0
    assert "no truth_* columns" in capsys.readouterr().out
    assert (tmp_path / "robot" / "figures").is_dir() and not (tmp_path / "robot" / "recordings").exists()
    assert "zones" not in pd.read_csv(tmp_path / "robot" / "hidden_states.csv").columns
    # a model without discretisers cannot read raw logs
    bare = model.copy()
    bare.metadata.pop("discretisers")
    bare.save(tmp_path / "bare.dbn")
    assert cli.main(["explain", "--model", str(tmp_path / "bare.dbn"), "--logs", str(log),
                     "--out", str(tmp_path / "o1")]) == 2
    assert "no discretisers" in capsys.readouterr().err
    assert not (tmp_path / "o1").exists()
    assert cli.main(["explain", "--model", str(root / "model.dbn"), "--logs", str(tmp_path / "nothing"),
                     "--out", str(tmp_path / "o2")]) == 2
    assert "no such raw log" in capsys.readouterr().err
    twice = tmp_path / "twice"
    twice.mkdir()
    for name in ("a.parquet", "b.parquet"):
        (twice / name).write_bytes(log.read_bytes())
    assert cli.main(["explain", "--model", str(root / "model.dbn"), "--logs", str(twice),
                     "--out", str(tmp_path / "o4")]) == 2
    assert "share the run_id" in capsys.readouterr().err and not (tmp_path / "o4").exists()
    # a folder's hidden files (a macOS copy's ._a.parquet) are not logs; any case of the suffix is
    (twice / "b.parquet").unlink()
    (twice / "a.parquet").rename(twice / "A.PARQUET")
    (twice / "._A.PARQUET").write_bytes(b"\x00\x05\x16\x07 not parquet")
    assert cli.main(["explain", "--model", str(root / "model.dbn"), "--logs", str(twice),
                     "--out", str(tmp_path / "o5"), "--plots", "0"]) == 0, capsys.readouterr().err
    assert len(pd.read_csv(tmp_path / "o5" / "steps.csv")) == len(pd.read_parquet(log))
    # a log with a column missing: the error names it, and nothing is written
    broken = pd.read_parquet(log).drop(columns=["v"])
    broken.to_parquet(tmp_path / "broken.parquet")
    assert cli.main(["explain", "--model", str(root / "model.dbn"), "--logs", str(tmp_path / "broken.parquet"),
                     "--out", str(tmp_path / "o3")]) == 2
    err = capsys.readouterr().err
    assert "broken.parquet" in err and "'v'" in err
    assert not (tmp_path / "o3").exists()
