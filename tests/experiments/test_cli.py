"""`dbnlab learn` on a small dataset folder."""

from __future__ import annotations

import numpy as np

from dbnlab import cli
from dbnlab.experiments import learning as L
from dbnlab.features.structure import navigation_model
from dbnlab.model.dbn import DBN


def test_learn_command_writes_a_loadable_model(tmp_path, capsys):
    truth = navigation_model("cause", n_env=2, n_state=3, rng=np.random.default_rng(0))
    data = truth.sample(np.full(6, 25), rng=np.random.default_rng(1))
    (tmp_path / "processed").mkdir()
    data.to_parquet(tmp_path / "processed" / "navigation.parquet")
    out = tmp_path / "models" / "navigation.dbn"
    code = cli.main(["learn", "--data", str(tmp_path), "--out", str(out), "--max-iter", "2",
                     "--seed", "3"])
    assert code == 0
    model = DBN.load(out)
    assert set(model.observed) == set(truth.observed) and len(model.hidden) == 2
    assert model.metadata["variant"] == L.DEFAULT_VARIANT
    assert model.cardinality("hidden_state") == L.DEFAULT_N_STATE
    assert model.metadata["learning"]["method"] == "exact"
    assert model.metadata["learning"]["n_rows"] == len(data)
    assert model.confidence_counts_ is not None
    assert "wrote" in capsys.readouterr().out


def test_learn_command_reports_a_missing_dataset(tmp_path, capsys):
    code = cli.main(["learn", "--data", str(tmp_path), "--out", str(tmp_path / "m.dbn"),
                     "--seed", "0"])
    assert code == 2
    assert "navigation.parquet" in capsys.readouterr().err
