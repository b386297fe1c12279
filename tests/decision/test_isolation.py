"""The decision layer sees only the saved model, its discretisers and the run's raw-log rows."""

from __future__ import annotations

import ast
from pathlib import Path

import numpy as np
import pandas as pd

import dbnlab.decision as decision_pkg
from dbnlab.decision.controller import DDNSchedule, DecisionSettings
from dbnlab.rawlog import truth_columns

RUNNERS = {"behaviors.py", "cli.py", "recording.py"}
"""Modules allowed to import the simulator: they run it or draw its world; the controller does not
read it."""

SETTINGS = DecisionSettings(n_belief=100, n_particles=8, horizon=10)


def _imports(path: Path) -> set[str]:
    tree = ast.parse(path.read_text())
    out: set[str] = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            out.update(a.name for a in node.names)
        elif isinstance(node, ast.ImportFrom) and node.module:
            out.add(node.module)
    return out


def test_decision_modules_do_not_import_the_simulator():
    folder = Path(decision_pkg.__file__).parent
    checked = 0
    for path in sorted(folder.glob("*.py")):
        if path.name in RUNNERS:
            continue
        bad = {m for m in _imports(path) if m.startswith("dbnlab.navigation")}
        assert not bad, f"{path.name} imports {bad}"
        checked += 1
    assert checked >= 5


def _replay(model, log, times, seed):
    """Decisions of a fresh schedule fed, at each time, the rows logged before it."""
    sch = DDNSchedule(model, "mixed", settings=SETTINGS, rng=np.random.default_rng(seed))
    out = []
    for t in times:
        out.append(sch(log[log["t"] < t - 1e-9], t))
    return out, [d.index for d in sch.decisions], [d.utility for d in sch.decisions]


def test_truth_columns_do_not_change_decisions(navigation_setup):
    _, _, log, model = navigation_setup
    truth = truth_columns(log.columns)
    assert truth, "the simulator's log should carry truth columns for this test to mean anything"
    times = np.arange(0.0, min(12.0, float(log["t"].iloc[-1])), 1.0)
    plain = log.drop(columns=truth)
    garbled = log.copy()
    rng = np.random.default_rng(0)
    for c in truth:
        garbled[c] = garbled[c].to_numpy()[rng.permutation(len(garbled))]
    a = _replay(model, plain, times, 5)
    b = _replay(model, garbled, times, 5)
    assert a[0] == b[0] and a[1] == b[1]
    for ua, ub in zip(a[2], b[2]):
        np.testing.assert_array_equal(ua, ub)


def test_online_decisions_replay_from_the_log_alone(navigation_setup):
    # decisions made inside the simulator equal decisions recomputed from the final log's rows
    from dbnlab.navigation.sim import simulate_run

    _, world, _, model = navigation_setup
    sch = DDNSchedule(model, "efficient", settings=SETTINGS, rng=np.random.default_rng(9))
    log, _ = simulate_run(world, sch, rng=np.random.default_rng(2), max_time_s=8)
    times = [d.t for d in sch.decisions]
    replay = DDNSchedule(model, "efficient", settings=SETTINGS, rng=np.random.default_rng(9))
    for t in times:
        replay(log.drop(columns=truth_columns(log.columns))[log["t"] < t - 1e-9], t)
    assert [d.index for d in replay.decisions] == [d.index for d in sch.decisions]
    assert len(times) >= 2


class _WholeRunObserver:
    """The observer protocol's minimum: ``update(log_so_far)`` -> every discrete row so far."""

    def __init__(self, discretisers):
        from dbnlab.features.dataset import OnlineObserver

        self.inner = OnlineObserver(discretisers)

    def update(self, log_so_far):
        return self.inner.update(log_so_far)


def test_new_rows_path_and_whole_run_observer_feed_the_same_decisions(navigation_setup):
    _, _, log, model = navigation_setup
    times = np.arange(0.0, min(10.0, float(log["t"].iloc[-1])), 1.0)
    plain = log.drop(columns=truth_columns(log.columns))
    fast = DDNSchedule(model, "efficient", settings=SETTINGS, rng=np.random.default_rng(3))
    slow = DDNSchedule(model, "efficient", settings=SETTINGS, rng=np.random.default_rng(3),
                       observer=_WholeRunObserver(model.metadata["discretisers"]))
    for t in times:
        fast(plain[plain["t"] < t - 1e-9], t)
        slow(plain[plain["t"] < t - 1e-9], t)
    assert [d.index for d in fast.decisions] == [d.index for d in slow.decisions]
    np.testing.assert_array_equal(fast.filter.particles, slow.filter.particles)


def test_encoding_categorical_rows_equals_encoding_their_values(navigation_setup):
    import pandas as pd

    _, _, log, model = navigation_setup
    sch = DDNSchedule(model, "efficient", settings=SETTINGS, rng=np.random.default_rng(0))
    rows = sch.observer.update(log.drop(columns=truth_columns(log.columns)).iloc[:12])
    odd = rows.copy()
    states = list(model.states("adequacy"))
    odd["adequacy"] = pd.Categorical([None, "no-such-state", *states * 4][: len(odd)],
                                     categories=[*states, "no-such-state"])
    as_values = odd.astype({c: object for c in odd.columns if c != "run"})
    a = sch._encode(odd)
    n_a = sch.n_unknown_values
    b = sch._encode(as_values)
    assert sch.n_unknown_values == 2 * n_a == 2 * int((odd["adequacy"] == "no-such-state").sum())
    np.testing.assert_array_equal(a, b)
    j = model.index("adequacy")
    assert a[0, j] == -1 and a[1, j] == -1 and (a[2:, j] >= 0).all()


def test_encoding_state_indices_equals_encoding_their_rows(navigation_setup):
    """The online observer hands its state indices straight to the controller; a state the
    model does not know is missing and counted, as when the rows come as a table."""
    import json

    from dbnlab.features.dataset import OnlineObserver

    _, _, log, model = navigation_setup
    meta = json.loads(json.dumps(model.metadata["discretisers"]))
    adequacy = next(v for v in meta["variables"] if v["name"] == "adequacy")
    adequacy["states"] = ["no-such-state", *adequacy["states"]]  # every real state one index up
    observer = OnlineObserver(meta)
    observer.advance(log.drop(columns=truth_columns(log.columns)).iloc[:12])
    codes = observer.codes().copy()
    k = list(observer.discretisers).index("adequacy")
    codes[[1, 4], k] = 0  # the state the model does not know
    codes[2, k] = -1  # missing
    sch = DDNSchedule(model, "efficient", settings=SETTINGS, rng=np.random.default_rng(0))
    got = sch._encode_codes(codes, observer.discretisers)
    assert sch.n_unknown_values == 2
    frame = observer.frame()
    for c, name in enumerate(observer.discretisers):
        frame[name] = pd.Categorical.from_codes(codes[:, c], dtype=observer.discretisers[name].dtype)
    np.testing.assert_array_equal(got, sch._encode(frame))
    assert sch.n_unknown_values == 4
    j = model.index("adequacy")
    assert (got[[1, 2, 4], j] == -1).all() and (np.delete(got[:, j], [1, 2, 4]) >= 0).all()
    assert observer.codes().shape == (12, len(observer.discretisers))
