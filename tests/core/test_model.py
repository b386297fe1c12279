"""The model container, sampling, and numerical stability of exact inference on long runs."""

import numpy as np
import pandas as pd
import pytest

from dbnlab import DBN, Variable
from dbnlab.errors import DataError, ModelError, ParameterError
from dbnlab.inference import exact

from . import oracle


def test_cpd_validation_errors_name_the_variable():
    v = [Variable.with_cardinality("H", 2, hidden=True), Variable.with_cardinality("X", 3)]
    with pytest.raises(ModelError, match="'X'.*sum to one"):
        DBN(v, {"X": ["H"]}, transition={"X": np.full((2, 3), 0.5)})
    with pytest.raises(ModelError, match="'X'.*shape"):
        DBN(v, {"X": ["H"]}, transition={"X": np.full((3,), 1 / 3)})
    with pytest.raises(ModelError, match="cycle"):
        DBN(v, {"X": ["H"], "H": ["X"]})
    with pytest.raises(ModelError, match="unknown parent"):
        DBN(v, {"X": ["Q"]})


def test_sampling_is_deterministic_and_honours_given_roots():
    model = oracle.random_tiny_model(np.random.default_rng(0))
    a = model.sample([5, 3], rng=np.random.default_rng(1), include_hidden=True)
    b = model.sample([5, 3], rng=np.random.default_rng(1), include_hidden=True)
    pd.testing.assert_frame_equal(a, b)
    assert list(a.columns) == list(model.observed) + list(model.hidden) + ["run"]
    assert a["run"].tolist() == [0] * 5 + [1] * 3
    roots = pd.DataFrame({"U": ["1", "0", "1", "1", "0", "0", "1", "1"]})
    c = model.sample([5, 3], rng=np.random.default_rng(2), roots=roots)
    assert c["U"].astype(str).tolist() == roots["U"].tolist()
    with pytest.raises(DataError, match="rows"):
        model.sample([5], rng=np.random.default_rng(2), roots=roots)
    with pytest.raises(DataError, match="'X1'"):
        model.sample([8], rng=np.random.default_rng(2), roots=roots.assign(X1="0"))
    with pytest.raises(ParameterError, match="rng"):
        model.sample([5], rng=None)


def test_sampling_frequencies_follow_the_cpds():
    v = [Variable.with_cardinality("U", 3)]
    model = DBN(v, transition={"U": [0.2, 0.3, 0.5]}, initial={"U": [1.0, 0.0, 0.0]})
    df = model.sample([20_000], rng=np.random.default_rng(0))
    freq = df["U"].cat.codes.value_counts(normalize=True).sort_index().to_numpy()
    np.testing.assert_allclose(freq, [0.2, 0.3, 0.5], atol=0.015)
    assert df["U"].iloc[0] == "0"


def test_outputs_are_distributions_aligned_with_rows():
    rng = np.random.default_rng(3)
    model = oracle.random_tiny_model(rng)
    df = model.sample([7, 4, 9], rng=rng)
    df.index = pd.RangeIndex(100, 100 + len(df))
    for out in (model.filter(df), model.smooth(df), model.predict_next(df)):
        for arr in out.values():
            assert arr.shape[0] == len(df)
            np.testing.assert_allclose(arr.sum(axis=1), 1.0, atol=1e-12)
    path = model.viterbi(df)
    assert path.index.equals(df.index)
    per_run = exact.log_likelihood(model, df, per_run=True)
    assert per_run.shape == (3,)
    assert per_run.sum() == pytest.approx(model.log_likelihood(df))


def _long_model():
    variables = [Variable.with_cardinality("H", 2, hidden=True), Variable.with_cardinality("G", 2, hidden=True),
                 Variable.with_cardinality("U", 2), Variable.with_cardinality("X", 3),
                 Variable.with_cardinality("Y", 4)]
    parents = {"H": [("H", 1), "U"], "G": [("G", 1), ("H", 1)], "X": ["H", ("X", 1)],
               "Y": ["G", ("H", 1)]}
    return DBN.random(variables, parents, rng=np.random.default_rng(5))


def _check_long(T):
    model = _long_model()
    rng = np.random.default_rng(6)
    df = pd.DataFrame({n: rng.integers(0, model.cardinality(n), size=T) for n in model.observed})
    lay = exact.layout(model, df, min_length=2)
    counts = exact.expected_counts(lay, model)
    assert np.isfinite(counts.log_likelihood)
    assert counts.log_likelihood < -T * 0.5  # thousands of nats below zero: no underflow
    for table in (counts.transition, counts.initial):
        for c in table.values():
            assert np.all(np.isfinite(c))
    assert counts.transition["X"].sum() == pytest.approx(T - 1, rel=1e-9)
    post = exact.posterior(lay, model)
    assert np.all(np.isfinite(post.gamma))
    np.testing.assert_allclose(post.gamma.sum(axis=1), 1.0, atol=1e-9)


