"""Rewards and discounting on hand-made trajectories."""

from __future__ import annotations

import numpy as np
import pytest

from dbnlab.decision.rewards import Objective, Reward, preset, trajectory_utility
from dbnlab.errors import ModelError, ParameterError

from .conftest import STATUS, race_model


def _traj(model, rows):
    """rows: list of (speed, status, adequacy) names."""
    out = np.zeros((len(rows), len(model.names)), dtype=np.int64)
    for k, (sp, st, ad) in enumerate(rows):
        out[k, model.index("speed")] = model.states("speed").index(sp)
        out[k, model.index("mission_status")] = STATUS.index(st)
        out[k, model.index("adequacy")] = model.states("adequacy").index(ad)
    return out


def test_efficient_pays_success_once_discounted():
    model = race_model()
    obj = preset("efficient", discount=0.5)
    # success at the third projected step: 0.5 ** 2
    traj = _traj(model, [("fast", "normal", "good")] * 3 + [("fast", "end", "good")])
    assert trajectory_utility(model, obj, traj) == pytest.approx(0.25)
    # rows after the death are ignored
    longer = np.vstack([traj, traj[-1:], traj[-1:]])
    assert trajectory_utility(model, obj, longer) == pytest.approx(0.25)
    # failure collects nothing
    fail = _traj(model, [("fast", "normal", "good"), ("fast", "fail", "good")])
    assert trajectory_utility(model, obj, fail) == 0.0


def test_mixed_counts_each_step_and_success_once():
    model = race_model()
    obj = preset("mixed", discount=1.0)
    traj = _traj(model, [
        ("slow", "normal", "good"),      # start row: not rewarded
        ("slow", "normal", "good"),      # +1
        ("slow", "normal", "aggressive"),  # -1
        ("slow", "normal", "shy"),       # -1
        ("slow", "end", "good"),         # +1e6 +1
    ])
    assert trajectory_utility(model, obj, traj) == pytest.approx(1e6 + 1 - 1 - 1 + 1)


def test_mixed_success_is_not_discounted_but_comfort_is():
    model = race_model()
    obj = preset("mixed", discount=0.5)
    assert obj.undiscounted_levels == (0,)
    traj = _traj(model, [
        ("slow", "normal", "good"),
        ("slow", "normal", "good"),        # +1
        ("slow", "normal", "aggressive"),  # -1 * 0.5
        ("slow", "end", "good"),           # +1e6 (in full) + 1 * 0.25
    ])
    assert trajectory_utility(model, obj, traj) == pytest.approx(1e6 + 1 - 0.5 + 0.25)
    comp = obj.compile(model)
    np.testing.assert_array_equal(comp.level_discounts, [1.0, 0.5])
    np.testing.assert_allclose(comp.level_weights(4), [[1, 1, 1, 1], [1, 0.5, 0.25, 0.125]])
    # the other presets discount every level
    assert preset("efficient").undiscounted_levels == () == preset("friendly").undiscounted_levels
    with pytest.raises(ParameterError, match="undiscounted levels"):
        Objective("x", (Reward("adequacy", "good", 1.0),), undiscounted_levels=(1,))


def test_friendly_equal_success_and_good_and_discount_per_step():
    model = race_model()
    obj = preset("friendly", discount=0.9)
    traj = _traj(model, [
        ("slow", "normal", "good"),
        ("slow", "normal", "good"),        # +1 * 1
        ("slow", "normal", "aggressive"),  # -1 * 0.9
        ("slow", "end", "good"),           # (+1 + 1) * 0.81
    ])
    assert trajectory_utility(model, obj, traj) == pytest.approx(1 - 0.9 + 2 * 0.81)


def test_enter_reward_only_on_change():
    model = race_model()
    obj = Objective("t", (Reward("adequacy", "shy", 5.0, on="enter"),), discount=1.0)
    traj = _traj(model, [("slow", "normal", "shy"), ("slow", "normal", "shy"),
                         ("slow", "normal", "good"), ("slow", "normal", "shy")])
    assert trajectory_utility(model, obj, traj) == pytest.approx(5.0)


def test_bad_objectives_are_refused():
    model = race_model()
    with pytest.raises(ParameterError):
        Objective("x", (), discount=0.0)
    with pytest.raises(ParameterError):
        Reward("adequacy", "good", 1.0, on="sometimes")
    with pytest.raises(ModelError, match="not a state"):
        Objective("x", (Reward("adequacy", "happy", 1.0),)).compile(model)
    with pytest.raises(ModelError, match="not in the model"):
        Objective("x", (Reward("comfort", "good", 1.0),)).compile(model)
    with pytest.raises(ParameterError, match="unknown behaviour"):
        preset("lazy")


def test_nothing_is_collected_after_the_death():
    # per-step rewards on rows after the mission ended (or failed) are not paid
    model = race_model()
    obj = preset("friendly", discount=1.0)
    for last in ("end", "fail"):
        traj = _traj(model, [("slow", "normal", "aggressive"), ("slow", "normal", "good"),
                             ("slow", last, "good"), ("slow", last, "good"), ("slow", last, "good")])
        assert trajectory_utility(model, obj, traj) == pytest.approx(1 + 1 + (last == "end"))


def test_the_utility_of_an_objective_is_the_sum_over_its_rewards():
    # the rewards one at a time add up to the objective of them all, two rewards on the same
    # state included (and the first of those does count)
    model = race_model()
    rewards = [Reward("adequacy", "good", 1.0), Reward("adequacy", "good", 0.5),
               Reward("adequacy", "shy", -2.0, on="enter"), Reward("adequacy", "shy", 0.25),
               Reward("mission_status", "end", 3.0, on="enter"), Reward("mission_status", "normal", -0.1)]
    rng = np.random.default_rng(0)
    names = [("slow", "normal", a) for a in rng.choice(["good", "aggressive", "shy"], size=8)]
    traj = _traj(model, [*names, ("fast", "end", "shy"), ("fast", "end", "good")])
    whole = trajectory_utility(model, Objective("all", tuple(rewards), discount=0.8), traj)
    one_by_one = sum(trajectory_utility(model, Objective("one", (r,), discount=0.8), traj) for r in rewards)
    assert whole == pytest.approx(one_by_one, rel=1e-12)
    assert whole != pytest.approx(sum(trajectory_utility(model, Objective("one", (r,), discount=0.8), traj)
                                      for r in rewards[1:]))
