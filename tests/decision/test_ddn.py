"""Choosing a decision: utility, confidence classes, failure avoidance, determinism."""

from __future__ import annotations

import dataclasses

import numpy as np
import pandas as pd
import pytest

from dbnlab.decision.ddn import ConfidenceClasses, DecisionMaker, choose
from dbnlab.decision.projection import Projection
from dbnlab.decision.rewards import preset
from dbnlab.decision.synthetic import belief_particles, navigation_like_model
from dbnlab.errors import ParameterError

from .conftest import STATUS, normal_state, race_model


def _proj(utility, confidence, p_fail, levels=None, levels_se=None, n_particles=10**6):
    c = len(utility)
    z = np.zeros(c)
    u = np.asarray(utility, float)
    lv = u[None, :] if levels is None else np.asarray(levels, float)
    se = np.zeros_like(lv) if levels_se is None else np.asarray(levels_se, float)
    return Projection(u, z, lv, se, np.asarray(confidence, float), np.asarray(p_fail, float),
                      z, z, n_particles, 5)


def test_confidence_classes_are_ordered():
    cc = ConfidenceClasses((0.9, 0.6, 0.3))
    np.testing.assert_array_equal(cc.classify(np.array([1.0, 0.9, 0.89, 0.6, 0.5, 0.1, 0.0])),
                                  [0, 0, 1, 1, 2, 3, 3])
    assert cc.n_classes == 4
    with pytest.raises(ParameterError):
        ConfidenceClasses((0.5, 0.9))


def test_choose_by_utility_inside_the_confident_class():
    # candidate 2 has the best utility but is not confident: 1 wins
    p = _proj([1.0, 2.0, 9.0], [0.95, 0.99, 0.2], [0.1, 0.1, 0.0])
    idx, rule, best, cls = choose(p, classes=ConfidenceClasses((0.9, 0.5)))
    assert (idx, rule, best) == (1, "utility", 0)
    # without confidence (the ablation) the raw utility wins
    assert choose(p, classes=None)[0] == 2


def test_avoid_failure_first_without_a_confident_class():
    p = _proj([5.0, 1.0, 2.0, 9.0], [0.7, 0.7, 0.7, 0.1], [0.30, 0.05, 0.06, 0.0])
    idx, rule, best, _ = choose(p, classes=ConfidenceClasses((0.9, 0.5)), fail_tolerance=0.02)
    # class 1 is the best class; within it 1 and 2 fail least (0.05, 0.06); 2 has more utility
    assert (idx, rule, best) == (2, "avoid-failure", 1)


def test_ties_prefer_low_failure_then_the_current_candidate():
    p = _proj([0.0, 0.0, 0.0, 0.0], [1, 1, 1, 1], [0.2, 0.1, 0.1, 0.1])
    assert choose(p, classes=ConfidenceClasses(), current=3)[0] == 3
    assert choose(p, classes=ConfidenceClasses(), current=0)[0] == 1


def test_failure_ties_allow_for_monte_carlo_error():
    # 32 particles: 2/32 and 1/32 failures are not told apart, the candidate in force is kept
    p = _proj([0.0, 0.0, 0.0], [1, 1, 1], [2 / 32, 1 / 32, 12 / 32], n_particles=32)
    assert choose(p, classes=ConfidenceClasses(), current=0)[0] == 0
    # 12/32 is clearly worse than 1/32: leaving it is right
    assert choose(p, classes=ConfidenceClasses(), current=2)[0] == 1
    # with many particles the same shares are different
    p = _proj([0.0, 0.0, 0.0], [1, 1, 1], [2 / 32, 1 / 32, 12 / 32], n_particles=10**6)
    assert choose(p, classes=ConfidenceClasses(), current=0)[0] == 1


def test_priority_levels_compare_within_monte_carlo_error():
    # level 0 (success): 0 and 1 equal within their errors, 2 clearly worse; level 1 decides
    levels = [[1e6, 0.99e6, 0.5e6], [-5.0, 3.0, 9.0]]
    se = [[2e4, 2e4, 2e4], [1.0, 1.0, 1.0]]
    total = np.sum(levels, axis=0)
    p = _proj(total, [1, 1, 1], [0, 0, 0], levels, se)
    assert choose(p, classes=ConfidenceClasses())[0] == 1
    # with no error, the strict sum wins
    p = _proj(total, [1, 1, 1], [0, 0, 0], levels, np.zeros((2, 3)))
    assert choose(p, classes=ConfidenceClasses())[0] == 0


