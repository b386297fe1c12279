"""The particle filter against brute-force enumeration on tiny models."""

from __future__ import annotations

import numpy as np
import pandas as pd
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from dbnlab.errors import DataError, ParameterError
from dbnlab.inference.particle import ParticleFilter, particle_filter, run_filter

from .test_particle_oracle import brute_force, sample_runs, tiny_model, two_hidden_model


def _hide(model, values, cols):
    out = values.copy()
    for c in cols:
        out[:, model.index(c)] = -1
    return out


def _batch(model, values, starts, lengths, n, seed, **kw):
    """Marginals of H and per-run log-likelihoods by the batch engine on encoded arrays."""
    from dbnlab.model.data import Encoded

    enc = Encoded(values, starts, lengths, np.arange(len(lengths), dtype=object),
                  pd.RangeIndex(values.shape[0]))
    return particle_filter(model, enc, n, rng=np.random.default_rng(seed), **kw)


@pytest.mark.parametrize("make", [tiny_model, two_hidden_model])
def test_marginals_converge_like_one_over_sqrt_n(make):
    model = make(3)
    full, _, _ = sample_runs(model, [6], rng=np.random.default_rng(1))
    run = _hide(model, full, model.hidden)
    _, exact, _ = brute_force(model, run)
    # the same run 40 times: 40 independent filters in one batch call
    reps = 40
    values = np.tile(run, (reps, 1))
    lengths = np.full(reps, 6)
    starts = np.arange(reps) * 6
    errs = {}
    for n in (64, 1024):
        res = _batch(model, values, starts, lengths, n, seed=n)
        err = 0.0
        for h in model.hidden:
            est = res.marginals[h].reshape(reps, 6, -1)
            err += np.mean((est - exact[h][None]) ** 2)
        errs[n] = np.sqrt(err)
    # 16 times more particles: RMS error about 4 times smaller
    ratio = errs[64] / errs[1024]
    assert 2.5 < ratio < 6.5, errs
    assert errs[1024] < 0.03


def test_log_likelihood_estimate_is_unbiased():
    model = tiny_model(5)
    full, _, _ = sample_runs(model, [5], rng=np.random.default_rng(2))
    run = _hide(model, full, ["H"])
    exact_ll, _, _ = brute_force(model, run)
    reps = 2000
    values = np.tile(run, (reps, 1))
    res = _batch(model, values, np.arange(reps) * 5, np.full(reps, 5), 8, seed=0,
                 resampling="multinomial")
    ratio = np.exp(res.run_log_likelihood - exact_ll)
    se = ratio.std() / np.sqrt(reps)
    assert abs(ratio.mean() - 1.0) < 4 * se + 1e-3, (ratio.mean(), se)
    assert np.isclose(res.log_likelihood, res.run_log_likelihood.sum())


@pytest.mark.parametrize("scheme", ["multinomial", "stratified", "systematic", "residual"])
def test_missing_observations_and_all_schemes(scheme):
    model = tiny_model(7)
    full, _, _ = sample_runs(model, [5], rng=np.random.default_rng(3))
    run = _hide(model, full, ["H"])
    run[1, model.index("Y2")] = -1  # a missing observed value: sampled like a hidden one
    run[3, model.index("U")] = -1
    exact_ll, exact, _ = brute_force(model, run)
    res = _batch(model, run, np.array([0]), np.array([5]), 40000, seed=1, resampling=scheme)
    np.testing.assert_allclose(res.marginals["H"], exact["H"], atol=0.02)
    assert abs(res.log_likelihood - exact_ll) < 0.05


def test_runs_of_different_lengths_and_row_order():
    model = tiny_model(2)
    full, starts, lengths = sample_runs(model, [3, 6, 4], rng=np.random.default_rng(4))
    values = _hide(model, full, ["H"])
    res = _batch(model, values, starts, lengths, 30000, seed=2)
    total = 0.0
    for s, n in zip(starts, lengths):
        ll, marg, _ = brute_force(model, values[s:s + n])
        total += ll
        np.testing.assert_allclose(res.marginals["H"][s:s + n], marg["H"], atol=0.02)
    assert abs(res.log_likelihood - total) < 0.05
    assert res.ess.shape == (values.shape[0],) and np.all(res.ess > 0)


