"""Same seed, same bytes: ``simulate``, ``dataset``, ``learn`` and ``behaviors`` from the command line,
run twice, with ``--n-jobs 1`` and ``--n-jobs 2``, and on an in-process Dask cluster.

Compared byte for byte: every CSV, parquet and JSON file the command writes. Not compared: rerun
recordings (``.rrd`` files carry random row ids by design of rerun) and, for a model file, the
zip container and the wall-clock ``seconds`` of the learning metadata; the model's JSON and every
CPD array inside are compared byte for byte.
"""

from __future__ import annotations

import hashlib
import io
import json
import shutil
import zipfile
from pathlib import Path

import pytest

from .cliutil import TINY_MAP, run_cli, write_map

PROJECT = Path(__file__).resolve().parents[2]
TEST_MAPS = ["test-00.json", "test-01.json"]


def digest(folder: Path, *, skip: tuple[str, ...] = (".rrd",)) -> dict[str, str]:
    """``{relative path: sha256}`` of every file under ``folder`` but those ending in ``skip``."""
    files = sorted(p for p in folder.rglob("*") if p.is_file() and not p.name.endswith(skip))
    return {str(p.relative_to(folder)): hashlib.sha256(p.read_bytes()).hexdigest() for p in files}


def model_content(path: Path) -> dict[str, bytes]:
    """Every member of a model file, ``model.json`` without the wall-clock learning time."""
    with zipfile.ZipFile(path) as z:
        out = {n: z.read(n) for n in z.namelist()}
    doc = json.loads(out["model.json"])
    doc.get("metadata", {}).get("learning", {}).pop("seconds", None)
    out["model.json"] = json.dumps(doc, sort_keys=True).encode()
    return out


def simulate(maps: Path, out: Path, *extra: str) -> dict[str, str]:
    code, _, err = run_cli(["simulate", "--maps", maps, "--runs", "1", "--seed", "11", "--out", out, *extra])
    assert code == 0, err
    return digest(out)


@pytest.fixture(scope="module")
def test_maps(tmp_path_factory) -> Path:
    """Two of the project's test maps."""
    folder = tmp_path_factory.mktemp("maps")
    for name in TEST_MAPS:
        shutil.copy(PROJECT / "data" / "maps" / "test" / name, folder / name)
    return folder


@pytest.fixture(scope="module")
def sim_one(test_maps, tmp_path_factory) -> tuple[Path, dict[str, str]]:
    out = tmp_path_factory.mktemp("sim") / "a"
    return out, simulate(test_maps, out, "--n-jobs", "1")


def test_simulate_same_seed_same_bytes_across_runs_and_n_jobs(test_maps, sim_one, tmp_path):
    out_a, a = sim_one
    assert any(k.endswith(".parquet") for k in a) and "runs.csv" in a
    assert simulate(test_maps, tmp_path / "b", "--n-jobs", "1") == a
    assert simulate(test_maps, tmp_path / "c", "--n-jobs", "2") == a


def test_simulate_on_a_dask_cluster_equals_n_jobs_1(test_maps, sim_one, tmp_path):
    distributed = pytest.importorskip("distributed")
    _, a = sim_one
    with distributed.LocalCluster(processes=False, n_workers=1, threads_per_worker=1,
                                  dashboard_address=None) as cluster:
        got = simulate(test_maps, tmp_path / "d", "--scheduler", cluster.scheduler_address)
    assert got == a


def test_dataset_same_seed_same_bytes(sim_one, tmp_path):
    raw, _ = sim_one
    digests = []
    for name in ("a", "b"):
        code, _, err = run_cli(["dataset", "--raw", raw, "--out", tmp_path / name, "--seed", "4"])
        assert code == 0, err
        digests.append(digest(tmp_path / name))
    assert {"navigation.parquet", "features.parquet", "discretisers.json"} <= set(digests[0])
    assert digests[0] == digests[1]


def test_learn_same_seed_same_model(base, tmp_path):
    models = []
    for name in ("a", "b"):
        out = tmp_path / f"{name}.dbn"
        code, _, err = run_cli(["learn", "--data", base["data"], "--out", out, "--max-iter", "3", "--seed", "8"])
        assert code == 0, err
        models.append(model_content(out))
    assert models[0] == models[1]
    # a different seed gives another model: the comparison above can fail
    code, _, err = run_cli(["learn", "--data", base["data"], "--out", tmp_path / "c.dbn", "--max-iter", "3",
                            "--seed", "9"])
    assert code == 0, err
    assert model_content(tmp_path / "c.dbn") != models[0]


WALL_CLOCK = ("timings.csv",)
"""The one ``dbnlab behaviors`` output that holds measured wall-clock time (decision latency)."""


def behaviors_outputs(out: Path) -> dict[str, object]:
    """Bytes of every output but the wall-clock timings."""
    return {k: v for k, v in digest(out).items() if k not in WALL_CLOCK}


def assert_same_outputs(a: dict[str, object], b: dict[str, object]) -> None:
    import pandas as pd

    assert set(a) == set(b)
    for k in a:
        if isinstance(a[k], pd.DataFrame):
            pd.testing.assert_frame_equal(a[k], b[k], check_exact=True)
        else:
            assert a[k] == b[k], k


def test_behaviors_same_seed_same_outputs_across_runs_and_n_jobs(base, tmp_path):
    maps = tmp_path / "maps"
    write_map(maps, TINY_MAP, "tiny.json")
    write_map(maps, {**TINY_MAP, "name": "tiny-b", "goal": [6.5, 1.0],
                     "people": [{"waypoints": [[7, 2.5], [2, 2.5]], "speed": 0.5, "radius": 0.25}]},
              "tiny-b.json")

    def behaviors(out: Path, n_jobs: str) -> dict[str, object]:
        code, _, err = run_cli(["behaviors", "--model", base["model"], "--maps", maps, "--runs", "1",
                                "--behaviors", "random,efficient", "--seed", "2", "--n-jobs", n_jobs,
                                "--out", out])
        assert code == 0, err
        return behaviors_outputs(out)

    a = behaviors(tmp_path / "a", "1")
    assert {"table2.csv", "table2.md", "tracks.parquet", "behaviors.json"} <= set(a)
    assert len(a["decisions.parquet"]) > 0
    assert_same_outputs(behaviors(tmp_path / "b", "1"), a)
    assert_same_outputs(behaviors(tmp_path / "c", "2"), a)


def test_model_arrays_read_back_identically(base):
    """The arrays of a model file are plain ``.npy`` (no pickle) and round-trip exactly."""
    import numpy as np

    from dbnlab.model.dbn import DBN

    model = DBN.load(base["model"])
    with zipfile.ZipFile(base["model"]) as z:
        for i, name in enumerate(model.names):
            arr = np.load(io.BytesIO(z.read(f"arrays/transition/{i}.npy")), allow_pickle=False)
            assert np.array_equal(arr, model.transition[name])
