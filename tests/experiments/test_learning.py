"""Learning helpers: EM traces, structure comparison, the saved model."""

from __future__ import annotations

import numpy as np
import pandas as pd
import pytest

from dbnlab.errors import DataError, ParameterError
from dbnlab.experiments import learning as L
from dbnlab.model.dbn import DBN


def test_split_runs_is_deterministic_and_disjoint():
    runs = [f"r{i}" for i in range(10)]
    a_train, a_test = L.split_runs(runs, 0.3, seed=4)
    b_train, b_test = L.split_runs(runs, 0.3, seed=4)
    assert list(a_test) == list(b_test) and len(a_test) == 3
    assert not set(a_train) & set(a_test) and set(a_train) | set(a_test) == set(runs)
    with pytest.raises(ParameterError):
        L.split_runs(runs, 1.5, seed=0)


def test_trace_and_compare_em(template, sticky_data):
    train, heldout = L.heldout_split(sticky_data, 0.25, seed=0)
    history, summary, models = L.compare_em(template, train, heldout, seed=3, methods=("exact",),
                                            max_iter=5)
    assert summary["method"].tolist() == ["exact"]
    row = summary.iloc[0]
    assert 1 <= row["n_iter"] <= 5 and row["seconds_per_iter"] > 0
    ll = history["log_likelihood"].to_numpy()
    assert len(ll) >= 1 and np.all(np.isfinite(ll))
    assert row["heldout_ll_per_step"] < 0 and 0 <= row["heldout_accuracy_pct"] <= 100


def test_compare_em_in_parallel_gives_the_same_fits(template, sticky_data):
    """Exact and particle EM run side by side in worker processes: the same histories, models
    and scores as one after the other (every method has its own seed)."""
    train, heldout = L.heldout_split(sticky_data, 0.25, seed=0)
    kw = dict(seed=5, max_iter={"exact": 4, "particle": 2}, n_particles=50)
    h1, s1, m1 = L.compare_em(template, train, heldout, n_jobs=1, **kw)
    h2, s2, m2 = L.compare_em(template, train, heldout, n_jobs=2, **kw)
    pd.testing.assert_frame_equal(h1, h2)
    scores = ["method", "n_iter", "train_ll_per_step", "heldout_ll_per_step", "heldout_accuracy_pct"]
    pd.testing.assert_frame_equal(s1[scores], s2[scores])
    assert list(m1) == list(m2) == ["exact", "particle"]
    for method in m1:
        for v in m1[method].transition:
            np.testing.assert_array_equal(m1[method].transition[v], m2[method].transition[v])
    assert s1.set_index("method")["n_iter"].to_dict() == {"exact": 4, "particle": 2}  # own budgets


def test_choose_structure_prefers_heldout_likelihood(template, sticky_data):
    train, heldout = L.heldout_split(sticky_data, 0.25, seed=0)
    small = template.copy()
    small.metadata.update(variant="tiny", n_env=3, n_state=0)
    comparison = L.compare_structures({"tiny": small}, train, heldout, seed=0, max_iter=3)
    assert comparison["candidate"].tolist() == ["tiny"]
    assert L.choose_structure(comparison)["candidate"] == "tiny"
    better = comparison.iloc[[0]].assign(candidate="better",
                                         heldout_ll_per_step=comparison["heldout_ll_per_step"] + 1)
    two = pd.concat([comparison, better], ignore_index=True)
    assert L.choose_structure(two)["candidate"] == "better"
    assert "heldout_status_ll_per_step" in comparison
    # near-ties (within tie_nats) go to the better mission-status prediction
    rows = pd.DataFrame({
        "candidate": ["a", "b", "c"], "heldout_ll_per_step": [-11.60, -11.64, -11.70],
        "heldout_status_ll_per_step": [-0.05, -0.03, -0.01], "heldout_accuracy_pct": [87.0] * 3,
        "n_parameters": [10, 20, 30],
    })
    assert L.choose_structure(rows)["candidate"] == "b"
    assert L.choose_structure(rows, tie_nats=0.0)["candidate"] == "a"
    assert L.choose_structure(rows, tie_nats=0.2)["candidate"] == "c"
    assert L.choose_structure(rows.drop(columns="heldout_status_ll_per_step"))["candidate"] == "a"
    with pytest.raises(ParameterError, match="tie_nats"):
        L.choose_structure(rows, tie_nats=-1)