def test_paired_particles_separate_what_independent_errors_would_tie():
    # 100 particles with widely spread utilities; candidate 1 is candidate 0 plus 0.01 on every
    # particle (common random numbers). Independent errors (about 0.03 each) call it a tie and
    # keep the candidate in force; the paired difference has no error and 1 wins.
    n = 100
    base = np.random.default_rng(0).random(n)
    per = np.stack([base, base + 0.01], axis=1)[None]  # (1, N, C)
    se = per[0].std(axis=0) / np.sqrt(n - 1)
    mean = per[0].mean(axis=0)
    indep = _proj(mean, [1, 1], [0.0, 0.0], mean[None], se[None], n_particles=n)
    assert choose(indep, classes=ConfidenceClasses(), current=0)[0] == 0
    paired = dataclasses.replace(indep, particle_levels=per, particle_fail=np.zeros((n, 2), bool))
    assert choose(paired, classes=ConfidenceClasses(), current=0)[0] == 1
    # noise in the difference as large as the gain: a tie again
    noisy = per.copy()
    noisy[0, :, 1] = base + 0.01 + np.random.default_rng(1).normal(0.0, 0.3, n)
    noisy_mean = noisy[0].mean(axis=0)
    p = dataclasses.replace(indep, utility=noisy_mean, utility_levels=noisy_mean[None],
                            particle_levels=noisy, particle_fail=np.zeros((n, 2), bool))
    assert choose(p, classes=ConfidenceClasses(), current=0)[0] == 0


def test_paired_failures_tell_a_consistent_difference_apart():
    # 32 particles: candidate 1 fails on the 8 particles 0 fails on and on 2 more. As
    # independent shares (10/32 against 8/32, SE of the difference 0.11) they tie and the
    # candidate in force (1) is kept; paired, the difference 0.0625 has an SE of 0.044.
    n = 32
    fail = np.zeros((n, 2), bool)
    fail[:8, :] = True
    fail[8:10, 1] = True
    p = _proj([0.0, 0.0], [1, 1], fail.mean(axis=0), n_particles=n)
    assert choose(p, classes=ConfidenceClasses(), current=1, fail_tolerance=0.0)[0] == 1
    p = dataclasses.replace(p, particle_levels=np.zeros((1, n, 2)), particle_fail=fail)
    assert choose(p, classes=ConfidenceClasses(), current=1, fail_tolerance=0.0)[0] == 0
    # a guard on 0 keeps the clearly riskier 1 out although it is worth more
    worth = np.array([0.0, 1.0])
    p = dataclasses.replace(p, utility=worth, utility_levels=worth[None],
                            particle_levels=np.broadcast_to(worth, (1, n, 2)))
    assert choose(p, classes=None, fail_tolerance=0.0)[0] == 1
    assert choose(p, classes=None, fail_tolerance=0.0, guard=0)[0] == 0


def test_the_guard_excludes_candidates_riskier_than_the_guarded_one():
    # 2 has the best utility but fails more often than the guard (0); 1 is as safe as 0
    p = _proj([1.0, 2.0, 5.0], [1, 1, 1], [0.10, 0.11, 0.30])
    assert choose(p, classes=ConfidenceClasses())[0] == 2
    assert choose(p, classes=ConfidenceClasses(), guard=0, fail_tolerance=0.02)[0] == 1
    assert choose(p, classes=ConfidenceClasses(), guard=0, fail_tolerance=0.0)[0] == 0
    # the Monte Carlo error of independent shares: with 100 particles 0.11 against 0.10 is
    # within it and 0.30 is not (SE of the difference 0.055); with 4, 0.30 is too (0.27)
    p100 = dataclasses.replace(p, n_particles=100)
    assert choose(p100, classes=ConfidenceClasses(), guard=0, fail_tolerance=0.0)[0] == 1
    p4 = dataclasses.replace(p, n_particles=4)
    assert choose(p4, classes=ConfidenceClasses(), guard=0, fail_tolerance=0.0)[0] == 2


