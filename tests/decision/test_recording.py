"""The decisions on a recording's timeline (dbnlab.decision.recording)."""

from __future__ import annotations

from types import SimpleNamespace

import numpy as np
import pandas as pd
import pytest

from dbnlab.decision.controller import DecisionRecord
from dbnlab.decision.recording import decisions_logger, record_navigation


def _decision(t, index, utility, confidence, p_fail, rule="utility", chosen_class=0, values=None):
    return DecisionRecord(t=t, index=index, values=values or {"max_v": 0.55, "linearity": 2.5}, rule=rule,
                          chosen_class=chosen_class, utility=np.asarray(utility, float),
                          confidence=np.asarray(confidence, float), classes=np.zeros(len(utility), dtype=int),
                          p_fail=np.asarray(p_fail, float), seconds=0.01)


def _schedule(*decisions):
    return SimpleNamespace(maker=SimpleNamespace(controls=("max_v", "linearity")), decisions=list(decisions))


class _Rec:
    """Collects what is logged: ``(time, entity, values, static)``."""

    def __init__(self):
        self.time = None
        self.rows = []

    def set_time(self, timeline, *, duration):
        assert timeline == "sim_time"
        self.time = duration

    def log(self, entity, archetype, static=False):
        import rerun as rr

        if isinstance(archetype, rr.Scalars):
            value = archetype.scalars.as_arrow_array().to_pylist()
        elif isinstance(archetype, rr.BarChart):
            value = archetype.values.as_arrow_array().to_pylist()[0]["buffer"]
        else:
            value = archetype.text.as_arrow_array().to_pylist()[0]
        self.rows.append((None if static else self.time, entity, value, static))

    def at(self, t):
        return {e: v for time, e, v, _ in self.rows if time == t}


SCHEDULE = _schedule(
    _decision(0.0, 1, [0.2, 0.5, 0.1], [0.9, 0.8, 0.3], [0.05, 0.1, 0.4]),
    # chosen by confidence: not the best utility
    _decision(1.2, 0, [0.2, 0.6, 0.1], [0.95, 0.4, 0.3], [0.02, 0.3, 0.4], rule="confidence", chosen_class=1,
              values={"max_v": 0.3, "linearity": 1.0}),
)


def test_decisions_are_logged_at_their_time_with_the_chosen_candidate():
    rec = _Rec()
    decisions_logger(SCHEDULE)(rec)
    static = [(e, v) for time, e, v, s in rec.rows if s]
    assert static == [("decision/candidates/index", "candidate k = row k of all combinations of max_v, linearity "
                       "(lexicographic order of level indices)")]
    assert {time for time, _, _, s in rec.rows if not s} == {0.0, 1.2}
    first, second = rec.at(0.0), rec.at(1.2)
    assert second["decision/candidates/utility"] == [0.2, 0.6, 0.1]
    assert second["decision/candidates/confidence"] == [0.95, 0.4, 0.3]
    assert second["decision/candidates/p_fail"] == [0.02, 0.3, 0.4]
    assert second["decision/chosen/utility"] == [0.2]
    assert second["decision/chosen/confidence"] == [0.95]
    assert second["decision/chosen/class"] == [1.0]
    assert second["decision/chosen/p_fail"] == [0.02]
    assert second["decision/best_utility"] == [0.6]
    assert second["decision/params/max_v"] == [0.3] and second["decision/params/linearity"] == [1.0]
    assert second["decision/log"] == ("t=1.2s chose #0 by confidence (class 1): max_v=0.3, linearity=1; "
                                      "utility 0.2, confidence 0.950, p_fail 0.020")
    assert first["decision/chosen/utility"] == [0.5] and first["decision/chosen/p_fail"] == [0.1]
    assert first["decision/chosen/confidence"] == [0.8]
    assert first["decision/best_utility"] == [0.5]
    assert first["decision/params/max_v"] == [0.55]
    assert first["decision/log"] == ("t=0.0s chose #1 by utility (class 0): max_v=0.55, linearity=2.5; "
                                     "utility 0.5, confidence 0.800, p_fail 0.100")


def test_record_navigation_passes_the_decisions_only_when_there_are_some(monkeypatch, tmp_path):
    import dbnlab.navigation as nav

    calls = []

    def fake_record_run(log, world, path, extra=None):
        calls.append(extra)
        return path

    monkeypatch.setattr(nav, "record_run", fake_record_run)
    log, world = pd.DataFrame(), object()
    assert record_navigation(log, world, tmp_path / "a.rrd") == tmp_path / "a.rrd"
    record_navigation(log, world, tmp_path / "b.rrd", schedule=_schedule())
    record_navigation(log, world, tmp_path / "c.rrd", schedule=SCHEDULE)
    assert calls[0] is None and calls[1] is None
    rec = _Rec()
    calls[2](rec)
    assert rec.at(1.2)["decision/chosen/utility"] == [0.2]


def test_record_navigation_without_the_simulator_hook_writes_the_decisions(monkeypatch, tmp_path):
    import dbnlab.navigation as nav

    monkeypatch.delattr(nav, "record_run")
    path = record_navigation(pd.DataFrame(), None, tmp_path / "rec" / "run-7.rrd", schedule=SCHEDULE)
    assert path == tmp_path / "rec" / "run-7.rrd"
    assert [p.name for p in path.parent.iterdir()] == ["run-7.rrd"]
    data = path.read_bytes()
    assert b"dbnlab-decisions" in data and b"run-7" in data
    for entity in (b"decision/candidates/utility", b"decision/chosen/p_fail", b"decision/log"):
        assert entity in data
    bare = record_navigation(pd.DataFrame(), None, tmp_path / "rec" / "run-8.rrd", schedule=_schedule())
    assert b"decision/log" not in bare.read_bytes()
    with pytest.raises(ImportError):
        from dbnlab.navigation import record_run  # noqa: F401
