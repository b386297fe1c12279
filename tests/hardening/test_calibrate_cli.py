"""`dbnlab learn --calibrate`: the failure hazard recalibrated on held-parameter navigations."""

from __future__ import annotations

import numpy as np

from dbnlab.learning.hazard import HazardCorrection
from dbnlab.model.dbn import DBN

from .cliutil import error_line, run_cli


def test_learn_with_calibrate_corrects_only_the_status_table(base, tmp_path):
    out = tmp_path / "cal.dbn"
    code, stdout, err = run_cli(["learn", "--data", base["data"], "--out", out, "--max-iter", "2", "--seed", "0",
                                 "--calibrate", base["maps"], "--calibrate-runs", "3", "--n-jobs", "1"])
    assert code == 0, err
    assert "recalibrated on 3 navigations" in stdout
    plain, cal = DBN.load(base["model"]), DBN.load(out)
    corr = HazardCorrection.from_json(cal.metadata["hazard_correction"])
    assert corr.n_runs == 3 and corr.n_rows > 0
    for name in plain.names:
        if name != "mission_status":
            np.testing.assert_array_equal(cal.transition[name], plain.transition[name], err_msg=name)
    assert not np.array_equal(cal.transition["mission_status"], plain.transition["mission_status"])
    np.testing.assert_allclose(cal.transition["mission_status"].sum(axis=-1), 1.0)


def test_learn_with_calibrate_refuses_a_missing_map_folder(base, tmp_path):
    out = tmp_path / "cal.dbn"
    code, _, err = run_cli(["learn", "--data", base["data"], "--out", out, "--max-iter", "2", "--seed", "0",
                            "--calibrate", tmp_path / "nowhere", "--n-jobs", "1"])
    assert code == 2
    assert "nowhere" in error_line(err)
    assert not out.exists()


def test_calibrate_hazard_checks_on_more_held_runs(base):
    import json

    from dbnlab.experiments.learning import calibrate_hazard

    model = DBN.load(base["model"])
    disc = json.loads((base["data"] / "discretisers.json").read_text())
    corrected, corr, check = calibrate_hazard(model, base["maps"], disc, runs=3, check_runs=3, seed=5)
    assert corr.n_runs == 3 and "hazard_correction" in corrected.metadata
    assert check["runs"].sum() == 3
    assert list(check.columns) == ["held_max_v", "runs", "failures", "forecast_em", "forecast_corrected",
                                   "fail_ll_per_step_em", "fail_ll_per_step_corrected"]
    assert (check[["forecast_em", "forecast_corrected"]] >= 0).all().all()