def test_no_underflow_at_5e4_steps():
    _check_long(50_000)


@pytest.mark.slow
def test_no_nan_or_inf_at_1e6_steps():
    _check_long(1_000_000)


def test_block_mode_equals_in_memory_mode(monkeypatch):
    """With a tiny block budget, pair potentials are built by blocks of rows: same results."""
    rng = np.random.default_rng(11)
    model = oracle.random_tiny_model(rng)
    df = model.sample([30, 12, 25, 2], rng=rng)
    lay = exact.layout(model, df)
    ref_counts = exact.expected_counts(lay, model)
    ref = (model.log_likelihood(df), model.smooth(df), model.filter(df), model.predict_next(df),
           model.viterbi(df))
    monkeypatch.setattr(exact, "BLOCK_ENTRIES", 3 * lay.K * lay.K)
    lay2 = exact.layout(model, df)
    assert exact.potentials(lay2, model).P_u is None
    counts = exact.expected_counts(lay2, model)
    assert counts.log_likelihood == pytest.approx(ref_counts.log_likelihood, abs=1e-9)
    for n in model.names:
        np.testing.assert_allclose(counts.transition[n], ref_counts.transition[n], atol=1e-9)
        np.testing.assert_allclose(counts.initial[n], ref_counts.initial[n], atol=1e-9)
    got = (model.log_likelihood(df), model.smooth(df), model.filter(df), model.predict_next(df),
           model.viterbi(df))
    assert got[0] == pytest.approx(ref[0], abs=1e-9)
    for a, b in zip(got[1:4], ref[1:4]):
        for k in a:
            np.testing.assert_allclose(a[k], b[k], atol=1e-9)
    pd.testing.assert_frame_equal(got[4], ref[4])


def test_sampling_reads_each_parent_at_its_lag():
    """Deterministic CPDs: A flips each step (reads A[t-1]); B copies A[t] (lag 0); C copies
    A[t-1] (lag 1); at t = 0 the initial slice has its own order: A copies B, which is drawn."""
    v = [Variable.with_cardinality(n, 2) for n in ("A", "B", "C")]
    flip, copy = np.array([[0.0, 1.0], [1.0, 0.0]]), np.eye(2)
    model = DBN(v, {"A": [("A", 1)], "B": ["A"], "C": [("A", 1)]}, {"A": ["B"], "B": [], "C": []},
                transition={"A": flip, "B": copy, "C": copy},
                initial={"A": copy, "B": [0.5, 0.5], "C": [1.0, 0.0]})
    df = model.sample([6, 1, 4] + [2] * 20, rng=np.random.default_rng(0))
    for _, run in df.groupby("run"):
        a, b, c = (run[n].cat.codes.to_numpy() for n in "ABC")
        assert a[0] == b[0] and c[0] == 0
        np.testing.assert_array_equal(a[1:], 1 - a[:-1])
        np.testing.assert_array_equal(b[1:], a[1:])
        np.testing.assert_array_equal(c[1:], a[:-1])


class _FixedUniforms:
    """Stands in for a generator inside :func:`draw`: every uniform is ``u``."""

    def __init__(self, u):
        self.u = u

    def random(self, n):
        return np.full(n, self.u)


def test_a_draw_never_lands_on_a_state_of_probability_zero():
    from dbnlab.model.sampling import draw

    probs = np.array([[0.0, 1.0, 0.0], [0.0, 0.0, 1.0], [0.5, 0.0, 0.5]])
    for u in (0.0, 0.5, np.nextafter(1.0, 0.0)):  # the uniforms' ends and an exact CDF value
        got = draw(probs, rng=_FixedUniforms(u))
        assert np.all(probs[np.arange(3), got] > 0), (u, got)
    # ten states of 0.1 sum to a little under one: a draw near one still lands on the last state
    assert draw(np.full((1, 10), 0.1), rng=_FixedUniforms(np.nextafter(1.0, 0.0)))[0] == 9


def test_sampling_refuses_missing_roots_and_empty_runs():
    model = oracle.random_tiny_model(np.random.default_rng(0))
    with pytest.raises(DataError, match="'U' is missing"):
        model.sample([3], rng=np.random.default_rng(1), roots=pd.DataFrame({"U": ["1", None, "0"]}))
    with pytest.raises(ParameterError, match="lengths"):
        model.sample([3, 0], rng=np.random.default_rng(1))