def test_guard_start_needs_a_start_set_and_guards_it(navigation_setup):
    from dbnlab.decision.controller import DDNSchedule, DecisionSettings

    model = navigation_setup[-1]
    with pytest.raises(ParameterError, match="guard_start needs start"):
        DDNSchedule(model, "efficient", settings=DecisionSettings(guard_start=True),
                    rng=np.random.default_rng(0))
    start = {"size_growing": 0.0, "security_distance": 0.15, "max_v": 0.55, "max_w": 1.4, "linearity": 2.5}
    sch = DDNSchedule(model, "efficient", settings=DecisionSettings(n_belief=20, n_particles=8, horizon=6,
                                                                    start=start, guard_start=True),
                      rng=np.random.default_rng(0))
    guard = sch.guard
    assert guard == sch.current is not None
    sch(pd.DataFrame(), 0.0)
    rec = sch.decisions[-1]
    assert rec.p_fail[rec.index] <= rec.p_fail[guard] + 1.0 * np.sqrt(2 * 0.25 / 8) + 1e-12
    assert sch.guard == guard  # the guarded set stays the start set when the decision changes it


def test_decision_prefers_the_obviously_better_candidate(rng):
    # fast ends the mission six times sooner at the same failure rate
    model = race_model(p_end=(0.05, 0.3), p_fail=(0.01, 0.01))
    dm = DecisionMaker(model, preset("efficient"), n_particles=200, horizon=30)
    d = dm.decide(normal_state(model, 50), rng=rng)
    assert d.states == {"speed": "fast"} and d.rule == "utility"
    assert d.projection.utility[1] > d.projection.utility[0]
    # friendly: fast is aggressive at every step, slow is good: slow wins
    d = DecisionMaker(model, preset("friendly"), n_particles=200).decide(normal_state(model, 50), rng=rng)
    assert d.states == {"speed": "slow"}


def test_unlearned_transitions_lose_under_confidence_but_not_in_the_ablation(rng):
    # the fast rows were never seen in training
    model = race_model(p_end=(0.05, 0.3), p_fail=(0.01, 0.01), counts=(100.0, 0.0))
    belief = normal_state(model, 50)
    d = DecisionMaker(model, preset("efficient"), n_particles=200).decide(belief, rng=rng)
    assert d.states == {"speed": "slow"}
    assert d.classes[1] > d.classes[0]
    d = DecisionMaker(model, preset("efficient"), n_particles=200, use_confidence=False).decide(belief, rng=rng)
    assert d.states == {"speed": "fast"}


def test_decisions_are_deterministic():
    model = navigation_like_model(rng=np.random.default_rng(8), n_env=3, n_state=4)
    belief = belief_particles(model, 80, rng=np.random.default_rng(9))
    dm = DecisionMaker(model, preset("mixed"), n_particles=20, horizon=10)
    a = dm.decide(belief, rng=np.random.default_rng(5))
    b = dm.decide(belief, rng=np.random.default_rng(5))
    assert a.index == b.index
    np.testing.assert_array_equal(a.projection.utility, b.projection.utility)
    assert a.projection.utility.shape == (432,)


def test_model_without_counts_needs_the_ablation():
    model = race_model()
    model.confidence_counts_ = None
    with pytest.raises(ParameterError, match="confidence counts"):
        DecisionMaker(model, preset("efficient"))
    DecisionMaker(model, preset("efficient"), use_confidence=False)


def test_ties_change_the_fewest_parameters_from_the_set_in_force():
    # candidates over two controls; 0 is in force but clearly worse; 1, 2 and 3 are equal.
    # 3 keeps control 1 of the set in force, 1 and 2 change both: 3 is chosen, not the first
    cand = np.array([[0, 0], [1, 1], [2, 1], [1, 0]])
    p = _proj([0.0, 5.0, 5.0, 5.0], [1, 1, 1, 1], [0.0, 0.0, 0.0, 0.0])
    assert choose(p, classes=ConfidenceClasses(), current=0, candidates=cand)[0] == 3
    # without the candidates' controls the lower index wins among the equals
    assert choose(p, classes=ConfidenceClasses(), current=0)[0] == 1


def test_the_start_set_is_the_candidate_in_force_before_the_first_decision(navigation_setup):
    from dbnlab.decision.controller import DDNSchedule, DecisionSettings

    model = navigation_setup[-1]
    start = {"size_growing": 0.0, "security_distance": 0.15, "max_v": 0.55, "max_w": 1.4, "linearity": 2.5}
    sch = DDNSchedule(model, "efficient", settings=DecisionSettings(n_belief=20, n_particles=4, horizon=3,
                                                                    start=start), rng=np.random.default_rng(0))
    states = sch.maker.candidates[sch.current]
    got = {c: float(sch.values[c][s]) for c, s in zip(sch.maker.controls, states)}
    # each value goes to the nearest state the model's discretisers know
    nearest = {c: float(sch.values[c][np.argmin(np.abs(sch.values[c] - v))]) for c, v in start.items()}
    assert got == pytest.approx(nearest)
    with pytest.raises(ParameterError, match="missing"):
        DDNSchedule(model, "efficient", settings=DecisionSettings(start={"max_v": 0.55}),
                    rng=np.random.default_rng(0))


