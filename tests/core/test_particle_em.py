"""Particle EM: expected counts against enumeration, likelihood rises, manners, determinism."""

from __future__ import annotations

import itertools

import numpy as np
import pandas as pd
import pytest

from dbnlab.errors import ParameterError
from dbnlab.learning.particle_em import ParticleEM, expected_counts, fit_particle_em
from dbnlab.model.data import Encoded

from .test_particle_oracle import joint_log_prob, sample_runs, tiny_model, two_hidden_model


def _encoded(values, starts, lengths):
    return Encoded(values, starts, lengths, np.arange(len(lengths), dtype=object),
                   pd.RangeIndex(values.shape[0]))


def _hidden_data(model, lengths, seed):
    full, starts, lengths = sample_runs(model, lengths, rng=np.random.default_rng(seed))
    values = full.copy()
    for h in model.hidden:
        values[:, model.index(h)] = -1
    return values, starts, lengths


def _completions(model, run):
    """Every completion of ``run``'s missing values and its posterior probability, by enumeration."""
    cards = [model.cardinality(n) for n in model.names]
    free = [(t, j) for t in range(run.shape[0]) for j in range(len(cards)) if run[t, j] < 0]
    fulls, lps = [], []
    for combo in itertools.product(*[range(cards[j]) for _, j in free]):
        f = run.copy()
        for (t, j), v in zip(free, combo):
            f[t, j] = v
        fulls.append(f)
        lps.append(joint_log_prob(model, f))
    lps = np.array(lps)
    p = np.exp(lps - lps.max())
    return fulls, p / p.sum()


def brute_counts(model, run):
    """Exact expected counts of every CPD entry for one run, by enumeration."""
    fulls, p = _completions(model, run)
    idx = {n: i for i, n in enumerate(model.names)}
    tr = {n: np.zeros(model.transition[n].shape) for n in model.names}
    ini = {n: np.zeros(model.initial[n].shape) for n in model.names}
    for w, f in zip(p, fulls):
        for n in model.names:
            pa = tuple(f[0, idx[q]] for q in model.initial_parents[n])
            ini[n][pa + (f[0, idx[n]],)] += w
            for t in range(1, f.shape[0]):
                pa = tuple(f[t - lag, idx[q]] for q, lag in model.parents[n])
                tr[n][pa + (f[t, idx[n]],)] += w
    return tr, ini


@pytest.mark.parametrize("lag, joint_coder", [(None, True), (4, True), (None, False)])
def test_smoothed_counts_match_enumeration(lag, joint_coder, monkeypatch):
    """Without the joint coder (past ``JointCoder.MAX_SIZE`` joint states) the particles' codes
    are read column by column; the counts are the same."""
    from dbnlab.inference.particle import JointCoder

    if not joint_coder:
        monkeypatch.setattr(JointCoder, "MAX_SIZE", 0)
    model = two_hidden_model(3)
    values, starts, lengths = _hidden_data(model, [5], seed=0)
    values[2, model.index("Z")] = -1  # a missing observation
    exact_t, exact_i = brute_counts(model, values)
    tr, ini, _ = expected_counts(model, values, starts, lengths, n_particles=20000,
                                 rng=np.random.default_rng(1), lag=lag)
    for n in model.names:
        np.testing.assert_allclose(tr[n], exact_t[n], atol=0.04)
        np.testing.assert_allclose(ini[n], exact_i[n], atol=0.03)


@pytest.mark.parametrize("algorithm", ["smoother", "paper"])
def test_counts_add_up_to_the_number_of_steps(algorithm):
    model = tiny_model(2)
    values, starts, lengths = _hidden_data(model, [4, 7, 2], seed=1)
    tr, ini, ll = expected_counts(model, values, starts, lengths, n_particles=200,
                                  rng=np.random.default_rng(0), algorithm=algorithm)
    for n in model.names:
        assert np.isclose(tr[n].sum(), lengths.sum() - len(lengths))
        assert np.isclose(ini[n].sum(), len(lengths))
        assert np.all(tr[n] >= 0)
    # counts of observed variables with observed parents are plain counts
    u = model.index("U")
    np.testing.assert_allclose(tr["U"], np.bincount(
        values[np.setdiff1d(np.arange(values.shape[0]), starts), u], minlength=2))
    assert np.isfinite(ll)


def test_particle_em_raises_the_exact_log_likelihood():
    from dbnlab.inference import exact

    truth = two_hidden_model(3)
    values, starts, lengths = _hidden_data(truth, [30] * 20, seed=0)
    enc = _encoded(values, starts, lengths)
    model = truth.copy().randomize(rng=np.random.default_rng(2))
    lls = [exact.log_likelihood(model, enc)]
    for it in range(4):  # one EM iteration at a time, scored exactly
        fit_particle_em(model, enc, n_particles=300, max_iter=1, init="model",
                        rng=np.random.default_rng(it))
        lls.append(exact.log_likelihood(model, enc))
    assert lls[-1] > lls[0] + 50, lls
    assert np.all(np.diff(lls) > -2.0), lls  # up to Monte Carlo noise, never down
    for n in model.names:
        np.testing.assert_allclose(model.transition[n].sum(axis=-1), 1.0)