def test_status_score_is_the_mean_log_probability_of_the_actual_status(template, sticky_data):
    model, _ = L.learn_navigation(template, sticky_data, seed=1, max_iter=3)
    acc, ll = L.one_step_scores(model, sticky_data, decision_variable="z")
    assert acc == pytest.approx(L.one_step_accuracy(model, sticky_data))
    frame = L.observed_frame(model, sticky_data)
    dist = model.predict_next(frame)["z"]
    codes = frame["z"].map({s: i for i, s in enumerate(model.states("z"))}).to_numpy()
    later = (frame["run"] == frame["run"].shift()).to_numpy()
    want = np.log(dist[np.flatnonzero(later), codes[later]]).mean()
    assert ll == pytest.approx(want)
    assert np.isnan(L.one_step_scores(model, sticky_data, decision_variable="absent")[1])


def test_saved_model_loads_and_reproduces_predictions(template, sticky_data, tmp_path):
    discretisers = {"v": {"kind": "kmeans", "edges": [0.1, 0.4]}}
    model, info = L.learn_navigation(template, sticky_data, seed=1, max_iter=4,
                                     discretisers=discretisers)
    path = L.save_navigation_model(model, tmp_path / "models" / "navigation.dbn")
    assert path.is_file() and not list(path.parent.glob(".*tmp*"))
    back = DBN.load(path)
    assert back.metadata["discretisers"] == discretisers
    assert back.metadata["learning"]["n_iter"] == info["n_iter"]
    assert back.confidence_counts_ is not None
    for n in template.names:
        np.testing.assert_array_equal(back.confidence_counts_[n], model.confidence_counts_[n])
    frame = L.observed_frame(model, sticky_data)
    a, b = model.predict_next(frame), back.predict_next(frame)
    for v in model.observed:
        np.testing.assert_array_equal(a[v], b[v])
    assert back.viterbi(frame).equals(model.viterbi(frame))


def test_dataset_paths(tmp_path, sticky_data):
    with pytest.raises(DataError, match="navigation.parquet"):
        L.dataset_paths(tmp_path)
    proc = tmp_path / "processed"
    proc.mkdir()
    sticky_data.to_parquet(proc / "navigation.parquet")
    (proc / "discretisers.json").write_text('{"a": 1}')
    data, disc = L.load_dataset(tmp_path)
    assert len(data) == len(sticky_data) and disc == {"a": 1}


def test_iteration_counts_from_a_history():
    history = [-100.0, -60.0, -52.0, -50.5, -50.01, -50.0]
    assert L.iterations_to_fraction(history, 0.99) == 3
    assert L.iterations_to_fraction(history, 0.999) == 4
    assert L.iterations_to_fraction(history, 0.5) == 1
    assert L.iterations_to_tolerance(history, n_rows=10, tol=0.2) == 3
    assert L.iterations_to_tolerance(history, n_rows=10, tol=1e-6) is None


def test_direct_hazard_learns_a_pooled_status_hazard_and_round_trips(make_sticky, tmp_path):
    from dbnlab.features import structure as S
    from dbnlab.inference import exact
    from dbnlab.learning.pooled import POOLED_KEY, fit_pooled

    template = S.navigation_model("direct-hazard", n_env=2, n_state=3, rng=np.random.default_rng(0))
    assert template.metadata[POOLED_KEY] == ["mission_status"]
    data = make_sticky(template, 8, (20, 30), rng=np.random.default_rng(1))
    model, _ = L.learn_navigation(template, data, seed=2, max_iter=3)
    # the status CPD is the logistic fit to its counts (its family is fully observed)
    lay = exact.layout(model, L.observed_frame(model, data), min_length=2)
    counts = exact.expected_counts(lay, model).transition["mission_status"]
    from dbnlab.learning.em import backoff_weights

    c = L.DEFAULT_PSEUDO_COUNT
    prior = (backoff_weights(model, lay.enc, c)["mission_status"] if L.DEFAULT_PRIOR == "backoff" else c)
    np.testing.assert_allclose(model.transition["mission_status"],
                               fit_pooled(model, "mission_status", counts, prior), atol=1e-10)
    # its confidence counts are the parents' value counts, not the sparse configuration counts
    conf = model.confidence_counts_["mission_status"].sum(-1)
    assert (conf > 0).mean() > (counts.sum(-1) > 0).mean()
    path = L.save_navigation_model(model, tmp_path / "navigation.dbn")
    back = DBN.load(path)
    frame = L.observed_frame(model, data)
    a, b = model.predict_next(frame), back.predict_next(frame)
    for v in model.observed:
        np.testing.assert_array_equal(a[v], b[v])


