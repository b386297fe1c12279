"""Exact inference equals brute-force enumeration over every hidden sequence (tiny models)."""

import numpy as np
import pandas as pd
import pytest

from dbnlab.errors import DataError, ModelError
from dbnlab.inference import exact
from dbnlab.model.data import encode

from . import oracle

TOL = 1e-9


def _sample_values(model, T, rng):
    """One run of observed values (T, n_vars), hidden columns -1, by ancestral sampling."""
    vals = np.zeros((T, len(model.names)), dtype=np.int64)
    for t in range(T):
        order = model.initial_order if t == 0 else model.order
        for n in order:
            j = model.index(n)
            if t == 0:
                idx = tuple(vals[0, model.index(p)] for p in model.initial_parents[n])
                p = model.initial[n][idx]
            else:
                idx = tuple(vals[t - lag, model.index(q)] for q, lag in model.parents[n])
                p = model.transition[n][idx]
            vals[t, j] = rng.choice(len(p), p=p)
    for h in model.hidden:
        vals[:, model.index(h)] = -1
    return vals


def _frame(model, runs):
    cols = {n: [] for n in model.observed}
    run = []
    for r, v in enumerate(runs):
        for n in model.observed:
            cols[n].extend(pd.array(np.where(v[:, model.index(n)] >= 0, v[:, model.index(n)], -1)
                                    ).tolist())
        run.extend([f"r{r}"] * len(v))
    df = pd.DataFrame({n: pd.array([None if x < 0 else int(x) for x in c], dtype="Int64")
                       for n, c in cols.items()})
    df["run"] = run
    return df


def _barren_na(model, v, rng):
    """Blank some trailing entries of leaf-like patterns: the last row's observed values."""
    v = v.copy()
    obs = [model.index(n) for n in model.observed if n not in model.roots]
    k = int(rng.integers(1, len(obs) + 1))
    for j in rng.choice(obs, size=k, replace=False):
        v[-1, j] = -1
    return v


def _assert_marginals_match(model, runs, filt, smooth, pred):
    """The filtering and smoothing marginals of every hidden variable and the one-step forecasts
    of every observed one, ``runs`` stacked in order, equal those by enumeration."""
    row = 0
    for v in runs:
        sl = slice(row, row + len(v))
        f_ref, s_ref = oracle.filter_marginals(model, v), oracle.smooth_marginals(model, v)
        for h in model.hidden:
            np.testing.assert_allclose(filt[h][sl], f_ref[h], atol=TOL, rtol=0)
            np.testing.assert_allclose(smooth[h][sl], s_ref[h], atol=TOL, rtol=0)
        for x, ref in oracle.predict_next(model, v).items():
            np.testing.assert_allclose(pred[x][sl], ref, atol=TOL, rtol=0)
        row += len(v)


@pytest.fixture(params=["whole", "gathered"])
def log_mode(request, monkeypatch):
    """Run a test with each CPD's logarithm taken on the whole table (the default for small
    tables) and on the entries the gathers read (the path of tables beyond
    ``exact.LOG_WHOLE_ENTRIES`` entries)."""
    if request.param == "gathered":
        monkeypatch.setattr(exact, "LOG_WHOLE_ENTRIES", 0)
    return request.param


@pytest.mark.parametrize("seed", range(8))
def test_all_queries_match_enumeration(seed, log_mode):
    rng = np.random.default_rng(seed)
    model = oracle.random_tiny_model(rng)
    runs = [_sample_values(model, int(rng.integers(2, 6)), rng) for _ in range(3)]
    runs.append(_sample_values(model, 1, rng))
    if seed % 2:
        runs[0] = _barren_na(model, runs[0], rng)
    df = _frame(model, runs)
    ll = model.log_likelihood(df)
    assert ll == pytest.approx(sum(oracle.log_likelihood(model, v) for v in runs), abs=TOL)
    filt = model.filter(df)
    smooth = model.smooth(df)
    pred = model.predict_next(df)
    path = model.viterbi(df)
    assert path.index.equals(df.index)
    row = 0
    for v in runs:
        T = len(v)
        sl = slice(row, row + T)
        f_ref = oracle.filter_marginals(model, v)
        s_ref = oracle.smooth_marginals(model, v)
        for h in model.hidden:
            np.testing.assert_allclose(filt[h][sl], f_ref[h], atol=TOL, rtol=0)
            np.testing.assert_allclose(smooth[h][sl], s_ref[h], atol=TOL, rtol=0)
        p_ref = oracle.predict_next(model, v)
        for x, ref in p_ref.items():
            np.testing.assert_allclose(pred[x][sl], ref, atol=TOL, rtol=0)
        best, _ = oracle.viterbi_score(model, v)
        ours = np.stack([path[h].cat.codes.to_numpy()[sl] for h in model.hidden], axis=1)
        mine, _ = oracle.viterbi_score(model, v, hidden_path=ours)
        assert mine == pytest.approx(best, abs=TOL)
        row += T
    # roots: one-hot on the given value
    u = encode(model, df).values[:, model.index("U")]
    np.testing.assert_array_equal(pred["U"].argmax(axis=1), u)


