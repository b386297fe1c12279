"""Helpers of the hardening tests: run ``dbnlab`` in-process, read its error line, write maps."""

from __future__ import annotations

import contextlib
import io
import json
import shutil
from pathlib import Path

from dbnlab import cli

TINY_MAP = {
    "format": "dbnlab-map/1",
    "name": "tiny",
    "bounds": [0, 0, 8, 3],
    "walls": [[0, 0, 8, 0], [8, 0, 8, 3], [8, 3, 0, 3], [0, 3, 0, 0]],
    "obstacles": [{"circle": [3.5, 2.2, 0.3]}],
    "start": [1.0, 1.5, 0.0],
    "goal": [6.0, 1.5],
    "time_limit_s": 40,
}


def run_cli(argv: list[str]) -> tuple[int, str, str]:
    """``dbnlab ARGV`` in this process: ``(exit code, stdout, stderr)``; argparse's own exits
    (usage errors) are caught and their code returned."""
    out, err = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        try:
            code = cli.main([str(a) for a in argv])
        except SystemExit as exc:  # argparse: usage error
            code = exc.code if isinstance(exc.code, int) else 2
    return code, out.getvalue(), err.getvalue()


def error_line(stderr: str) -> str:
    """The ``dbnlab <command>: error: ...`` line of stderr (progress bars dropped)."""
    lines = [ln for ln in stderr.replace("\r", "\n").splitlines() if ": error: " in ln]
    assert len(lines) == 1, f"expected exactly one error line, got {lines!r} in {stderr!r}"
    return lines[0]


def write_map(folder: Path, doc: dict | str, name: str = "m.json") -> Path:
    folder.mkdir(parents=True, exist_ok=True)
    path = folder / name
    path.write_text(doc if isinstance(doc, str) else json.dumps(doc))
    return path


def copy_tree(src: Path, dst: Path) -> Path:
    shutil.copytree(src, dst)
    return dst
