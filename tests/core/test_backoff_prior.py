"""The back-off Dirichlet prior: weights from the data's persistence, EM monotone in the
log-posterior, unseen rows predicting persistence, counting consistent with EM's M-step."""

import warnings

import numpy as np
import pandas as pd
import pytest

from dbnlab import DBN, Variable
from dbnlab.errors import ParameterError
from dbnlab.learning.counting import fit_counts
from dbnlab.learning.em import ConvergenceWarning, backoff_weights


def _model(rng):
    variables = [Variable.with_cardinality("P", 3), Variable.with_cardinality("H", 2, hidden=True),
                 Variable.with_cardinality("X", 3), Variable.with_cardinality("Y", 2)]
    parents = {"P": [], "H": [("H", 1), "P"], "X": ["H", ("X", 1), "P"], "Y": ["H"]}
    return DBN.random(variables, parents, rng=rng)


def _data(rng, n_runs=6, length=30):
    rows = []
    for r in range(n_runs):
        x = np.maximum.accumulate(np.where(rng.random(length) < 0.15, np.arange(length), 0)) % 3
        rows.append(pd.DataFrame({"run": r, "P": rng.integers(0, 2, length),  # P = 2 never seen
                                  "X": x, "Y": rng.integers(0, 2, length)}))
    return pd.concat(rows, ignore_index=True)


def test_weights_follow_persistence_and_keep_the_row_total():
    rng = np.random.default_rng(0)
    model, data = _model(rng), _data(rng)
    w = backoff_weights(model, data, 0.5)
    assert "H" not in w  # hidden: uniform
    k = model.cardinality("X")
    wx = np.broadcast_to(w["X"], model.transition["X"].shape)
    np.testing.assert_allclose(wx.sum(axis=-1), 0.5 * k)
    own_axis = [p for p, _ in model.parents["X"]].index("X")
    diag = np.moveaxis(wx, own_axis, -2)[..., np.arange(k), np.arange(k)]
    assert np.all(diag > 0.5 * k * 0.6)  # X mostly persists: most weight on staying
    assert w["Y"].shape == (1, 2)  # no own previous value: the marginal


def test_em_with_backoff_never_lowers_the_log_posterior():
    rng = np.random.default_rng(1)
    model, data = _model(rng), _data(rng)
    with warnings.catch_warnings():
        warnings.simplefilter("error", ConvergenceWarning)
        fitted = model.copy().fit(data, max_iter=15, tol=0.0, prior="backoff", pseudo_count=0.5,
                                  rng=np.random.default_rng(2))
    assert fitted.n_iter_ == 15
    assert np.all(np.isfinite(fitted.log_likelihood_history_))


def test_unseen_rows_predict_persistence_instead_of_a_uniform_guess():
    rng = np.random.default_rng(3)
    model, data = _model(rng), _data(rng)
    obs = DBN([model.variable(n) for n in ("P", "X")], {"P": [], "X": [("X", 1), "P"]})
    uniform = fit_counts(obs.copy(), data[["run", "P", "X"]], pseudo_count=0.5)
    backoff = fit_counts(obs.copy(), data[["run", "P", "X"]], pseudo_count=0.5, prior="backoff")
    unseen_u = uniform.transition["X"][:, 2, :]  # parameter level 2 never occurs in the data
    unseen_b = backoff.transition["X"][:, 2, :]
    np.testing.assert_allclose(unseen_u, 1.0 / 3.0)
    assert np.all(unseen_b.argmax(axis=-1) == np.arange(3))  # stays where it was
    np.testing.assert_allclose(unseen_b.sum(axis=-1), 1.0)


def test_unknown_prior_and_particle_prior_refused():
    rng = np.random.default_rng(4)
    model, data = _model(rng), _data(rng)
    with pytest.raises(ParameterError, match="prior must be one of"):
        model.copy().fit(data, max_iter=2, prior="jeffreys", rng=rng)
    with pytest.raises(ParameterError, match="method='exact' only"):
        model.copy().fit(data, method="particle", max_iter=1, prior="backoff", rng=rng)


def _by_hand(model, data, name, pseudo_count):
    """The back-off weights of ``name`` counted run by run with plain loops."""
    k = model.cardinality(name)

    def values(part):
        return [int(v) if pd.notna(v) else None for v in part[name]]

    if (name, 1) in model.parents[name]:
        cnt = np.ones((k, k))
        for _, part in data.groupby("run", sort=False):
            vals = values(part)
            for a, b in zip(vals[:-1], vals[1:]):
                if a is not None and b is not None:
                    cnt[a, b] += 1
        return pseudo_count * k * cnt / cnt.sum(axis=1, keepdims=True)
    cnt = np.ones(k)
    for v in values(data):
        if v is not None:
            cnt[v] += 1
    return pseudo_count * k * cnt / cnt.sum()


def test_weights_are_the_add_one_frequencies_within_runs():
    """Transitions are counted within runs only (never from the last row of a run to the first
    of the next), add-one smoothed; missing values count nowhere."""
    rng = np.random.default_rng(5)
    model = _model(rng)
    data = _data(rng, n_runs=4, length=9)
    data["X"] = data["X"].astype(object)
    data["Y"] = data["Y"].astype(object)
    data.loc[[3, 20], "X"] = None
    data.loc[[7, 30], "Y"] = None
    w = backoff_weights(model, data, 0.5)
    own_axis = [p for p, _ in model.parents["X"]].index("X")
    wx = np.moveaxis(np.broadcast_to(w["X"], model.transition["X"].shape), own_axis, 0)
    for rest in np.ndindex(wx.shape[1:-1]):
        np.testing.assert_allclose(wx[(slice(None),) + rest], _by_hand(model, data, "X", 0.5))
    np.testing.assert_allclose(w["Y"].reshape(-1), _by_hand(model, data, "Y", 0.5))


def test_fit_without_hidden_variables_uses_the_backoff_prior_too():
    """``fit`` on a fully observed model is counting with the prior asked for, and its history
    holds the log-likelihood of the fitted CPDs."""
    rng = np.random.default_rng(6)
    model = _model(rng)
    data = _data(rng)
    obs = DBN([model.variable(n) for n in ("P", "X")], {"P": [], "X": [("X", 1), "P"]})
    fitted = obs.copy().fit(data[["run", "P", "X"]], pseudo_count=0.5, prior="backoff")
    counted = fit_counts(obs.copy(), data[["run", "P", "X"]], pseudo_count=0.5, prior="backoff")
    np.testing.assert_allclose(fitted.transition["X"], counted.transition["X"])
    assert fitted.log_likelihood_history_ == pytest.approx(
        [fitted.log_likelihood(data[["run", "P", "X"]])])
