"""Pooled (log-linear) CPDs: the table is the logistic model on every configuration, it recovers
an additive truth, keeps structural zeros, EM with it stays monotone, and its confidence counts
are what its rows rest on."""

import warnings

import numpy as np
import pandas as pd
import pytest
from sklearn.linear_model import LogisticRegression

from dbnlab import DBN, Variable
from dbnlab.errors import ModelError
from dbnlab.learning.em import ConvergenceWarning
from dbnlab.learning.pooled import INTERACTIONS_KEY, POOLED_KEY, confidence_counts, fit_pooled


def _family(pooled=True, hidden=False, rng=None):
    """S (status-like, own previous value) <- S[t-1], A[t], B[t]; A and B roots; optionally a
    hidden H that Y reads."""
    variables = [Variable.with_cardinality("A", 3), Variable.with_cardinality("B", 4),
                 Variable.with_cardinality("S", 3)]
    parents = {"A": [], "B": [], "S": [("S", 1), "A", "B"]}
    if hidden:
        variables += [Variable.with_cardinality("H", 2, hidden=True), Variable.with_cardinality("Y", 2)]
        parents.update({"H": [("H", 1)], "Y": ["H", ("Y", 1)]})
    meta = {POOLED_KEY: ["S"]} if pooled else {}
    if rng is not None:
        return DBN.random(variables, parents, rng=rng, metadata=meta)
    return DBN(variables, parents, metadata=meta)


def _additive_truth():
    """P(S[t] | S[t-1], A, B) with additive log-odds in A and B."""
    rng = np.random.default_rng(0)
    wa, wb, b0 = rng.normal(0, 1.0, (3, 3, 3)), rng.normal(0, 1.0, (3, 4, 3)), rng.normal(0, 1, (3, 3))
    logit = b0[:, None, None, :] + wa[:, :, None, :] + wb[:, None, :, :]
    p = np.exp(logit - logit.max(-1, keepdims=True))
    return p / p.sum(-1, keepdims=True)


def _data(truth, rng, n_runs, length, hidden=False):
    rows = []
    for r in range(n_runs):
        a, b = rng.integers(0, 3, length), rng.integers(0, 4, length)
        s = np.zeros(length, dtype=int)
        s[0] = rng.integers(0, 3)
        for t in range(1, length):
            s[t] = rng.choice(3, p=truth[s[t - 1], a[t], b[t]])
        frame = {"run": r, "A": a, "B": b, "S": s}
        if hidden:
            frame["Y"] = rng.integers(0, 2, length)
        rows.append(pd.DataFrame(frame))
    return pd.concat(rows, ignore_index=True)


def _counts(model, data):
    from dbnlab.inference import exact

    # a copy: the E-step's counts of a family without hidden variables are read-only
    return exact.expected_counts(exact.layout(model, data), model).transition["S"].copy()


def _one_hot(a, b):
    """The logistic model's design: A (3 values) one-hot, then B (4 values)."""
    z = np.zeros((a.size, 7))
    z[np.arange(a.size), a] = 1
    z[np.arange(a.size), 3 + b] = 1
    return z


_GRID = _one_hot(*(g.ravel() for g in np.meshgrid(np.arange(3), np.arange(4), indexing="ij")))


def test_table_is_the_logistic_model_on_every_configuration():
    rng = np.random.default_rng(1)
    model = _family()
    data = _data(_additive_truth(), rng, 20, 40)
    counts = _counts(model, data)
    table = fit_pooled(model, "S", counts, 0.0, C=2.0)
    s, a, b = (data[c].to_numpy() for c in ("S", "A", "B"))
    prev = np.r_[-1, s[:-1]]
    prev[data["run"].ne(data["run"].shift()).to_numpy()] = -1
    for g in range(3):
        rows = prev == g
        lr = LogisticRegression(C=2.0, max_iter=2000, tol=1e-8).fit(_one_hot(a[rows], b[rows]), s[rows])
        want = np.zeros((12, 3))
        want[:, lr.classes_] = lr.predict_proba(_GRID)
        # the rows' own counts are the sample weights: same fit as one sample per row
        np.testing.assert_allclose(table[g].reshape(12, 3), want, atol=2e-4)