@pytest.mark.parametrize("seed", range(4))
def test_intra_slice_observed_parents(seed):
    rng = np.random.default_rng(100 + seed)
    model = oracle.random_tiny_model(rng, intra_observed=True)
    runs = [_sample_values(model, 4, rng), _sample_values(model, 3, rng)]
    df = _frame(model, runs)
    assert model.log_likelihood(df) == pytest.approx(
        sum(oracle.log_likelihood(model, v) for v in runs), abs=TOL)
    smooth = model.smooth(df)
    ref = oracle.smooth_marginals(model, runs[1])
    for h in model.hidden:
        np.testing.assert_allclose(smooth[h][4:], ref[h], atol=TOL, rtol=0)


def test_hidden_evidence_clamps_the_state():
    rng = np.random.default_rng(7)
    model = oracle.random_tiny_model(rng)
    v = _sample_values(model, 4, rng)
    df = _frame(model, [v])
    h = np.zeros(4, dtype=object)
    h[:] = None
    h[2] = "1"
    df_e = df.assign(H2=h)
    vv = v.copy()
    vv[2, model.index("H2")] = 1
    assert model.log_likelihood(df_e, hidden_evidence=True) == pytest.approx(
        oracle.log_likelihood(model, vv), abs=TOL)
    sm = model.smooth(df_e, hidden_evidence=True)
    np.testing.assert_allclose(sm["H2"][2], [0.0, 1.0], atol=TOL)
    np.testing.assert_allclose(sm["H1"], oracle.smooth_marginals(model, vv)["H1"], atol=TOL)


@pytest.mark.parametrize("seed", range(4))
def test_interior_missing_values_match_enumeration(seed, log_mode):
    """Missing values that present ones depend on (a root, an observed parent at t-1) are summed
    out exactly (their variables are promoted to clamped hidden variables)."""
    rng = np.random.default_rng(300 + seed)
    model = oracle.random_tiny_model(rng)
    runs = [_sample_values(model, 4, rng), _sample_values(model, 3, rng)]
    runs[0][1, model.index("U")] = -1  # U is a parent of H1 at t
    obs = [n for n in model.observed if n != "U"]
    runs[1][int(rng.integers(0, 2)), model.index(obs[seed % len(obs)])] = -1
    df = _frame(model, runs)
    assert model.log_likelihood(df) == pytest.approx(
        sum(oracle.log_likelihood(model, v) for v in runs), abs=TOL)
    filt, smooth, pred = model.filter(df), model.smooth(df), model.predict_next(df)
    assert set(filt) == set(model.hidden)
    _assert_marginals_match(model, runs, filt, smooth, pred)
    assert list(model.viterbi(df).columns) == list(model.hidden)


@pytest.mark.parametrize("seed", range(3))
def test_predict_next_sums_out_trailing_missing_values(seed):
    """Missing values at the end of a run, which no present value depends on, are still
    conditioning values of the next step's forecast: summed out as interior ones are."""
    rng = np.random.default_rng(400 + seed)
    model = oracle.random_tiny_model(rng)
    v = _sample_values(model, 4, rng)
    for n in model.observed:
        if n not in model.roots:
            v[2:, model.index(n)] = -1
    pred = model.predict_next(_frame(model, [v]))
    for x, ref in oracle.predict_next(model, v).items():
        np.testing.assert_allclose(pred[x], ref, atol=TOL, rtol=0)


def test_missing_values_beyond_the_exact_limit_point_to_particles(monkeypatch):
    rng = np.random.default_rng(3)
    model = oracle.random_tiny_model(rng)
    v = _sample_values(model, 4, rng)
    v[1, model.index("U")] = -1
    df = _frame(model, [v])
    monkeypatch.setattr(exact, "MAX_JOINT_STATES", 4)
    with pytest.raises(DataError, match=r"'U'.*row 1.*particle"):
        model.log_likelihood(df)