def test_estimator_manners_and_determinism():
    truth = tiny_model(4)
    values, starts, lengths = _hidden_data(truth, [12] * 6, seed=2)
    enc = _encoded(values, starts, lengths)
    est = ParticleEM(n_particles=100, max_iter=4, rng=np.random.default_rng(7))
    assert est.n_particles == 100 and est.algorithm == "smoother"
    m1 = truth.copy()
    assert est.fit(m1, enc) is est
    assert est.model_ is m1 and len(est.log_likelihood_history_) <= 5
    assert est.n_iter_ == len(est.log_likelihood_history_) - 1
    assert m1.n_iter_ == est.n_iter_ and m1.converged_ == est.converged_
    assert len(est.iteration_seconds_) == len(est.log_likelihood_history_) - (not est.converged_)
    for n in m1.names:
        assert m1.confidence_counts_[n].shape == m1.transition[n].shape
        assert m1.initial_confidence_counts_[n].shape == m1.initial[n].shape
    m2 = truth.copy()
    ParticleEM(n_particles=100, max_iter=4, rng=np.random.default_rng(7)).fit(m2, enc)
    for n in m1.names:
        assert m1.transition[n].tobytes() == m2.transition[n].tobytes()
    assert m1.log_likelihood_history_ == m2.log_likelihood_history_


def test_paper_algorithm_runs_and_keeps_cpds_normalised():
    truth = two_hidden_model(5)
    values, starts, lengths = _hidden_data(truth, [20] * 5, seed=3)
    model = truth.copy()
    fit_particle_em(model, _encoded(values, starts, lengths), n_particles=200, max_iter=3,
                    algorithm="paper", rng=np.random.default_rng(0))
    assert 1 <= model.n_iter_ <= 3
    assert all(np.isfinite(model.log_likelihood_history_))
    for n in model.names:
        np.testing.assert_allclose(model.transition[n].sum(axis=-1), 1.0)
        np.testing.assert_allclose(model.initial[n].sum(axis=-1), 1.0)


def test_model_fit_delegates_to_particle_em():
    truth = tiny_model(6)
    values, starts, lengths = _hidden_data(truth, [10] * 4, seed=4)
    frame = pd.DataFrame({n: values[:, truth.index(n)] for n in truth.observed})
    frame["run"] = np.repeat(np.arange(4), 10)
    model = truth.copy()
    out = model.fit(frame, method="particle", n_particles=50, max_iter=2,
                    rng=np.random.default_rng(0))
    assert out is model and model.n_iter_ >= 1


def test_bad_parameters():
    model = tiny_model(0)
    values, starts, lengths = _hidden_data(model, [5], seed=0)
    enc = _encoded(values, starts, lengths)
    with pytest.raises(ParameterError, match="rng"):
        ParticleEM(n_particles=10).fit(model.copy(), enc)
    with pytest.raises(ParameterError, match="algorithm"):
        ParticleEM(algorithm="magic", rng=np.random.default_rng(0)).fit(model.copy(), enc)
    with pytest.raises(ParameterError, match="lag"):
        expected_counts(model, values, starts, lengths, n_particles=5, lag=-1,
                        rng=np.random.default_rng(0))
    with pytest.raises(ParameterError, match="n_particles"):
        ParticleEM(n_particles=0, rng=np.random.default_rng(0)).fit(model.copy(), enc)


def _fixed_lag_counts(model, run, lag):
    """Exact fixed-lag counts of the transitions: step s given the observations up to s + lag
    (enumeration on the run cut after s + lag), summed over s."""
    tr = {n: np.zeros(model.transition[n].shape) for n in model.names}
    for s in range(1, run.shape[0]):
        step = _step_counts(model, run[: s + lag + 1], s)
        for n in model.names:
            tr[n] += step[n]
    return tr


def _step_counts(model, run, s):
    """Exact expected counts of the transitions at step s alone, given all of ``run``."""
    fulls, p = _completions(model, run)
    idx = {n: i for i, n in enumerate(model.names)}
    out = {n: np.zeros(model.transition[n].shape) for n in model.names}
    for w, f in zip(p, fulls):
        for n in model.names:
            pa = tuple(f[s - lag, idx[q]] for q, lag in model.parents[n])
            out[n][pa + (f[s, idx[n]],)] += w
    return out