@pytest.mark.parametrize("ess_threshold", [0.5, 1.0])
def test_online_filter_matches_batch_and_brute_force(ess_threshold):
    """Step by step, the online filter draws, weighs and resamples as the batch engine does
    (``ess_threshold=1``: resampling at every step)."""
    model = two_hidden_model(4)
    full, _, _ = sample_runs(model, [5], rng=np.random.default_rng(5))
    run = _hide(model, full, model.hidden)
    batch = _batch(model, run, np.array([0]), np.array([5]), 500, seed=9,
                   ess_threshold=ess_threshold)
    pf = ParticleFilter(model, 500, rng=np.random.default_rng(9), ess_threshold=ess_threshold)
    names = model.names
    first = {n: int(v) for n, v in zip(names, run[0]) if v >= 0}
    pf.start(first)
    online = {h: [pf.marginals[h]] for h in model.hidden}
    for t in range(1, 5):
        pf.step(run[t])
        for h in model.hidden:
            online[h].append(pf.marginals[h])
    for h in model.hidden:
        np.testing.assert_allclose(np.array(online[h]), batch.marginals[h], atol=1e-12)
    assert np.isclose(pf.log_likelihood, batch.log_likelihood)
    assert pf.particles.shape == (500, len(names))
    assert pf.log_weights.shape == (500,) and np.isclose(pf.weights.sum(), 1.0)
    obs_cols = [model.index(n) for n in model.observed]
    assert np.all(pf.particles[:, obs_cols] == run[4, obs_cols])  # observed values clamped
    draws = pf.sample(200, rng=np.random.default_rng(0))
    assert draws.shape == (200, len(names))
    if ess_threshold == 1.0:  # just resampled: equal weights
        np.testing.assert_allclose(pf.log_weights, -np.log(500))
    clone = pf.copy()
    clone.step(run[4])
    assert pf.t == 5 and clone.t == 6


def test_online_filter_with_a_kept_compilation_is_the_same_filter():
    """A filter given the model's compile_model (kept by the decision layer for all its
    navigations) draws and weighs exactly as one that compiles the model itself."""
    from dbnlab.inference.particle import compile_model

    model = two_hidden_model(4)
    full, _, _ = sample_runs(model, [6], rng=np.random.default_rng(3))
    run = _hide(model, full, model.hidden)
    kept = compile_model(model)
    filters = [ParticleFilter(model, 300, rng=np.random.default_rng(4)),
               ParticleFilter(model, 300, rng=np.random.default_rng(4), compiled=kept)]
    for pf in filters:
        pf.start(run[0])
        for t in range(1, 6):
            pf.step(run[t])
    np.testing.assert_array_equal(filters[0].particles, filters[1].particles)
    np.testing.assert_array_equal(filters[0].log_weights, filters[1].log_weights)
    assert filters[0].log_likelihood == filters[1].log_likelihood


def test_online_state_names_missing_values_and_evidence():
    model = tiny_model(1)
    pf = ParticleFilter(model, 200, rng=np.random.default_rng(0), resampling="residual")
    pf.start({"U": "1", "Y1": 0, "Y2": None, "Y3": float("nan")})
    pf.step({"U": 0, "H": "2", "Y1": "1", "Y2": "0", "Y3": "1"})  # H given: clamped evidence
    np.testing.assert_allclose(pf.marginals["H"], [0.0, 0.0, 1.0])
    assert np.all(pf.particles[:, model.index("H")] == 2)
    with pytest.raises(DataError, match="'Y9'"):
        pf.step({"Y9": 1})
    with pytest.raises(DataError, match="not one of its states"):
        pf.step({"Y1": "7"})
    with pytest.raises(ParameterError, match="n_particles"):
        ParticleFilter(model, 0, rng=np.random.default_rng(0))
    with pytest.raises(ParameterError, match="start"):
        ParticleFilter(model, 5, rng=np.random.default_rng(0)).step({"U": 0})


