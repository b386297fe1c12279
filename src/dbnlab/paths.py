"""Where the project's folders are: its root, and paths taken from it."""

from __future__ import annotations

import os
from pathlib import Path

PROJECT_DIR = Path(__file__).resolve().parents[2]
"""The project's root (``src/dbnlab/paths.py`` is two folders below it): ``notebooks/``,
``data/``, ``docs/`` and ``reports/`` are here."""


def project_path(path: str | os.PathLike) -> Path:
    """``path`` made absolute: a relative path is taken from the project's root
    (:data:`PROJECT_DIR`), not from the working directory.

    The notebooks pass their ``data_dir`` and ``reports_dir`` through it: the report runner
    gives them absolute paths, but JupyterLab (``make lab``) runs a notebook in ``notebooks/``,
    where the defaults ``"data"`` and ``"reports"`` would name folders that do not exist."""
    p = Path(path).expanduser()
    return p if p.is_absolute() else PROJECT_DIR / p