def test_failure_scores_count_and_forecast_the_failures(make_sticky):
    from dbnlab.features import structure as S

    template = S.navigation_model("direct-sparse", n_env=2, n_state=3, rng=np.random.default_rng(0))
    data = make_sticky(template, 6, (15, 25), rng=np.random.default_rng(1))
    model, _ = L.learn_navigation(template, data, seed=2, max_iter=2)
    ll, expected, observed = L.failure_scores(model, data)
    frame = L.observed_frame(model, data)
    later = (frame["run"] == frame["run"].shift()).to_numpy()
    assert observed == int((frame["mission_status"].astype(str).to_numpy()[later] == "fail").sum())
    p = model.predict_next(frame)["mission_status"][later, model.states("mission_status").index("fail")]
    assert expected == pytest.approx(p.sum())
    y = frame["mission_status"].astype(str).to_numpy()[later] == "fail"
    assert ll == pytest.approx(np.mean(np.where(y, np.log(p), np.log1p(-p))))


def test_near_ties_prefer_the_validation_failure_score():
    rows = pd.DataFrame({
        "candidate": ["a", "b", "c"], "heldout_ll_per_step": [-11.60, -11.62, -11.64],
        "heldout_status_ll_per_step": [-0.05, -0.03, -0.04],
        "validation_fail_ll_per_step": [-0.06, -0.07, -0.04], "heldout_accuracy_pct": [87.0] * 3,
        "n_parameters": [10, 20, 30],
    })
    assert L.choose_structure(rows)["candidate"] == "c"
    assert L.choose_structure(rows.assign(validation_fail_ll_per_step=np.nan))["candidate"] == "b"


def test_policy_validation_gives_dataset_rows_of_hand_tuned_runs(tmp_path):
    from dbnlab.features.discretise import Discretisers
    from dbnlab.features.extract import compute_features
    from dbnlab.navigation.generator import generate_map, write_map
    from dbnlab.navigation.schedules import RandomSchedule
    from dbnlab.navigation.sim import simulate_run
    from dbnlab.navigation.world import load_map

    write_map(generate_map(rng=np.random.default_rng(12), name="tiny"), tmp_path / "tiny.json")
    log, _ = simulate_run(load_map(tmp_path / "tiny.json"), RandomSchedule(rng=np.random.default_rng(1)),
                          rng=np.random.default_rng(2), max_time_s=30)
    ds = Discretisers.fit(compute_features(log), seed=0, window=5)
    rows = L.policy_validation(tmp_path, ds.to_dict(), runs=2, seed=0)
    assert rows["run"].nunique() == 2 and len(rows) > 10
    assert (rows["max_v"].astype(str) == "0.55").all()  # the hand-tuned cap throughout
    again = L.policy_validation(tmp_path, ds.to_dict(), runs=2, seed=0)
    pd.testing.assert_frame_equal(rows, again)


def test_split_runs_holds_out_at_least_one_run_and_trains_on_at_least_one():
    runs = ["c", "a", "e", "b", "d"]
    train, test = L.split_runs(runs, 0.01, seed=0)
    assert len(test) == 1 and len(train) == 4
    train, test = L.split_runs(runs, 0.99, seed=0)
    assert len(test) == 4 and len(train) == 1
    for seed in range(5):
        train, test = L.split_runs(runs, 0.4, seed=seed)
        assert list(train) == [r for r in runs if r in set(train)]
        assert list(test) == [r for r in runs if r in set(test)]


