"""Notebooks 04 (structure comparison, EM comparison, final model) and 05 (cross-validation)
reuse their stages: a second report on the same dataset reads the results back instead of
learning again, and leaves the same tables, figures and model file, byte for byte; a forced
recomputation (``reuse=False``) leaves them the same too, wall-clock timings apart
(``learning_timings``)."""

from __future__ import annotations

import hashlib
import json
import shutil
from pathlib import Path

from dbnlab.report import run_report

ROOT = Path(__file__).resolve().parents[2]
NOTEBOOKS = ["04-learning", "05-table1"]
STAGES = ["structures", "em", "final", "crossval"]


def _outputs(reports: Path, data: Path) -> dict[str, str]:
    files = [p for p in sorted(reports.rglob("*")) if p.is_file()
             and (p.suffix in (".csv", ".md", ".png") or p.parent.name == "figures")]
    files.append(data / "models" / "navigation.dbn")
    return {p.name: hashlib.sha256(p.read_bytes()).hexdigest() for p in files}


def test_reports_reuse_learning_and_crossval_and_recompute_the_same(base, tmp_path):
    data = tmp_path / "data"
    shutil.copytree(base["data"], data / "processed")
    got, flags = [], []
    for name, reuse in (("first", True), ("second", True), ("forced", False)):
        overrides = {nb: {"reuse": reuse} for nb in NOTEBOOKS}
        out = run_report("smoke", notebooks_dir=ROOT / "notebooks", out_dir=tmp_path / name,
                         data_dir=data, only=NOTEBOOKS, overrides=overrides, progress=False)
        metrics = json.loads((out / "metrics.json").read_text())
        flags.append({**metrics["04-learning"]["stages_reused"],
                      **metrics["05-table1"]["stages_reused"]})
        got.append(_outputs(out, data))
    assert flags == [dict.fromkeys(STAGES, False), dict.fromkeys(STAGES, True),
                     dict.fromkeys(STAGES, False)]
    assert {"table1.csv", "learning_structures.csv", "learning_em.csv", "learning_timings.csv",
            "table1.png", "learning_em_history.png", "navigation.dbn"} <= set(got[0])
    assert got[1] == got[0]
    clock = {"learning_timings.csv", "learning_timings.md"}
    assert {k: v for k, v in got[2].items() if k not in clock} == {
        k: v for k, v in got[0].items() if k not in clock}
