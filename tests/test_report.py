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
    assert metrics["report"]["data_dir"] == "data"  # inside the project: named from its root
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


def test_metrics_are_strict_json_whatever_the_values(tmp_path):
    import numpy as np

    from dbnlab.report import _merge_metrics

    write_metrics("01-a", {"inf": float("inf"), "pair": (1, float("-inf")), "np": np.float64("nan"),
                           "arr": np.array([0.5, np.inf]), "path": tmp_path / "x"}, tmp_path)
    write_metrics("02-b", {"n": np.int64(3)}, tmp_path)
    merged = _merge_metrics(tmp_path, {"profile": "smoke", "total_seconds": float("nan")})

    def refuse(name):
        raise AssertionError(f"{name} in metrics.json")

    on_disk = json.loads((tmp_path / "metrics.json").read_text(), parse_constant=refuse)
    assert on_disk == {
        "01-a": {"inf": None, "pair": [1, None], "np": None, "arr": [0.5, None], "path": str(tmp_path / "x")},
        "02-b": {"n": 3},
        "report": {"profile": "smoke", "total_seconds": None},
    }
    assert merged["01-a"] == on_disk["01-a"] and merged["report"]["profile"] == "smoke"


def test_index_links_every_output_escaped_and_leaves_out_the_readme(tmp_path):
    from dbnlab.report import _write_index

    build = tmp_path / "build"
    (build / "figures").mkdir(parents=True)
    (build / "runs" / "nav").mkdir(parents=True)
    for rel in ("r&d.csv", "r&d.md", "README.md", "figures/a<b>.png", "runs/x.rrd", "runs/nav/y.rrd"):
        (build / rel).write_text("x")
    page = _write_index(build, [Path("01-s&p.py")], {"profile": "<smoke>", "seed": 7}).read_text()
    assert 'href="01-s&amp;p.html"' in page and 'href="01-s&amp;p.ipynb"' in page
    assert 'href="r&amp;d.csv"' in page and 'href="r&amp;d.md"' in page and "r&d" not in page
    assert 'src="figures/a&lt;b&gt;.png"' in page and "<b>.png" not in page
    assert 'href="runs/x.rrd"' in page and 'href="runs/nav/y.rrd"' in page
    assert "README.md" not in page and "&lt;smoke&gt;" in page and "<smoke>" not in page

    empty = tmp_path / "empty"
    empty.mkdir()
    page = _write_index(empty, [], {"profile": "smoke"}).read_text()
    assert page.count("<em>none</em>") == 3


def test_swap_in_replaces_the_report_whole_and_carries_the_committed_readme(tmp_path):
    from dbnlab.report import _swap_in

    out = tmp_path / "reports"
    out.mkdir()
    (out / "README.md").write_text("committed\n")
    (out / "gone.csv").write_text("old")
    for own_readme in (False, True):
        build = tmp_path / ".reports.build-1"
        build.mkdir()
        (build / "index.html").write_text("new")
        if own_readme:
            (build / "README.md").write_text("from the build\n")
        _swap_in(build, out)
        assert {p.name: p.read_text() for p in out.iterdir()} == {
            "index.html": "new", "README.md": "from the build\n" if own_readme else "committed\n"}
        assert sorted(p.name for p in tmp_path.iterdir()) == ["reports"]


def test_stale_builds_are_the_build_and_old_folders_of_that_report(tmp_path):
    from dbnlab.report import _stale_builds

    out = tmp_path / "reports"
    for name in (".reports.build-1", ".reports.old-2", ".reports-failed", ".other.build-3", "reports"):
        (tmp_path / name).mkdir()
    (tmp_path / ".reports.build-4").write_text("a file")
    assert sorted(p.name for p in _stale_builds(out)) == [".reports.build-1", ".reports.old-2"]


def test_a_failed_build_replaces_the_previous_failed_one_even_when_its_html_fails(tmp_path, monkeypatch):
    from dbnlab import report

    def unreadable(ipynb):
        raise ValueError(f"{ipynb.name} is not a notebook")

    monkeypatch.setattr(report, "_render_html", unreadable)
    out = tmp_path / "reports"
    for k in (1, 2):
        build = tmp_path / f".reports.build-{k}"
        build.mkdir()
        (build / f"from-{k}.txt").write_text("x")
        target = build / "02-bad.ipynb"
        target.write_text("{not a notebook")
        report._keep_failed(build, out, target)
    failed = tmp_path / ".reports-failed"
    assert sorted(p.name for p in failed.iterdir()) == ["02-bad.ipynb", "from-2.txt"]
    assert sorted(p.name for p in tmp_path.iterdir()) == [".reports-failed"]


def test_find_notebooks_refuses_a_notebook_in_both_forms_and_ignores_other_names(tmp_path):
    for name in ("01-a.py", "02-b.ipynb", "1-c.py", "03-d.txt", "x04-e.py", "05 f.py"):
        (tmp_path / name).write_text("")
    assert [p.name for p in find_notebooks(tmp_path)] == ["01-a.py", "02-b.ipynb"]
    (tmp_path / "01-a.ipynb").write_text("")
    with pytest.raises(ParameterError, match=r"\['01-a'\] exist both"):
        find_notebooks(tmp_path)


def test_a_notebooks_own_parameters_override_the_common_ones(monkeypatch):
    from dbnlab import report

    monkeypatch.setitem(report.PROFILES, "t", {"common": {"a": 1, "b": 1}, "01-x": {"b": 2}})
    assert report.profile_parameters("t", "01-x") == {"a": 1, "b": 2}
    assert report.profile_parameters("t", "02-y") == {"a": 1, "b": 1}


def test_markdown_table_shows_the_index_when_asked_and_blanks_missing_values(tmp_path):
    import pandas as pd

    df = pd.DataFrame({"k": ["x", "y"], "v": [1.0, float("nan")]}).set_index("k")
    _, md = write_table(df, "t", tmp_path, index=True)
    assert md.read_text() == "| k | v |\n|---|---|\n| x | 1.00 |\n| y |  |\n"


def test_project_path_takes_relative_paths_from_the_project_root(tmp_path):
    from dbnlab.paths import PROJECT_DIR, project_path

    assert (PROJECT_DIR / "notebooks").is_dir() and (PROJECT_DIR / "pyproject.toml").is_file()
    assert project_path("data") == PROJECT_DIR / "data"
    assert project_path(Path("reports") / "x") == PROJECT_DIR / "reports" / "x"
    assert project_path(tmp_path) == tmp_path and project_path(str(tmp_path)) == tmp_path
    assert project_path("~/d") == Path.home() / "d"


def test_executed_notebooks_name_the_report_folder_not_the_build(built):
    import nbformat

    _, _, out = built
    nb = nbformat.read(out / "01-good.ipynb", as_version=4)
    injected = [c.source for c in nb.cells if "injected-parameters" in c.metadata.get("tags", [])]
    assert len(injected) == 1
    assert f"reports_dir = {json.dumps(str(out))}" in injected[0]
    assert ".build-" not in injected[0]
