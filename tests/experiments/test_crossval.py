"""Cross-validation over runs: folds, scoring, same-as-before, baselines, intervals."""

from __future__ import annotations

import numpy as np
import pandas as pd
import pytest

from dbnlab.errors import ParameterError
from dbnlab.experiments import crossval as cvm
from dbnlab.experiments.crossval import (
    ClassifierPredictor,
    HistoryPredictor,
    SameAsBefore,
    bootstrap_accuracy,
    cross_validate,
    make_folds,
    same_as_before_accuracy,
    score_predictions,
    target_variables,
)


@pytest.mark.parametrize("n_runs,n_folds", [(10, 10), (23, 10), (7, 2), (5, 3)])
def test_every_run_in_exactly_one_test_fold(n_runs, n_folds):
    runs = [f"r{i}" for i in range(n_runs)]
    folds = make_folds(runs, n_folds, seed=11)
    assert len(folds) == n_folds
    flat = [r for f in folds for r in f]
    assert sorted(flat) == sorted(runs)
    assert len(flat) == len(set(flat))
    order = {r: i for i, r in enumerate(runs)}
    assert all(np.all(np.diff([order[r] for r in f]) > 0) for f in folds)  # in the order given
    sizes = [len(f) for f in folds]
    assert max(sizes) - min(sizes) <= 1 and min(sizes) >= 1
    again = make_folds(runs, n_folds, seed=11)
    assert all(np.array_equal(a, b) for a, b in zip(folds, again))
    other = make_folds(runs, n_folds, seed=12)
    if n_runs > n_folds:
        assert any(not np.array_equal(a, b) for a, b in zip(folds, other))


def test_fold_arguments_checked():
    with pytest.raises(ParameterError, match="n_folds"):
        make_folds(["a", "b"], 1, seed=0)
    with pytest.raises(ParameterError, match="3 runs"):
        make_folds(["a", "b", "c"], 4, seed=0)
    with pytest.raises(ParameterError, match="distinct"):
        make_folds(["a", "a"], 2, seed=0)


class _Recorder:
    """Remembers the runs it was trained on and tested on; predicts state 0."""

    seen: list[tuple[set, set]] = []

    def __init__(self, template):
        self.template = template

    def fit(self, train, *, rng):
        self.train_runs = set(train["run"])
        return self

    def predict(self, test):
        _Recorder.seen.append((self.train_runs, set(test["run"])))
        return {v: np.zeros(len(test), dtype=np.int64) for v in target_variables(self.template)}


def test_no_run_crosses_folds(template, sticky_data):
    _Recorder.seen = []
    res = cross_validate(sticky_data, template, n_folds=4, seed=5,
                         predictors={"rec": lambda: _Recorder(template)})
    assert len(_Recorder.seen) == 4
    all_runs = set(sticky_data["run"])
    tested = set()
    for train_runs, test_runs in _Recorder.seen:
        assert not train_runs & test_runs
        assert train_runs | test_runs == all_runs
        assert not tested & test_runs
        tested |= test_runs
    assert tested == all_runs
    assert sorted(np.bincount(res.fold).tolist()) == [3, 3, 3, 3]


def test_same_as_before_two_ways_agree(template, sticky_data):
    data = sticky_data.copy()
    data.loc[[4, 40, 41], "x"] = pd.NA  # missing values: skipped at t, wrong at t+1
    res = cross_validate(data, template, n_folds=3, seed=1,
                         predictors={"same_as_before": lambda: SameAsBefore(template)})
    from_cv = res.accuracy()["same_as_before"]
    direct = same_as_before_accuracy(data, target_variables(template))
    np.testing.assert_allclose(from_cv.to_numpy(), direct.loc[from_cv.index].to_numpy(), atol=1e-12)
    # the sticky generator keeps a value with probability 0.8 (+ redraws of the same value)
    assert np.all((direct > 70) & (direct < 100))


