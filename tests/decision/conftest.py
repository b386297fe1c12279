"""Small models for the decision tests."""

from __future__ import annotations

import numpy as np
import pytest

from dbnlab.model.dbn import DBN, Variable

STATUS = ("begin", "normal", "end", "fail")


def race_model(p_end=(0.05, 0.3), p_fail=(0.01, 0.01), counts=(100.0, 100.0)) -> DBN:
    """A control ``speed`` (slow, fast) and the mission status: from begin/normal the mission ends
    with ``p_end[speed]`` and fails with ``p_fail[speed]`` per step; adequacy is ``aggressive`` when
    fast, ``good`` when slow. ``counts[speed]``: training count of every row with that speed."""
    speed = Variable("speed", ("slow", "fast"))
    status = Variable("mission_status", STATUS)
    adequacy = Variable("adequacy", ("good", "aggressive", "shy"))
    hidden = Variable("h", ("a", "b"), hidden=True)
    parents = {
        "mission_status": [("speed", 0), ("mission_status", 1)],
        "adequacy": [("speed", 0)],
        "h": [("h", 1)],
    }
    st = np.zeros((2, 4, 4))
    for s in range(2):
        for prev in range(4):
            if prev >= 2:
                st[s, prev] = np.eye(4)[prev]
            else:
                st[s, prev] = [0.0, 1 - p_end[s] - p_fail[s], p_end[s], p_fail[s]]
    ad = np.array([[0.9, 0.05, 0.05], [0.1, 0.85, 0.05]])
    model = DBN([speed, status, adequacy, hidden], parents,
                transition={"mission_status": st, "adequacy": ad, "h": np.array([[0.9, 0.1], [0.2, 0.8]])})
    cc = {}
    for name in model.names:
        cc[name] = model.transition[name] * 100.0
    cc["mission_status"] = st * np.asarray(counts)[:, None, None]
    cc["adequacy"] = ad * np.asarray(counts)[:, None]
    model.confidence_counts_ = cc
    return model


def normal_state(model: DBN, n: int) -> np.ndarray:
    out = np.zeros((n, len(model.names)), dtype=np.int64)
    out[:, model.index("mission_status")] = STATUS.index("normal")
    return out


@pytest.fixture
def rng():
    return np.random.default_rng(12345)


@pytest.fixture(scope="session")
def navigation_setup(tmp_path_factory):
    """A generated map, one random-schedule log on it, and a navigation-structured model with
    discretisers fitted on that log and random training counts: ``(map_dir, world, log, model)``."""
    from dbnlab.features.discretise import Discretisers
    from dbnlab.features.extract import compute_features
    from dbnlab.features.structure import navigation_model
    from dbnlab.navigation.generator import generate_map, write_map
    from dbnlab.navigation.schedules import RandomSchedule
    from dbnlab.navigation.sim import simulate_run
    from dbnlab.navigation.world import load_map

    folder = tmp_path_factory.mktemp("decision-maps")
    write_map(generate_map(rng=np.random.default_rng(12), name="tiny"), folder / "tiny.json")
    world = load_map(folder / "tiny.json")
    log, _ = simulate_run(world, RandomSchedule(rng=np.random.default_rng(1)),
                          rng=np.random.default_rng(2), max_time_s=30)
    ds = Discretisers.fit(compute_features(log), seed=0, window=5)
    model = navigation_model(states_from=ds, rng=np.random.default_rng(3))
    counts_rng = np.random.default_rng(4)
    model.confidence_counts_ = {
        n: model.transition[n] * counts_rng.gamma(0.5, 10, size=model.transition[n].shape[:-1])[..., None]
        for n in model.names
    }
    return folder, world, log, model