def test_deterministic_for_a_fixed_generator():
    model = two_hidden_model(1)
    full, starts, lengths = sample_runs(model, [4, 7], rng=np.random.default_rng(6))
    values = _hide(model, full, model.hidden)
    a = _batch(model, values, starts, lengths, 300, seed=11)
    b = _batch(model, values, starts, lengths, 300, seed=11)
    c = _batch(model, values, starts, lengths, 300, seed=12)
    for h in model.hidden:
        assert a.marginals[h].tobytes() == b.marginals[h].tobytes()
    assert a.log_likelihood == b.log_likelihood != c.log_likelihood


def test_impossible_observation_gives_minus_infinity():
    model = tiny_model(0)
    tr = model.transition["Y3"].copy()
    tr[:, :] = [1.0, 0.0]
    model.set_cpds(transition={"Y3": tr})
    full, starts, lengths = sample_runs(model, [4], rng=np.random.default_rng(0))
    values = _hide(model, full, ["H"])
    values[2, model.index("Y3")] = 1
    res = run_filter(model, values, starts, lengths, 50, rng=np.random.default_rng(0))
    assert res.run_log_likelihood[0] == -np.inf


@settings(max_examples=12, deadline=None, derandomize=True)
@given(seed=st.integers(0, 10_000), two=st.booleans(), length=st.integers(2, 8))
def test_marginals_and_log_likelihood_match_exact_inference(seed, two, length):
    from dbnlab.inference import exact

    model = (two_hidden_model if two else tiny_model)(seed)
    full, starts, lengths = sample_runs(model, [length, 3], rng=np.random.default_rng(seed))
    values = _hide(model, full, model.hidden)
    from dbnlab.model.data import Encoded

    enc = Encoded(values, starts, lengths, np.arange(2, dtype=object),
                  pd.RangeIndex(values.shape[0]))
    want = exact.filter_marginals(model, enc)
    res = particle_filter(model, enc, 4000, rng=np.random.default_rng(seed))
    for h in model.hidden:
        np.testing.assert_allclose(res.marginals[h], want[h], atol=0.08)
    assert abs(res.log_likelihood - exact.log_likelihood(model, enc)) < 0.3


def test_model_filter_particle_method_matches_exact():
    """``model.filter(method="particle")`` estimates what ``model.filter()`` computes exactly."""
    import numpy as np

    from dbnlab import DBN, Variable
    from dbnlab.errors import ParameterError

    u = Variable("u", ("a", "b"))
    h = Variable("h", ("0", "1", "2"), hidden=True)
    y = Variable("y", ("lo", "hi"))
    model = DBN.random([u, h, y], {"h": [("h", 1), "u"], "y": ["h", ("y", 1)]},
                       rng=np.random.default_rng(3))
    data = model.sample([20, 15], rng=np.random.default_rng(4))
    exact = model.filter(data)
    approx = model.filter(data, method="particle", n_particles=20000, rng=np.random.default_rng(5))
    assert approx["h"].shape == exact["h"].shape
    assert np.abs(approx["h"] - exact["h"]).max() < 0.05
    with pytest.raises(ParameterError, match="rng"):
        model.filter(data, method="particle")
    with pytest.raises(ParameterError, match="method"):
        model.filter(data, method="magic")


def test_online_sample_draws_by_weight():
    """``sample`` resamples the weighted particles: its frequencies are the weighted marginals,
    not the particles' plain frequencies."""
    model = tiny_model(1)
    full, _, _ = sample_runs(model, [3], rng=np.random.default_rng(7))
    run = _hide(model, full, ["H"])
    pf = ParticleFilter(model, 4000, rng=np.random.default_rng(1), ess_threshold=0.0)
    pf.start(run[0])
    pf.step(run[1])
    h = model.index("H")
    plain = np.bincount(pf.particles[:, h], minlength=3) / 4000
    assert np.abs(plain - pf.marginals["H"]).max() > 0.05  # the weights matter here
    draws = pf.sample(40000, rng=np.random.default_rng(2))
    np.testing.assert_allclose(np.bincount(draws[:, h], minlength=3) / 40000, pf.marginals["H"],
                               atol=0.01)


