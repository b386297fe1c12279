"""Resampling schemes: unbiased offspring counts, shapes, determinism, log-weight helpers."""

from __future__ import annotations

import numpy as np
import pytest

from dbnlab.errors import ParameterError
from dbnlab.inference import resampling as rs

SCHEMES = sorted(rs.SCHEMES)


@pytest.mark.parametrize("name", SCHEMES)
def test_mean_offspring_counts_equal_m_times_weights(name):
    rng = np.random.default_rng(0)
    w = rng.dirichlet(np.full(7, 0.7))
    w[3] = 0.0
    w /= w.sum()
    m, reps = 50, 4000
    # (reps, N) rows resampled in one call: the batched form is the one the filter uses
    anc = rs.get_scheme(name)(np.tile(w, (reps, 1)), m, rng=rng)
    assert anc.shape == (reps, m)
    counts = np.stack([np.bincount(a, minlength=7) for a in anc])
    assert np.all(counts.sum(axis=1) == m)
    assert np.all(counts[:, 3] == 0)  # a zero-weight particle is never chosen
    mean = counts.mean(axis=0)
    se = counts.std(axis=0) / np.sqrt(reps) + 1e-9
    assert np.all(np.abs(mean - m * w) < 5 * se + 1e-9), (mean, m * w)
    assert np.all(np.diff(anc, axis=1) >= 0)  # sorted within each row


@pytest.mark.parametrize("name", SCHEMES)
def test_one_dimensional_and_deterministic(name):
    w = np.array([0.1, 0.2, 0.3, 0.4])
    a1 = rs.get_scheme(name)(w, 10, rng=np.random.default_rng(5))
    a2 = rs.get_scheme(name)(w, 10, rng=np.random.default_rng(5))
    assert a1.shape == (10,) and a1.dtype == np.int64
    np.testing.assert_array_equal(a1, a2)
    assert a1.min() >= 0 and a1.max() <= 3


def test_low_variance_schemes_have_lower_variance_than_multinomial():
    rng = np.random.default_rng(1)
    w = rng.dirichlet(np.ones(20))
    var = {}
    for name in SCHEMES:
        anc = rs.get_scheme(name)(np.tile(w, (2000, 1)), 20, rng=rng)
        counts = np.stack([np.bincount(a, minlength=20) for a in anc])
        var[name] = counts.var(axis=0).sum()
    for name in ("residual", "stratified", "systematic"):
        assert var[name] < var["multinomial"]


def test_residual_keeps_deterministic_copies():
    w = np.array([0.5, 0.25, 0.25])
    anc = rs.residual(w, 4, rng=np.random.default_rng(0))
    np.testing.assert_array_equal(anc, [0, 0, 1, 2])


@pytest.mark.parametrize("name", SCHEMES)
def test_each_row_is_resampled_from_its_own_weights(name):
    """Rows of a batched call are independent filters with different weights (as the runs of
    the particle filter are): each row's mean offspring counts are M times its own weights,
    and two rows share no randomness."""
    rng = np.random.default_rng(2)
    w = rng.dirichlet(np.ones(6), 3)
    w[1, 2] = 0.0
    w[1] /= w[1].sum()
    m, reps = 13, 3000
    anc = rs.get_scheme(name)(np.tile(w, (reps, 1)), m, rng=rng)
    assert anc.shape == (3 * reps, m) and np.all(np.diff(anc, axis=1) >= 0)
    counts = np.stack([np.bincount(a, minlength=6) for a in anc]).reshape(reps, 3, 6)
    assert np.all(counts.sum(axis=2) == m)
    assert np.all(counts[:, 1, 2] == 0)
    mean = counts.mean(axis=0)
    se = counts.std(axis=0) / np.sqrt(reps) + 1e-9
    assert np.all(np.abs(mean - m * w) < 5 * se + 1e-9), (mean, m * w)
    for j in range(6):
        a, b = counts[:, 0, j], counts[:, 2, j]
        if a.std() > 0 and b.std() > 0:
            assert abs(np.corrcoef(a, b)[0, 1]) < 0.12, j


def test_log_weight_helpers():
    log_w = np.log(np.array([[1.0, 2.0, 1.0], [1.0, 1.0, 1.0]])) + 1000.0
    w, log_total = rs.normalise_log_weights(log_w)
    np.testing.assert_allclose(w[0], [0.25, 0.5, 0.25])
    np.testing.assert_allclose(log_total, [np.log(4) + 1000, np.log(3) + 1000])
    np.testing.assert_allclose(rs.ess(w), [1 / (0.25**2 * 2 + 0.25), 3.0])
    np.testing.assert_allclose(rs.ess_from_log_weights(log_w), rs.ess(w))
    np.testing.assert_allclose(rs.log_sum_exp(log_w), log_total)
    np.testing.assert_allclose(rs.log_sum_exp(log_w, axis=0), np.log([2, 3, 2]) + 1000.0)
    assert rs.log_sum_exp(np.full(3, -np.inf)) == -np.inf
    w2, lt2 = rs.normalise_log_weights(np.full((1, 4), -np.inf))
    np.testing.assert_allclose(w2, 0.25)
    assert lt2[0] == -np.inf


def test_bad_input_is_refused():
    rng = np.random.default_rng(0)
    with pytest.raises(ParameterError, match="resampling must be one of"):
        rs.get_scheme("bootstrap")
    with pytest.raises(ParameterError, match="non-negative"):
        rs.systematic(np.array([0.5, -0.1, 0.6]), 3, rng=rng)
    with pytest.raises(ParameterError, match="positive integer"):
        rs.systematic(np.array([0.5, 0.5]), 0, rng=rng)
