"""The report runner: notebooks in order, parameters injected, atomic swap, clear failures."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from dbnlab import cli
from dbnlab.errors import ParameterError
from dbnlab.report import NotebookFailed, find_notebooks, run_report, write_metrics, write_table

GOOD = '''\
# %% tags=["parameters"]
profile = "paper"
seed = 0
reports_dir = "."
data_dir = "."
n_jobs = 1

# %%
import matplotlib
matplotlib.use("Agg")
import matplotlib.pyplot as plt
import pandas as pd
from dbnlab.report import save_figure, write_metrics, write_table

fig, ax = plt.subplots()
ax.plot([0, 1], [seed, seed + 1])
save_figure(fig, "line", reports_dir)
write_table(pd.DataFrame({"a": [1.0, 2.5], "b": ["x", "y"]}), "tiny", reports_dir)
write_metrics("01-good", {"seed": seed, "profile": profile, "data_dir": data_dir}, reports_dir)
'''

BAD = '''\
# %% tags=["parameters"]
profile = "paper"
seed = 0
reports_dir = "."
data_dir = "."
n_jobs = 1

# %%
x = 1

# %%
raise ValueError("broken on purpose")
'''


def _notebooks(tmp_path: Path, bad: bool) -> Path:
    folder = tmp_path / "notebooks"
    folder.mkdir()
    (folder / "01-good.py").write_text(GOOD)
    if bad:
        (folder / "02-bad.py").write_text(BAD)
    (folder / "helper.py").write_text("# not a numbered notebook: ignored\n")
    return folder


@pytest.fixture(scope="module")
def built(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("report")
    nbs = _notebooks(tmp, bad=False)
    out = tmp / "reports"
    out.mkdir()
    (out / "README.md").write_text("committed readme\n")
    run_report("smoke", notebooks_dir=nbs, out_dir=out, data_dir=tmp / "data", progress=False)
    return tmp, nbs, out


def test_report_builds_index_metrics_figures(built):
    tmp, _, out = built
    index = (out / "index.html").read_text()
    assert "01-good.html" in index and "figures/line.png" in index and "tiny.csv" in index
    assert (out / "01-good.ipynb").exists() and (out / "01-good.html").exists()
    assert (out / "figures" / "line.png").stat().st_size > 0
    metrics = json.loads((out / "metrics.json").read_text())
    assert metrics["01-good"]["seed"] == 7  # the smoke profile's seed was injected
    assert metrics["01-good"]["profile"] == "smoke"
    assert Path(metrics["01-good"]["data_dir"]) == (tmp / "data").resolve()
    assert metrics["report"]["notebooks"] == ["01-good.py"]
    assert (out / "README.md").read_text() == "committed readme\n"
    assert (out / "tiny.md").read_text().startswith("| a | b |")


def test_failing_notebook_names_cell_and_keeps_previous_report(built, tmp_path):
    _, _, out = built
    before = {p.relative_to(out): p.read_bytes() for p in out.rglob("*") if p.is_file()}
    nbs = _notebooks(tmp_path, bad=True)
    with pytest.raises(NotebookFailed) as info:
        run_report("smoke", notebooks_dir=nbs, out_dir=out, data_dir=tmp_path / "data", progress=False)
    err = info.value
    assert err.notebook == "02-bad.py" and err.ename == "ValueError"
    assert "broken on purpose" in str(err) and "cell" in str(err)
    after = {p.relative_to(out): p.read_bytes() for p in out.rglob("*") if p.is_file()}
    assert after == before
    failed = out.with_name(f".{out.name}-failed")
    assert (failed / "02-bad.ipynb").exists() and (failed / "02-bad.html").exists()
    assert not list(out.parent.glob(".reports.build-*"))


def test_cli_report_exit_code_and_message(tmp_path, capsys):
    nbs = _notebooks(tmp_path, bad=True)
    out = tmp_path / "reports"
    code = cli.main(["report", "--profile", "smoke", "--notebooks", str(nbs), "--out", str(out)])
    assert code == 1
    errtext = capsys.readouterr().err
    assert "02-bad.py" in errtext and "cell" in errtext and "ValueError" in errtext
    assert not (out / "index.html").exists()


def test_unknown_profile_is_a_parameter_error(tmp_path):
    nbs = _notebooks(tmp_path, bad=False)
    with pytest.raises(ParameterError, match="unknown profile 'fast'"):
        run_report("fast", notebooks_dir=nbs, out_dir=tmp_path / "r", progress=False)
    assert cli.main(["report", "--profile", "fast", "--notebooks", str(nbs), "--out", str(tmp_path / "r")]) == 2


def test_find_notebooks_orders_and_filters(tmp_path):
    nbs = _notebooks(tmp_path, bad=True)
    assert [p.name for p in find_notebooks(nbs)] == ["01-good.py", "02-bad.py"]
    with pytest.raises(ParameterError, match="does not exist"):
        find_notebooks(tmp_path / "missing")


def test_write_helpers_merge_and_escape(tmp_path):
    import pandas as pd

    write_metrics("s", {"a": 1, "nan": float("nan")}, tmp_path)
    write_metrics("s", {"b": 2}, tmp_path)
    data = json.loads((tmp_path / "metrics" / "s.json").read_text())
    assert data == {"a": 1, "b": 2, "nan": None}
    csv, md = write_table(pd.DataFrame({"v": [0.123456]}), "t", tmp_path, float_format="%.3f")
    assert csv.read_text() == "v\n0.123\n" and "0.123" in md.read_text()


def test_study_notebooks_have_parameters_cell_first():
    """Every committed notebook's first code cell is papermill's parameters cell, and the
    notebooks are committed without outputs."""
    import jupytext

    root = Path(__file__).resolve().parents[1] / "notebooks"
    paths = find_notebooks(root)
    assert paths, "no study notebook in notebooks/"
    for path in paths:
        nb = jupytext.read(path)
        code = [c for c in nb.cells if c.cell_type == "code"]
        assert code and "parameters" in code[0].metadata.get("tags", []), path.name
        assert all(not c.get("outputs") for c in code), f"{path.name} has outputs"


def test_unknown_notebook_parameter_is_refused_before_anything_runs(tmp_path):
    nbs = _notebooks(tmp_path, bad=False)
    out = tmp_path / "reports"
    with pytest.raises(ParameterError, match=r"01-good.py has no parameter\(s\) \['windw'\]"):
        run_report("smoke", notebooks_dir=nbs, out_dir=out, data_dir=tmp_path / "data",
                   overrides={"01-good": {"windw": 3}}, progress=False)
    assert not out.exists() and not list(tmp_path.glob(".reports.build-*"))
