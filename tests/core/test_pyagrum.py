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
            df.loc[rng.random(len(df)) < missing, c] = None if c != "e1" else pd.NA
    return df


def _runs(df: pd.DataFrame) -> list[pd.DataFrame]:
    return [part.reset_index(drop=True) for _, part in df.groupby("run", sort=False)]


def _inference(model: DBN, run: pd.DataFrame) -> tuple[object, object]:
    """The unrolled network of one run and pyAgrum's inference given all of the run."""
    bn = model.to_pyagrum(len(run))
    ie = gum.LazyPropagation(bn)
    ie.setEvidence(evidence(model, run))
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


def _each_step_against_pyagrum(model, df, ours, names, evidence_at) -> None:
    """``ours[x][row]`` against pyAgrum's posterior of ``x`` at every step of every run, given
    the evidence ``evidence_at(run, t)``."""
    row = 0
    for run in _runs(df):
        ie = gum.LazyPropagation(model.to_pyagrum(len(run)))
        for t in range(len(run)):
            ie.setEvidence(evidence_at(run, t))
            ie.makeInference()
            for x in names:
                np.testing.assert_allclose(ours[x][row + t], ie.posterior(node_name(x, t)).toarray(),
                                           atol=1e-10, err_msg=f"{x} at step {t}")
        row += len(run)


def test_smoothing_equals_pyagrum_posteriors(case):
    model, df = case
    _each_step_against_pyagrum(model, df, model.smooth(df), model.hidden,
                               lambda run, t: evidence(model, run))


def test_filtering_equals_pyagrum_posteriors_on_the_rows_so_far(case):
    model, df = case
    _each_step_against_pyagrum(model, df, model.filter(df), model.hidden,
                               lambda run, t: evidence(model, run, until=t + 1))


def test_one_step_prediction_equals_pyagrum_posteriors(case):
    model, df = case

    def rows_before_and_roots_at(run, t):
        ev = evidence(model, run, until=t)
        ev.update({node_name(r, t): str(run[r].iloc[t]) for r in model.roots if pd.notna(run[r].iloc[t])})
        return ev

    predicted = [x for x in model.observed if x not in model.roots]
    _each_step_against_pyagrum(model, df, model.predict_next(df), predicted, rows_before_and_roots_at)


def test_viterbi_equals_pyagrum_most_probable_explanation():
    """Our path is a most probable one: its joint probability is that of pyAgrum's MPE. The
    paths themselves may differ where two are exactly as probable (here: equal observations at
    two steps let ``he`` swap its values there) and pyAgrum's threads break the tie either way."""
    rng = np.random.default_rng(5)
    model = _model(rng)
    df = _data(model, rng, missing=0.0)
    ours = model.viterbi(df)
    row, same = 0, 0
    for run in _runs(df):
        _, ie = _inference(model, run)
        mpe, log2_posterior = ie.mpeLog2Posterior()

        def joint(path, run=run):
            full = np.array([[model.states(n).index(str(run[n].iloc[t] if n in model.observed else path[n][t]))
                              for n in model.names] for t in range(len(run))])
            return oracle.joint_logprob(model, full[None])[0]

        theirs = {h: [model.states(h)[mpe[node_name(h, t)]] for t in range(len(run))] for h in model.hidden}
        mine = {h: list(ours[h].iloc[row:row + len(run)].astype(str)) for h in model.hidden}
        peer_max = log2_posterior * np.log(2.0) + np.log(ie.evidenceProbability())
        np.testing.assert_allclose(joint(theirs), peer_max, atol=1e-9)
        np.testing.assert_allclose(joint(mine), peer_max, atol=1e-9)
        same += mine == theirs
        row += len(run)
    assert same >= 2  # and the path itself wherever no tie hides it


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


def _family_posterior(ie, nodes: list[str]) -> np.ndarray:
    """P(nodes | evidence) with axes in the order of ``nodes`` (evidence nodes one-hot)."""
    ie.addJointTarget(set(nodes))
    ie.makeInference()
    p = ie.jointPosterior(set(nodes))
    axes = list(p.names)[::-1]  # pyAgrum's array axes: its variable sequence reversed
    return np.transpose(p.toarray(), [axes.index(n) for n in nodes])


def test_one_exact_em_step_equals_pyagrum_expected_counts(case):
    """An M-step from the expected family counts pyAgrum's posteriors give (summed over steps and
    runs, tied across the transition slices; missing cells summed out), with the same Dirichlet
    pseudo-counts, is dbnlab's EM step. Missing cells follow :func:`dbnlab.inference.exact.layout`:
    a variable with a missing cell that a present or hidden value depends on is summed out as a
    hidden variable wherever it is missing; the missing cells of the other variables (here
    ``e2``, which has no children) add no counts: their factor sums to 1, their CPD does not
    enter the likelihood there (an EM step on the model with those cells summed out, of the same
    likelihood)."""
    model, df = case
    a = 0.5
    stepped = model.copy().fit(df, method="exact", max_iter=1, init="model", pseudo_count=a,
                               rng=np.random.default_rng(0))
    counts = {"transition": {n: np.zeros_like(model.transition[n]) for n in model.names},
              "initial": {n: np.zeros_like(model.initial[n]) for n in model.names}}
    runs = [(run, model.to_pyagrum(len(run)), evidence(model, run)) for run in _runs(df)]
    # the observed variables with a missing cell that a present or hidden value depends on (a
    # child in the unrolled network), closed under the rule: summed out as hidden variables
    promoted: set[str] = set()
    while True:
        counted = set(model.hidden) | promoted
        new = {bn.variable(i).description() for run, bn, ev in runs for i in bn.nodes()
               if bn.variable(i).name() not in ev
               and any(bn.variable(c).name() in ev or bn.variable(c).description() in counted
                       for c in bn.children(i))} - counted
        if not new:
            break
        promoted |= new
    for run, bn, ev in runs:
        ie = gum.LazyPropagation(bn)
        ie.setEvidence(ev)
        for n in model.names:
            for t in range(len(run)):
                if n in model.observed and n not in promoted and node_name(n, t) not in ev:
                    continue  # summed out on its own: its factor is 1, it adds no counts
                if t == 0:
                    fam, kind = [node_name(p, 0) for p in model.initial_parents[n]], "initial"
                else:
                    fam, kind = [node_name(p, t - lag) for p, lag in model.parents[n]], "transition"
                counts[kind][n] += _family_posterior(ie, [*fam, node_name(n, t)])
            ie.eraseAllJointTargets()
    assert promoted and set(model.observed) - promoted  # both kinds of missing cell occur
    for kind in ("transition", "initial"):
        for n in model.names:
            num = counts[kind][n] + a
            expected = num / num.sum(axis=-1, keepdims=True)
            np.testing.assert_allclose(getattr(stepped, kind)[n], expected, atol=1e-10, err_msg=f"{kind} {n}")


def test_evidence_defaults_to_the_observed_cells_of_the_rows_asked_for(case):
    model, _ = case
    run = model.sample([6], rng=np.random.default_rng(2), include_hidden=True).drop(columns="run")
    assert set(model.hidden) <= set(run.columns)
    ev = evidence(model, run)
    assert ev == {node_name(c, t): str(run[c].iloc[t]) for c in model.observed for t in range(6)}
    assert evidence(model, run, until=2) == {k: v for k, v in ev.items() if int(k.split("#")[1]) < 2}
    assert evidence(model, run, until=99) == ev
    assert evidence(model, run, columns=["he"]) == {node_name("he", t): str(run["he"].iloc[t]) for t in range(6)}
