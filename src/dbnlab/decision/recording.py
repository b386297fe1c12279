"""Recordings of DDN navigations: the decisions on the simulator's timelines.

:func:`record_navigation` writes ``<path>`` through the simulator's recording hook
(``dbnlab.navigation.record_run(log, world, path, extra=...)``: map, robot, scan, people, signals)
with the decision timelines added as extra scalar series aligned with the log's rows (each
decision holds until the next): ``decision/utility``, ``decision/confidence``,
``decision/class``, ``decision/p_fail``, ``decision/best_utility`` and the chosen parameters
``decision/<parameter>``. Beside it, ``<stem>-decisions.rrd`` holds every candidate's expected
utility, confidence and failure probability at every decision as bar charts over the candidate
index, on the ``sim_time`` timeline, and the rule that chose, as text. Open both in one viewer
(``rerun a.rrd a-decisions.rrd``).
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

APPLICATION_ID = "dbnlab-decisions"


def decision_timelines(log: pd.DataFrame, decisions: pd.DataFrame) -> dict[str, np.ndarray]:
    """``{name: (len(log),) float}``: each decision's values from its time until the next one
    (NaN before the first)."""
    t = log["t"].to_numpy(dtype=float)
    if decisions is None or len(decisions) == 0:
        return {}
    dt = decisions["t"].to_numpy(dtype=float)
    k = np.searchsorted(dt, t + 1e-9, side="right") - 1
    have = k >= 0
    out: dict[str, np.ndarray] = {}
    cols = ["utility", "confidence", "class", "p_fail", "best_utility"]
    cols += [c for c in decisions.columns if c not in ("t", "candidate", "rule", "seconds", *cols)]
    for c in cols + ["candidate"]:
        vals = pd.to_numeric(decisions[c], errors="coerce").to_numpy(dtype=float)
        col = np.full(len(t), np.nan)
        col[have] = vals[k[have]]
        out[f"decision/{c}"] = col
    return out


def record_decisions(schedule: Any, path: str | os.PathLike, *, recording_id: str | None = None) -> Path:
    """Every candidate's utility, confidence and failure probability at every decision of a
    :class:`~dbnlab.decision.controller.DDNSchedule`, as a rerun file."""
    import rerun as rr

    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    rec = rr.RecordingStream(APPLICATION_ID, recording_id=recording_id or path.stem)
    tmp = path.with_name(f".{path.stem}.tmp-{os.getpid()}.rrd")
    rec.save(str(tmp))
    controls = list(schedule.maker.controls)
    rec.log("decision/candidates/index", rr.TextDocument(
        "candidate k = row k of all combinations of " + ", ".join(controls)
        + " (lexicographic order of level indices)"), static=True)
    for d in schedule.decisions:
        rec.set_time("sim_time", duration=float(d.t))
        rec.log("decision/candidates/utility", rr.BarChart(np.asarray(d.utility, dtype=float)))
        rec.log("decision/candidates/confidence", rr.BarChart(np.asarray(d.confidence, dtype=float)))
        rec.log("decision/candidates/p_fail", rr.BarChart(np.asarray(d.p_fail, dtype=float)))
        text = (f"t={d.t:.1f}s chose #{d.index} by {d.rule} (class {d.chosen_class}): "
                + ", ".join(f"{k}={v:g}" for k, v in d.values.items())
                + f"; utility {d.utility[d.index]:.4g}, confidence {d.confidence[d.index]:.3f}, "
                f"p_fail {d.p_fail[d.index]:.3f}")
        rec.log("decision/log", rr.TextLog(text))
    rec.flush()
    rec.disconnect()
    os.replace(tmp, path)
    return path


def record_navigation(log: pd.DataFrame, world: Any, path: str | os.PathLike, schedule: Any = None) -> list[Path]:
    """The simulator's recording of ``log`` (with decision timelines when ``schedule`` is a
    DDN schedule) and, for a DDN schedule, the per-candidate decisions file. Returns the paths
    written."""
    path = Path(path)
    written: list[Path] = []
    extra = decision_timelines(log, schedule.decisions_frame()) if schedule is not None else {}
    try:
        from dbnlab.navigation import record_run
    except ImportError:
        record_run = None
    if record_run is not None:
        record_run(log, world, path, extra=extra)
        written.append(path)
    if schedule is not None and schedule.decisions:
        written.append(record_decisions(schedule, path.with_name(f"{path.stem}-decisions.rrd")))
    return written
