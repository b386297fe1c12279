"""Recordings of navigations with the decisions on the simulator's timeline.

:func:`record_navigation` writes one rerun file per navigation through the simulator's recording
hook (``dbnlab.navigation.record_run(log, world, path, extra=...)``: map, robot, scan, people,
parameters and signals on the ``sim_time`` timeline). For a DDN navigation the hook's ``extra``
callable adds, at every decision time:

- ``decision/candidates/utility``, ``decision/candidates/confidence``,
  ``decision/candidates/p_fail``: bar charts over the candidate index (row k of all
  combinations of the controls' levels, lexicographic): every candidate's expected utility,
  confidence and projected failure probability;
- ``decision/chosen/utility``, ``decision/chosen/confidence``, ``decision/chosen/class``,
  ``decision/chosen/p_fail``, ``decision/best_utility`` and ``decision/params/<parameter>``:
  scalar series of the chosen candidate;
- ``decision/log``: one line per decision (time, candidate, rule, values).
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

APPLICATION_ID = "dbnlab-decisions"


def decisions_logger(schedule: Any):
    """A callable ``extra(rec)`` logging the decisions of a
    :class:`~dbnlab.decision.controller.DDNSchedule` into an open ``rr.RecordingStream``."""

    def log(rec: Any) -> None:
        import rerun as rr

        controls = list(schedule.maker.controls)
        rec.log("decision/candidates/index", rr.TextDocument(
            "candidate k = row k of all combinations of " + ", ".join(controls)
            + " (lexicographic order of level indices)"), static=True)
        for d in schedule.decisions:
            rec.set_time("sim_time", duration=float(d.t))
            rec.log("decision/candidates/utility", rr.BarChart(np.asarray(d.utility, dtype=float)))
            rec.log("decision/candidates/confidence", rr.BarChart(np.asarray(d.confidence, dtype=float)))
            rec.log("decision/candidates/p_fail", rr.BarChart(np.asarray(d.p_fail, dtype=float)))
            k = d.index
            for name, value in (("utility", d.utility[k]), ("confidence", d.confidence[k]),
                                ("class", d.chosen_class), ("p_fail", d.p_fail[k])):
                rec.log(f"decision/chosen/{name}", rr.Scalars(float(value)))
            rec.log("decision/best_utility", rr.Scalars(float(np.max(d.utility))))
            for name, value in d.values.items():
                rec.log(f"decision/params/{name}", rr.Scalars(float(value)))
            text = (f"t={d.t:.1f}s chose #{k} by {d.rule} (class {d.chosen_class}): "
                    + ", ".join(f"{n}={v:g}" for n, v in d.values.items())
                    + f"; utility {d.utility[k]:.4g}, confidence {d.confidence[k]:.3f}, "
                    f"p_fail {d.p_fail[k]:.3f}")
            rec.log("decision/log", rr.TextLog(text))

    return log


def record_navigation(log: pd.DataFrame, world: Any, path: str | os.PathLike, schedule: Any = None) -> Path:
    """The recording of one navigation (with its decisions when ``schedule`` is a DDN schedule
    that decided), written atomically; returns the path."""
    path = Path(path)
    extra = decisions_logger(schedule) if schedule is not None and schedule.decisions else None
    try:
        from dbnlab.navigation import record_run
    except ImportError:
        record_run = None
    if record_run is not None:
        return record_run(log, world, path, extra=extra)
    # without the simulator's hook: the decisions alone
    from dbnlab.navigation.record import write_recording

    def write(rec: Any) -> None:
        if extra is not None:
            extra(rec)

    return write_recording(path, path.with_name(f".{path.stem}.tmp-{os.getpid()}.rrd"),
                           APPLICATION_ID, path.stem, write)