def test_iteration_counts_at_their_boundaries():
    assert L.iterations_to_fraction([-10.0], 0.99) is None
    assert L.iterations_to_fraction([-10.0, -10.0, -12.0], 0.99) == 0
    # per step: 0, 1, 1.25 -- the second gain equals the tolerance, which is not less than it
    assert L.iterations_to_tolerance([0.0, 4.0, 5.0], n_rows=4, tol=0.25) is None
    assert L.iterations_to_tolerance([0.0, 4.0, 5.0], n_rows=4, tol=0.5) == 2


def test_one_step_scores_average_per_variable_over_the_scored_steps(template, sticky_data):
    model = template.copy().randomize(rng=np.random.default_rng(0))
    data = sticky_data.copy()
    rng = np.random.default_rng(2)
    data.loc[rng.random(len(data)) < 0.5, "x"] = None
    data.loc[rng.random(len(data)) < 0.1, "z"] = None
    acc, ll = L.one_step_scores(model, data, decision_variable="z")
    dist = model.predict_next(L.observed_frame(model, data))
    runs = data["run"].tolist()
    per_variable, z_logs = [], []
    for v in ("x", "y", "z"):
        states = list(model.states(v))
        rows = [i for i in range(len(data)) if i and runs[i] == runs[i - 1] and pd.notna(data[v].iloc[i])]
        right = [states[int(dist[v][i].argmax())] == data[v].iloc[i] for i in rows]
        per_variable.append(100.0 * np.mean(right))
        if v == "z":
            z_logs = [np.log(dist[v][i, states.index(data[v].iloc[i])]) for i in rows]
    assert acc == pytest.approx(np.mean(per_variable))
    assert ll == pytest.approx(np.mean(z_logs))
    assert L.per_step_log_likelihood(model, data) == pytest.approx(
        model.log_likelihood(L.observed_frame(model, data)) / len(data))


def test_a_variable_never_observed_is_left_out_of_the_mean_accuracy(template, sticky_data):
    model = template.copy().randomize(rng=np.random.default_rng(0))
    both = L.one_step_scores(model, sticky_data, decision_variable="z")[0]
    without_x = L.one_step_scores(model, sticky_data.assign(x=None), decision_variable="z")[0]
    dist = model.predict_next(L.observed_frame(model, sticky_data.assign(x=None)))
    runs = sticky_data["run"].tolist()
    rows = [i for i in range(len(runs)) if i and runs[i] == runs[i - 1]]
    per_variable = [100.0 * np.mean([list(model.states(v))[int(dist[v][i].argmax())] == sticky_data[v].iloc[i]
                                     for i in rows]) for v in ("y", "z")]
    assert without_x == pytest.approx(np.mean(per_variable)) and without_x != pytest.approx(2 / 3 * np.mean(per_variable))
    assert not np.isnan(both)
    assert np.isnan(L.one_step_scores(model, sticky_data.assign(x=None, y=None, z=None), decision_variable="z")[0])


def test_failure_scores_need_a_failure_state():
    from dbnlab.errors import ModelError
    from dbnlab.model.dbn import Variable

    model = DBN([Variable("mission_status", ("running", "done"))],
                {"mission_status": [("mission_status", 1)]})
    data = pd.DataFrame({"run": ["a"] * 3, "mission_status": ["running", "running", "done"]})
    with pytest.raises(ModelError, match="'fail'"):
        L.failure_scores(model, data)


def test_choose_structure_boundaries():
    rows = pd.DataFrame({
        "candidate": ["a", "b", "c", "d"], "heldout_ll_per_step": [-11.5, -11.75, -11.75, -11.0],
        "heldout_status_ll_per_step": [-0.5, -0.25, -0.25, -0.1],
        "heldout_accuracy_pct": [80.0, 80.0, 80.0, np.nan], "n_parameters": [10, 30, 20, 5],
    })
    # d predicts no step exactly; b and c are exactly tie_nats below a, c has fewer parameters
    assert L.choose_structure(rows, tie_nats=0.25)["candidate"] == "c"
    assert L.choose_structure(rows, tie_nats=0.125)["candidate"] == "a"
    assert L.choose_structure(rows.assign(heldout_accuracy_pct=np.nan))["candidate"] == "d"
    val = rows.assign(validation_fail_ll_per_step=[np.nan, -0.5, np.nan, np.nan])
    assert L.choose_structure(val, tie_nats=0.25)["candidate"] == "b"


