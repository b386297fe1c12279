"""The report runner (``dbnlab report`` / ``make report``) and the helpers notebooks write with.

:func:`run_report` executes every notebook ``notebooks/NN-topic.py`` (jupytext py:percent, or
``.ipynb``) in order with papermill, passing the profile's parameters (:mod:`dbnlab.profiles`),
and builds the report in a temporary folder beside ``reports/``: executed notebooks, their HTML,
``figures/``, tables (CSV + Markdown), ``runs/*.rrd`` recordings, ``metrics.json`` (what each
notebook reports, merged) and ``index.html`` linking all of it. Only when every notebook succeeded
is the temporary folder swapped in for ``reports/``; a failure (or a kill) leaves the previous
report whole, keeps the partial build in ``.reports-failed/`` for inspection, and names the
notebook, the cell and the error.

Inside a notebook, :func:`save_figure`, :func:`write_table` and :func:`write_metrics` put their
output where the runner collects it (``reports_dir`` is one of the injected parameters), and
:func:`~dbnlab.paths.project_path` resolves the notebook's folders from the project's root.
"""

from __future__ import annotations

import contextlib
import html
import json
import math
import os
import re
import shutil
import sys
import time
from collections.abc import Mapping
from pathlib import Path
from typing import Any

from dbnlab.errors import ParameterError
from dbnlab.fileio import atomic_write_text
from dbnlab.profiles import PROFILES

NOTEBOOK_PATTERN = re.compile(r"^\d\d-[\w-]+\.(py|ipynb)$")
METRICS_SUBDIR = "metrics"
class NotebookFailed(RuntimeError):
    """A notebook raised while the report was built."""

    def __init__(self, notebook: str, cell: int | None, ename: str, evalue: str) -> None:
        self.notebook, self.cell, self.ename, self.evalue = notebook, cell, ename, evalue
        where = f"cell {cell}" if cell is not None else "kernel"
        super().__init__(f"notebook {notebook} failed in {where}: {ename}: {evalue}")


# ---------------------------------------------------------------------------------- helpers
def _json_default(obj: Any) -> Any:
    try:
        import numpy as np

        if isinstance(obj, np.generic):
            return obj.item()
        if isinstance(obj, np.ndarray):
            return obj.tolist()
    except ImportError:  # pragma: no cover
        pass
    if isinstance(obj, Path):
        return str(obj)
    raise TypeError(f"not JSON serialisable: {type(obj).__name__}")


def _clean_json(obj: Any) -> Any:
    """NaN/inf become null so metrics.json stays strict JSON."""
    if isinstance(obj, float) and not math.isfinite(obj):
        return None
    if isinstance(obj, dict):
        return {str(k): _clean_json(v) for k, v in obj.items()}
    if isinstance(obj, list | tuple):
        return [_clean_json(v) for v in obj]
    return obj


def save_figure(fig: Any, name: str, reports_dir: str | os.PathLike, *, dpi: int = 120) -> Path:
    """Save a matplotlib figure as ``reports_dir/figures/<name>.png``; returns the path."""
    path = Path(reports_dir) / "figures" / f"{name}.png"
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.stem}.tmp-{os.getpid()}.png")
    fig.savefig(tmp, dpi=dpi, bbox_inches="tight")
    os.replace(tmp, path)
    return path


def write_table(df: Any, name: str, reports_dir: str | os.PathLike, *, float_format: str = "%.2f",
                index: bool = False) -> tuple[Path, Path]:
    """Write a DataFrame as ``reports_dir/<name>.csv`` and ``<name>.md``; returns both paths."""
    root = Path(reports_dir)
    csv_path, md_path = root / f"{name}.csv", root / f"{name}.md"
    atomic_write_text(csv_path, df.to_csv(index=index, float_format=float_format, lineterminator="\n"))
    atomic_write_text(md_path, _markdown_table(df, float_format, index) + "\n")
    return csv_path, md_path


def _markdown_table(df: Any, float_format: str, index: bool) -> str:
    frame = df.reset_index() if index else df

    def fmt(v: Any) -> str:
        if isinstance(v, float):
            return "" if math.isnan(v) else float_format % v
        return str(v)

    header = "| " + " | ".join(str(c) for c in frame.columns) + " |"
    rule = "|" + "|".join("---" for _ in frame.columns) + "|"
    rows = ["| " + " | ".join(fmt(v) for v in row) + " |" for row in frame.itertuples(index=False)]
    return "\n".join([header, rule, *rows])