def test_recovers_an_additive_truth_and_beats_counting_on_unseen_rows():
    rng = np.random.default_rng(2)
    truth = _additive_truth()
    model = _family()
    data = _data(truth, rng, 150, 60)
    counts = _counts(model, data)
    table = fit_pooled(model, "S", counts, 1.0)
    err = np.abs(table - truth)
    assert err.mean() < 0.02 and err.max() < 0.08
    np.testing.assert_allclose(table.sum(-1), 1.0)
    # a configuration hidden from the data is still predicted from its parents' terms
    masked = counts.copy()
    masked[0, 2, 3] = 0
    pooled_row = fit_pooled(model, "S", masked, 1.0)[0, 2, 3]
    counting_row = (masked[0, 2, 3] + 1.0) / (masked[0, 2, 3] + 1.0).sum()
    kl = lambda p: float(np.sum(truth[0, 2, 3] * np.log(truth[0, 2, 3] / p)))  # noqa: E731
    assert kl(pooled_row) < 0.02 < kl(counting_row)


def test_structural_zeros_stay_zero_and_an_unseen_group_takes_the_prior():
    rng = np.random.default_rng(3)
    model = _family()
    data = _data(_additive_truth(), rng, 10, 30)
    counts = _counts(model, data)
    counts[1, ..., 2] = 0.0
    counts[2] = 0.0  # no data from S = 2
    cpd = model.transition["S"].copy()
    cpd[1, ..., 2] = 0.0  # S: 1 -> 2 impossible
    cpd /= cpd.sum(-1, keepdims=True)
    model.set_cpds(transition={"S": cpd})
    table = fit_pooled(model, "S", counts, 0.5)
    assert np.all(table[1, ..., 2] == 0)
    np.testing.assert_allclose(table.sum(-1), 1.0)
    np.testing.assert_allclose(table[2], 1.0 / 3)


def test_em_with_a_pooled_cpd_never_lowers_the_objective():
    rng = np.random.default_rng(4)
    model = _family(hidden=True, rng=rng)
    data = _data(_additive_truth(), rng, 8, 30, hidden=True)
    with warnings.catch_warnings():
        warnings.simplefilter("error", ConvergenceWarning)
        fitted = model.copy().fit(data, max_iter=10, tol=0.0, pseudo_count=0.5,
                                  rng=np.random.default_rng(5))
    h = np.array(fitted.log_likelihood_history_)
    assert np.all(np.diff(h[1:]) >= -1e-9 * np.abs(h[2:]))
    np.testing.assert_allclose(fitted.transition["S"], fit_pooled(fitted, "S", _counts(fitted, data), 0.5))


def test_confidence_counts_are_the_smallest_parent_value_count():
    rng = np.random.default_rng(6)
    model = _family()
    data = _data(_additive_truth(), rng, 5, 20)
    counts = _counts(model, data)
    conf = confidence_counts(model, {"S": counts})["S"]
    rows = counts.sum(-1)
    for g in range(3):
        for a in range(3):
            for b in range(4):
                want = min(rows[g, a, :].sum(), rows[g, :, b].sum())
                assert conf[g, a, b].sum() == pytest.approx(want)


def test_unknown_pooled_name_is_a_model_error():
    model = _family()
    model.metadata[POOLED_KEY] = ["A"]
    with pytest.raises(ModelError, match="'A'"):
        confidence_counts(model, {"S": np.zeros(model.transition["S"].shape)})


def test_pooled_metadata_survives_save_and_load(tmp_path):
    model = _family()
    model.save(tmp_path / "m.dbn")
    assert DBN.load(tmp_path / "m.dbn").metadata[POOLED_KEY] == ["S"]