def test_a_decision_with_hold_rolls_out_the_base_candidate():
    # fast ends the mission sooner; with hold=3 every candidate is projected for 3 steps, then slow
    model = race_model(p_end=(0.05, 0.3), p_fail=(0.01, 0.01))
    belief = normal_state(model, 50)
    dm = DecisionMaker(model, preset("efficient"), n_particles=400, horizon=30, hold=3)
    with pytest.raises(ParameterError, match="needs base"):
        dm.decide(belief, rng=np.random.default_rng(1))
    d = dm.decide(belief, rng=np.random.default_rng(1), base=0)
    held = DecisionMaker(model, preset("efficient"), n_particles=400, horizon=30).decide(
        belief, rng=np.random.default_rng(1))
    u, h = d.projection.utility, held.projection.utility
    # the base candidate handing over to itself is its held projection
    assert u[0] == pytest.approx(h[0], rel=1e-12)
    # three fast steps, then slow: better than slow throughout, worse than fast throughout
    assert h[0] < u[1] < h[1]
    assert d.states == {"speed": "fast"}
    with pytest.raises(ParameterError, match="hold must be >= 1"):
        DecisionMaker(model, preset("efficient"), hold=0)


def test_hold_steps_need_a_start_set(navigation_setup):
    from dbnlab.decision.controller import DDNSchedule, DecisionSettings

    model = navigation_setup[-1]
    with pytest.raises(ParameterError, match="hold_steps needs start"):
        DDNSchedule(model, "efficient", settings=DecisionSettings(hold_steps=5), rng=np.random.default_rng(0))
    start = {"size_growing": 0.0, "security_distance": 0.15, "max_v": 0.55, "max_w": 1.4, "linearity": 2.5}
    sch = DDNSchedule(model, "efficient", settings=DecisionSettings(n_belief=20, n_particles=4, horizon=6,
                                                                    start=start, hold_steps=2),
                      rng=np.random.default_rng(0))
    assert sch.base == sch.current is not None
    particles, weights = sch.belief()
    d = sch.maker.decide(particles, weights=weights, rng=np.random.default_rng(1), base=sch.base)
    assert 0 <= d.index < len(sch.maker.candidates)


def test_min_count_sets_which_rows_count_as_well_learned():
    # every row was counted 100 times: confident under min_count 50, not under 200
    model = race_model(counts=(100.0, 100.0))
    belief = normal_state(model, 20)
    sure = DecisionMaker(model, preset("efficient"), n_particles=50, horizon=10, min_count=50.0)
    d = sure.decide(belief, rng=np.random.default_rng(1))
    np.testing.assert_array_equal(d.projection.confidence, [1.0, 1.0])
    assert d.rule == "utility" and d.chosen_class == 0
    unsure = DecisionMaker(model, preset("efficient"), n_particles=50, horizon=10, min_count=200.0)
    d = unsure.decide(belief, rng=np.random.default_rng(1))
    np.testing.assert_array_equal(d.projection.confidence, [0.0, 0.0])
    assert d.rule == "avoid-failure" and d.chosen_class == unsure.confidence_classes.n_classes - 1


def test_belief_weights_pick_the_particles_projected():
    # half the belief particles have ended already (no utility left), half are under way: with
    # all the weight on the latter the decision projects them alone
    model = race_model(p_end=(0.05, 0.3), p_fail=(0.01, 0.01))
    belief = normal_state(model, 40)
    belief[20:, model.index("mission_status")] = STATUS.index("end")
    weights = np.r_[np.ones(20), np.zeros(20)]
    dm = DecisionMaker(model, preset("efficient", discount=1.0), n_particles=100, horizon=15)
    weighted = dm.decide(belief, weights=weights, rng=np.random.default_rng(2))
    alone = dm.decide(belief[:20], rng=np.random.default_rng(2))
    np.testing.assert_array_equal(weighted.projection.utility, alone.projection.utility)
    # the weights are relative: scaled, the same decision
    scaled = dm.decide(belief, weights=3.5 * weights, rng=np.random.default_rng(2))
    np.testing.assert_array_equal(scaled.projection.utility, weighted.projection.utility)


