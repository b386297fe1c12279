"""pyAgrum's junction-tree inference on the unrolled network as a peer of exact inference.

A navigation-shaped DBN (two hidden variables, a hidden environment causing observed
environment variables, a hidden state driven by a control root, observed variables with their
own previous values and cross-lag links) over several runs of 7-20 steps, with missing cells:
too long for brute-force enumeration, small enough for pyAgrum's ``LazyPropagation`` on the
unrolled ``BayesNet`` (:mod:`dbnlab.model.pyagrum_io`)."""

import numpy as np
import pandas as pd
import pytest

from dbnlab import DBN, Variable
from dbnlab.errors import ModelError, ParameterError
from dbnlab.model.pyagrum_io import evidence, node_name

from . import oracle

gum = pytest.importorskip("pyagrum")

LENGTHS = (12, 20, 7)


def _model(rng: np.random.Generator) -> DBN:
    variables = [
        Variable("u", ("slow", "fast")),
        Variable("g", ("a", "b", "c")),
        Variable("he", ("open", "tight"), hidden=True),
        Variable("hs", ("calm", "busy", "stuck"), hidden=True),
        Variable("e1", ("near", "mid", "far")),
        Variable("e2", ("few", "many")),
        Variable("r", ("lo", "mid", "hi")),
        Variable("s", ("begin", "normal", "end")),
    ]
    parents = {
        "he": [("he", 1), ("hs", 1)],
        "hs": [("hs", 1), "he", "u"],
        "e1": ["he", ("e1", 1)],
        "e2": ["he"],
        "r": ["hs", ("r", 1), "g"],
        "s": ["hs", ("s", 1), ("r", 1)],
    }
    return DBN.random(variables, parents, rng=rng)


def _data(model: DBN, rng: np.random.Generator, *, missing: float) -> pd.DataFrame:
    df = model.sample(list(LENGTHS), rng=rng)
    for c in model.observed:
        if missing > 0:
            df[c] = df[c].astype(object)
            df.loc[rng.random(len(df)) < missing, c] = None
    return df


def _runs(df: pd.DataFrame) -> list[pd.DataFrame]:
    return [part.reset_index(drop=True) for _, part in df.groupby("run", sort=False)]


def _inference(model: DBN, run: pd.DataFrame, **kwargs) -> tuple[object, object]:
    bn = model.to_pyagrum(len(run))
    ie = gum.LazyPropagation(bn)
    ie.setEvidence(evidence(model, run, **kwargs))
    ie.makeInference()
    return bn, ie


@pytest.fixture(scope="module")
def case():
    rng = np.random.default_rng(11)
    model = _model(rng)
    return model, _data(model, rng, missing=0.1)


def test_unrolled_network_holds_the_tied_cpds(case):
    model, _ = case
    bn = model.to_pyagrum(3)
    assert bn.size() == 3 * len(model.names)
    assert set(bn.parents(node_name("hs", 2))) == {bn.idFromName(n) for n in ("hs#1", "he#2", "u#2")}
    assert set(bn.parents(node_name("hs", 0))) == {bn.idFromName(n) for n in ("he#0", "u#0")}
    cpt = bn.cpt(node_name("r", 2))
    for k, (hs, r1, g) in enumerate([(0, 2, 1), (2, 0, 2), (1, 1, 0)]):
        inst = {"hs#2": hs, "r#1": r1, "g#2": g}
        np.testing.assert_allclose(cpt[inst], model.transition["r"][hs, r1, g], atol=1e-15, err_msg=str(k))


def test_log_likelihood_equals_pyagrum_evidence_probability(case):
    model, df = case
    peer = sum(np.log(_inference(model, run)[1].evidenceProbability()) for run in _runs(df))
    assert np.isfinite(peer)
    np.testing.assert_allclose(model.log_likelihood(df), peer, rtol=0, atol=1e-9)


def test_smoothing_equals_pyagrum_posteriors(case):
    model, df = case
    ours = model.smooth(df)
    row = 0
    for run in _runs(df):
        _, ie = _inference(model, run)
        for t in range(len(run)):
            for h in model.hidden:
                np.testing.assert_allclose(ours[h][row + t], ie.posterior(node_name(h, t)).toarray(), atol=1e-10)
        row += len(run)


def test_filtering_equals_pyagrum_posteriors_on_the_rows_so_far(case):
    model, df = case
    ours = model.filter(df)
    row = 0
    for run in _runs(df):
        bn = model.to_pyagrum(len(run))
        ie = gum.LazyPropagation(bn)
        for t in range(len(run)):
            ie.setEvidence(evidence(model, run, until=t + 1))
            ie.makeInference()
            for h in model.hidden:
                np.testing.assert_allclose(ours[h][row + t], ie.posterior(node_name(h, t)).toarray(), atol=1e-10)
        row += len(run)


def test_one_step_prediction_equals_pyagrum_posteriors(case):
    model, df = case
    ours = model.predict_next(df)
    row = 0
    for run in _runs(df):
        bn = model.to_pyagrum(len(run))
        ie = gum.LazyPropagation(bn)
        for t in range(len(run)):
            ev = evidence(model, run, until=t)  # the rows before t ...
            ev.update({node_name(r, t): str(run[r].iloc[t]) for r in model.roots  # ... the roots at t
                       if run[r].iloc[t] is not None})
            ie.setEvidence(ev)
            ie.makeInference()
            for x in model.observed:
                if x in model.roots:
                    continue
                np.testing.assert_allclose(ours[x][row + t], ie.posterior(node_name(x, t)).toarray(),
                                           atol=1e-10, err_msg=f"{x} at step {t}")
        row += len(run)


def test_viterbi_equals_pyagrum_most_probable_explanation():
    rng = np.random.default_rng(5)
    model = _model(rng)
    df = _data(model, rng, missing=0.0)
    ours = model.viterbi(df)
    row = 0
    for run in _runs(df):
        bn, ie = _inference(model, run)
        mpe = ie.mpe()
        theirs = {h: [model.states(h)[mpe[node_name(h, t)]] for t in range(len(run))] for h in model.hidden}
        for h in model.hidden:
            assert list(ours[h].iloc[row:row + len(run)].astype(str)) == theirs[h], h
        # and the path's joint probability is pyAgrum's: a tie could not hide a worse path
        full = np.array([[model.states(n).index(str(run[n].iloc[t])) if n in model.observed
                          else model.states(n).index(str(ours[n].iloc[row + t])) for n in model.names]
                         for t in range(len(run))])
        joint = oracle.joint_logprob(model, full[None])[0]
        np.testing.assert_allclose(joint - np.log(ie.evidenceProbability()),
                                   ie.mpeLog2Posterior()[1] * np.log(2.0), atol=1e-8)
        row += len(run)


def test_unroll_and_evidence_reject_bad_input(case):
    model, df = case
    with pytest.raises(ParameterError, match="n_steps"):
        model.to_pyagrum(0)
    bad = _runs(df)[0].copy()
    bad["e1"] = bad["e1"].astype(object)
    bad.loc[2, "e1"] = "nowhere"
    with pytest.raises(ModelError, match=r"'e1' at step 2 is 'nowhere'"):
        evidence(model, bad)
    with pytest.raises(ModelError, match="not variables"):
        evidence(model, bad.assign(nope="x"), columns=["e1", "nope"])
