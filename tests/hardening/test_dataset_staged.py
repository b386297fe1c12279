"""``dbnlab dataset`` changes its output folder as a whole: the five files are built in a staging
folder beside it and moved in together, so an error, an interrupt (while building or among the
final renames) or a process killed outright leaves the previous dataset whole, and no debris."""

from __future__ import annotations

import hashlib
import shutil
from pathlib import Path

import pytest

from dbnlab.features import dataset as dataset_mod

from .cliutil import run_cli

FILES = {"navigation.parquet", "features.parquet", "discretisers.json", "datacard.json", "datacard.md"}


def _digest(folder: Path) -> dict[str, str]:
    return {p.name: hashlib.sha256(p.read_bytes()).hexdigest() for p in sorted(folder.iterdir())}


def _debris(out: Path) -> list[str]:
    near = [p.name for p in out.parent.iterdir() if p.name.startswith(f".{out.name}.")]
    inside = [p.name for p in out.iterdir() if p.name.startswith(".")]
    return near + inside


@pytest.fixture()
def previous(base, tmp_path):
    """A copy of the session's dataset folder, with an extra file of someone else's, and its
    digests."""
    out = tmp_path / "processed"
    shutil.copytree(base["data"], out)
    (out / "notes.txt").write_text("kept\n")
    assert {p.name for p in out.iterdir()} >= FILES
    return out, _digest(out)


def _dataset(base, out: Path, seed: int = 7) -> tuple[int, str]:
    code, _, err = run_cli(["dataset", "--raw", base["raw"], "--out", out, "--seed", str(seed)])
    return code, err


def test_failing_last_write_leaves_the_previous_dataset(base, previous, monkeypatch):
    out, before = previous

    def disk_full(card):
        raise OSError(28, "No space left on device")

    monkeypatch.setattr(dataset_mod, "datacard_markdown", disk_full)  # the last of the five files
    code, err = _dataset(base, out)
    assert code == 1 and err.strip().splitlines()[-1] == "dbnlab dataset: error: No space left on device"
    assert _digest(out) == before
    assert _debris(out) == []


def test_interrupt_among_the_final_renames_rolls_back(base, previous, monkeypatch):
    import dbnlab.stages as stages

    out, before = previous
    real = stages.os.replace
    calls = []

    def interrupted(src, dst):
        calls.append(dst)
        if len(calls) == 5:  # a few files already moved in
            raise KeyboardInterrupt
        return real(src, dst)

    monkeypatch.setattr(stages.os, "replace", interrupted)
    code, _ = _dataset(base, out)
    monkeypatch.setattr(stages.os, "replace", real)
    assert code == 130
    assert len(calls) > 5  # the rollback renamed the moved entries back
    assert _digest(out) == before
    assert _debris(out) == []


def test_a_new_seed_replaces_all_five_files_and_keeps_other_entries(base, previous):
    out, before = previous
    code, err = _dataset(base, out, seed=7)
    assert code == 0, err
    after = _digest(out)
    assert set(after) == set(before)
    assert after["notes.txt"] == before["notes.txt"]
    assert after["datacard.json"] != before["datacard.json"]  # the seed is in the card
    assert _debris(out) == []
    # the same seed again: byte-identical files
    assert _dataset(base, out, seed=7)[0] == 0
    assert _digest(out) == after


def test_leftovers_of_a_killed_run_are_cleaned_up_or_put_back(base, previous):
    out, before = previous
    # killed while building: a staging folder beside out; killed between the two renames of an
    # entry: the previous entry moved aside and nothing in its place
    stale = out.parent / f".{out.name}.staged-99999"
    stale.mkdir()
    (stale / "navigation.parquet").write_bytes(b"half")
    (out / "datacard.md").rename(out / ".datacard.md.old-99999")
    (out / ".features.parquet.old-99998").write_bytes(b"older")  # its replacement is in place
    from dbnlab.stages import staged_output

    with staged_output(out):
        pass
    assert _digest(out) == before
    assert _debris(out) == []