def test_the_ablation_has_no_confidence_classes():
    model = race_model()
    assert DecisionMaker(model, preset("efficient"), use_confidence=False).classes is None
    dm = DecisionMaker(model, preset("efficient"))
    assert dm.classes is dm.confidence_classes


def test_utility_ties_are_measured_against_the_best_candidate():
    # 0 is noisy and well below; 1 is best; 2 is 1 minus 0.01 on every particle: paired with the
    # best, 2 is clearly worse (no error at all), however noisy 0 is
    n = 64
    rng = np.random.default_rng(3)
    base = rng.random(n)
    per = np.stack([base - 0.2 + rng.normal(0, 1.0, n), base + 0.05, base + 0.04], axis=1)[None]
    mean = per[0].mean(axis=0)
    p = _proj(mean, [1, 1, 1], [0.0, 0.0, 0.0], mean[None], per[0].std(axis=0)[None] / np.sqrt(n - 1),
              n_particles=n)
    p = dataclasses.replace(p, particle_levels=per, particle_fail=np.zeros((n, 3), bool))
    assert choose(p, classes=ConfidenceClasses(), current=2)[0] == 1


def test_a_utility_tie_is_within_tie_z_standard_errors_of_the_paired_mean_difference():
    # per particle, candidate 1 beats candidate 0 by (0, 0, 0, 4): a mean of 1 with a standard
    # error of std(ddof=1) / sqrt(4) = 1; within 1.05 standard errors it ties (0, in force, is
    # kept), within 0.95 it does not
    per = np.array([[0.0, 0.0], [1.0, 1.0], [2.0, 2.0], [3.0, 7.0]])[None]
    mean = per[0].mean(axis=0)
    p = _proj(mean, [1, 1], [0.0, 0.0], mean[None], n_particles=4)
    p = dataclasses.replace(p, particle_levels=per, particle_fail=np.zeros((4, 2), bool))
    assert choose(p, classes=ConfidenceClasses(), current=0, tie_z=1.05)[0] == 0
    assert choose(p, classes=ConfidenceClasses(), current=0, tie_z=0.95)[0] == 1


def test_independent_failure_shares_tie_within_their_binomial_standard_errors():
    # 100 particles each, no per-particle record: 0.5 and 0.6 differ by 0.1, SE of the difference
    # sqrt(0.5 * 0.5 / 100 + 0.6 * 0.4 / 100) = 0.07: not a tie at one SE, a tie at 1.5
    p = _proj([0.0, 0.0], [1, 1], [0.5, 0.6], n_particles=100)
    assert choose(p, classes=ConfidenceClasses(), current=1, fail_tolerance=0.0, tie_z=1.0)[0] == 0
    assert choose(p, classes=ConfidenceClasses(), current=1, fail_tolerance=0.0, tie_z=1.5)[0] == 1


def test_among_equal_candidates_the_higher_utility_wins():
    # 1.0 and 1.5 with standard errors of 1: equal within their errors; nothing else tells them
    # apart, and the higher estimate is taken
    p = _proj([1.0, 1.5], [1, 1], [0.0, 0.0], levels_se=[[1.0, 1.0]])
    assert choose(p, classes=ConfidenceClasses())[0] == 1
    p = _proj([1.5, 1.0], [1, 1], [0.0, 0.0], levels_se=[[1.0, 1.0]])
    assert choose(p, classes=ConfidenceClasses())[0] == 0
    # with priority levels, equal on both: the last level's utility decides
    levels = [[1e6, 0.99e6], [2.0, 3.0]]
    p = _proj(np.sum(levels, axis=0), [1, 1], [0.0, 0.0], levels, [[2e4, 2e4], [5.0, 5.0]])
    assert choose(p, classes=ConfidenceClasses())[0] == 1


def test_independent_utility_errors_add_up_in_the_difference():
    # standard errors of 1 each: the difference has sqrt(2); 1.2 apart is a tie (0, in force,
    # is kept), 1.6 apart is not
    p = _proj([1.0, 2.2], [1, 1], [0.0, 0.0], levels_se=[[1.0, 1.0]])
    assert choose(p, classes=ConfidenceClasses(), current=0)[0] == 0
    p = _proj([1.0, 2.6], [1, 1], [0.0, 0.0], levels_se=[[1.0, 1.0]])
    assert choose(p, classes=ConfidenceClasses(), current=0)[0] == 1
