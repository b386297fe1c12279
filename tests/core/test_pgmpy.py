"""pgmpy in and out, and pgmpy's DBNInference forward pass as a peer for filtering."""

import warnings

import numpy as np
import pytest

from dbnlab import DBN, Variable
from dbnlab.errors import ModelError

from . import oracle

pytest.importorskip("pgmpy")


def _small_dbn(rng):
    variables = [
        Variable("H", ("lo", "mid", "hi"), hidden=True),
        Variable("U", ("off", "on")),
        Variable("X", ("a", "b")),
        Variable("Y", ("p", "q", "r")),
    ]
    parents = {"H": [("H", 1), "U"], "X": ["H", ("X", 1)], "Y": [("H", 1), "H", "U"]}
    return DBN.random(variables, parents, rng=rng)


def test_round_trip_keeps_every_cpd():
    rng = np.random.default_rng(0)
    for model in (_small_dbn(rng), oracle.random_tiny_model(rng)):
        pg = model.to_pgmpy()
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            pg.check_model()
        back = DBN.from_pgmpy(pg, hidden=list(model.hidden))
        assert set(back.names) == set(model.names)
        assert set(back.hidden) == set(model.hidden)
        for n in model.names:
            assert back.states(n) == model.states(n)
            assert back.parents[n] == model.parents[n]
            assert back.initial_parents[n] == model.initial_parents[n]
            np.testing.assert_array_equal(back.transition[n], model.transition[n])
            np.testing.assert_array_equal(back.initial[n], model.initial[n])


def test_from_pgmpy_by_hand():
    from pgmpy.factors.discrete import TabularCPD
    from pgmpy.models import DynamicBayesianNetwork

    d = DynamicBayesianNetwork()
    d.add_edges_from([(("H", 0), ("Y", 0)), (("H", 0), ("H", 1))])
    d.add_cpds(
        TabularCPD(("H", 0), 2, [[0.3], [0.7]]),
        TabularCPD(("H", 1), 2, [[0.9, 0.2], [0.1, 0.8]], evidence=[("H", 0)], evidence_card=[2]),
        TabularCPD(("Y", 0), 3, [[0.5, 0.1], [0.25, 0.1], [0.25, 0.8]], evidence=[("H", 0)],
                   evidence_card=[2]),
        TabularCPD(("Y", 1), 3, [[0.5, 0.1], [0.25, 0.1], [0.25, 0.8]], evidence=[("H", 1)],
                   evidence_card=[2]),
    )
    m = DBN.from_pgmpy(d, hidden=["H"])
    assert m.parents["H"] == (("H", 1),) and m.parents["Y"] == (("H", 0),)
    np.testing.assert_allclose(m.transition["H"], [[0.9, 0.1], [0.2, 0.8]])
    np.testing.assert_allclose(m.initial["Y"][1], [0.1, 0.1, 0.8])
    with pytest.raises(ModelError, match="'Z'"):
        DBN.from_pgmpy(d, hidden=["Z"])
    with pytest.raises(ModelError, match="pgmpy"):
        DBN.from_pgmpy(object())


def test_filter_equals_pgmpy_forward_inference():
    from pgmpy.inference import DBNInference

    rng = np.random.default_rng(3)
    model = _small_dbn(rng)
    df = model.sample([5], rng=rng).drop(columns="run")
    ours = model.filter(df)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        inf = DBNInference(model.to_pgmpy())
        for t in range(len(df)):
            evidence = {(c, s): df[c].iloc[s] for c in model.observed for s in range(t + 1)}
            res = inf.forward_inference([("H", t)], evidence)  # one query variable per call
            factor = res[("H", t)]
            # From t = 1 on, pgmpy's unrolled result loses the state names: positions 0..k-1.
            assert list(factor.state_names[("H", t)]) in (list(model.states("H")), [0, 1, 2])
            probs = np.asarray(factor.values)
            np.testing.assert_allclose(ours["H"][t], probs, atol=1e-10)


def test_initial_parents_that_pgmpy_cannot_express():
    v = [Variable.with_cardinality("A", 2), Variable.with_cardinality("B", 2)]
    m = DBN(v, {"B": [("A", 0)]}, initial_parents={"B": []})
    with pytest.raises(ModelError, match="initial"):
        m.to_pgmpy()


def test_from_pgmpy_keeps_the_slice0_cpd_of_a_variable_without_a_slice1_cpd():
    from pgmpy.factors.discrete import TabularCPD
    from pgmpy.models import DynamicBayesianNetwork

    d = DynamicBayesianNetwork()
    for n in ("Y", "U", "X"):
        d.add_node(n)
    d.add_edges_from([(("U", 0), ("X", 0)), (("U", 0), ("Y", 0)), (("Y", 0), ("Y", 1))])
    y1 = [[0.5, 0.1, 0.2, 0.2, 0.6, 0.3], [0.25, 0.1, 0.2, 0.3, 0.2, 0.3], [0.25, 0.8, 0.6, 0.5, 0.2, 0.4]]
    d.add_cpds(
        TabularCPD(("U", 0), 2, [[0.3], [0.7]], state_names={("U", 0): ["off", "on"]}),
        TabularCPD(("X", 0), 2, [[0.9, 0.4], [0.1, 0.6]], evidence=[("U", 0)], evidence_card=[2]),
        TabularCPD(("Y", 0), 3, [[0.5, 0.1], [0.25, 0.1], [0.25, 0.8]], evidence=[("U", 0)],
                   evidence_card=[2]),
        TabularCPD(("Y", 1), 3, y1, evidence=[("Y", 0), ("U", 1)], evidence_card=[3, 2]),
    )
    m = DBN.from_pgmpy(d)
    assert m.names == tuple(str(n) for n, _ in d.get_slice_nodes(0))
    assert m.states("U") == ("off", "on") and m.states("Y") == ("0", "1", "2")
    assert m.parents["X"] == (("U", 0),) and m.parents["U"] == ()
    np.testing.assert_array_equal(m.transition["X"], [[0.9, 0.1], [0.4, 0.6]])
    np.testing.assert_array_equal(m.transition["U"], [0.3, 0.7])
    assert m.parents["Y"] == (("Y", 1), ("U", 0)) and m.initial_parents["Y"] == ("U",)
    for y, u in np.ndindex(3, 2):
        np.testing.assert_array_equal(m.transition["Y"][y, u], np.asarray(y1)[:, 2 * y + u])