def test_scoring_skips_run_starts_and_missing():
    actual = np.array([[0, 1], [0, 1], [1, -1], [2, 0], [2, 0]])
    predicted = np.array([[0, 1], [0, 0], [1, 0], [-1, 0], [2, 0]])
    starts, lengths = np.array([0, 3]), np.array([3, 2])
    correct, counted = score_predictions(actual, predicted, starts, lengths)
    np.testing.assert_array_equal(counted, [[2, 1], [1, 1]])
    np.testing.assert_array_equal(correct, [[2, 0], [1, 1]])


def test_results_do_not_depend_on_n_jobs(template, sticky_data):
    preds = {"same_as_before": lambda: SameAsBefore(template),
             "classifier": lambda: ClassifierPredictor(template)}
    one = cross_validate(sticky_data, template, n_folds=3, seed=9, predictors=preds, n_jobs=1)
    two = cross_validate(sticky_data, template, n_folds=3, seed=9, predictors=preds, n_jobs=2)
    for p in preds:
        np.testing.assert_array_equal(one.correct[p], two.correct[p])
    np.testing.assert_array_equal(one.fold, two.fold)


def test_classifier_learns_a_deterministic_rule(template, make_sticky):
    rng = np.random.default_rng(0)
    data = make_sticky(template, 10, (30, 40), rng=rng, stay=0.3)
    # y at t is a function of p2 at t: a classifier on the next parameters must find it
    data["y"] = np.where(data["p2"] == "a", "q0", "q1")
    res = cross_validate(data, template, n_folds=2, seed=0, predictors={
        "classifier": lambda: ClassifierPredictor(template),
        "same_as_before": lambda: SameAsBefore(template)})
    acc = res.accuracy()
    assert acc.loc["y", "classifier"] == 100.0
    assert acc.loc["y", "same_as_before"] < 90.0


def test_history_predictor_reads_older_steps(template, make_sticky):
    rng = np.random.default_rng(1)
    data = make_sticky(template, 16, (30, 40), rng=rng, stay=0.2)
    # x at t is z's state two steps back: no first-order predictor can see it, three lags can
    z2 = data.groupby("run")["z"].shift(2)
    data["x"] = np.where(z2.isin(["s0", "s1"]), "q0", np.where(z2 == "s2", "q1", "q2"))
    preds = {"same_as_before": lambda: SameAsBefore(template),
             "classifier": lambda: ClassifierPredictor(template),
             "history": lambda: HistoryPredictor(template, lags=3, max_iter=30)}
    res = cross_validate(data, template, n_folds=2, seed=0, predictors=preds)
    acc = res.accuracy()
    # the first two steps of a run have no z two steps back (their x is q2: not learnable)
    assert acc.loc["x", "history"] > 97.0
    assert acc.loc["x", "classifier"] < 70.0 and acc.loc["x", "same_as_before"] < 70.0
    again = cross_validate(data, template, n_folds=2, seed=0, predictors=preds)
    np.testing.assert_array_equal(res.correct["history"], again.correct["history"])


def test_history_predictor_arguments_checked(template):
    with pytest.raises(ParameterError, match="lags"):
        HistoryPredictor(template, lags=0)
    with pytest.raises(ParameterError, match="max_iter"):
        HistoryPredictor(template, max_iter=0)
    with pytest.raises(ParameterError, match="history"):
        cvm.default_predictors(template, baselines=("histories",))


def test_bootstrap_interval_contains_point():
    rng = np.random.default_rng(4)
    counted = rng.integers(20, 60, size=(15, 3))
    correct = rng.binomial(counted, [0.6, 0.8, 0.95])
    ref = rng.binomial(counted, 0.5)
    out = bootstrap_accuracy(correct, counted, rng=np.random.default_rng(1), n_boot=500,
                             reference=ref)
    assert out["point"].shape == (4,)
    assert np.all(out["low"] <= out["point"]) and np.all(out["point"] <= out["high"])
    assert np.all(out["diff_low"] <= out["diff_point"]) and np.all(out["diff_point"] <= out["diff_high"])
    np.testing.assert_allclose(out["point"][:3], 100 * correct.sum(0) / counted.sum(0))
    np.testing.assert_allclose(out["point"][3], out["point"][:3].mean())
    again = bootstrap_accuracy(correct, counted, rng=np.random.default_rng(1), n_boot=500,
                               reference=ref)
    np.testing.assert_array_equal(out["low"], again["low"])


