"""The navigation structure as data (dbnlab.features.structure)."""

from __future__ import annotations

import numpy as np
import pytest

from dbnlab.errors import ModelError
from dbnlab.features import structure as S
from dbnlab.features import variables as V


def test_nineteen_observed_in_four_sets():
    assert len(V.OBSERVED) == 19
    assert [len(V.GROUP_MEMBERS[g]) for g in V.GROUPS] == [5, 5, 4, 5]
    assert set(V.PARAMETERS) == {"size_growing", "security_distance", "max_v", "max_w", "linearity"}


@pytest.mark.parametrize("name", S.BUILDABLE)
def test_every_variant_builds_a_valid_dbn(name):
    model = S.navigation_model(name, n_env=3, n_state=4, rng=np.random.default_rng(0))
    assert model.hidden == V.HIDDEN
    assert model.observed == V.OBSERVED
    assert set(model.roots) == set(V.PARAMETERS)  # the parameters are the only roots
    assert model.cardinality(V.HIDDEN_ENV) == 3 and model.cardinality(V.HIDDEN_STATE) == 4
    assert model.metadata["structure"]["variant"] == name
    # Figure 2c: every non-parameter variable has its own previous value as a parent
    for x in (*V.ENVIRONMENT, *V.ROBOT, *V.MISSION, *V.HIDDEN):
        assert (x, 1) in model.parents[x]
    # the robot and mission variables hang off the hidden state (Figure 3b)
    for x in (*V.ROBOT, *V.MISSION):
        assert ((V.HIDDEN_STATE, 0) in model.parents[x]) == (x not in S.VARIANTS[name].observed_only)
    assert model.metadata.get("pooled_cpds", []) == list(S.VARIANTS[name].pooled)
    if S.VARIANTS[name].state_params:  # the parameters act through the hidden state (Figure 2b)
        assert all((p, 0) in model.parents[V.HIDDEN_STATE] for p in V.PARAMETERS)
    else:  # the parameters act on observed variables directly, through the variant's links
        assert not any(p in V.PARAMETERS for p, _ in model.parents[V.HIDDEN_STATE])
        acting = {p for x in V.OBSERVED for p, _ in model.parents[x]} & set(V.PARAMETERS)
        assert acting == {p for _, p, _ in S.VARIANTS[name].links if p in V.PARAMETERS}
        assert {"max_v", "max_w"} <= acting
    assert model.table_size == sum(S.table_sizes(name, n_env=3, n_state=4).values())
    for n in model.names:
        np.testing.assert_allclose(model.transition[n].sum(axis=-1), 1.0)


def test_cause_and_summary_differ_in_the_direction_of_the_environment_links():
    cause, summary = S.parents("cause"), S.parents("summary")
    for e in V.ENVIRONMENT:
        assert (V.HIDDEN_ENV, 0) in cause[e] and (e, 0) not in cause[V.HIDDEN_ENV]
        assert (e, 0) in summary[V.HIDDEN_ENV] and (V.HIDDEN_ENV, 0) not in summary[e]
        assert (V.HIDDEN_STATE, 1) in summary[e]  # Figure 2d: robot acts on the perception
    assert (V.HIDDEN_STATE, 1) in cause[V.HIDDEN_ENV]
    assert (V.HIDDEN_ENV, 1) in S.parents("cause-lag")[V.HIDDEN_STATE]
    assert (V.HIDDEN_ENV, 1) not in cause[V.HIDDEN_STATE]


def test_flat_is_too_large_and_hidden_variants_are_small():
    table = S.memory_comparison(n_env=4, n_state=5)
    flat = table.set_index("variant").loc["flat"]
    assert flat["cpd_entries"] > 10**12
    assert flat["largest_table"] in (*V.ROBOT, *V.MISSION)
    for name in S.BUILDABLE:
        row = table.set_index("variant").loc[name]
        assert row["cpd_entries"] < 10**8  # direct-hazard: 2.3e7, its pooled status table
        assert row["fraction_of_flat"] < 1e-6
        assert row["joint_hidden_states"] == 20
    with pytest.raises(ModelError, match="cannot be built"):
        S.navigation_model("flat")


def test_states_from_mapping_dataframe_and_errors():
    import pandas as pd

    states = S.default_states()
    model = S.navigation_model("cause", states_from=states)
    from dbnlab.navigation.params import PARAMETERS

    assert model.states("max_v") == tuple(f"{x:g}" for x in PARAMETERS["max_v"])
    frame = pd.DataFrame({n: [states[n][0], states[n][-1]] for n in V.OBSERVED})
    frame["valleys"] = ["10", "2"]
    got = S.observed_states(frame)
    assert got["valleys"] == ("2", "10")  # numeric order
    with pytest.raises(ModelError, match="unknown structure variant 'nope'"):
        S.navigation_model("nope")
    with pytest.raises(ModelError, match="no states for observed"):
        S.navigation_model("cause", states_from={"v": ("a", "b")})


def test_structure_graph_has_two_slices():
    g = S.structure_graph("cause")
    assert g.number_of_nodes() == 2 * 21
    assert g.has_edge((V.HIDDEN_ENV, 1), ("cluttering", 1))
    assert g.has_edge(("v", 0), ("v", 1))
    assert g.nodes[(V.HIDDEN_ENV, 1)]["hidden"]
