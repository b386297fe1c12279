"""The vectorised projection against the plain-loop reference, and its savings."""

from __future__ import annotations

import numpy as np
import pytest

from dbnlab.decision.projection import (
    CompiledModel,
    _lookup_table,
    all_candidates,
    project,
    project_reference,
    relevant_variables,
)
from dbnlab.decision.rewards import preset
from dbnlab.decision.synthetic import belief_particles, navigation_like_model
from dbnlab.errors import ParameterError
from dbnlab.model.dbn import DBN, Variable

from .conftest import STATUS, normal_state, race_model

FIELDS = ("utility", "utility_se", "utility_levels", "utility_levels_se", "confidence", "p_fail", "p_end",
          "mean_steps", "particle_levels", "particle_fail")


def _assert_same_projection(cm, particles, horizon, seed, **kw):
    """The vectorised projection and the reference loop give the same numbers; returns the
    vectorised one."""
    a = project(cm, particles, horizon=horizon, rng=np.random.default_rng(seed), **kw)
    b = project_reference(cm, particles, horizon=horizon, rng=np.random.default_rng(seed), **kw)
    for f in FIELDS:
        np.testing.assert_allclose(getattr(a, f), getattr(b, f), rtol=1e-12, atol=1e-12, err_msg=f)
    return a


def _normal_particles(model, n=20, seed=2):
    """Random joint states with the mission under way (status ``normal``)."""
    cards = [model.cardinality(name) for name in model.names]
    particles = np.random.default_rng(seed).integers(0, cards, size=(n, len(model.names)))
    particles[:, model.index("mission_status")] = 1
    return particles


@pytest.fixture(scope="module")
def nav():
    return navigation_like_model(rng=np.random.default_rng(3), n_env=3, n_state=4)


@pytest.mark.parametrize("behaviour", ["efficient", "friendly", "mixed"])
def test_vectorised_equals_reference_loop_for_a_fixed_rng(nav, behaviour):
    rng = np.random.default_rng(0)
    cands = all_candidates((4, 3, 4, 3, 3))[rng.choice(432, size=6, replace=False)]
    cm = CompiledModel(nav, preset(behaviour), candidates=cands)
    particles = belief_particles(nav, 12, rng=rng)
    a = _assert_same_projection(cm, particles, horizon=25, seed=7)
    assert np.all(a.mean_steps <= 25) and np.all(a.p_end + a.p_fail <= 1)


