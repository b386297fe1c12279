"""The exact E-step by chunks of rows, with working arrays kept on the layout between calls:
the same expected counts whatever the chunk sizes, and nothing stale from an earlier call."""

from __future__ import annotations

import numpy as np
import pytest

from dbnlab import DBN, Variable
from dbnlab.inference import exact


def _data(seed: int):
    """Two hidden variables (pair factors at t-1 and t, a prev-only and a cur-only factor), a
    root, two observed variables; five runs of uneven lengths."""
    rng = np.random.default_rng(seed)
    variables = [Variable.with_cardinality("H1", 3, hidden=True),
                 Variable.with_cardinality("H2", 2, hidden=True),
                 Variable.with_cardinality("U", 2), Variable.with_cardinality("X1", 3),
                 Variable.with_cardinality("X2", 2)]
    parents = {"H1": [("H1", 1), ("U", 0)], "H2": [("H2", 1), ("H1", 0)],
               "X1": [("H1", 0), ("X1", 1)], "X2": [("H2", 1), ("H1", 1), ("U", 0)]}
    model = DBN.random(variables, parents, rng=rng)
    return model, model.sample([40, 3, 25, 2, 17], rng=rng)


def _assert_same(a: exact.Counts, b: exact.Counts, model) -> None:
    assert a.log_likelihood == pytest.approx(b.log_likelihood, rel=1e-12, abs=1e-12)
    for n in model.names:
        np.testing.assert_allclose(a.transition[n], b.transition[n], rtol=1e-12, atol=1e-12)
        np.testing.assert_allclose(a.initial[n], b.initial[n], rtol=1e-12, atol=1e-12)


@pytest.mark.parametrize("block_mode", [False, True])
def test_tiny_chunks_give_the_same_counts(monkeypatch, block_mode):
    model, df = _data(3)
    if block_mode:  # pair potentials by blocks of rows, no in-memory (C, K, K) table
        lay0 = exact.layout(model, df)
        monkeypatch.setattr(exact, "BLOCK_ENTRIES", lay0.C * lay0.K * lay0.K - 1)
    lay = exact.layout(model, df)
    assert (exact.potentials(lay, model).P_u is None) == block_mode
    ref = exact.expected_counts(lay, model)
    monkeypatch.setattr(exact, "CHUNK_ENTRIES", 2 * lay.K)  # 2 rows per chunk
    monkeypatch.setattr(exact, "PAIR_BLOCK_ENTRIES", lay.K * lay.K)  # 1 row per pair block
    assert len(exact._chunks(lay.T - lay.R, lay.K)) > 40
    got = exact.expected_counts(exact.layout(model, df), model)
    _assert_same(got, ref, model)
    # counts sum to the number of rows of each slice (observed children always present)
    for n in model.observed:
        assert got.transition[n].sum() == pytest.approx(lay.T - lay.R, rel=1e-12)
        assert got.initial[n].sum() == pytest.approx(lay.R, rel=1e-12)


def test_reused_working_arrays_leave_nothing_stale():
    model, df = _data(4)
    other = model.copy()
    other.randomize(rng=np.random.default_rng(9))
    lay = exact.layout(model, df)
    first = exact.expected_counts(lay, model)
    work = {k: id(v) for k, v in lay._work.items()}
    assert {"alpha", "beta", "log_cur"} <= set(work)
    # another model on the same layout, then the first again: each as on a fresh layout
    _assert_same(exact.expected_counts(lay, other), exact.expected_counts(exact.layout(other, df), other), other)
    again = exact.expected_counts(lay, model)
    _assert_same(again, first, model)
    assert {k: id(v) for k, v in lay._work.items()} == work  # the same arrays, not new ones
    # the public functions return arrays of their own, untouched by later E-steps
    fw = exact.forward(lay, exact.potentials(lay, model))
    alpha = fw.alpha.copy()
    exact.expected_counts(lay, other)
    np.testing.assert_array_equal(fw.alpha, alpha)
    assert fw.log_norm.sum() == pytest.approx(first.log_likelihood, rel=1e-12)