def write_metrics(section: str, values: Mapping[str, Any], reports_dir: str | os.PathLike) -> Path:
    """Merge ``values`` into the metrics of ``section`` (collected into ``reports/metrics.json``)."""
    path = Path(reports_dir) / METRICS_SUBDIR / f"{section}.json"
    current: dict[str, Any] = {}
    if path.exists():
        current = json.loads(path.read_text(encoding="utf-8"))
    current.update(json.loads(json.dumps(dict(values), default=_json_default)))
    atomic_write_text(path, json.dumps(_clean_json(current), indent=2, sort_keys=True))
    return path


def read_metrics(reports_dir: str | os.PathLike) -> dict[str, Any]:
    """The merged ``metrics.json`` of a built report."""
    return json.loads((Path(reports_dir) / "metrics.json").read_text(encoding="utf-8"))


# ---------------------------------------------------------------------------------- runner
def find_notebooks(notebooks_dir: str | os.PathLike) -> list[Path]:
    """The study's notebooks, ``NN-topic.py`` or ``NN-topic.ipynb``, in order."""
    folder = Path(notebooks_dir)
    if not folder.is_dir():
        raise ParameterError(f"notebook folder {str(folder)!r} " + ("is a file, not a folder" if folder.exists()
                                                                   else "does not exist"))
    found = sorted(p for p in folder.iterdir() if NOTEBOOK_PATTERN.match(p.name))
    stems = [p.stem for p in found]
    dupes = sorted({s for s in stems if stems.count(s) > 1})
    if dupes:
        raise ParameterError(f"notebooks {dupes} exist both as .py and .ipynb in {str(folder)!r}")
    return found


def profile_parameters(profile: str, stem: str) -> dict[str, Any]:
    """The parameters of ``stem`` under ``profile``: common ones, then the notebook's own."""
    if profile not in PROFILES:
        raise ParameterError(f"unknown profile {profile!r}; choose one of {sorted(PROFILES)}")
    table = PROFILES[profile]
    params = dict(table.get("common", {}))
    params.update(table.get(stem, {}))
    return params


def _read_notebook(path: Path) -> Any:
    if path.suffix == ".py":
        import jupytext

        nb = jupytext.read(path)
    else:
        import nbformat

        nb = nbformat.read(path, as_version=4)
    nb.metadata["kernelspec"] = {"name": "python3", "display_name": "Python 3", "language": "python"}
    return nb


def _declared_parameters(nb: Any) -> set[str]:
    """Names assigned in the notebook's cell tagged ``parameters``."""
    import ast

    for cell in nb.cells:
        if cell.cell_type == "code" and "parameters" in cell.metadata.get("tags", []):
            tree = ast.parse(cell.source)
            return {
                t.id
                for node in tree.body if isinstance(node, ast.Assign | ast.AnnAssign)
                for t in (node.targets if isinstance(node, ast.Assign) else [node.target])
                if isinstance(t, ast.Name)
            }
    return set()


def _point_at_report(ipynb: Path, build: Path, out: Path) -> Any:
    """In the executed notebook's injected parameters, name the report folder its outputs end
    up in (``out``) instead of the build folder it wrote to, which is renamed to ``out`` at the
    end: the notebook, opened from the report and run again, writes to the report. Returns the
    notebook."""
    import nbformat
    from papermill.translators import PythonTranslator

    nb = nbformat.read(ipynb, as_version=4)
    # the assignments as papermill writes them into the injected cell
    old, new = (f"reports_dir = {PythonTranslator.translate_str(str(d))}" for d in (build, out))
    changed = False
    for cell in nb.cells:
        if "injected-parameters" in cell.get("metadata", {}).get("tags", []) and old in cell.source:
            cell.source = cell.source.replace(
                old, f"{new}  # the run wrote to the build folder that became this report")
            changed = True
    if changed:
        atomic_write_text(ipynb, nbformat.writes(nb))
    return nb


def _render_html(ipynb: Path, nb: Any = None) -> Path:
    """``ipynb`` as HTML beside it; ``nb``: the notebook already read from it."""
    import nbformat
    from nbconvert import HTMLExporter

    if nb is None:
        nb = nbformat.read(ipynb, as_version=4)
    body, _ = HTMLExporter().from_notebook_node(nb)
    out = ipynb.with_suffix(".html")
    atomic_write_text(out, body)
    return out


def _merge_metrics(build: Path, extra: Mapping[str, Any]) -> dict[str, Any]:
    merged: dict[str, Any] = {}
    folder = build / METRICS_SUBDIR
    if folder.is_dir():
        for f in sorted(folder.glob("*.json")):
            merged[f.stem] = json.loads(f.read_text(encoding="utf-8"))
    merged["report"] = dict(extra)
    atomic_write_text(build / "metrics.json", json.dumps(_clean_json(merged), indent=2, sort_keys=True))
    return merged