def _summary_model(rng):
    """A hidden variable summarising a same-slice observed variable (X1 -> H1) and an observed
    variable with a same-slice observed parent (X2 -> X3): both summed out by predict_next."""
    from dbnlab import DBN, Variable

    variables = [
        Variable.with_cardinality("H1", int(rng.integers(2, 4)), hidden=True),
        Variable.with_cardinality("H2", 2, hidden=True),
        Variable.with_cardinality("U", 2),
        Variable.with_cardinality("X1", 3),
        Variable.with_cardinality("X2", 2),
        Variable.with_cardinality("X3", 3),
    ]
    parents = {
        "H1": [("H1", 1), ("X1", 0), ("U", 0)],
        "H2": [("H2", 1), ("H1", 0)],
        "X1": [("X1", 1), ("H2", 1)],
        "X2": [("X2", 1), ("H1", 1), ("U", 0)],
        "X3": [("X2", 0), ("H2", 0), ("X3", 1)],
    }
    return DBN.random(variables, parents, rng=rng)


@pytest.mark.parametrize("seed", range(3))
def test_predict_next_sums_out_same_slice_observed_parents(seed):
    rng = np.random.default_rng(200 + seed)
    model = _summary_model(rng)
    runs = [_sample_values(model, int(rng.integers(2, 5)), rng) for _ in range(2)]
    df = _frame(model, runs)
    pred = model.predict_next(df)
    row = 0
    for v in runs:
        ref = oracle.predict_next(model, v)
        for x, r in ref.items():
            np.testing.assert_allclose(pred[x][row : row + len(v)], r, atol=TOL, rtol=0)
        row += len(v)
    assert model.log_likelihood(df) == pytest.approx(
        sum(oracle.log_likelihood(model, v) for v in runs), abs=TOL)


def test_predict_next_refuses_what_it_cannot_sum_out():
    from dbnlab import DBN

    rng = np.random.default_rng(5)
    base = _summary_model(rng)
    # X1 now also a same-slice parent of X3: shared by two factors
    parents = dict(base.parents)
    parents["X3"] = parents["X3"] + (("X1", 0),)
    model = DBN.random(base.variables, parents, rng=rng)
    df = _frame(model, [_sample_values(model, 3, rng)])
    with pytest.raises(ModelError, match="'X1'.*both"):
        model.predict_next(df)
    # X2 with a hidden same-slice parent cannot be summed out for X3
    parents = dict(base.parents)
    parents["X2"] = parents["X2"] + (("H2", 0),)
    model = DBN.random(base.variables, parents, rng=rng)
    df = _frame(model, [_sample_values(model, 3, rng)])
    with pytest.raises(ModelError, match="'X2'.*particle"):
        model.predict_next(df)


