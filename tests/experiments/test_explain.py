"""Profiles of hidden states and zones from the raw logs."""

from __future__ import annotations

import numpy as np
import pandas as pd
import pytest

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


def _profile_case() -> tuple[pd.DataFrame, pd.DataFrame, pd.Series]:
    """16 steps, the first 8 in state 0 and the last 8 in state 1 (none in state 2); shares and
    lifts are exact binary fractions."""
    data = pd.DataFrame({
        "run": ["r0"] * 16,
        "p1": ["hi"] * 8 + ["lo"] * 8,
        "p2": ["a"] * 6 + ["b"] * 2 + ["a"] * 2 + ["b"] * 2 + ["c"] * 4,
        "x": ["q0"] * 10 + ["q1"] * 6,
        "y": ["q0"] * 5 + ["q1"] * 3 + ["q0"] * 3 + ["q1"] * 5,
        "z": ["s3"] * 2 + ["s0"] * 13 + ["s2"],
    })
    path = pd.DataFrame({"h": ["0"] * 8 + ["1"] * 8})
    zones = pd.Series(["room"] * 4 + [""] * 2 + [None] * 2 + ["door"] * 6 + ["room"] * 2)
    return data, path, zones


def test_profile_keeps_values_at_the_share_and_lift_thresholds(template):
    data, path, zones = _profile_case()
    prof = hidden_state_profiles(template, data, path, zones=zones)
    # state 0: z=s3 at 2/8 (overall 2/16), x=q0 at 8/8 (10/16), y=q0 at 5/8 (8/16: lift 1.25)
    # state 1: x=q1 at 6/8 (6/16), y=q1 at 5/8 (8/16); z=s2 at 1/8 is under the share threshold
    assert prof["likely"].tolist() == ["z=s3 25% x2.0; x=q0 100% x1.6; y=q0 62% x1.2",
                                       "x=q1 75% x2.0; y=q1 62% x1.2", ""]
    assert prof["steps"].tolist() == [8, 8, 0] and prof["share_pct"].tolist() == [50.0, 50.0, 0.0]
    assert prof["zones"].tolist() == ["room 100%", "door 75%, room 25%", ""]
    assert sorted(c for c in prof.columns if c.startswith("zone_")) == ["zone_door_pct", "zone_room_pct"]
    assert prof["zone_door_pct"].tolist() == [0.0, 75.0, 0.0]
    strict = hidden_state_profiles(template, data, path, min_share=0.25, min_lift=1.3)
    assert strict["likely"].tolist()[:2] == ["z=s3 25% x2.0; x=q0 100% x1.6", "x=q1 75% x2.0"]


def test_profile_of_chosen_variables_keeps_the_top_lifts_first(template):
    data, path, _ = _profile_case()
    prof = hidden_state_profiles(template, data, path, variables=("p1", "p2", "x", "y", "z"))
    assert prof["likely"].tolist()[:2] == [
        "p1=hi 100% x2.0; z=s3 25% x2.0; x=q0 100% x1.6; p2=a 75% x1.5",
        "p1=lo 100% x2.0; p2=c 50% x2.0; x=q1 75% x2.0; y=q1 62% x1.2",
    ]
    two = hidden_state_profiles(template, data, path, variables=("p1", "p2", "x", "y", "z"), top=2)
    assert two["likely"].iloc[0] == "p1=hi 100% x2.0; z=s3 25% x2.0"


def test_zones_align_despite_time_noise_under_a_millisecond(tmp_path):
    t = np.arange(40) * 0.1
    pd.DataFrame({"t": t, "truth_zone": [f"z{k}" for k in range(40)]}).to_parquet(tmp_path / "a.parquet")
    data = pd.DataFrame({"run": "a", "t": t + np.where(np.arange(40) % 2, 1e-7, -1e-7)})
    assert zones_for(data, tmp_path).tolist() == [f"z{k}" for k in range(40)]


def test_viterbi_timelines_give_the_state_at_every_step_and_its_name_at_every_change(template):
    from dbnlab.experiments.explain import viterbi_timelines

    path = pd.DataFrame({"h": ["2", "2", "0", "0", "0", "1"]})
    run = pd.DataFrame({"t": [0.0, 0.4, 0.8, 1.2, 1.6, 2.0]})
    out = viterbi_timelines(template, path, run)
    assert out["viterbi/h"].tolist() == [2.0, 2.0, 0.0, 0.0, 0.0, 1.0]
    assert out["viterbi/h"].index.tolist() == run["t"].tolist()
    assert out["viterbi/h/state"].to_dict() == {0.0: "h -> 2", 0.8: "h -> 0", 2.0: "h -> 1"}
    bare = viterbi_timelines(template, path, run.drop(columns="t"))
    assert bare["viterbi/h/state"].index.tolist() == pytest.approx([0.0, 0.8, 2.0])