def test_no_hidden_and_hmm_structures(template):
    nh = cvm.no_hidden_model(template)
    assert nh.hidden == ()
    assert set(nh.observed) == set(template.observed)
    assert nh.parents["x"] == (("x", 1),)
    assert nh.parents["y"] == (("y", 1), ("p2", 0))
    assert nh.parents["z"] == (("z", 1), ("x", 1))
    assert nh.roots == template.roots
    hmm = cvm.flat_hmm_model(template, 5)
    assert hmm.hidden == (cvm.HMM_STATE,)
    assert hmm.cardinality(cvm.HMM_STATE) == 5
    for v in target_variables(template):
        assert hmm.parents[v] == ((cvm.HMM_STATE, 0),)
    assert hmm.roots == template.roots


def test_all_predictors_on_data_from_a_known_dbn(template):
    truth = template.copy().randomize(rng=np.random.default_rng(8), concentration=0.3)
    data = truth.sample(np.full(24, 40), rng=np.random.default_rng(9))
    res = cross_validate(data, template, n_folds=2, seed=4, max_iter=15, hmm_states=3)
    acc = res.accuracy()
    assert list(acc.columns) == ["same_as_before", "dbn", "no_hidden", "flat_hmm", "classifier",
                                 "history"]
    assert acc.shape == (3, 6) and np.all((acc >= 0) & (acc <= 100))
    # the learned structure is the generating one: it must predict better than persistence
    assert acc["dbn"].mean() > acc["same_as_before"].mean()
    assert res.counted.sum() == 24 * 39 * 3
    assert all(i["n_iter"] >= 1 for i in res.info["dbn"])


def test_change_steps_and_log_loss(template):
    truth = template.copy().randomize(rng=np.random.default_rng(8), concentration=0.3)
    data = truth.sample(np.full(10, 30), rng=np.random.default_rng(9))
    res = cross_validate(data, template, n_folds=2, seed=4, max_iter=5, hmm_states=3,
                         baselines=("same_as_before", "flat_hmm"))
    ch = res.change_accuracy()
    assert np.all(ch["same_as_before"] == 0.0)
    assert np.all((ch["changed_pct"] > 0) & (ch["changed_pct"] < 100))
    direct = 100 - cvm.same_as_before_accuracy(data, res.variables)
    np.testing.assert_allclose(ch["changed_pct"].to_numpy(), direct.to_numpy(), atol=1e-9)
    loss = res.log_loss()
    assert list(loss.columns) == ["dbn", "flat_hmm"]
    assert np.all(np.isfinite(loss.to_numpy())) and np.all(loss.to_numpy() > 0)


