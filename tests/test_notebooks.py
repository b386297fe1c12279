"""Every notebook of the study runs end to end in the smoke profile (one shared build).

The report is built once per test session into a temporary folder with a temporary data folder,
so the test never touches ``data/`` or ``reports/``. A notebook that is added to ``notebooks/`` is
run here automatically, and must write its metrics under its own name.
"""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from dbnlab.report import find_notebooks, run_report

ROOT = Path(__file__).resolve().parents[1]
NOTEBOOKS = find_notebooks(ROOT / "notebooks")


@pytest.fixture(scope="session")
def smoke_report(tmp_path_factory):
    if not NOTEBOOKS:
        pytest.fail("notebooks/ holds no study notebook")
    tmp = tmp_path_factory.mktemp("smoke-report")
    out = run_report("smoke", notebooks_dir=ROOT / "notebooks", out_dir=tmp / "reports",
                     data_dir=tmp / "data", progress=False)
    return out, json.loads((out / "metrics.json").read_text())


@pytest.mark.parametrize("notebook", [p.stem for p in NOTEBOOKS])
def test_notebook_ran_and_reported(smoke_report, notebook):
    out, metrics = smoke_report
    assert (out / f"{notebook}.html").exists()
    assert notebook in metrics, f"{notebook} wrote no metrics (write_metrics({notebook!r}, ...))"
    assert metrics[notebook], f"{notebook} wrote empty metrics"


def test_index_links_every_notebook(smoke_report):
    out, metrics = smoke_report
    index = (out / "index.html").read_text()
    for p in NOTEBOOKS:
        assert f"{p.stem}.html" in index
    assert metrics["report"]["profile"] == "smoke"


def test_table1_also_predicts_unseen_maps(smoke_report):
    """Notebook 05 asks the saved model to predict navigations of the test maps under both
    schedules and reports them beside same-as-before."""
    out, metrics = smoke_report
    unseen = metrics["05-table1"]["unseen"]
    assert set(unseen) == {"random", "hand-tuned"}
    for part in unseen.values():
        assert part["navigations"] >= 1
        assert 0.0 <= part["dbn_pct"] <= 100.0 and 0.0 <= part["same_as_before_pct"] <= 100.0
        assert abs(part["improvement"] - (part["dbn_pct"] - part["same_as_before_pct"])) < 0.02
        assert len(part["per_variable_improvement"]) == 14
    assert (out / "table1_unseen.csv").is_file()


def test_a_notebook_finds_the_project_folders_from_notebooks_dir(smoke_report, tmp_path):
    """JupyterLab (``make lab``) runs a notebook with ``notebooks/`` as its working directory:
    relative ``data_dir`` and ``reports_dir`` are still taken from the project's root."""
    import os

    import papermill

    from dbnlab.report import _read_notebook, profile_parameters

    out, _ = smoke_report
    data = out.parent / "data"  # the smoke build's data folder
    reports = tmp_path / "lab-reports"
    path = ROOT / "notebooks" / "03-structure.py"
    params = profile_parameters("smoke", path.stem)
    params.pop("data_subdir", None)
    params.update(profile="smoke", data_dir=os.path.relpath(data, ROOT), reports_dir=os.path.relpath(reports, ROOT))
    papermill.execute_notebook(_read_notebook(path), str(tmp_path / "out.ipynb"), parameters=params,
                               kernel_name="python3", cwd=str(ROOT / "notebooks"), progress_bar=False,
                               log_output=False, extra_arguments=["--IPKernelApp.log_level=50"])
    assert (reports / "03_table_sizes.csv").is_file()
    assert not (ROOT / "notebooks" / os.path.relpath(reports, ROOT)).exists()