def test_online_filter_with_a_missing_value_at_the_previous_step():
    """A value missing at t-1 that a variable at t depends on (Y1 <- Y1[t-1]) is read from the
    particles, where it was sampled, not from the observation row."""
    model = tiny_model(6)
    full, _, _ = sample_runs(model, [4], rng=np.random.default_rng(8))
    run = _hide(model, full, ["H"])
    run[1, model.index("Y1")] = -1
    exact_ll, exact, _ = brute_force(model, run)
    pf = ParticleFilter(model, 30000, rng=np.random.default_rng(3))
    pf.start(run[0])
    marg = [pf.marginals["H"]]
    for t in range(1, 4):
        pf.step(run[t])
        marg.append(pf.marginals["H"])
    np.testing.assert_allclose(np.array(marg), exact["H"], atol=0.02)
    assert abs(pf.log_likelihood - exact_ll) < 0.05


def test_runs_that_resample_and_runs_that_do_not_share_a_step():
    """With ``ess_threshold=1`` a run whose weights are uneven resamples and one with even
    weights does not; after resampling, the run's particles carry equal weights again (so an
    uninformative next row leaves its ESS at N) while the other run keeps its own."""
    model = tiny_model(3)
    full, _, _ = sample_runs(model, [2], rng=np.random.default_rng(1))
    informative = _hide(model, full, ["H"])
    informative[1] = -1  # nothing observed at the second step but the root
    informative[1, model.index("U")] = full[1, model.index("U")]
    blank = informative.copy()
    blank[0] = informative[1]
    values = np.concatenate([informative, blank])
    res = _batch(model, values, np.array([0, 2]), np.array([2, 2]), 500, seed=4,
                 ess_threshold=1.0)
    assert res.ess[0] < 499  # uneven: resampled
    np.testing.assert_allclose(res.ess[[1, 2, 3]], 500.0, rtol=1e-9)


def test_hidden_values_given_in_every_row_make_the_filter_exact():
    """Hidden columns given at every row (``hidden_evidence=True``): nothing is sampled, the
    marginals are one-hot on the given values and the log-likelihood estimate is exact."""
    from dbnlab.inference import exact

    model = two_hidden_model(2)
    df = model.sample([5, 3], rng=np.random.default_rng(2), include_hidden=True)
    res = particle_filter(model, df, 50, rng=np.random.default_rng(0), hidden_evidence=True)
    for h in model.hidden:
        codes = df[h].cat.codes.to_numpy()
        np.testing.assert_array_equal(res.marginals[h], np.eye(2)[codes])
    assert res.log_likelihood == pytest.approx(
        exact.log_likelihood(model, df, hidden_evidence=True), abs=1e-9)


def test_a_run_whose_particles_all_die_goes_on_with_uniform_weights():
    """Every particle impossible at some row of one run: that run's log-likelihood is -inf and
    it is filtered on from uniform weights (as if that row's observation were missing); the
    other runs of the batch are untouched."""
    import warnings

    from dbnlab import DBN, Variable
    from dbnlab.inference import exact

    h, y = Variable("h", ("a", "b"), hidden=True), Variable("y", ("lo", "hi"))
    m = DBN([h, y], {"h": [("h", 1)], "y": ["h"]},
            transition={"h": np.array([[0.9, 0.1], [0.2, 0.8]]),
                        "y": np.array([[1.0, 0.0], [0.3, 0.7]])},
            initial={"h": np.array([1.0, 0.0]), "y": np.array([[1.0, 0.0], [0.3, 0.7]])})
    data = pd.DataFrame({"y": ["hi", "lo", "hi", "lo", "hi", "hi"],
                         "run": ["dead"] * 3 + ["alive"] * 3})
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)
        res = particle_filter(m, data, 4000, rng=np.random.default_rng(0))
    assert res.run_log_likelihood[0] == -np.inf and np.isfinite(res.run_log_likelihood[1])
    dropped = data.assign(y=data["y"].where(data.index != 0, None))  # y = hi impossible at row 0
    np.testing.assert_allclose(res.marginals["h"], exact.filter_marginals(m, dropped)["h"],
                               atol=0.03)