def test_bootstrap_resamples_whole_runs_at_the_given_level():
    # 400 runs of 10 steps, each all right or all wrong: resampling runs, the pooled accuracy of
    # a draw is a binomial share of the 400 runs (steps resampled alone would spread 3x less)
    from scipy.stats import binom

    n_runs = 400
    right = np.random.default_rng(5).permutation(np.repeat([0, 1], n_runs // 2))
    counted = np.full((n_runs, 1), 10)
    correct = 10 * right[:, None]
    for level in (0.95, 0.8):
        out = bootstrap_accuracy(correct, counted, rng=np.random.default_rng(6), n_boot=4000, level=level)
        tail = (1 - level) / 2
        exact = 100 * binom.ppf([tail, 1 - tail], n_runs, 0.5) / n_runs
        assert out["point"][0] == 50.0
        np.testing.assert_allclose([out["low"][0], out["high"][0]], exact, atol=0.4)


def test_bootstrap_pairs_each_draw_across_variables_and_predictors():
    rng = np.random.default_rng(7)
    counted = rng.integers(5, 80, size=(30, 3))  # runs of very different lengths
    # always right: every draw of runs gives exactly 100 %, whatever the draw's length
    out = bootstrap_accuracy(counted, counted, rng=np.random.default_rng(1), n_boot=300)
    np.testing.assert_array_equal(out["low"], 100.0)
    np.testing.assert_array_equal(out["high"], 100.0)
    # a reference right on the same steps but one run: the difference is that run's, in every
    # draw that holds it, and 0 on the variables where the two agree
    correct = rng.binomial(counted, 0.7)
    reference = correct.copy()
    reference[4, 0] -= 1
    out = bootstrap_accuracy(correct, counted, rng=np.random.default_rng(1), n_boot=300, reference=reference)
    assert out["diff_point"][0] == pytest.approx(100 / counted[:, 0].sum())
    assert out["diff_low"][0] >= 0 and out["diff_high"][0] > 0
    np.testing.assert_array_equal(out["diff_low"][1:3], 0.0)
    np.testing.assert_array_equal(out["diff_high"][1:3], 0.0)


def test_a_variable_without_scored_steps_has_no_accuracy_and_stays_out_of_the_mean():
    # variable 1 is never scored; variable 2 only in run 0, so some draws of runs hold none of it
    counted = np.array([[10, 0, 4], [10, 0, 0], [10, 0, 0], [10, 0, 0]])
    correct = np.array([[7, 0, 3], [8, 0, 0], [9, 0, 0], [6, 0, 0]])
    out = bootstrap_accuracy(correct, counted, rng=np.random.default_rng(3), n_boot=400)
    assert out["point"][0] == 75.0 and np.isnan(out["point"][1]) and out["point"][2] == 75.0
    assert out["point"][3] == 75.0  # the mean of the two variables with an accuracy
    assert np.isnan(out["low"][1]) and np.isnan(out["high"][1])
    # a draw holding run 0 gives variable 2 exactly 75 %; draws without it are left out
    assert out["low"][2] == 75.0 and out["high"][2] == 75.0
    assert np.isfinite(out["low"][3]) and out["low"][3] <= 75.0 <= out["high"][3]
    # every draw's mean is over the variables it scored: at least run 3's 60 % (counting the
    # unscored variables as 0 % would put it near 25 %)
    assert out["low"][3] >= 60.0
    # the pooled tables agree: NaN where nothing was scored, not 0
    np.testing.assert_array_equal(cvm.pooled_pct(correct.sum(0), counted.sum(0)), [75.0, np.nan, 75.0])
    np.testing.assert_array_equal(cvm.per_scored_step(np.array([3.0, 0.0]), np.array([2, 0])), [1.5, np.nan])
    np.testing.assert_array_equal(cvm.mean_over_variables(np.array([[np.nan, np.nan], [np.nan, 4.0]])), [np.nan, 4.0])
    data = pd.DataFrame({"run": [0, 0, 1, 1], "a": ["u", "u", "v", "u"], "b": [None, None, "u", None]})
    np.testing.assert_array_equal(cvm.same_as_before_accuracy(data, ["a", "b"]).to_numpy(), [50.0, np.nan])


def test_change_steps_need_a_known_previous_value():
    # a missing value at t-1 is not a change at t (same-as-before has no prediction there: it is
    # scored wrong, but not among the changes)
    actual = np.array([[0, 1], [0, -1], [1, 1], [1, 1], [-1, 0], [2, 0], [2, 1]])
    starts = np.array([0, 4])
    np.testing.assert_array_equal(cvm.change_steps(actual, starts),
                                  [[False, False], [False, False], [True, False], [False, False],
                                   [False, False], [False, False], [False, True]])


def test_log_probability_sums_the_log_of_the_actual_values_probability():
    rng = np.random.default_rng(8)
    n, cards = 9, (3, 2)
    actual = np.stack([rng.integers(0, k, n) for k in cards], axis=1)
    actual[[2, 6], 0] = -1  # missing: not scored
    dist = [rng.dirichlet(np.ones(k), size=n) for k in cards]
    starts, lengths = np.array([0, 4]), np.array([4, 5])
    got = cvm.log_probability(dist, actual, starts, lengths)
    want = np.zeros((2, 2))
    for r, (s, m) in enumerate(zip(starts, lengths)):
        for t in range(s + 1, s + m):  # a run's first step is not scored
            for j in range(2):
                if actual[t, j] >= 0:
                    want[r, j] += np.log(dist[j][t, actual[t, j]])
    np.testing.assert_allclose(got, want, rtol=1e-12)
