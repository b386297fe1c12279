"""Profiles of hidden states and zones from the raw logs."""

from __future__ import annotations

import numpy as np
import pandas as pd

from dbnlab.experiments.explain import hidden_state_profiles, plot_viterbi_timeline, zones_for


def test_profile_finds_the_value_a_state_makes_likely(template, sticky_data):
    data = sticky_data.copy()
    h = np.where(data["x"] == "q2", "1", np.where(data["y"] == "q0", "0", "2"))
    path = pd.DataFrame({"h": h}, index=data.index)
    zones = pd.Series(np.where(h == "1", "corridor", "room"), index=data.index)
    prof = hidden_state_profiles(template, data, path, zones=zones)
    assert prof["state"].tolist() == ["0", "1", "2"]
    assert prof["steps"].sum() == len(data)
    assert abs(prof["share_pct"].sum() - 100) < 1e-9
    one = prof.loc[prof["state"] == "1"].iloc[0]
    assert one["likely"].startswith("x=q2 100%")
    assert one["zone_corridor_pct"] == 100.0 and one["zones"] == "corridor 100%"
    assert "y=q0" in prof.loc[prof["state"] == "0", "likely"].iloc[0]


def test_zones_align_on_run_and_time(tmp_path):
    raw = tmp_path / "raw"
    raw.mkdir()
    for run, zone in (("a", "room"), ("b", "crowd")):
        pd.DataFrame({"t": np.arange(5) * 0.4, "truth_zone": [zone] * 4 + ["door"]}).to_parquet(
            raw / f"{run}.parquet")
    data = pd.DataFrame({"run": ["a", "a", "b", "b", "c"], "t": [0.8, 1.6, 0.0, 2.0, 0.0]})
    z = zones_for(data, tmp_path)
    assert z.iloc[:3].tolist() == ["room", "door", "crowd"]
    assert pd.isna(z.iloc[3]) and pd.isna(z.iloc[4])


def test_timeline_figure(template, sticky_data):
    import matplotlib

    matplotlib.use("Agg")
    run = sticky_data.loc[sticky_data["run"] == "run000"]
    path = pd.DataFrame({"h": np.where(run["x"] == "q0", "0", "2")}, index=run.index)
    fig = plot_viterbi_timeline(template, run, path, zones=pd.Series(["room"] * len(run)),
                                variables=("x", "z"))
    assert len(fig.axes) == 4


def test_viterbi_path_goes_into_the_runs_recording(template, tmp_path):
    from rerun.chunk import RrdReader

    from dbnlab.experiments.explain import record_viterbi
    from dbnlab.navigation.generator import generate_map_set
    from dbnlab.navigation.sim import simulate_many

    generate_map_set(tmp_path / "maps", 1, seed=2, prefix="t1")
    runs, _ = simulate_many(tmp_path / "maps", 1, "random", seed=3, out=tmp_path / "sim",
                            progress=False)
    run_id = runs["run_id"].iloc[0]
    log = pd.read_parquet(tmp_path / "sim" / "raw" / f"{run_id}.parquet")
    n = len(log)
    run_data = pd.DataFrame({"run": run_id, "t": log["t"].to_numpy()})
    path = pd.DataFrame({"h": np.array(["0", "1", "2"])[np.arange(n) * 3 // n]})
    out = record_viterbi(template, run_data, path, run=run_id, raw_dir=tmp_path / "sim",
                         reports_dir=tmp_path / "reports", maps_dir=tmp_path / "maps")
    assert out == tmp_path / "reports" / "runs" / f"{run_id}-viterbi.rrd" and out.is_file()
    entities = {str(ch.entity_path) for ch in RrdReader(out).store().stream()}
    assert "/extra/viterbi/h" in entities and "/extra/viterbi/h/state" in entities
    assert record_viterbi(template, run_data, path, run="nope", raw_dir=tmp_path / "sim",
                          reports_dir=tmp_path / "reports", maps_dir=tmp_path / "maps") is None
