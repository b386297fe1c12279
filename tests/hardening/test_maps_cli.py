"""``dbnlab maps``: a new set of procedural maps, reproducible from its seed, validated."""

from __future__ import annotations

from dbnlab.navigation.world import load_maps

from .cliutil import error_line, run_cli


def test_maps_command_writes_a_reproducible_valid_set(tmp_path):
    code, _, err = run_cli(["maps", "--n", "2", "--seed", "9", "--prefix", "fresh", "--out", tmp_path / "a"])
    assert code == 0, err
    files = sorted(p.name for p in (tmp_path / "a").iterdir())
    assert files == ["fresh-00.json", "fresh-01.json"]
    assert [w.name for w in load_maps(tmp_path / "a")] == ["fresh-00", "fresh-01"]
    assert "fresh-00: " in err and "people" in err
    run_cli(["maps", "--n", "2", "--seed", "9", "--prefix", "fresh", "--out", tmp_path / "b"])
    run_cli(["maps", "--n", "2", "--seed", "10", "--prefix", "fresh", "--out", tmp_path / "c"])
    a, b, c = ((tmp_path / d / "fresh-01.json").read_bytes() for d in "abc")
    assert a == b and a != c
    code, _, err = run_cli(["maps", "--n", "2", "--prefix", "../x", "--out", tmp_path / "d"])
    assert code == 2 and "--prefix" in error_line(err) and not (tmp_path / "d").exists()