def _write_index(build: Path, notebooks: list[Path], summary: Mapping[str, Any]) -> Path:
    def links(paths: list[Path]) -> str:
        if not paths:
            return "<p><em>none</em></p>"
        items = "".join(
            f'<li><a href="{html.escape(str(p.relative_to(build)))}">'
            f"{html.escape(str(p.relative_to(build)))}</a></li>"
            for p in paths
        )
        return f"<ul>{items}</ul>"

    nb_items = "".join(
        f'<li><a href="{html.escape(p.stem)}.html">{html.escape(p.stem)}</a> '
        f'(<a href="{html.escape(p.stem)}.ipynb">ipynb</a>)</li>'
        for p in notebooks
    )
    tables = sorted(p for p in build.glob("*.csv")) + sorted(p for p in build.glob("*.md") if p.name != "README.md")
    figures = sorted((build / "figures").glob("*.png")) if (build / "figures").is_dir() else []
    recordings = sorted(build.rglob("*.rrd"))
    thumbs = "".join(
        f'<figure style="display:inline-block;margin:6px"><a href="{html.escape(str(p.relative_to(build)))}">'
        f'<img src="{html.escape(str(p.relative_to(build)))}" style="max-width:320px;max-height:240px"></a>'
        f"<figcaption>{html.escape(p.stem)}</figcaption></figure>"
        for p in figures
    )
    meta = html.escape(json.dumps(summary, indent=1, sort_keys=True))
    page = f"""<!doctype html>
<html><head><meta charset="utf-8"><title>dbnlab report ({html.escape(str(summary.get('profile')))})</title>
<style>body{{font-family:sans-serif;max-width:1100px;margin:2em auto;line-height:1.4}}
pre{{background:#f4f4f4;padding:8px}}</style></head>
<body>
<h1>dbnlab — Learning the Behavior Model of a Robot, rebuilt</h1>
<p>Profile <b>{html.escape(str(summary.get('profile')))}</b>, seed {html.escape(str(summary.get('seed')))}.
Recordings open with <code>.venv/bin/rerun FILE.rrd</code>; metrics of every notebook are in
<a href="metrics.json">metrics.json</a>.</p>
<h2>Notebooks</h2><ol>{nb_items}</ol>
<h2>Tables</h2>{links(tables)}
<h2>Figures</h2>{thumbs or '<p><em>none</em></p>'}
<h2>Recordings</h2>{links(recordings)}
<h2>Run</h2><pre>{meta}</pre>
</body></html>
"""
    path = build / "index.html"
    atomic_write_text(path, page)
    return path


def _swap_in(build: Path, out: Path) -> None:
    """Replace ``out`` by ``build`` with renames only; the committed README.md is carried over."""
    readme = out / "README.md"
    if readme.exists() and not (build / "README.md").exists():
        shutil.copy2(readme, build / "README.md")
    old = out.with_name(f".{out.name}.old-{os.getpid()}")
    if out.exists():
        os.replace(out, old)
    os.replace(build, out)
    if old.exists():
        shutil.rmtree(old, ignore_errors=True)


def _stale_builds(out: Path) -> list[Path]:
    return [p for p in out.parent.glob(f".{out.name}.build-*") if p.is_dir()] + [
        p for p in out.parent.glob(f".{out.name}.old-*") if p.is_dir()
    ]


