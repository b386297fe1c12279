"""Stages are built atomically and reused while their parameters and inputs are unchanged."""

from __future__ import annotations

import pytest

from dbnlab.stages import run_stage, stage_key


def test_stage_reused_until_inputs_or_params_change(tmp_path):
    src = tmp_path / "in.txt"
    src.write_text("a")
    calls = []

    def build(folder):
        calls.append(folder)
        (folder / "out.txt").write_text(src.read_text() * 2)

    out = tmp_path / "stage"
    assert run_stage(out, build, params={"n": 1}, inputs=[src])[1] is False
    assert run_stage(out, build, params={"n": 1}, inputs=[src])[1] is True
    assert len(calls) == 1 and (out / "out.txt").read_text() == "aa"
    assert run_stage(out, build, params={"n": 2}, inputs=[src])[1] is False
    src.write_text("b")
    assert run_stage(out, build, params={"n": 2}, inputs=[src])[1] is False
    assert (out / "out.txt").read_text() == "bb" and len(calls) == 3


def test_failing_stage_leaves_previous_output(tmp_path):
    out = tmp_path / "stage"
    run_stage(out, lambda d: (d / "x").write_text("good"), params={})

    def broken(folder):
        (folder / "x").write_text("half")
        raise RuntimeError("boom")

    with pytest.raises(RuntimeError, match="boom"):
        run_stage(out, broken, params={"v": 2})
    assert (out / "x").read_text() == "good"
    assert not list(tmp_path.glob(".stage.tmp-*"))


def test_key_depends_on_folder_content(tmp_path):
    d = tmp_path / "d"
    d.mkdir()
    (d / "f").write_text("1")
    k1 = stage_key({}, [d])
    (d / "f").write_text("2")
    assert stage_key({}, [d]) != k1