def test_pairwise_marginals_match_enumeration():
    rng = np.random.default_rng(21)
    model = oracle.random_tiny_model(rng)
    v = _sample_values(model, 4, rng)
    df = _frame(model, [v])
    pairs = exact.smooth_pairs(model, df)
    joint = exact.smooth_joint(model, df)
    np.testing.assert_array_equal(pairs[0], 0.0)
    np.testing.assert_allclose(pairs[1:].sum(axis=2), joint[:-1], atol=1e-12)
    np.testing.assert_allclose(pairs[1:].sum(axis=1), joint[1:], atol=1e-12)
    # one pair by enumeration: P(H1_{t-1}, H1_t)
    full = oracle.completions(model, v)
    lp = oracle.joint_logprob(model, full)
    w = np.exp(lp - lp.max())
    w /= w.sum()
    i, c1 = model.index("H1"), model.cardinality("H1")
    for t in (1, 3):
        ref = np.zeros((c1, c1))
        np.add.at(ref, (full[:, t - 1, i], full[:, t, i]), w)
        K = pairs.shape[1]
        ours = pairs[t].reshape(c1, K // c1, c1, K // c1).sum(axis=(1, 3))
        np.testing.assert_allclose(ours, ref, atol=TOL)


def _has_lag1_only_observed_factor(model):
    """Some observed variable depends on hidden variables at t-1 only (a factor of h_{t-1})."""
    for x in model.observed:
        hid = {lag for p, lag in model.parents[x] if model.variable(p).hidden}
        if hid == {1}:
            return True
    return False


@pytest.mark.parametrize("seed", [0, 2, 3])
def test_expected_counts_match_enumeration(seed, log_mode):
    """The E-step's expected count of every CPD entry, both slices, is the posterior family
    count by enumeration: hidden transitions, observed children of hidden variables at t, at
    t-1 only, and at both, over runs of several lengths (one of a single row)."""
    rng = np.random.default_rng(seed)
    model = oracle.random_tiny_model(rng)
    assert _has_lag1_only_observed_factor(model)
    runs = [_sample_values(model, T, rng) for T in (4, 3, 1)]
    counts = exact.expected_counts(exact.layout(model, _frame(model, runs)), model)
    ref = [oracle.expected_counts(model, v) for v in runs]
    for n in model.names:
        np.testing.assert_allclose(counts.transition[n], sum(r[0][n] for r in ref), atol=TOL,
                                   rtol=0, err_msg=f"transition {n}")
        np.testing.assert_allclose(counts.initial[n], sum(r[1][n] for r in ref), atol=TOL,
                                   rtol=0, err_msg=f"initial {n}")
    assert counts.log_likelihood == pytest.approx(
        sum(oracle.log_likelihood(model, v) for v in runs), abs=TOL)


def test_viterbi_score_is_the_best_joint_log_probability():
    rng = np.random.default_rng(31)
    model = oracle.random_tiny_model(rng)
    runs = [_sample_values(model, T, rng) for T in (3, 4, 1)]
    df = _frame(model, runs)
    codes, score = exact.viterbi_codes(model, df)
    assert score == pytest.approx(sum(oracle.viterbi_score(model, v)[0] for v in runs), abs=TOL)
    # the score is that of the path returned
    cards = [model.cardinality(h) for h in model.hidden]
    path = np.stack(np.unravel_index(codes, cards), axis=1)
    row, total = 0, 0.0
    for v in runs:
        total += oracle.viterbi_score(model, v, hidden_path=path[row : row + len(v)])[0]
        row += len(v)
    assert score == pytest.approx(total, abs=TOL)


def test_per_run_log_likelihoods_follow_the_runs_of_the_data():
    """``per_run=True``: one value per run in the order the runs appear in the data (not the
    longest-first order the forward pass works in)."""
    rng = np.random.default_rng(32)
    model = oracle.random_tiny_model(rng)
    runs = [_sample_values(model, T, rng) for T in (2, 5, 1, 3)]
    df = _frame(model, runs)
    per_run = exact.log_likelihood(model, df, per_run=True)
    np.testing.assert_allclose(per_run, [oracle.log_likelihood(model, v) for v in runs],
                               atol=TOL, rtol=0)


@pytest.mark.parametrize("seed", range(40))
def test_a_run_with_nothing_observed_has_log_likelihood_zero(seed, log_mode):
    """P(no observation) = 1: a run whose every observed cell is missing scores 0 to rounding,
    and never the few 1e-15 above 0 that the product of its step normalisers can round to;
    beside observed runs it adds nothing to their enumerated log-likelihood."""
    rng = np.random.default_rng(seed)
    model = oracle.random_tiny_model(rng)
    observed = [_sample_values(model, int(rng.integers(1, 5)), rng) for _ in range(2)]
    blank = np.full((int(rng.integers(1, 30)), len(model.names)), -1, dtype=np.int64)
    df = _frame(model, [blank, *observed])
    per_run = exact.log_likelihood(model, df, per_run=True)
    assert -1e-12 <= per_run[0] <= 0.0
    np.testing.assert_allclose(per_run[1:], [oracle.log_likelihood(model, v) for v in observed],
                               atol=TOL, rtol=0)
    assert np.all(per_run <= 0.0)


def test_impossible_data_has_log_likelihood_minus_infinity_and_is_named(log_mode):
    """A row no hidden state can explain: that run's log-likelihood is -inf (not NaN), the
    other runs keep theirs, and the posterior queries name the row and run."""
    rng = np.random.default_rng(33)
    model = oracle.random_tiny_model(rng)
    x = "X1"
    tr = model.transition[x].copy()
    tr[..., -1] = 0.0  # the last value of X1 is impossible after the first row
    tr /= tr.sum(axis=-1, keepdims=True)
    model.set_cpds(transition={x: tr})
    runs = [_sample_values(model, 4, rng), _sample_values(model, 5, rng)]
    runs[1][2, model.index(x)] = model.cardinality(x) - 1
    df = _frame(model, runs)
    per_run = exact.log_likelihood(model, df, per_run=True)
    assert per_run[0] == pytest.approx(oracle.log_likelihood(model, runs[0]), abs=TOL)
    assert per_run[1] == -np.inf
    assert model.log_likelihood(df) == -np.inf
    for query in (model.filter, model.smooth, model.viterbi):
        with pytest.raises(DataError, match="probability zero.*row 6 of run 'r1'"):
            query(df)


def _static_hidden_model(rng):
    """Hidden variables without hidden parents at t-1 (no pair factors): H driven by the root
    and an observed variable at t-1, G by H at t; Y depends on H at t-1 only."""
    from dbnlab import DBN, Variable

    variables = [
        Variable.with_cardinality("U", 2),
        Variable.with_cardinality("H", 3, hidden=True),
        Variable.with_cardinality("G", 2, hidden=True),
        Variable.with_cardinality("X", 3),
        Variable.with_cardinality("Y", 2),
    ]
    parents = {"H": [("U", 0), ("X", 1)], "G": [("H", 0)], "X": [("G", 0), ("X", 1)],
               "Y": [("H", 1)]}
    return DBN.random(variables, parents, rng=rng)


def test_hidden_variables_without_lag_one_hidden_parents_match_enumeration():
    rng = np.random.default_rng(34)
    model = _static_hidden_model(rng)
    runs = [_sample_values(model, T, rng) for T in (4, 2, 3)]
    df = _frame(model, runs)
    assert exact.potentials(exact.layout(model, df), model).pair == []
    assert model.log_likelihood(df) == pytest.approx(
        sum(oracle.log_likelihood(model, v) for v in runs), abs=TOL)
    filt, smooth, pred = model.filter(df), model.smooth(df), model.predict_next(df)
    _, score = exact.viterbi_codes(model, df)
    assert score == pytest.approx(sum(oracle.viterbi_score(model, v)[0] for v in runs), abs=TOL)
    counts = exact.expected_counts(exact.layout(model, df), model)
    _assert_marginals_match(model, runs, filt, smooth, pred)
    ref = [oracle.expected_counts(model, v) for v in runs]
    for n in model.names:
        np.testing.assert_allclose(counts.transition[n], sum(r[0][n] for r in ref), atol=TOL)


def test_predict_next_of_a_missing_root_is_its_distribution_given_the_past():
    """A root missing at row t is forecast by P(U_t | rows < t): its initial CPD on the first
    row of a run, its transition CPD afterwards (by enumeration, the past summed out)."""
    rng = np.random.default_rng(35)
    model = oracle.random_tiny_model(rng)
    runs = [_sample_values(model, 4, rng), _sample_values(model, 3, rng)]
    u = model.index("U")
    runs[0][2, u] = -1
    runs[1][0, u] = -1
    df = _frame(model, runs)
    pred = model.predict_next(df)
    for r, t, row in ((0, 2, 2), (1, 0, 4)):
        v = runs[r]
        past = oracle.log_likelihood(model, v[:t]) if t else 0.0
        ref = []
        for c in range(model.cardinality("U")):
            w = np.full((t + 1, v.shape[1]), -1, dtype=np.int64)
            w[:t] = v[:t]
            w[t, u] = c
            ref.append(np.exp(oracle.log_likelihood(model, w) - past))
        np.testing.assert_allclose(pred["U"][row], ref, atol=TOL, rtol=0)
    assert not np.allclose(model.initial["U"], model.transition["U"])


def test_logarithms_of_gathered_entries_are_those_of_the_whole_table(monkeypatch):
    """The log-likelihood, the posteriors and the expected counts are bit for bit the same
    whether each CPD's logarithm is taken on the whole table or on the entries read."""
    rng = np.random.default_rng(5)
    model = oracle.random_tiny_model(rng)
    tr = model.transition["X1"].copy()
    tr[..., 0] = 0.0  # structural zeros: log 0 = -inf on both paths
    tr /= tr.sum(axis=-1, keepdims=True)
    model.set_cpds(transition={"X1": tr})
    runs = [_barren_na(model, _sample_values(model, T, rng), rng) for T in (6, 4, 5)]
    df = _frame(model, runs)

    def queries():
        counts = exact.expected_counts(exact.layout(model, df), model)
        return (exact.log_likelihood(model, df, per_run=True), model.smooth(df),
                model.predict_next(df), counts.transition, counts.initial)

    whole = queries()
    monkeypatch.setattr(exact, "LOG_WHOLE_ENTRIES", 0)
    gathered = queries()
    np.testing.assert_array_equal(gathered[0], whole[0])
    for a, b in zip(gathered[1:], whole[1:]):
        assert a.keys() == b.keys()
        for k in a:
            np.testing.assert_array_equal(a[k], b[k], err_msg=str(k))
