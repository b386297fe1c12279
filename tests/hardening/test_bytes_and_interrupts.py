"""Byte-identical outputs and interrupted commands.

- behaviors: every output but ``timings.csv`` (measured decision latency) is a function of the
  seed and the inputs.
- learn: the model file (fixed zip timestamps, no wall clock in its metadata) is byte-identical.
- simulate: an interrupted ``dbnlab simulate`` into an existing folder leaves it unchanged
  (outputs are staged in a sibling folder and moved in at the end).
"""

from __future__ import annotations

import hashlib
from pathlib import Path

import pytest

from .cliutil import run_cli


def _digest(folder: Path) -> dict[str, str]:
    return {str(p.relative_to(folder)): hashlib.sha256(p.read_bytes()).hexdigest()
            for p in sorted(folder.rglob("*"))
            if p.is_file() and not p.name.endswith(".rrd") and p.name != "timings.csv"}


def test_behaviors_outputs_are_byte_identical(base, tmp_path):
    got = []
    for name in ("a", "b"):
        code, _, err = run_cli(["behaviors", "--model", base["model"], "--maps", base["maps"], "--runs", "1",
                                "--behaviors", "random,efficient", "--seed", "2", "--n-jobs", "1",
                                "--out", tmp_path / name])
        assert code == 0, err
        got.append(_digest(tmp_path / name))
    assert got[0] == got[1]


def test_learn_writes_byte_identical_model_files(base, tmp_path):
    import time

    got = []
    for name in ("a", "b"):
        code, _, err = run_cli(["learn", "--data", base["data"], "--out", tmp_path / f"{name}.dbn",
                                "--max-iter", "2", "--seed", "8"])
        assert code == 0, err
        got.append((tmp_path / f"{name}.dbn").read_bytes())
        time.sleep(2.1)  # zip timestamps have a 2 s resolution
    assert got[0] == got[1]


@pytest.mark.parametrize("stop, code_words", [("ctrl-c", (130, "interrupted")), ("sigterm", (143, "terminated"))])
def test_interrupted_simulate_leaves_the_previous_out_folder_unchanged(stop, code_words, base, tmp_path, monkeypatch):
    """Ctrl-C, or a ``SIGTERM`` (which unwinds the same way), in the middle of ``simulate``: one
    line, the previous ``--out`` as it was, no staging folder beside it, and the signal
    handler the command set is gone."""
    import os
    import shutil
    import signal

    from dbnlab.navigation import sim

    out = tmp_path / "out"
    shutil.copytree(base["raw"], out)
    before = _digest(out)
    real = sim._run_task
    calls = []

    def interrupted(*args, **kwargs):
        calls.append(1)
        if len(calls) == 2:
            if stop == "sigterm":
                os.kill(os.getpid(), signal.SIGTERM)
            else:
                raise KeyboardInterrupt
        return real(*args, **kwargs)

    monkeypatch.setattr(sim, "_run_task", interrupted)
    previous = signal.getsignal(signal.SIGTERM)
    code, _, err = run_cli(["simulate", "--maps", base["maps"], "--runs", "3", "--seed", "99", "--n-jobs", "1",
                            "--out", out])
    assert (code, f"dbnlab simulate: {code_words[1]}" in err) == (code_words[0], True)
    assert _digest(out) == before
    assert [p.name for p in tmp_path.iterdir() if p.name.startswith(".out.")] == []
    assert signal.getsignal(signal.SIGTERM) is previous