def test_structure_scores_are_those_of_the_candidate_learned_from_its_own_seed(template, sticky_data):
    train, heldout = L.heldout_split(sticky_data, 0.25, seed=0)
    candidates = {"one": template, "two": template.copy()}
    table = L.compare_structures(candidates, train, heldout, seed=4, max_iter=2).set_index("candidate")
    for (label, cand), seq in zip(candidates.items(), np.random.SeedSequence(4).spawn(2)):
        model, info = L.trace_fit(cand, train, "exact", rng=np.random.default_rng(seq), max_iter=2)
        row = table.loc[label]
        assert row["train_ll_per_step"] == pytest.approx(L.per_step_log_likelihood(model, train))
        assert row["heldout_ll_per_step"] == pytest.approx(L.per_step_log_likelihood(model, heldout))
        assert row["heldout_accuracy_pct"] == pytest.approx(L.one_step_accuracy(model, heldout))
        assert row["n_iter"] == info["n_iter"]
    assert table.loc["one", "heldout_ll_per_step"] != table.loc["two", "heldout_ll_per_step"]
    assert table["validation_fail_ll_per_step"].isna().all()


def test_em_history_is_per_training_step_from_iteration_one(template, sticky_data):
    train, heldout = L.heldout_split(sticky_data, 0.25, seed=0)
    history, summary, models = L.compare_em(template, train, heldout, seed=3, methods=("exact",),
                                            max_iter=4, tol=0.2)
    model, info = L.trace_fit(template, train, "exact", max_iter=4, tol=0.2,
                              rng=np.random.default_rng(np.random.SeedSequence(3).spawn(1)[0]))
    assert history["log_likelihood"].tolist() == pytest.approx(info["history"])
    assert history["iteration"].tolist() == list(range(1, len(info["history"]) + 1))
    np.testing.assert_allclose(history["log_likelihood_per_step"], history["log_likelihood"] / len(train))
    row = summary.iloc[0]
    assert row["n_iter"] == model.n_iter_ and row["iter_to_tol"] == info["iter_to_tol"]
    assert info["iter_to_tol"] is not None
    assert info["iter_to_tol"] == L.iterations_to_tolerance(info["history"], len(train), 0.2)
    assert row["train_ll_per_step"] == pytest.approx(L.per_step_log_likelihood(model, train))
    assert row["heldout_ll_per_step"] == pytest.approx(L.per_step_log_likelihood(model, heldout))
    assert row["heldout_accuracy_pct"] == pytest.approx(L.one_step_accuracy(model, heldout))


def test_learned_model_records_runs_and_rows(template, sticky_data):
    model, info = L.learn_navigation(template, sticky_data, seed=1, max_iter=2)
    learning = model.metadata["learning"]
    assert learning["n_runs"] == 12 and learning["n_rows"] == len(sticky_data)
    assert learning["n_iter"] == info["n_iter"] and learning["max_iter"] == 2
    assert learning["log_likelihood_per_step"] == pytest.approx(
        L.per_step_log_likelihood(model, sticky_data))


def test_timings_table_has_a_row_per_fit():
    comparison = pd.DataFrame({"candidate": ["a/env2/state3"], "n_iter": [4], "seconds": [2.0]})
    em = pd.DataFrame({"method": ["exact"], "n_iter": [5], "seconds": [3.0], "seconds_per_iter": [0.6]})
    table = L.timings_table(comparison, em, {"n_iter": 0, "seconds": 1.5, "seconds_per_iter": 1.5})
    assert table.to_dict(orient="list") == {
        "step": ["structure a/env2/state3", "exact EM", "final model"], "n_iter": [4, 5, 0],
        "seconds": [2.0, 3.0, 1.5], "seconds_per_iter": [0.5, 0.6, 1.5]}
    assert len(L.timings_table(comparison.assign(n_iter=0), em)) == 2
    assert L.timings_table(comparison.assign(n_iter=0), em)["seconds_per_iter"].iloc[0] == 2.0


