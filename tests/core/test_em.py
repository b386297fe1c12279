"""Exact EM: hmmlearn as a peer on an HMM-shaped model, monotonicity, counting MLE."""

import warnings

import numpy as np
import pandas as pd
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from dbnlab import DBN, Variable
from dbnlab.errors import ModelError, ParameterError
from dbnlab.inference import exact
from dbnlab.learning.counting import fit_counts

from . import oracle


def _hmm_model(rng, K=3, M=4):
    variables = [Variable.with_cardinality("H", K, hidden=True), Variable.with_cardinality("X", M)]
    model = DBN.random(variables, {"H": [("H", 1)], "X": ["H"]}, rng=rng)
    model.set_cpds(initial={"X": model.transition["X"]})  # hmmlearn ties emissions over time
    return model


def _hmm_data(rng, lengths, M=4):
    x = rng.integers(0, M, size=sum(lengths))
    run = np.repeat(np.arange(len(lengths)), lengths)
    return pd.DataFrame({"X": x, "run": run}), x


def _hmmlearn(model, n_iter):
    from hmmlearn.hmm import CategoricalHMM

    K = model.cardinality("H")
    peer = CategoricalHMM(n_components=K, n_iter=n_iter, tol=0.0, init_params="", params="ste",
                          n_features=model.cardinality("X"), implementation="scaling")
    peer.startprob_ = model.initial["H"].copy()
    peer.transmat_ = model.transition["H"].copy()
    peer.emissionprob_ = model.transition["X"].copy()
    return peer


def test_log_likelihood_equals_hmmlearn_score():
    rng = np.random.default_rng(0)
    model = _hmm_model(rng)
    lengths = [50, 7, 120, 1, 30]
    df, x = _hmm_data(rng, lengths)
    peer = _hmmlearn(model, 1)
    assert model.log_likelihood(df) == pytest.approx(peer.score(x[:, None], lengths), abs=1e-8)


def test_one_em_step_equals_hmmlearn():
    rng = np.random.default_rng(1)
    model = _hmm_model(rng)
    lengths = [40, 15, 90, 33]
    df, x = _hmm_data(rng, lengths)
    peer = _hmmlearn(model, 1)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        peer.fit(x[:, None], lengths)
    counts = exact.expected_counts(exact.layout(model, df), model)
    emission = counts.initial["X"] + counts.transition["X"]
    emission /= emission.sum(axis=1, keepdims=True)
    fitted = model.copy().fit(df, max_iter=1, tol=0.0, init="model", pseudo_count=0.0)
    np.testing.assert_allclose(fitted.initial["H"], peer.startprob_, atol=1e-8, rtol=0)
    np.testing.assert_allclose(fitted.transition["H"], peer.transmat_, atol=1e-8, rtol=0)
    np.testing.assert_allclose(emission, peer.emissionprob_, atol=1e-8, rtol=0)
    assert fitted.n_iter_ == 1
    assert len(fitted.log_likelihood_history_) == 2
    assert fitted.log_likelihood_history_[0] == pytest.approx(
        model.log_likelihood(df), abs=1e-9)


def _tiny_data(model, rng, n_runs, T):
    df = model.sample([T] * n_runs, rng=rng)
    return df