def _repeated_fit(counts_g, C):
    """sklearn on one sample per count (the integer counts of one group), one-hot A then B."""
    cells = np.argwhere(counts_g > 0)
    reps = counts_g[tuple(cells.T)].astype(int)
    a, b, s = (np.repeat(cells[:, j], reps) for j in range(3))
    lr = LogisticRegression(C=C, max_iter=2000, tol=1e-8).fit(_one_hot(a, b), s)
    out = np.zeros((12, 3))
    out[:, lr.classes_] = lr.predict_proba(_GRID)
    return out.reshape(3, 4, 3)


def test_a_group_that_saw_two_values_is_the_binary_logistic_model_with_the_prior_floor():
    rng = np.random.default_rng(7)
    model = _family()
    counts = rng.integers(0, 6, model.transition["S"].shape).astype(float)
    counts[0, ..., 2] = 0.0  # from S = 0 only values 0 and 1 were seen
    a = 0.7
    table = fit_pooled(model, "S", counts, a, C=1.5)
    n = counts[0].sum()
    want = (n * _repeated_fit(counts[0], 1.5) + a) / (n + 3 * a)  # u uniform, total pseudo-count 3a
    np.testing.assert_allclose(table[0], want, atol=2e-4)
    np.testing.assert_allclose(table[0, ..., 2], a / (n + 3 * a))


def test_a_structural_zero_of_one_row_stays_zero_and_the_prior_avoids_it():
    rng = np.random.default_rng(8)
    model = _family()
    cpd = model.transition["S"].copy()
    cpd[1, ..., 2] = 0.0  # S: 1 -> 2 impossible everywhere
    cpd[2, 0, 0, 1] = 0.0  # and S: 2 -> 1 only when A = 0 and B = 0
    cpd /= cpd.sum(-1, keepdims=True)
    model.set_cpds(transition={"S": cpd})
    counts = rng.integers(0, 6, cpd.shape).astype(float) * (cpd > 0)
    counts[1, ..., 1] = 0.0  # from S = 1 only value 0 seen: the allowed unseen value 1 takes the floor
    a = 0.5
    table = fit_pooled(model, "S", counts, a)
    np.testing.assert_allclose(table.sum(-1), 1.0)
    assert table[2, 0, 0, 1] == 0 and np.all(table[2].reshape(-1, 3)[1:, 1] > 0)
    assert np.all(table[1, ..., 2] == 0)
    n = counts[1].sum()  # two allowed values: total pseudo-count 2a, u = (1/2, 1/2)
    np.testing.assert_allclose(table[1, ..., 1], a / (n + 2 * a))


def test_a_cpd_pooled_over_its_own_previous_value_alone_is_the_smoothed_frequency():
    model = DBN([Variable.with_cardinality("S", 3)], {"S": [("S", 1)]}, metadata={POOLED_KEY: ["S"]})
    counts = np.array([[5.0, 3.0, 0.0], [0.0, 4.0, 4.0], [1.0, 1.0, 6.0]])
    table = fit_pooled(model, "S", counts, 0.5)
    want = (counts + 0.5) / (counts.sum(-1, keepdims=True) + 1.5)
    np.testing.assert_allclose(table, want)


def test_the_fit_is_the_same_fresh_or_from_the_cache():
    from dbnlab.learning import pooled

    rng = np.random.default_rng(9)
    model = _family()
    counts = rng.integers(1, 6, model.transition["S"].shape).astype(float)
    cases = [(counts, 0.5, 1.0), (counts * 3.0, 0.5, 1.0), (counts, 2.0, 1.0), (counts, 0.5, 0.05)]
    pooled._CACHE.clear()
    fresh = []
    for c, a, C in cases:
        fresh.append(fit_pooled(model, "S", c, a, C=C))
        pooled._CACHE.clear()
    for (c, a, C), want in zip(cases, fresh):  # now each after the others, the cache filled
        got = fit_pooled(model, "S", c, a, C=C)
        np.testing.assert_array_equal(got, want)
        got[...] = 0.0  # the caller's copy: changing it leaves the cached fit alone
        hit = fit_pooled(model, "S", c, a, C=C)
        np.testing.assert_array_equal(hit, want)
        hit[...] = 0.0  # also a copy when it came from the cache
        np.testing.assert_array_equal(fit_pooled(model, "S", c, a, C=C), want)
    assert not np.allclose(fresh[0], fresh[1]) and not np.allclose(fresh[0], fresh[2])
    assert not np.allclose(fresh[0], fresh[3])