def test_fixed_lag_counts_condition_on_exactly_lag_steps_ahead():
    model = two_hidden_model(3)
    values, starts, lengths = _hidden_data(model, [5], seed=0)
    want0, want1 = _fixed_lag_counts(model, values, 0), _fixed_lag_counts(model, values, 1)
    gap = max(np.abs(want0[n] - want1[n]).max() for n in model.names)
    assert gap > 0.1  # the two lags differ enough for the check to tell them apart
    for lag, want in ((0, want0), (1, want1)):
        tr, _, _ = expected_counts(model, values, starts, lengths, n_particles=20000,
                                   rng=np.random.default_rng(2), lag=lag)
        for n in model.names:
            np.testing.assert_allclose(tr[n], want[n], atol=gap / 3)


@pytest.mark.parametrize("max_iter, history, n_iter, converged", [
    # tol 0, patience 2: -90 again is no gain (stale 1), -95 stale 2: stop without an M-step
    (10, [-100.0, -90.0, -90.0, -95.0], 3, True),
    # stopped by max_iter: one more E-step scores the returned CPDs
    (2, [-100.0, -90.0, -90.0], 2, False),
])
def test_convergence_counts_stale_iterations_and_m_steps(monkeypatch, max_iter, history, n_iter, converged):
    from dbnlab.learning import particle_em

    script = iter([-100.0, -90.0, -90.0, -95.0, -91.0, -80.0, -70.0])
    real_counts, real_m_step = particle_em.expected_counts, particle_em.m_step
    m_steps = []

    def scripted(*args, **kwargs):
        trans, init, _ = real_counts(*args, **kwargs)
        return trans, init, next(script)

    monkeypatch.setattr(particle_em, "expected_counts", scripted)
    monkeypatch.setattr(particle_em, "m_step", lambda *a: m_steps.append(1) or real_m_step(*a))
    model = tiny_model(4)
    values, starts, lengths = _hidden_data(model, [6] * 2, seed=3)
    est = ParticleEM(n_particles=20, max_iter=max_iter, tol=0.0, patience=2, rng=np.random.default_rng(0))
    est.fit(model, _encoded(values, starts, lengths))
    assert est.log_likelihood_history_ == history
    assert est.n_iter_ == model.n_iter_ == len(m_steps) == n_iter
    assert est.converged_ is model.converged_ is converged


def test_m_step_is_counts_plus_pseudo_counts_keeping_zeros_and_unseen_rows():
    from dbnlab import DBN, Variable
    from dbnlab.learning.particle_em import m_step
    from dbnlab.learning.pooled import POOLED_KEY, fit_pooled

    v = [Variable.with_cardinality("U", 2), Variable.with_cardinality("S", 3),
         Variable.with_cardinality("X", 3)]
    model = DBN.random(v, {"U": [], "S": [("S", 1), "U"], "X": [("X", 1)]}, rng=np.random.default_rng(0),
                       metadata={POOLED_KEY: ["S"]})
    cur = model.transition["X"].copy()
    cur[0, 2] = 0.0  # X: 0 -> 2 impossible
    cur /= cur.sum(-1, keepdims=True)
    model.set_cpds(transition={"X": cur})
    rng = np.random.default_rng(1)
    trans = {n: rng.integers(0, 5, model.transition[n].shape).astype(float) for n in model.names}
    trans["X"][0, 2] = 7.0  # a count on the structural zero is ignored
    init = {n: rng.integers(0, 5, model.initial[n].shape).astype(float) for n in model.names}
    before = model.copy()
    for pseudo in (0.5, 0.0):
        m = before.copy()
        t = {n: a.copy() for n, a in trans.items()}
        t["X"][1] = 0.0  # no count from X = 1: with no pseudo-count the row is kept
        m_step(m, t, init, pseudo)
        num = np.where(cur > 0, t["X"] + pseudo, 0.0)
        want_x = cur.copy()  # row X = 1 kept when it has nothing to normalise
        seen = num.sum(-1) > 0
        want_x[seen] = num[seen] / num[seen].sum(-1, keepdims=True)
        assert seen[1] == (pseudo > 0)
        np.testing.assert_allclose(m.transition["X"], want_x)
        np.testing.assert_allclose(m.initial["S"], (init["S"] + pseudo) / (init["S"] + pseudo).sum(-1, keepdims=True))
        np.testing.assert_allclose(m.transition["S"], fit_pooled(before, "S", t["S"], pseudo))


def test_the_e_step_log_likelihood_is_the_sum_over_runs():
    model = tiny_model(4)
    values, starts, lengths = _hidden_data(model, [8, 5, 6], seed=4)
    _, _, ll = expected_counts(model, values, starts, lengths, n_particles=5000, rng=np.random.default_rng(3))
    exact = model.log_likelihood(_encoded(values, starts, lengths))
    assert ll == pytest.approx(exact, rel=0.02)
