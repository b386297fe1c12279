"""Small shared inputs for the hardening tests: a tiny map, its raw logs, dataset and model.

Everything is built once per session through the command line (a few seconds in all) and is
read-only for the tests: a test that needs a damaged copy copies it into its own ``tmp_path``.
"""

from __future__ import annotations

from pathlib import Path

import pytest

from .cliutil import TINY_MAP, run_cli, write_map


@pytest.fixture(scope="session")
def base(tmp_path_factory) -> dict[str, Path]:
    """``{"maps", "raw", "data", "model"}``: a tiny map folder, 2 simulated runs on it, the
    discrete dataset built from them, and a model learned on it (2 EM iterations)."""
    root = tmp_path_factory.mktemp("hardening")
    maps = root / "maps"
    write_map(maps, TINY_MAP, "tiny.json")
    steps = [
        ["simulate", "--maps", maps, "--runs", "2", "--seed", "1", "--n-jobs", "1", "--out", root / "raw"],
        ["dataset", "--raw", root / "raw", "--out", root / "data", "--seed", "0"],
        ["learn", "--data", root / "data", "--out", root / "model.dbn", "--max-iter", "2", "--seed", "0"],
    ]
    for argv in steps:
        code, _, err = run_cli(argv)
        assert code == 0, err
    return {"maps": maps, "raw": root / "raw", "data": root / "data", "model": root / "model.dbn"}
