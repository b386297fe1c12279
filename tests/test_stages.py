"""Stages are built atomically and reused while their parameters and inputs are unchanged."""

from __future__ import annotations

from pathlib import Path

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


def test_key_ignores_params_order_bytecode_and_the_stamp(tmp_path):
    assert stage_key({"a": 1, "b": 2}) == stage_key({"b": 2, "a": 1})
    d = tmp_path / "pkg"
    (d / "__pycache__").mkdir(parents=True)
    (d / "mod.py").write_text("x = 1\n")
    key = stage_key({}, [d])
    (d / "__pycache__" / "mod.cpython-311.pyc").write_bytes(b"\x00compiled")
    (d / "old.pyc").write_bytes(b"\x00compiled")
    (d / ".stage.json").write_text('{"key": "whatever"}')
    assert stage_key({}, [d]) == key
    (d / "mod.py").write_text("x = 2\n")
    assert stage_key({}, [d]) != key


def test_key_changes_when_a_file_is_renamed_or_an_input_appears(tmp_path):
    d = tmp_path / "d"
    d.mkdir()
    (d / "f").write_text("1")
    key = stage_key({}, [d])
    (d / "f").rename(d / "g")
    assert stage_key({}, [d]) != key
    absent = tmp_path / "absent"
    missing_key = stage_key({}, [absent])
    absent.mkdir()
    assert stage_key({}, [absent]) != missing_key


def test_force_or_an_unreadable_stamp_rebuilds(tmp_path):
    out = tmp_path / "stage"
    calls = []

    def build(folder):
        calls.append(folder)
        (folder / "x").write_text(str(len(calls)))

    assert run_stage(out, build, params={})[1] is False
    assert run_stage(out, build, params={}, force=True)[1] is False
    assert (out / "x").read_text() == "2"
    (out / ".stage.json").write_text("{not json")
    assert run_stage(out, build, params={})[1] is False
    assert run_stage(out, build, params={})[1] is True
    assert len(calls) == 3


def test_rebuild_leaves_no_debris_and_clears_a_killed_build(tmp_path):
    out = tmp_path / "stage"
    run_stage(out, lambda d: (d / "x").write_text("1"), params={"v": 1})
    killed = tmp_path / ".stage.tmp-99999"
    killed.mkdir()
    (killed / "x").write_text("half")
    run_stage(out, lambda d: (d / "x").write_text("2"), params={"v": 2})
    assert (out / "x").read_text() == "2"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["stage"]
    assert sorted(p.name for p in out.iterdir()) == [".stage.json", "x"]


def test_interrupted_stage_leaves_previous_output(tmp_path):
    out = tmp_path / "stage"
    run_stage(out, lambda d: (d / "x").write_text("good"), params={})

    def interrupted(folder):
        (folder / "x").write_text("half")
        raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt):
        run_stage(out, interrupted, params={"v": 2})
    assert (out / "x").read_text() == "good"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["stage"]


def test_reuse_or_build_reads_the_result_back_from_the_stage_files(tmp_path):
    from dbnlab.stages import reuse_or_build

    def build(folder):
        (folder / "n").write_text("41")

    def load(folder):
        return int((folder / "n").read_text()) + 1

    assert reuse_or_build(tmp_path / "s", build, load, params={}) == (42, False)
    assert reuse_or_build(tmp_path / "s", build, load, params={}) == (42, True)


def _entries(folder):
    return {p.name: p.read_text() for p in folder.iterdir()}


def test_staged_output_replaces_its_own_outputs_and_keeps_the_rest(tmp_path):
    from dbnlab.stages import staged_output

    out = tmp_path / "out"
    out.mkdir()
    for name, text in (("a.rrd", "old"), ("b.rrd", "old"), ("table.csv", "old"),
                       ("notes.txt", "mine"), (".notes.old-copy", "mine too")):
        (out / name).write_text(text)
    with staged_output(out, replaces=["*.rrd"]) as tmp:
        (tmp / "a.rrd").write_text("new")
        (tmp / "table.csv").write_text("new")
    assert _entries(out) == {"a.rrd": "new", "table.csv": "new", "notes.txt": "mine",
                             ".notes.old-copy": "mine too"}
    assert sorted(p.name for p in tmp_path.iterdir()) == ["out"]


def test_staged_output_interrupted_leaves_the_folder_as_it_was(tmp_path):
    from dbnlab.stages import staged_output

    out = tmp_path / "out"
    out.mkdir()
    (out / "a.csv").write_text("old")
    with pytest.raises(KeyboardInterrupt), staged_output(out, replaces=["*.csv"]) as tmp:
        (tmp / "a.csv").write_text("half")
        raise KeyboardInterrupt
    assert _entries(out) == {"a.csv": "old"}
    assert sorted(p.name for p in tmp_path.iterdir()) == ["out"]


def test_staged_output_interrupted_takes_back_the_folders_it_made(tmp_path):
    from dbnlab.stages import staged_output

    (tmp_path / "deep").mkdir()
    (tmp_path / "deep" / "kept.txt").write_text("mine")
    with pytest.raises(KeyboardInterrupt), staged_output(tmp_path / "deep" / "x" / "y" / "out") as tmp:
        (tmp / "a.csv").write_text("half")
        raise KeyboardInterrupt
    # x/ and x/y/ were made for the output and go; deep/ was there and stays as it was
    assert sorted(p.name for p in (tmp_path / "deep").iterdir()) == ["kept.txt"]
    with staged_output(tmp_path / "deep" / "x" / "out") as tmp:
        (tmp / "a.csv").write_text("done")
    assert (tmp_path / "deep" / "x" / "out" / "a.csv").read_text() == "done"


def test_staged_output_moves_tables_in_last(tmp_path, monkeypatch):
    import dbnlab.stages as stages

    real, placed = stages.os.replace, []

    def replace(src, dst):
        if ".staged-" in str(src):
            placed.append(Path(dst).name)
        return real(src, dst)

    monkeypatch.setattr(stages.os, "replace", replace)
    with stages.staged_output(tmp_path / "out") as tmp:
        for name in ("a.csv", "b.json", "model.dbn", "runs", "z.parquet"):
            (tmp / name).write_text("x")
    assert sorted(placed[:3]) == ["model.dbn", "runs", "z.parquet"]
    assert sorted(placed[3:]) == ["a.csv", "b.json"]


def test_staged_output_interrupted_among_the_renames_takes_back_new_entries(tmp_path, monkeypatch):
    import dbnlab.stages as stages

    out = tmp_path / "out"
    (out / "runs").mkdir(parents=True)
    (out / "runs" / "a.rrd").write_text("old")
    (out / "a.csv").write_text("old")
    real = stages.os.replace

    def replace(src, dst):
        if Path(src).name == "a.csv" and ".staged-" in str(src):
            raise KeyboardInterrupt
        return real(src, dst)

    monkeypatch.setattr(stages.os, "replace", replace)
    with pytest.raises(KeyboardInterrupt), stages.staged_output(out) as tmp:
        (tmp / "runs").mkdir()
        (tmp / "runs" / "b.rrd").write_text("new")
        (tmp / "model.dbn").write_text("new")
        (tmp / "a.csv").write_text("new")
    assert sorted(str(p.relative_to(out)) for p in out.rglob("*")) == ["a.csv", "runs", "runs/a.rrd"]
    assert (out / "a.csv").read_text() == "old" and (out / "runs" / "a.rrd").read_text() == "old"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["out"]