def test_counts_without_hidden_variables_are_kept_read_only_and_still_right():
    """The E-step keeps the counts of a family without hidden variables (they do not depend on
    the model): on one layout, the same read-only arrays at every call, equal to a fresh
    layout's under another model; the families with hidden variables still follow the model."""
    from dbnlab.inference import exact

    rng = np.random.default_rng(8)
    model = _family(hidden=True, rng=rng)
    data = _data(_additive_truth(), rng, 6, 12, hidden=True)
    lay = exact.layout(model, data)
    first = exact.expected_counts(lay, model)
    other = model.copy()
    other.randomize(rng=np.random.default_rng(9))
    again = exact.expected_counts(lay, other)
    fresh = exact.expected_counts(exact.layout(other, data), other)
    assert ("S", "transition") in lay.fixed_keys and ("Y", "transition") not in lay.fixed_keys
    assert again.transition["S"] is first.transition["S"]
    assert not again.transition["S"].flags.writeable
    for table in ("transition", "initial"):
        for n in other.names:
            np.testing.assert_array_equal(getattr(again, table)[n], getattr(fresh, table)[n],
                                          err_msg=f"{table} {n}")
    assert not np.array_equal(again.transition["H"], first.transition["H"])
    assert again.log_likelihood == fresh.log_likelihood


def test_a_read_only_counts_array_is_fitted_like_a_writeable_copy():
    """fit_pooled remembers the key of a read-only counts array (no rescan at every EM
    iteration); the fit is the same as for a writeable copy, and a writeable array changed in
    place between two fits is fitted anew."""
    rng = np.random.default_rng(4)
    model = _family()
    counts = _counts(model, _data(_additive_truth(), rng, 10, 30))
    frozen = counts.copy()
    frozen.flags.writeable = False
    a = fit_pooled(model, "S", frozen, 1.0)
    b = fit_pooled(model, "S", frozen, 1.0)
    np.testing.assert_array_equal(a, b)
    np.testing.assert_array_equal(fit_pooled(model, "S", counts, 1.0), a)
    counts[0, 0, 0] += 5.0
    changed = fit_pooled(model, "S", counts, 1.0)
    assert not np.array_equal(changed, a)


def _interacting_truth():
    """P(S[t] | S[t-1], A, B) with an A x B term in the log-odds besides the additive ones."""
    rng = np.random.default_rng(10)
    wa, wb, b0 = rng.normal(0, 1.0, (3, 3, 3)), rng.normal(0, 1.0, (3, 4, 3)), rng.normal(0, 1, (3, 3))
    wab = rng.normal(0, 1.5, (3, 3, 4, 3))
    logit = b0[:, None, None, :] + wa[:, :, None, :] + wb[:, None, :, :] + wab
    p = np.exp(logit - logit.max(-1, keepdims=True))
    return p / p.sum(-1, keepdims=True)


def _with_pair(model, pair=(("A", 0), ("B", 0))):
    model.metadata[INTERACTIONS_KEY] = {"S": [[list(r) for r in pair]]}
    return model