@settings(max_examples=12, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(seed=st.integers(0, 10_000), n_runs=st.integers(1, 4), T=st.integers(2, 12))
def test_em_never_lowers_the_log_likelihood(seed, n_runs, T):
    rng = np.random.default_rng(seed)
    truth = oracle.random_tiny_model(rng)
    df = _tiny_data(truth, rng, n_runs, T)
    model = oracle.random_tiny_model(np.random.default_rng(seed)).randomize(rng=rng)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        model.fit(df, max_iter=8, tol=0.0, init="model", pseudo_count=0.0)
    h = np.array(model.log_likelihood_history_)
    assert np.all(np.diff(h) >= -1e-9 * np.maximum(1, np.abs(h[1:])))
    assert model.log_likelihood(df) == pytest.approx(h[-1], abs=1e-9)
    for table in (model.transition, model.initial):
        for cpd in table.values():
            assert np.all(cpd >= 0)
            np.testing.assert_allclose(cpd.sum(axis=-1), 1.0, atol=1e-12)


def test_em_with_pseudo_counts_restarts_and_attributes():
    rng = np.random.default_rng(4)
    truth = oracle.random_tiny_model(rng)
    df = truth.sample([30, 25, 40], rng=rng)
    model = oracle.random_tiny_model(np.random.default_rng(4))
    a = model.copy().fit(df, n_init=3, max_iter=30, rng=np.random.default_rng(9))
    b = model.copy().fit(df, n_init=3, max_iter=30, rng=np.random.default_rng(9))
    for n in model.names:
        np.testing.assert_array_equal(a.transition[n], b.transition[n])
    assert a.n_iter_ >= 1 and isinstance(a.converged_, bool)
    total = sum(a.confidence_counts_[n].sum() for n in ["X1"])
    assert total == pytest.approx(len(df) - 3)  # one per transition row of each run
    assert a.initial_confidence_counts_["H1"].sum() == pytest.approx(3)


def test_em_parameter_errors():
    rng = np.random.default_rng(0)
    model = oracle.random_tiny_model(rng)
    df = model.sample([5], rng=rng)
    with pytest.raises(ParameterError, match="rng"):
        model.fit(df)
    with pytest.raises(ParameterError, match="max_iter"):
        model.fit(df, max_iter=0, rng=rng)
    with pytest.raises(ParameterError, match="method"):
        model.fit(df, method="magic")
    with pytest.raises(Exception, match="run 1"):
        model.fit(model.sample([5, 1], rng=rng), rng=rng)


def test_counting_mle_matches_frequencies():
    rng = np.random.default_rng(2)
    variables = [Variable.with_cardinality("U", 2), Variable.with_cardinality("X", 3)]
    model = DBN(variables, {"X": [("X", 1), "U"]})
    df = pd.DataFrame({"U": [0, 1, 1, 0, 1, 0], "X": [0, 2, 2, 1, 0, 0], "run": [0, 0, 0, 1, 1, 1]})
    fit_counts(model, df, pseudo_count=0.0)
    # transitions (X[t-1], U[t]) -> X[t]: (0,1)->2, (2,1)->2, (1,1)->0, (0,0)->0
    np.testing.assert_allclose(model.transition["X"][0, 1], [0, 0, 1])
    np.testing.assert_allclose(model.transition["X"][1, 1], [1, 0, 0])
    np.testing.assert_allclose(model.transition["X"][1, 0], [1 / 3] * 3)  # unseen: kept
    np.testing.assert_allclose(model.initial["U"], [1.0, 0.0])
    np.testing.assert_allclose(model.transition["U"], [0.25, 0.75])
    assert model.confidence_counts_["X"][0, 1, 2] == 1
    smoothed = fit_counts(DBN(variables, {"X": [("X", 1), "U"]}), df, pseudo_count=1.0)
    np.testing.assert_allclose(smoothed.transition["X"][0, 1], [1 / 4, 1 / 4, 2 / 4])
    assert DBN(variables, {"X": [("X", 1), "U"]}).fit(df, pseudo_count=0.0).converged_
    with pytest.raises(ModelError, match="hidden"):
        fit_counts(oracle.random_tiny_model(rng), df)
    del rng


def test_em_with_interior_missing_values_is_monotone():
    rng = np.random.default_rng(8)
    truth = oracle.random_tiny_model(rng)
    df = truth.sample([12, 10], rng=rng)
    df["U"] = df["U"].astype(object)
    df.loc[[3, 15], "U"] = None
    df["X1"] = df["X1"].astype(object)
    df.loc[[5], "X1"] = None
    model = oracle.random_tiny_model(np.random.default_rng(8))
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        model.fit(df, max_iter=6, tol=0.0, rng=np.random.default_rng(1), pseudo_count=0.0)
    h = np.array(model.log_likelihood_history_)
    assert np.all(np.diff(h) >= -1e-9 * np.abs(h[1:]))
    assert model.log_likelihood(df) == pytest.approx(h[-1], abs=1e-9)
    assert not model.hidden or set(model.hidden) == {"H1", "H2"}


def _runs_of(model, df):
    """The encoded rows of every run of ``df`` (hidden columns -1), for the oracle."""
    from dbnlab.model.data import encode

    enc = encode(model, df)
    return [enc.values[s] for s in enc.run_slices()]


def _enumerated_counts(model, df):
    ref = [oracle.expected_counts(model, v) for v in _runs_of(model, df)]
    return ({n: sum(r[0][n] for r in ref) for n in model.names},
            {n: sum(r[1][n] for r in ref) for n in model.names})


def _map_update(cpd, counts, alpha):
    """normalise(counts + alpha on the non-zero entries), a row with nothing kept as it was."""
    num = counts + alpha * (cpd > 0)
    tot = num.sum(axis=-1, keepdims=True)
    return np.where(tot > 0, num / np.where(tot > 0, tot, 1.0), cpd)


@pytest.mark.parametrize("pseudo_count", [0.0, 0.7])
def test_one_em_step_is_the_map_update_of_the_enumerated_counts(pseudo_count):
    """One EM step from the current CPDs: enumerated expected counts plus the pseudo-count on
    the non-zero entries only (structural zeros stay zero), normalised; a parent configuration
    the data never reaches (here U = 1) keeps its row when it has no pseudo-count either."""
    rng = np.random.default_rng(12)
    model = oracle.random_tiny_model(rng)
    tr = model.transition["H1"].copy()
    tr[..., 0, -1] = 0.0  # a structural zero of the hidden dynamics
    tr /= tr.sum(axis=-1, keepdims=True)
    x3 = model.transition["X3"].copy()
    x3[(0,) * (x3.ndim - 1)] = [1.0, 0.0]  # and of an observed CPD
    model.set_cpds(transition={"H1": tr, "X3": x3})
    df = model.sample([4, 3, 4], rng=rng)
    df["U"] = "0"  # U = 1 never occurs
    trans, init = _enumerated_counts(model, df)
    stepped = model.copy().fit(df, max_iter=1, tol=0.0, init="model", pseudo_count=pseudo_count)
    for n in model.names:
        np.testing.assert_allclose(stepped.transition[n],
                                   _map_update(model.transition[n], trans[n], pseudo_count),
                                   atol=1e-9, rtol=0, err_msg=f"transition {n}")
        np.testing.assert_allclose(stepped.initial[n],
                                   _map_update(model.initial[n], init[n], pseudo_count),
                                   atol=1e-9, rtol=0, err_msg=f"initial {n}")
    assert np.all(stepped.transition["H1"][..., 0, -1] == 0.0)
    assert np.all(stepped.transition["X3"][(0,) * (x3.ndim - 1)][1] == 0.0)
    if pseudo_count == 0.0:  # rows with U = 1 saw nothing: kept, not reset
        u_axis = [p for p, _ in model.parents["H1"]].index("U")
        np.testing.assert_array_equal(np.take(stepped.transition["H1"], 1, axis=u_axis),
                                      np.take(model.transition["H1"], 1, axis=u_axis))


@pytest.mark.parametrize("prior", ["uniform", "backoff"])
def test_the_m_step_maximises_the_expected_log_likelihood_plus_the_log_prior(prior):
    """``maximise`` and ``log_prior`` describe one objective: the M-step's CPDs score at least
    as high on ``sum(counts * log cpd) + log_prior`` as CPDs that differ in any one table
    (here: that table from the M-step of another prior)."""
    from dbnlab.learning import em

    rng = np.random.default_rng(13)
    model = oracle.random_tiny_model(rng)
    df = model.sample([6, 5], rng=rng)
    a = 0.8
    lay = exact.layout(model, df)
    counts = exact.expected_counts(lay, model)
    weights = em.backoff_weights(model, lay.enc, a) if prior == "backoff" else None
    best_t, best_i = em.maximise(model, counts, a, weights)
    others = [em.maximise(model, counts, a)]  # the uniform prior's M-step
    for f in (0.5, 2.0):  # weaker and stronger priors of the same shape
        others.append(em.maximise(model, counts, f * a,
                                  None if weights is None else {n: f * w for n, w in weights.items()}))

    def xlogy(c, p):  # c log p, 0 where c = 0
        with np.errstate(divide="ignore"):
            return float(np.where(c > 0, c * np.log(np.where(c > 0, p, 1.0)), 0.0).sum())

    def objective(trans, init):
        m = model.copy()
        m.set_cpds(transition=trans, initial=init)
        q = sum(xlogy(counts.transition[n], trans[n]) + xlogy(counts.initial[n], init[n])
                for n in model.names)
        with np.errstate(divide="ignore"):
            return q + em.log_prior(m, a, weights)

    top = objective(best_t, best_i)
    for n in model.names:
        for other_t, other_i in others:
            assert objective(best_t | {n: other_t[n]}, best_i) <= top + 1e-9, n
            assert objective(best_t, best_i | {n: other_i[n]}) <= top + 1e-9, n
    assert em.log_prior(model, 0.0) == 0.0


def test_em_with_pseudo_counts_does_not_warn_when_only_the_likelihood_dips():
    """Started from the maximum-likelihood fit, a strong prior pulls the CPDs away: the
    log-likelihood falls, the MAP objective EM monitors does not (no ConvergenceWarning)."""
    from dbnlab.learning.em import ConvergenceWarning

    rng = np.random.default_rng(14)
    truth = oracle.random_tiny_model(rng)
    df = truth.sample([8, 8], rng=rng)
    model = oracle.random_tiny_model(np.random.default_rng(14)).fit(
        df, max_iter=30, tol=0.0, pseudo_count=0.0, rng=np.random.default_rng(1))
    with warnings.catch_warnings():
        warnings.simplefilter("error", ConvergenceWarning)
        model.fit(df, max_iter=3, tol=0.0, init="model", pseudo_count=3.0)
    assert model.log_likelihood_history_[1] < model.log_likelihood_history_[0] - 1.0


def test_restarts_keep_the_best_one_and_its_counts():
    """``n_init`` restarts from ``rng.spawn(n_init)``: the fitted model is the restart with the
    highest final log-likelihood, with that restart's history and confidence counts (those of
    the fitted model)."""
    rng = np.random.default_rng(15)
    truth = oracle.random_tiny_model(rng)
    df = truth.sample([10, 8], rng=rng)
    base = oracle.random_tiny_model(np.random.default_rng(15))
    kw = dict(max_iter=4, tol=0.0, pseudo_count=0.5)
    singles = []
    for child in np.random.default_rng(13).spawn(3):
        singles.append(base.copy().randomize(rng=child).fit(df, init="model", **kw))
    finals = [s.log_likelihood_history_[-1] for s in singles]
    assert np.argmax(finals) == 1  # neither the first nor the last restart is the best
    fitted = base.copy().fit(df, n_init=3, rng=np.random.default_rng(13), **kw)
    best = singles[int(np.argmax(finals))]
    assert fitted.log_likelihood_history_ == pytest.approx(best.log_likelihood_history_, abs=1e-9)
    for n in base.names:
        np.testing.assert_allclose(fitted.transition[n], best.transition[n], atol=1e-12)
    counts = exact.expected_counts(exact.layout(fitted, df), fitted)
    for n in base.names:
        np.testing.assert_allclose(fitted.confidence_counts_[n], counts.transition[n], atol=1e-9)
        np.testing.assert_allclose(fitted.initial_confidence_counts_[n], counts.initial[n],
                                   atol=1e-9)
