"""What the commands leave behind: file permissions, an ``--out`` that cannot be written, a rerun into the same ``--out``, and the same rule for raw
logs in every command that reads them."""

from __future__ import annotations

import json
import os
import stat
import sys

import numpy as np
import pandas as pd
import pytest

from .cliutil import TINY_MAP, copy_tree, error_line, run_cli, write_map


def test_written_files_get_the_permissions_of_the_umask(base, tmp_path):
    """Files written through a temporary file are not left at the temporary file's 0600."""
    old = os.umask(0o022)
    try:
        out = tmp_path / "raw"
        code, _, err = run_cli(["simulate", "--maps", base["maps"], "--runs", "1", "--seed", "3",
                                "--n-jobs", "1", "--out", out])
        assert code == 0, err
        code, _, err = run_cli(["learn", "--data", base["data"], "--out", tmp_path / "m.dbn",
                                "--max-iter", "1"])
        assert code == 0, err
    finally:
        os.umask(old)
    files = [out / "runs.csv", *(out / "raw").glob("*.parquet"), tmp_path / "m.dbn"]
    assert len(files) >= 3
    for f in files:
        assert stat.S_IMODE(f.stat().st_mode) == 0o644, f


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="/proc is Linux's")
def test_an_out_that_cannot_be_written_is_refused_before_any_work(base, tmp_path, monkeypatch):
    """``/proc`` passes a permission check but takes no file: refused up front, even by ``learn``
    (before EM), in one line."""
    from dbnlab.experiments import learning

    def no_em(*args, **kwargs):
        raise AssertionError("EM ran before --out was checked")

    monkeypatch.setattr(learning, "learn_navigation", no_em)
    for argv in (["learn", "--data", base["data"], "--out", "/proc/dbnlab-test.dbn"],
                 ["maps", "--n", "1", "--out", "/proc/dbnlab-test"]):
        code, _, err = run_cli(argv)
        assert code == 2, err
        assert "cannot write into /proc" in error_line(err)


def test_a_file_system_error_while_working_is_one_line(base, tmp_path, monkeypatch):
    """An ``OSError`` in the middle of a command (here: a full disk while writing the model)
    prints one line naming the file, exits 1 and leaves nothing half-written."""
    import dbnlab.fileio as fileio

    real = fileio.os.replace

    def disk_full(src, dst):
        raise OSError(28, "No space left on device", str(dst))

    monkeypatch.setattr(fileio.os, "replace", disk_full)
    target = tmp_path / "m.dbn"
    code, _, err = run_cli(["learn", "--data", base["data"], "--out", target, "--max-iter", "1"])
    monkeypatch.setattr(fileio.os, "replace", real)
    assert code == 1
    assert "Traceback" not in err
    assert error_line(err) == f"dbnlab learn: error: {target}: No space left on device"
    assert list(tmp_path.iterdir()) == []


def test_a_rerun_removes_the_outputs_it_no_longer_writes(base, tmp_path):
    """A second run into the same ``--out`` leaves no stale output of the first beside its own:
    the recordings of a ``--record`` simulation, the maps of a larger set with the same prefix,
    the figures and recordings of ``explain``. Files of someone else's stay."""
    out = tmp_path / "sim"
    for extra in (["--record"], []):
        code, _, err = run_cli(["simulate", "--maps", base["maps"], "--runs", "1", "--seed", "5",
                                "--n-jobs", "1", "--out", out, *extra])
        assert code == 0, err
        if extra:
            assert list((out / "runs").glob("*.rrd"))
            (out / "notes.txt").write_text("mine\n")
    assert not (out / "runs").exists() and (out / "notes.txt").exists()

    maps = tmp_path / "maps"
    for n in (3, 1):
        code, _, err = run_cli(["maps", "--n", str(n), "--seed", "4", "--prefix", "v", "--out", maps])
        assert code == 0, err
    assert sorted(p.name for p in maps.iterdir()) == ["v-00.json"]

    exp = tmp_path / "explain"
    for plots in ("2", "0"):
        code, _, err = run_cli(["explain", "--model", base["model"], "--logs", base["raw"], "--out", exp,
                                "--plots", plots])
        assert code == 0, err
        assert (exp / "figures").exists() == (plots == "2")
    assert (exp / "steps.csv").exists()