def test_an_interaction_is_the_logistic_model_with_a_term_per_joint_value():
    rng = np.random.default_rng(11)
    model = _with_pair(_family())
    data = _data(_interacting_truth(), rng, 20, 40)
    table = fit_pooled(model, "S", _counts(model, data), 0.0, C=2.0)
    s, a, b = (data[c].to_numpy() for c in ("S", "A", "B"))
    prev = np.r_[-1, s[:-1]]
    prev[data["run"].ne(data["run"].shift()).to_numpy()] = -1

    def design(a, b):
        z = np.zeros((a.size, 19))
        z[:, :7] = _one_hot(a, b)
        z[np.arange(a.size), 7 + 4 * a + b] = 1
        return z

    grid_a, grid_b = (g.ravel() for g in np.meshgrid(np.arange(3), np.arange(4), indexing="ij"))
    for g in range(3):
        rows = prev == g
        lr = LogisticRegression(C=2.0, max_iter=5000, tol=1e-10).fit(design(a[rows], b[rows]), s[rows])
        want = np.zeros((12, 3))
        want[:, lr.classes_] = lr.predict_proba(design(grid_a, grid_b))
        np.testing.assert_allclose(table[g].reshape(12, 3), want, atol=2e-4)
    # the pair named the other way round is the same model
    swapped = fit_pooled(_with_pair(_family(), (("B", 0), ("A", 0))), "S", _counts(model, data), 0.0, C=2.0)
    np.testing.assert_allclose(swapped, table, atol=1e-6)


def test_an_interaction_recovers_a_truth_that_the_additive_fit_cannot():
    rng = np.random.default_rng(12)
    truth = _interacting_truth()
    data = _data(truth, rng, 150, 60)
    additive = fit_pooled(_family(), "S", _counts(_family(), data), 1.0)
    paired = fit_pooled(_with_pair(_family()), "S", _counts(_family(), data), 1.0)
    err_add, err_pair = np.abs(additive - truth).mean(), np.abs(paired - truth).mean()
    assert err_pair < 0.02 < err_add
    np.testing.assert_allclose(paired.sum(-1), 1.0)


@pytest.mark.parametrize("pair, match", [
    ((("A", 0), ("C", 0)), "is not a pair of its parents"),
    ((("A", 0), ("A", 0)), "two distinct parents"),
    ((("S", 1), ("A", 0)), "other than its own previous value"),
    ((("A", 0),), "is not a pair"),
])
def test_a_bad_interaction_is_a_model_error(pair, match):
    model = _family()
    model.metadata[INTERACTIONS_KEY] = {"S": [[list(r) for r in pair]]}
    with pytest.raises(ModelError, match=match):
        fit_pooled(model, "S", np.ones(model.transition["S"].shape), 0.5)


@pytest.mark.parametrize("spec", ["nonsense", {"S": "A x B"}, [["A", 0], ["B", 0]]])
def test_malformed_interaction_metadata_is_a_model_error(spec):
    model = _family()
    model.metadata[INTERACTIONS_KEY] = spec
    with pytest.raises(ModelError, match="must map a variable to a list of parent pairs"):
        confidence_counts(model, {"S": np.ones(model.transition["S"].shape)})


def test_confidence_counts_with_an_interaction_also_rest_on_the_joint_value_count():
    rng = np.random.default_rng(13)
    model = _with_pair(_family())
    data = _data(_additive_truth(), rng, 5, 20)
    counts = _counts(model, data)
    conf = confidence_counts(model, {"S": counts})["S"]
    rows = counts.sum(-1)
    single = np.minimum(rows.sum(axis=2, keepdims=True), rows.sum(axis=1, keepdims=True))
    assert (rows < single).any()  # the joint value's count binds somewhere
    for g in range(3):
        for a in range(3):
            for b in range(4):
                want = min(rows[g, a, :].sum(), rows[g, :, b].sum(), rows[g, a, b])
                assert conf[g, a, b].sum() == pytest.approx(want)


def test_interactions_survive_save_and_load_and_refit_the_same(tmp_path):
    rng = np.random.default_rng(14)
    model = _with_pair(_family())
    data = _data(_interacting_truth(), rng, 10, 30)
    model.save(tmp_path / "m.dbn")
    loaded = DBN.load(tmp_path / "m.dbn")
    assert loaded.metadata[INTERACTIONS_KEY] == {"S": [[["A", 0], ["B", 0]]]}
    np.testing.assert_array_equal(fit_pooled(loaded, "S", _counts(loaded, data), 0.5),
                                  fit_pooled(model, "S", _counts(model, data), 0.5))
