"""The decision layer's entry points refuse what they cannot use with a ParameterError naming
it, rather than a numpy exception from deep inside or a silently wrong value."""

from __future__ import annotations

import numpy as np
import pytest

from dbnlab.errors import ParameterError

from .conftest import normal_state, race_model

G = np.random.default_rng


@pytest.fixture()
def maker():
    from dbnlab.decision import DecisionMaker
    from dbnlab.decision.rewards import preset

    return DecisionMaker(race_model(), preset("mixed"), n_particles=20, horizon=5)


def test_decide_checks_its_arguments(maker):
    belief = normal_state(maker.model, 4)
    assert maker.decide(belief, rng=G(0)).index in range(len(maker.candidates))
    for kwargs, match in [
        ({"rng": 0}, "numpy Generator"),
        ({"rng": G(0), "weights": [1.0]}, "weights must be 4"),
        ({"rng": G(0), "weights": [0, 0, 0, 0]}, "positive sum"),
        ({"rng": G(0), "weights": [np.nan, 1, 1, 1]}, "finite"),
        ({"rng": G(0), "current": 7}, "current must be a candidate index"),
        ({"rng": G(0), "current": -1}, "current must be a candidate index"),
    ]:
        with pytest.raises(ParameterError, match=match):
            maker.decide(belief, **kwargs)
    with pytest.raises(ParameterError, match="state indices"):
        maker.decide(belief.astype(float) + 0.5, rng=G(0))


@pytest.mark.parametrize("kwargs, match", [
    ({"tie_z": np.nan}, "tie_z must be finite"),
    ({"fail_tolerance": -0.1}, "fail_tolerance must be >= 0"),
    ({"min_count": -1.0}, "min_count must be >= 0"),
    ({"n_particles": 2.5}, "n_particles must be a whole number"),
    ({"horizon": "3"}, "horizon must be a whole number"),
])
def test_decision_maker_settings_are_checked(kwargs, match):
    from dbnlab.decision import DecisionMaker
    from dbnlab.decision.rewards import preset

    with pytest.raises(ParameterError, match=match):
        DecisionMaker(race_model(), preset("mixed"), **kwargs)


@pytest.mark.parametrize("make, match", [
    (lambda rew, obj: rew("adequacy", "good", "1"), "value must be a number"),
    (lambda rew, obj: rew("adequacy", "good", 1.0, level=None), "level must be a whole number"),
    (lambda rew, obj: obj("o", rew("adequacy", "good", 1.0)), "sequence of Reward objects"),
    (lambda rew, obj: obj("o", (), discount="0.9"), "discount must be a number"),
    (lambda rew, obj: obj("o", (), terminal_states="end"), "terminal_states must be a sequence"),
])
def test_rewards_and_objectives_check_their_fields(make, match):
    from dbnlab.decision.rewards import Objective, Reward

    with pytest.raises(ParameterError, match=match):
        make(Reward, Objective)