def test_explain_scores_by_plain_loops_with_missing_values(template, sticky_data):
    from dbnlab.experiments.explain import explain, prediction_timelines

    model = template.copy().randomize(rng=np.random.default_rng(0))
    data = sticky_data.copy()
    data["t"] = data.groupby("run").cumcount() * 0.4
    rng = np.random.default_rng(1)
    for v in ("x", "z"):
        data.loc[rng.random(len(data)) < 0.2, v] = None
    data["y"] = None
    ex = explain(model, data)
    assert ex.steps["t"].tolist() == data["t"].tolist()
    dist = model.predict_next(data[["run", *model.observed]])
    runs = data["run"].tolist()
    summary = ex.summary.set_index("variable")
    for v in ("x", "y", "z"):
        values = data[v].tolist()
        guess = np.asarray(model.states(v), dtype=object)[dist[v].argmax(axis=1)]
        scored = [i for i in range(len(data)) if i and runs[i] == runs[i - 1] and pd.notna(values[i])]
        hit = ex.steps[f"hit_{v}"]
        assert hit.notna().sum() == len(scored) and hit.iloc[scored].notna().all()
        assert [int(hit.iloc[i]) for i in scored] == [int(guess[i] == values[i]) for i in scored]
        assert summary.loc[v, "scored"] == len(scored)
        if scored:
            dbn = 100 * np.mean([guess[i] == values[i] for i in scored])
            same = 100 * np.mean([values[i - 1] == values[i] for i in scored])
            assert summary.loc[v, "dbn_pct"] == pytest.approx(dbn)
            assert summary.loc[v, "same_as_before_pct"] == pytest.approx(same)
    assert np.isnan(summary.loc["y", "dbn_pct"])
    # plain float columns, so the tables written from them round and format as numbers
    assert {str(summary[c].dtype) for c in ("dbn_pct", "same_as_before_pct", "improvement")} == {"float64"}
    assert summary.loc["mean", "scored"] == summary.loc[["x", "y", "z"], "scored"].sum()
    assert summary.loc["mean", "dbn_pct"] == pytest.approx(summary.loc[["x", "z"], "dbn_pct"].mean())
    assert summary.loc["mean", "improvement"] == pytest.approx(
        summary.loc[["x", "z"], "dbn_pct"].mean() - summary.loc[["x", "z"], "same_as_before_pct"].mean())
    lines = prediction_timelines(ex, "run003")
    rows = ex.steps.loc[ex.steps["run"] == "run003"]
    known = rows["hit_x"].notna()
    assert set(lines) == {"predict/hit/x", "predict/hit/y", "predict/hit/z"}
    assert lines["predict/hit/x"].index.tolist() == rows.loc[known, "t"].tolist()
    assert lines["predict/hit/x"].tolist() == rows.loc[known, "hit_x"].astype(float).tolist()
    assert lines["predict/hit/y"].empty


def test_a_state_of_one_step_is_profiled(template, sticky_data):
    h = np.where(np.arange(len(sticky_data)) == 5, "2", "0")
    prof = hidden_state_profiles(template, sticky_data, pd.DataFrame({"h": h}))
    one = prof.loc[prof["state"] == "2"].iloc[0]
    assert one["steps"] == 1
    values = sorted(s.split(" ")[0] for s in one["likely"].split("; "))
    assert values == [f"{v}={sticky_data[v].iloc[5]}" for v in ("x", "y", "z")]


def test_explain_steps_carry_the_models_own_inference(template, sticky_data):
    from dbnlab.experiments.explain import explain

    model = template.copy().randomize(rng=np.random.default_rng(5))
    ex = explain(model, sticky_data)
    frame = sticky_data[["run", *model.observed]]
    assert (ex.steps["viterbi_h"].to_numpy() == model.viterbi(frame)["h"].to_numpy()).all()
    marg = model.smooth(frame)["h"]
    assert ex.steps["smoothed_h"].tolist() == [model.states("h")[k] for k in marg.argmax(axis=1)]
    np.testing.assert_allclose(ex.steps["smoothed_h_p"], marg.max(axis=1))
    dist = model.predict_next(frame)
    for v in ("x", "y", "z"):
        np.testing.assert_allclose(ex.steps[f"predicted_{v}_p"], dist[v].max(axis=1))
    assert ex.log_likelihood == pytest.approx(model.log_likelihood(frame))
    assert ex.log_likelihood_per_step == pytest.approx(ex.log_likelihood / len(sticky_data))


def test_profiles_and_zones_refuse_misaligned_input(template, sticky_data, tmp_path):
    from dbnlab.errors import DataError

    path = pd.DataFrame({"h": ["0"] * (len(sticky_data) - 1)})
    with pytest.raises(DataError, match="Viterbi path has"):
        hidden_state_profiles(template, sticky_data, path)
    with pytest.raises(DataError, match="'t' column"):
        zones_for(sticky_data, tmp_path)