def run_report(
    profile: str = "paper",
    *,
    notebooks_dir: str | os.PathLike = "notebooks",
    out_dir: str | os.PathLike = "reports",
    data_dir: str | os.PathLike | None = None,
    seed: int | None = None,
    overrides: Mapping[str, Mapping[str, Any]] | None = None,
    only: list[str] | None = None,
    progress: bool = True,
) -> Path:
    """Execute every notebook with the profile's parameters and swap the new report in.

    Parameters
    ----------
    profile
        A key of :data:`dbnlab.profiles.PROFILES`.
    data_dir
        Data folder the notebooks read and write (default: ``<project>/data`` joined with the
        profile's ``data_subdir``).
    seed
        Overrides the profile's seed.
    overrides
        ``{notebook stem or "common": {parameter: value}}`` applied over the profile.
    only
        Run only these notebook stems (the index still links every output of the build).

    Returns the report folder. Raises :class:`NotebookFailed` (the previous report untouched).
    """
    import papermill
    from papermill.exceptions import PapermillExecutionError

    if profile not in PROFILES:
        raise ParameterError(f"unknown profile {profile!r}; choose one of {sorted(PROFILES)}")
    notebooks = find_notebooks(notebooks_dir)
    if not notebooks:
        raise ParameterError(f"no notebooks (NN-topic.py or .ipynb) in {str(notebooks_dir)!r}")
    if only is not None:
        unknown = sorted(set(only) - {p.stem for p in notebooks})
        if unknown:
            raise ParameterError(f"unknown notebook(s) {unknown} in {str(notebooks_dir)!r}")
        notebooks = [p for p in notebooks if p.stem in only]
    out = Path(out_dir).resolve()
    project = Path(notebooks_dir).resolve().parent
    overrides = {k: dict(v) for k, v in (overrides or {}).items()}

    # Every notebook is read and its parameters checked before anything runs or is written.
    common = dict(PROFILES[profile].get("common", {}))
    common.update(overrides.get("common", {}))
    if seed is not None:
        common["seed"] = seed
    plan = []
    for path in notebooks:
        params = profile_parameters(profile, path.stem)
        params.update(common)
        params.update(overrides.get(path.stem, {}))
        params.pop("data_subdir", None)
        params["profile"] = profile
        nb = _read_notebook(path)
        unknown = sorted(set(params) - {"reports_dir", "data_dir"} - _declared_parameters(nb))
        if unknown:
            raise ParameterError(
                f"notebook {path.name} has no parameter(s) {unknown} in its parameters cell"
            )
        plan.append((path, nb, params))

    for stale in _stale_builds(out):
        shutil.rmtree(stale, ignore_errors=True)
    build = out.with_name(f".{out.name}.build-{os.getpid()}")
    build.mkdir(parents=True)
    (build / "figures").mkdir()
    (build / "runs").mkdir()

    if data_dir is None:
        data_root = project / "data" / str(common.get("data_subdir", ""))
    else:
        data_root = Path(data_dir)
    data_root = data_root.resolve()
    data_root.mkdir(parents=True, exist_ok=True)

    started = time.perf_counter()
    timings: dict[str, float] = {}
    n = len(notebooks)
    for k, (path, nb, params) in enumerate(plan, 1):
        params.update(reports_dir=str(build), data_dir=str(data_root))
        target = build / f"{path.stem}.ipynb"
        if progress:
            print(f"[{k}/{n}] {path.name} ...", end="", flush=True, file=sys.stderr)
        t0 = time.perf_counter()
        try:
            papermill.execute_notebook(
                nb,
                str(target),
                parameters=params,
                kernel_name="python3",
                cwd=str(project),
                progress_bar=False,
                log_output=False,
                # the kernel's own log would interleave with progress: its start-up warnings
                # (transport) and the "KeyboardInterrupt caught" error of the SIGINT that
                # jupyter_client sends at every shutdown; a cell's error and a dead kernel still
                # reach papermill
                extra_arguments=["--IPKernelApp.log_level=50"],
            )
        except PapermillExecutionError as err:
            if progress:
                print(" FAILED", file=sys.stderr)
            _keep_failed(build, out, target)
            raise NotebookFailed(path.name, err.cell_index, err.ename, str(err.evalue)) from None
        except Exception as err:  # kernel died, unreadable notebook, ...
            if progress:
                print(" FAILED", file=sys.stderr)
            _keep_failed(build, out, target)
            raise NotebookFailed(path.name, None, type(err).__name__, str(err)) from err
        _render_html(target, _point_at_report(target, build, out))
        timings[path.stem] = round(time.perf_counter() - t0, 2)
        if progress:
            print(
                f" done in {timings[path.stem]:.1f} s (elapsed {time.perf_counter() - started:.1f} s)",
                file=sys.stderr,
            )

    summary = {
        "profile": profile,
        "seed": common.get("seed"),
        "notebooks": [p.name for p in notebooks],
        "seconds": timings,
        "total_seconds": round(time.perf_counter() - started, 2),
        # relative to the project when inside it: the report names no folder of the machine it ran on
        "data_dir": str(data_root.relative_to(project)) if data_root.is_relative_to(project) else str(data_root),
    }
    _merge_metrics(build, summary)
    _write_index(build, notebooks, summary)
    _swap_in(build, out)
    return out


def _keep_failed(build: Path, out: Path, target: Path) -> None:
    """Render the partial notebook and move the failed build to ``.<out>-failed`` for inspection."""
    if target.exists():
        # The HTML of a broken notebook is a courtesy: never mask the notebook's own error.
        with contextlib.suppress(Exception):
            _render_html(target)
    failed = out.with_name(f".{out.name}-failed")
    shutil.rmtree(failed, ignore_errors=True)
    os.replace(build, failed)


def report_command(args: Any) -> int:
    """``dbnlab report``: run the notebooks; exit 1 naming notebook, cell and error on failure."""
    try:
        out = run_report(
            args.profile, notebooks_dir=args.notebooks, out_dir=args.out, seed=args.seed
        )
    except NotebookFailed as err:
        failed = Path(args.out).resolve().with_name(f".{Path(args.out).name}-failed")
        print(f"dbnlab report: error: {err}", file=sys.stderr)
        print(f"dbnlab report: the previous report is untouched; the partial build is in {failed}",
              file=sys.stderr)
        return 1
    print(f"report written to {out / 'index.html'}")
    return 0
