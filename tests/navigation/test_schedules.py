"""Parameter schedules by name."""

from __future__ import annotations

import numpy as np
import pandas as pd
import pytest

from dbnlab.errors import ParameterError
from dbnlab.navigation.params import PARAMETER_NAMES, all_combinations
from dbnlab.navigation.schedules import StaticSchedule, schedule_factory


def test_random_static_holds_one_uniform_combination_per_run():
    factory = schedule_factory("random-static")
    assert factory.name == "random-static"
    rng = np.random.default_rng(0)
    combos = {tuple(map(float, c)) for c in all_combinations()}
    seen = []
    for _ in range(200):
        sch = factory(None, rng)
        assert isinstance(sch, StaticSchedule)
        first = sch(pd.DataFrame(), 0.0)
        # the same set at every call of the run
        assert sch(pd.DataFrame(), 57.0) == first
        seen.append(tuple(first[n] for n in PARAMETER_NAMES))
    assert set(seen) <= combos
    # uniform over 576 combinations: 200 draws hit many different ones and every top speed
    assert len(set(seen)) > 150
    assert {s[PARAMETER_NAMES.index("max_v")] for s in seen} == {0.3, 0.55, 0.9, 1.2}


def test_unknown_schedule_names_list_the_known_ones():
    with pytest.raises(ParameterError, match="random-static"):
        schedule_factory("static-random")