def test_dataset_paths_prefer_the_processed_folder_and_the_first_discretisers(tmp_path, sticky_data):
    proc = tmp_path / "processed"
    proc.mkdir()
    sticky_data.to_parquet(proc / "navigation.parquet")
    sticky_data.iloc[:5].to_parquet(tmp_path / "navigation.parquet")
    (proc / "b-discretisers.json").write_text('{"b": 1}')
    (proc / "a-discretisers.json").write_text('{"a": 1}')
    assert L.dataset_paths(tmp_path) == (proc / "navigation.parquet", proc / "a-discretisers.json")
    data, disc = L.load_dataset(tmp_path)
    assert len(data) == len(sticky_data) and disc == {"a": 1}
    sticky_data.iloc[:0].to_parquet(proc / "navigation.parquet")
    with pytest.raises(DataError, match="no rows"):
        L.load_dataset(tmp_path)


def test_dataset_times_come_from_the_features_only_when_the_rows_line_up(tmp_path, sticky_data):
    proc = tmp_path / "processed"
    proc.mkdir()
    sticky_data.to_parquet(proc / "navigation.parquet")
    feats = pd.DataFrame({"run": sticky_data["run"], "t": np.arange(len(sticky_data)) * 0.4})
    feats.to_parquet(proc / "features.parquet")
    t = L.dataset_times(tmp_path, sticky_data)
    assert t.tolist() == feats["t"].tolist() and t.index.equals(sticky_data.index)
    feats.assign(run=feats["run"].to_numpy()[::-1]).to_parquet(proc / "features.parquet")
    assert L.dataset_times(tmp_path, sticky_data) is None
    feats.iloc[1:].to_parquet(proc / "features.parquet")
    assert L.dataset_times(tmp_path, sticky_data) is None


def test_candidates_and_the_default_template_carry_their_cardinalities():
    cands = L.navigation_candidates(["direct-sparse"], [2], [3], rng=np.random.default_rng(0))
    assert list(cands) == ["direct-sparse/env2/state3"]
    model = cands["direct-sparse/env2/state3"]
    assert {k: model.metadata[k] for k in ("variant", "n_env", "n_state")} == {
        "variant": "direct-sparse", "n_env": 2, "n_state": 3}
    assert sorted(model.cardinality(h) for h in model.hidden) == [2, 3]
    default = L.default_template("direct-sparse", n_env=3, n_state=2, rng=np.random.default_rng(0))
    assert {k: default.metadata[k] for k in ("variant", "n_env", "n_state")} == {
        "variant": "direct-sparse", "n_env": 3, "n_state": 2}
    assert sorted(default.cardinality(h) for h in default.hidden) == [2, 3]


def test_trace_fit_learns_a_copy_and_times_each_iteration(template, sticky_data):
    before = {n: template.transition[n].copy() for n in template.names}
    discretisers = {"v": {"edges": [0.1]}}
    model, info = L.learn_navigation(template, sticky_data, seed=0, max_iter=2,
                                     discretisers=discretisers)
    for n in template.names:
        np.testing.assert_array_equal(template.transition[n], before[n])
    assert info["seconds_per_iter"] == pytest.approx(info["seconds"] / info["n_iter"])
    discretisers["v"]["edges"].append(0.5)
    assert model.metadata["discretisers"] == {"v": {"edges": [0.1]}}
    with pytest.raises(ParameterError, match="'exact' or 'particle'"):
        L.trace_fit(template, sticky_data, "gibbs", rng=np.random.default_rng(0))


def test_learning_helpers_refuse_bad_input(tmp_path, sticky_data):
    rows = pd.DataFrame({"candidate": ["a"], "heldout_ll_per_step": [-1.0],
                         "heldout_accuracy_pct": [50.0], "n_parameters": [3]})
    for tie in (np.nan, np.inf):
        with pytest.raises(ParameterError, match="tie_nats"):
            L.choose_structure(rows, tie_nats=tie)
    with pytest.raises(ParameterError, match="no candidate"):
        L.choose_structure(rows.iloc[:0])
    with pytest.raises(ParameterError, match="at least 2 runs"):
        L.split_runs(["only"], 0.5, seed=0)
    sticky_data.drop(columns="run").to_parquet(tmp_path / "navigation.parquet")
    with pytest.raises(DataError, match="no 'run' column"):
        L.load_dataset(tmp_path)
    sticky_data.to_parquet(tmp_path / "navigation.parquet")
    data, disc = L.load_dataset(tmp_path)
    assert disc is None and len(data) == len(sticky_data)