def test_every_command_reads_raw_logs_by_the_same_rule(base, tmp_path):
    """A NaN burst in a measured column is a missing feature for ``dataset`` and for ``explain``
    alike (docs/raw-log.md); a negative speed cap is refused by both, naming the file."""
    raw = copy_tree(base["raw"], tmp_path / "raw")
    f = raw / "raw" / "tiny-000.parquet"
    log = pd.read_parquet(f)
    log.loc[3:5, "v"] = np.nan
    log.to_parquet(f)
    code, _, err = run_cli(["dataset", "--raw", raw, "--out", tmp_path / "data"])
    assert code == 0, err
    code, _, err = run_cli(["explain", "--model", base["model"], "--logs", f, "--out", tmp_path / "e"])
    assert code == 0, err

    log.loc[2, "max_v"] = -1.0
    log.to_parquet(f)
    for argv in (["dataset", "--raw", raw, "--out", tmp_path / "data2"],
                 ["explain", "--model", base["model"], "--logs", f, "--out", tmp_path / "e2"]):
        code, _, err = run_cli(argv)
        assert code == 2
        line = error_line(err)
        assert "tiny-000.parquet" in line and "'max_v'" in line and "negative" in line


def test_learn_without_discretisers_warns_that_the_model_cannot_read_raw_logs(base, tmp_path):
    data = copy_tree(base["data"], tmp_path / "data")
    (data / "discretisers.json").unlink()
    code, _, err = run_cli(["learn", "--data", data, "--out", tmp_path / "m.dbn", "--max-iter", "1"])
    assert code == 0, err
    assert "warning" in err and "no discretisers" in err


def test_map_names_and_run_ids_are_plain_file_names(tmp_path):
    from dbnlab.fileio import MAX_NAME_CHARS, name_problem

    assert name_problem("train-00-000") is None
    for bad in ("", "a/b", "a\\b", ".hidden", "has space", "tab\there", "x" * (MAX_NAME_CHARS + 1), None, 3):
        assert name_problem(bad) is not None, bad
    doc = json.loads(json.dumps(TINY_MAP))
    doc["name"] = "../up"
    code, _, err = run_cli(["simulate", "--maps", write_map(tmp_path / "maps", doc).parent,
                            "--out", tmp_path / "out"])
    assert code == 2 and "'../up'" in error_line(err) and not (tmp_path / "out").exists()


def test_name_limits_are_inclusive_and_control_characters_are_refused():
    from dbnlab.fileio import MAX_NAME_CHARS, name_problem

    assert name_problem("x" * MAX_NAME_CHARS) is None
    assert name_problem("x" * 10, max_len=10) is None
    assert name_problem("x" * 11, max_len=10) is not None
    for bad in ("a\x00b", "a\x7fb", "a\x1bb"):
        assert name_problem(bad) is not None, repr(bad)


def test_atomic_write_keeps_the_previous_file_on_an_error_or_an_interrupt(tmp_path):
    from dbnlab.fileio import atomic_write, atomic_write_text

    target = atomic_write_text(tmp_path / "t.txt", "previous")
    for exc in (OSError("disk full"), KeyboardInterrupt()):
        def write(tmp, exc=exc):
            with open(tmp, "w") as fh:
                fh.write("half")
            raise exc

        with pytest.raises(type(exc)):
            atomic_write(target, write)
        assert target.read_text() == "previous"
        assert [p.name for p in tmp_path.iterdir()] == ["t.txt"]


def test_atomic_write_takes_back_the_folders_it_made_when_interrupted(tmp_path):
    from dbnlab.fileio import atomic_write

    def interrupted(tmp):
        with open(tmp, "w") as fh:
            fh.write("half")
        raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt):
        atomic_write(tmp_path / "a" / "b" / "m.dbn", interrupted)
    assert list(tmp_path.iterdir()) == []
    (tmp_path / "a").mkdir()
    (tmp_path / "a" / "other.txt").write_text("x")
    with pytest.raises(KeyboardInterrupt):
        atomic_write(tmp_path / "a" / "b" / "m.dbn", interrupted)
    assert sorted(p.name for p in (tmp_path / "a").iterdir()) == ["other.txt"]


def test_atomic_write_follows_a_strict_umask(tmp_path):
    from dbnlab.fileio import atomic_write_text

    old = os.umask(0o077)
    try:
        path = atomic_write_text(tmp_path / "private.txt", "x")
    finally:
        os.umask(old)
    assert stat.S_IMODE(path.stat().st_mode) == 0o600