def test_per_particle_results_add_up_to_the_candidate_means(nav):
    # the paired per-particle utilities and failures the tie rules read are the ones averaged
    rng = np.random.default_rng(4)
    cands = all_candidates((4, 3, 4, 3, 3))[rng.choice(432, size=5, replace=False)]
    cm = CompiledModel(nav, preset("mixed"), candidates=cands)
    a = project(cm, belief_particles(nav, 16, rng=rng), horizon=30, rng=np.random.default_rng(5))
    assert a.particle_levels.shape == (a.utility_levels.shape[0], 16, 5)
    np.testing.assert_allclose(a.particle_levels.mean(axis=1), a.utility_levels, rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(a.particle_fail.mean(axis=0), a.p_fail, rtol=0, atol=1e-15)


def test_mixed_success_level_is_the_probability_of_success(nav):
    # undiscounted, the 10^6 paid once on success averages to 10^6 x the share that ended
    rng = np.random.default_rng(6)
    cands = all_candidates((4, 3, 4, 3, 3))[rng.choice(432, size=5, replace=False)]
    cm = CompiledModel(nav, preset("mixed", discount=0.9), candidates=cands)
    a = project(cm, belief_particles(nav, 40, rng=rng), horizon=40, rng=np.random.default_rng(7))
    assert np.any(a.p_end > 0)
    np.testing.assert_allclose(a.utility_levels[0], 1e6 * a.p_end, rtol=1e-12)


def test_projection_matches_exact_probabilities_in_distribution():
    # two candidates; P(end within H) and P(fail within H) in closed form
    model = race_model(p_end=(0.05, 0.3), p_fail=(0.02, 0.01))
    cm = CompiledModel(model, preset("efficient", discount=1.0))
    h = 10
    res = project(cm, normal_state(model, 4000), horizon=h, rng=np.random.default_rng(1))
    for k, (pe, pf) in enumerate(((0.05, 0.02), (0.3, 0.01))):
        stop = 1 - (1 - pe - pf) ** h
        assert res.p_end[k] == pytest.approx(pe / (pe + pf) * stop, abs=0.03)
        assert res.p_fail[k] == pytest.approx(pf / (pe + pf) * stop, abs=0.02)
        # efficient without discount: utility = P(end within H)
        assert res.utility[k] == pytest.approx(res.p_end[k])


@pytest.mark.parametrize("expect_status", [True, False])
def test_the_status_in_expectation_gives_the_exact_failure_probability(expect_status):
    # nothing but the status is random here: carried in expectation, every particle holds the
    # exact probabilities (up to the Russian roulette of the last 5 %); drawn, they are binomial
    model = race_model(p_end=(0.05, 0.3), p_fail=(0.02, 0.01))
    cm = CompiledModel(model, preset("efficient", discount=0.95), expect_status=expect_status)
    assert (cm.status_table is not None) == expect_status
    h, n = 200, 400
    res = project(cm, normal_state(model, n), horizon=h, rng=np.random.default_rng(1))
    for k, (pe, pf) in enumerate(((0.05, 0.02), (0.3, 0.01))):
        go = 1 - pe - pf
        stop = 1 - go ** h
        utility = pe * (1 - (0.95 * go) ** h) / (1 - 0.95 * go)  # sum of 0.95^k go^k pe
        if expect_status:
            assert res.p_fail[k] == pytest.approx(pf / (pe + pf) * stop, abs=0.004)
            assert res.p_end[k] == pytest.approx(pe / (pe + pf) * stop, abs=0.004)
            assert res.utility[k] == pytest.approx(utility, abs=0.004)
            assert res.mean_steps[k] == pytest.approx((1 - go ** h) / (1 - go), rel=0.03)
            assert res.utility_se[k] < 0.002
        else:
            assert res.p_fail[k] == pytest.approx(pf / (pe + pf) * stop, abs=0.08)
            assert res.utility_se[k] > 0.005
    # a particle's probabilities of ending and failing are in [0, 1] and sum to at most 1
    assert np.all((res.particle_fail >= 0) & (res.particle_fail <= 1))


def test_the_status_is_drawn_when_another_variable_reads_it():
    # adequacy given the previous status: the status cannot be carried in expectation
    speed = Variable("speed", ("slow", "fast"))
    status = Variable("mission_status", STATUS)
    adequacy = Variable("adequacy", ("good", "aggressive", "shy"))
    model = race_model()
    parents = {"mission_status": [("speed", 0), ("mission_status", 1)],
               "adequacy": [("speed", 0), ("mission_status", 1)], "h": [("h", 1)]}
    ad = np.broadcast_to(model.transition["adequacy"][:, None, :], (2, 4, 3)).copy()
    other = DBN([speed, status, adequacy, Variable("h", ("a", "b"), hidden=True)], parents,
                transition={"mission_status": model.transition["mission_status"], "adequacy": ad,
                            "h": model.transition["h"]})
    other.confidence_counts_ = {nm: other.transition[nm] * 100.0 for nm in other.names}
    assert CompiledModel(other, preset("friendly")).status_table is None
    assert CompiledModel(model, preset("friendly")).status_table is not None


def test_lookup_table_is_exact_inverse_cdf():
    rng = np.random.default_rng(4)
    probs = rng.dirichlet(np.full(5, 0.3), size=50)
    probs[0] = [0.5, 0.5, 0.0, 0.0, 0.0]  # a CDF step exactly on a bin edge, zero-probability states
    cdf = np.cumsum(probs, axis=1)[:, :4].T.copy()
    table = _lookup_table(cdf, 64).reshape(50, 64)
    u = rng.random(20000)
    rows = rng.integers(0, 50, 20000)
    exact = (u[None, :] >= cdf[:, rows]).sum(axis=0)
    fast = table[rows, np.floor(u * 64).astype(int)]
    known = fast >= 0
    assert known.mean() > 0.8
    np.testing.assert_array_equal(fast[known], exact[known])


@pytest.mark.parametrize("card,q", [(2, 64), (4, 64), (6, 128), (3, 4096)])
def test_lookup_table_equals_its_definition_bin_by_bin(card, q):
    rng = np.random.default_rng(card)
    probs = rng.dirichlet(np.full(card, 0.4), size=300)
    probs[:40] = np.round(probs[:40] * 8) / 8  # CDF steps on bin edges
    probs[:40, -1] = 1 - probs[:40, :-1].sum(axis=1).clip(max=1)
    probs[:40] = probs[:40].clip(min=0) / probs[:40].clip(min=0).sum(axis=1, keepdims=True)
    probs[40:50] = np.eye(card)[0]
    probs[50:60] = np.eye(card)[-1]
    cdf = np.cumsum(probs, axis=1)[:, : card - 1].T.copy()
    lo, hi = np.arange(q) / q, (np.arange(q) + 1) / q
    state = (cdf.T[:, :, None] <= lo[None, None, :]).sum(axis=1)
    inside = ((cdf.T[:, :, None] > lo) & (cdf.T[:, :, None] < hi)).any(axis=1)
    np.testing.assert_array_equal(_lookup_table(cdf, q), np.where(inside, -1, state).reshape(-1))


@pytest.mark.parametrize("card,q", [(4, 64), (70, 64)])
def test_lookup_codes_built_in_row_blocks_equal_the_codes_built_at_once(card, q, monkeypatch):
    """The lookup codes are built a block of rows at a time (a large failure hazard peaked at
    2.6 GB at once): blocks of 1, 7 and 64 rows, and blocks that leave a short last one, give
    the codes of the whole table (int8 codes, and int16 beyond 64 states)."""
    from dbnlab.decision import projection as P

    rng = np.random.default_rng(card)
    probs = rng.dirichlet(np.full(card, 0.4), size=301)
    cdf = np.cumsum(probs, axis=1)[:, : card - 1].T.copy()
    ok = (rng.random(301) < 0.5).astype(np.intp)
    monkeypatch.setattr(P, "LOOKUP_BLOCK_ENTRIES", 1 << 40)
    whole = P._lookup_codes(cdf, ok, q)
    assert whole.dtype == (np.int8 if card <= 64 else np.int16) and whole.shape == (301 * q,)
    table = _lookup_table(cdf, q).reshape(301, q)
    s = P._ok_shift(card)
    np.testing.assert_array_equal(whole.reshape(301, q) & ((1 << s) - 1), np.where(table >= 0, table, 0))
    np.testing.assert_array_equal((whole.reshape(301, q) >> s) & 1, np.broadcast_to(ok[:, None], (301, q)))
    for rows in (1, 7, 64):
        monkeypatch.setattr(P, "LOOKUP_BLOCK_ENTRIES", rows * q)
        np.testing.assert_array_equal(P._lookup_codes(cdf, ok, q), whole)


def test_barren_variables_are_not_sampled(nav):
    cm = CompiledModel(nav, preset("efficient"))
    need = set(relevant_variables(nav, ("mission_status",)))
    assert set(cm.sampled_names) == need - set(nav.roots)
    # environment observations depend on the hidden environment only: nothing reads them
    assert "cluttering" not in cm.sampled_names and "hidden_env" in cm.sampled_names
    # adequacy joins with the friendly objective
    assert "adequacy" in CompiledModel(nav, preset("friendly")).sampled_names


def test_common_random_numbers_make_identical_candidates_identical(nav):
    cands = all_candidates((4, 3, 4, 3, 3))[[5, 5, 17]]
    cm = CompiledModel(nav, preset("mixed"), candidates=cands)
    res = project(cm, belief_particles(nav, 30, rng=np.random.default_rng(2)), horizon=20,
                  rng=np.random.default_rng(3))
    assert res.utility[0] == res.utility[1] and res.confidence[0] == res.confidence[1]


def test_bad_inputs(nav):
    cm = CompiledModel(nav, preset("efficient"), candidates=all_candidates((4, 3, 4, 3, 3))[:2])
    good = belief_particles(nav, 5, rng=np.random.default_rng(0))
    with pytest.raises(ParameterError, match="horizon"):
        project(cm, good, horizon=0, rng=np.random.default_rng(0))
    with pytest.raises(ParameterError, match="shape"):
        project(cm, good[:, :3], horizon=3, rng=np.random.default_rng(0))
    bad = good.copy()
    bad[0, 0] = 99
    with pytest.raises(ParameterError, match="outside"):
        project(cm, bad, horizon=3, rng=np.random.default_rng(0))
    with pytest.raises(ParameterError, match="candidates"):
        CompiledModel(nav, preset("efficient"), candidates=np.zeros((2, 3), dtype=int))


def test_priority_levels_sum_to_the_utility(nav):
    cm = CompiledModel(nav, preset("mixed"), candidates=all_candidates((4, 3, 4, 3, 3))[:5])
    res = project(cm, belief_particles(nav, 40, rng=np.random.default_rng(1)), horizon=15,
                  rng=np.random.default_rng(2))
    assert res.utility_levels.shape == (2, 5)
    np.testing.assert_allclose(res.utility_levels.sum(axis=0), res.utility)
    # level 0 is the success reward: 10^6 times a discounted success probability
    assert np.all(res.utility_levels[0] <= 1e6 * res.p_end + 1e-6)


def _direct_model(rng):
    """Controls act on the robot and the status only: the hidden state and the strategy are
    shared by every candidate."""
    from dbnlab.model.dbn import DBN, Variable

    variables = [
        Variable("max_v", ("lo", "mid", "hi")), Variable("security_distance", ("near", "far")),
        Variable("hidden_state", ("a", "b", "c"), hidden=True), Variable("strategy", ("s0", "s1", "s2")),
        Variable("v", ("v0", "v1", "v2")), Variable("mission_status", ("begin", "normal", "end", "fail")),
        Variable("adequacy", ("good", "aggressive", "shy")),
    ]
    parents = {
        "hidden_state": [("hidden_state", 1)],
        "strategy": [("hidden_state", 0), ("strategy", 1)],
        "v": [("hidden_state", 0), ("v", 1), ("max_v", 0)],
        "mission_status": [("hidden_state", 0), ("mission_status", 1), ("v", 1), ("strategy", 1),
                           ("security_distance", 0)],
        "adequacy": [("v", 1), ("adequacy", 1), ("hidden_state", 0)],
    }
    model = DBN.random(variables, parents, rng=rng, concentration=0.5)
    model.confidence_counts_ = {n: model.transition[n] * rng.uniform(0, 3, model.transition[n].shape[:-1])[..., None]
                                for n in model.names}
    return model


def test_shared_variables_match_the_reference_loop():
    from dbnlab.decision.rewards import Objective, Reward

    model = _direct_model(np.random.default_rng(11))
    objective = Objective("custom", (
        Reward("mission_status", "end", 5.0, on="enter", level=0),
        Reward("strategy", "s1", 0.3, level=0),
        Reward("strategy", "s2", -0.7, on="enter", level=1),
        Reward("adequacy", "good", 1.0, level=1),
        Reward("adequacy", "shy", -2.0, on="enter", level=1),
    ), discount=0.95)
    cm = CompiledModel(model, objective)
    shared = {n for n, t in zip(cm.sampled_names, cm.tables) if t.shared}
    assert shared == {"hidden_state", "strategy"}
    a = _assert_same_projection(cm, _normal_particles(model), horizon=15, seed=4)
    assert 0 < a.confidence.mean() < 1


def test_controls_nothing_reads_are_projected_once_with_the_same_numbers():
    from dbnlab.decision.rewards import Objective, Reward
    from dbnlab.model.dbn import DBN, Variable

    base = _direct_model(np.random.default_rng(11))
    # a third control that no variable reads: its 4 levels share one projection
    variables = [*(base.variable(n) for n in base.names), Variable("linearity", ("k0", "k1", "k2", "k3"))]
    model = DBN.random(variables, {**base.parents, "linearity": []}, rng=np.random.default_rng(3),
                       concentration=0.5)
    rng = np.random.default_rng(5)
    model.confidence_counts_ = {n: model.transition[n] * rng.uniform(0, 3, model.transition[n].shape[:-1])[..., None]
                                for n in model.names}
    objective = Objective("custom", (Reward("mission_status", "end", 5.0, on="enter"),
                                     Reward("adequacy", "good", 1.0)), discount=0.95)
    cm = CompiledModel(model, objective)
    assert cm.n_candidates == 3 * 2 * 4 and len(cm.projected) == 3 * 2
    np.testing.assert_array_equal(cm.projected[cm.expand][:, :2], cm.candidates[:, :2])
    a = _assert_same_projection(cm, _normal_particles(model), horizon=15, seed=4)
    assert a.utility.shape == (cm.n_candidates,)
    # a reward on the control makes it read: nothing is pruned
    rewarded = Objective("custom", (*objective.rewards, Reward("linearity", "k3", 0.5)), discount=0.95)
    assert len(CompiledModel(model, rewarded).projected) == 24


def _lagged_control_model(rng):
    """As :func:`_direct_model`, with a control read at lag 1 too (``max_v[t-1]`` by the
    status): the step where a held candidate hands over to the base mixes both."""
    from dbnlab.model.dbn import DBN

    base = _direct_model(rng)
    parents = {**base.parents}
    parents["mission_status"] = [*parents["mission_status"], ("max_v", 1)]
    model = DBN.random([base.variable(n) for n in base.names], parents, rng=rng, concentration=0.5)
    model.confidence_counts_ = {n: model.transition[n] * rng.uniform(0, 3, model.transition[n].shape[:-1])[..., None]
                                for n in model.names}
    return model


@pytest.mark.parametrize("hold", [1, 2, 6])
@pytest.mark.parametrize("behaviour", ["efficient", "mixed"])
def test_held_then_base_equals_the_reference_loop(nav, hold, behaviour):
    rng = np.random.default_rng(1)
    cands = all_candidates((4, 3, 4, 3, 3))[rng.choice(432, size=6, replace=False)]
    cm = CompiledModel(nav, preset(behaviour), candidates=cands)
    particles = belief_particles(nav, 12, rng=rng)
    _assert_same_projection(cm, particles, horizon=20, seed=3, hold=hold, base=cands[2])


@pytest.mark.parametrize("hold", [1, 3])
def test_held_then_base_with_lagged_controls_and_shared_variables(hold):
    model = _lagged_control_model(np.random.default_rng(12))
    cm = CompiledModel(model, preset("efficient"))
    assert any(t.control_lag1 for t in cm.tables)
    particles = _normal_particles(model, n=30)
    a = _assert_same_projection(cm, particles, horizon=15, seed=5, hold=hold, base=np.array([2, 0]))
    held = project(cm, particles, horizon=15, rng=np.random.default_rng(5))
    # the base candidate handing over to itself is the base candidate held throughout
    k = int(np.flatnonzero((cm.candidates == [2, 0]).all(axis=1))[0])
    for f in FIELDS:
        np.testing.assert_allclose(getattr(a, f)[..., k], getattr(held, f)[..., k], rtol=1e-12, err_msg=f)
    # and the others differ from their held projections (the hand-over changes something)
    assert not np.allclose(a.utility, held.utility)


def test_a_hold_as_long_as_the_horizon_is_the_held_projection(nav):
    cm = CompiledModel(nav, preset("efficient"), candidates=all_candidates((4, 3, 4, 3, 3))[:8])
    particles = belief_particles(nav, 10, rng=np.random.default_rng(4))
    a = project(cm, particles, horizon=10, rng=np.random.default_rng(2), hold=10, base=cm.candidates[0])
    b = project(cm, particles, horizon=10, rng=np.random.default_rng(2))
    for f in FIELDS:
        np.testing.assert_array_equal(getattr(a, f), getattr(b, f), err_msg=f)


def test_hold_arguments_are_checked(nav):
    cm = CompiledModel(nav, preset("efficient"), candidates=all_candidates((4, 3, 4, 3, 3))[:4])
    good = belief_particles(nav, 5, rng=np.random.default_rng(0))
    with pytest.raises(ParameterError, match="hold must be >= 1"):
        project(cm, good, horizon=5, rng=np.random.default_rng(0), hold=0, base=cm.candidates[0])
    with pytest.raises(ParameterError, match="hold needs base"):
        project(cm, good, horizon=5, rng=np.random.default_rng(0), hold=2)
    with pytest.raises(ParameterError, match="one state index per control"):
        project(cm, good, horizon=5, rng=np.random.default_rng(0), hold=2, base=np.array([0, 9, 0, 0, 0]))


def test_objectives_of_one_model_share_its_sampling_tables_and_a_changed_cpd_gets_its_own():
    model = navigation_like_model(rng=np.random.default_rng(11), n_env=3, n_state=4)
    particles = belief_particles(model, 12, rng=np.random.default_rng(1))
    a = CompiledModel(model, preset("efficient"))
    b = CompiledModel(model, preset("friendly"))
    mine = {model.names[a.rows[t.index]]: t for t in a.tables}
    theirs = {model.names[b.rows[t.index]]: t for t in b.tables}
    assert set(mine) <= set(theirs)
    for name, tab in mine.items():
        assert tab.lookup is theirs[name].lookup and tab.rows is theirs[name].rows
        assert not tab.lookup.flags.writeable
    before = project(a, particles, horizon=20, rng=np.random.default_rng(4))
    # the same CPD changed in place: compiled again, its tables are its own, and they sample it
    status = model.transition["mission_status"]
    status[...] = status[..., ::-1]
    c = CompiledModel(model, preset("efficient"))
    tab_a = mine["mission_status"]
    tab_c = next(t for t in c.tables if model.names[c.rows[t.index]] == "mission_status")
    assert tab_c.lookup is not tab_a.lookup and not np.array_equal(tab_c.cdf, tab_a.cdf)
    after = _assert_same_projection(c, particles, horizon=20, seed=4)
    assert not np.allclose(after.p_fail, before.p_fail)


def test_a_row_counted_exactly_min_count_times_is_well_learned():
    # counting MLE gives whole-number training counts: a row seen once (count 1.0, the default
    # min_count) is well learned, one seen in expectation 0.999 times is not
    model = race_model(p_end=(0.05, 0.3), p_fail=(0.02, 0.01))
    counts = np.zeros((2, 4, 4))
    counts[0, :, 1] = 1.0  # slow: every row counted exactly once
    counts[1, :, 1] = 0.999  # fast: just short of once
    model.confidence_counts_ = {**model.confidence_counts_, "mission_status": counts}
    cm = CompiledModel(model, preset("efficient"))
    assert cm.sampled_names == ("mission_status",)
    res = _assert_same_projection(cm, normal_state(model, 50), horizon=10, seed=3)
    np.testing.assert_array_equal(res.confidence, [1.0, 0.0])
    # a larger min_count puts the once-seen rows below it
    strict = CompiledModel(model, preset("efficient"), min_count=1.5)
    np.testing.assert_array_equal(
        project(strict, normal_state(model, 50), horizon=10, rng=np.random.default_rng(3)).confidence, [0.0, 0.0])


def test_integer_training_counts_on_the_threshold_match_the_reference_loop():
    # whole-number counts, many rows exactly at min_count = 2: the compiled flags and the
    # reference loop's own reading of the counts must agree on every one of them
    model = _direct_model(np.random.default_rng(21))
    rng = np.random.default_rng(22)
    counts = {}
    for n in model.names:
        c = np.zeros(model.transition[n].shape)
        c[..., 0] = rng.integers(0, 4, c.shape[:-1])  # only a row's total counts
        counts[n] = c
    model.confidence_counts_ = counts
    cm = CompiledModel(model, preset("mixed"), min_count=2.0)
    on_threshold = [np.isclose(model.confidence_counts_[n].sum(axis=-1), 2.0).mean() for n in cm.sampled_names]
    assert min(on_threshold) > 0.1
    a = _assert_same_projection(cm, _normal_particles(model), horizon=12, seed=6)
    assert a.confidence.min() > 0 and a.confidence.max() < 1


@pytest.mark.parametrize("hold", [None, 1, 2, 4])
def test_rewards_on_a_control_match_the_reference_loop(hold):
    # a reward read from a control itself (a value reward and an enter reward: the candidate
    # differs from the particle's starting control, then from the base after the hand-over);
    # the controls in every state buffer must be the ones in force at that step
    from dbnlab.decision.rewards import Objective, Reward

    model = _lagged_control_model(np.random.default_rng(13))
    # rare deaths: no particle is dropped from the block in the first steps (dropping one
    # copies the surviving states into every buffer)
    status = model.transition["mission_status"]
    status[..., 2:] *= 0.02
    status /= status.sum(axis=-1, keepdims=True)
    objective = Objective("custom", (
        Reward("mission_status", "end", 5.0, on="enter"),
        Reward("max_v", "hi", 0.5),
        Reward("max_v", "lo", -1.0, on="enter"),
        Reward("security_distance", "far", 0.25, on="enter", level=1),
        Reward("security_distance", "near", 0.125, level=1),
    ), discount=0.9)
    cm = CompiledModel(model, objective)
    particles = _normal_particles(model, n=30)
    particles[:, model.index("max_v")] = np.arange(30) % 3
    kw = {} if hold is None else {"hold": hold, "base": np.array([0, 1])}
    a = _assert_same_projection(cm, particles, horizon=12, seed=8, **kw)
    assert np.ptp(a.utility_levels[1]) > 0


def test_standard_errors_are_those_of_the_per_particle_utilities(nav):
    rng = np.random.default_rng(8)
    cands = all_candidates((4, 3, 4, 3, 3))[rng.choice(432, size=4, replace=False)]
    cm = CompiledModel(nav, preset("mixed"), candidates=cands)
    n = 25
    res = project(cm, belief_particles(nav, n, rng=rng), horizon=20, rng=np.random.default_rng(9))
    per = res.particle_levels  # (n_levels, N, C)
    # the standard error of a mean of N particles: sample standard deviation / sqrt(N)
    np.testing.assert_allclose(res.utility_levels_se, per.std(axis=1, ddof=1) / np.sqrt(n), rtol=1e-12)
    np.testing.assert_allclose(res.utility_se, per.sum(axis=0).std(axis=0, ddof=1) / np.sqrt(n), rtol=1e-12)
    assert np.all(res.utility_se > 0)


def test_candidates_in_any_order_share_the_projection_of_their_group():
    # the linearity control no variable reads, candidates listed in a shuffled order: each gets
    # the numbers of its group's projection, as the reference loop computes them one by one
    from dbnlab.decision.rewards import Objective, Reward
    from dbnlab.model.dbn import DBN, Variable

    base = _direct_model(np.random.default_rng(11))
    variables = [*(base.variable(n) for n in base.names), Variable("linearity", ("k0", "k1", "k2"))]
    model = DBN.random(variables, {**base.parents, "linearity": []}, rng=np.random.default_rng(3),
                       concentration=0.5)
    rng = np.random.default_rng(6)
    model.confidence_counts_ = {n: model.transition[n] * rng.uniform(0, 3, model.transition[n].shape[:-1])[..., None]
                                for n in model.names}
    cands = all_candidates((3, 2, 3))[rng.permutation(18)]
    objective = Objective("custom", (Reward("mission_status", "end", 5.0, on="enter"),
                                     Reward("adequacy", "good", 1.0)), discount=0.95)
    cm = CompiledModel(model, objective, candidates=cands)
    assert len(cm.projected) == 6
    np.testing.assert_array_equal(cm.projected[cm.expand][:, :2], cands[:, :2])
    _assert_same_projection(cm, _normal_particles(model), horizon=10, seed=2)


def test_particle_states_must_be_below_the_cardinalities(nav):
    cm = CompiledModel(nav, preset("efficient"), candidates=all_candidates((4, 3, 4, 3, 3))[:2])
    particles = belief_particles(nav, 5, rng=np.random.default_rng(0))
    for name in ("mission_status", "hidden_state", "v"):
        bad = particles.copy()
        bad[0, nav.index(name)] = nav.cardinality(name)
        with pytest.raises(ParameterError, match="outside"):
            project(cm, bad, horizon=3, rng=np.random.default_rng(0))
        with pytest.raises(ParameterError, match="outside"):
            project_reference(cm, bad, horizon=3, rng=np.random.default_rng(0))


def test_the_direct_layout_prunes_the_candidates_and_equals_the_reference_loop():
    # the learned model's layout: only (size growing, security distance, max v) differ for
    # what is projected, the status is carried in expectation, and the projection is the same
    model = navigation_like_model(rng=np.random.default_rng(12), n_env=3, n_state=4, layout="direct")
    assert all(p[0] not in {"size_growing", "security_distance", "max_v"} for p in model.parents["hidden_state"])
    full = CompiledModel(model, preset("mixed"))
    assert full.n_candidates == 432 and len(full.projected) == 4 * 3 * 4
    assert full.status_table is not None
    status = model.transition["mission_status"]
    np.testing.assert_allclose(status.sum(axis=-1), 1.0, rtol=0, atol=1e-12)
    fail = status[..., 1, 3]  # the failure hazard out of normal: riskier with a faster cap
    assert np.all(np.diff(fail, axis=5) > 0) and np.all(np.diff(fail, axis=4) < 0)
    rng = np.random.default_rng(13)
    cands = all_candidates((4, 3, 4, 3, 3))[rng.choice(432, size=6, replace=False)]
    cm = CompiledModel(model, preset("mixed"), candidates=cands)
    _assert_same_projection(cm, belief_particles(model, 12, rng=rng), horizon=25, seed=14)


def test_an_unknown_layout_is_refused():
    with pytest.raises(ParameterError, match="unknown layout 'paper'"):
        navigation_like_model(rng=np.random.default_rng(0), layout="paper")
