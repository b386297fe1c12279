"""Safety: no file is ever unpickled, model files with object arrays are refused, JupyterLab stays local.

A model or data file from someone else must not be able to run code: dbnlab reads JSON,
parquet, CSV and ``.npy`` arrays with ``allow_pickle=False`` only.
"""

from __future__ import annotations

import io
import json
import re
import zipfile
from pathlib import Path

import numpy as np
import pytest

from dbnlab.errors import ModelError
from dbnlab.model.dbn import DBN

PROJECT = Path(__file__).resolve().parents[2]
SOURCES = sorted((PROJECT / "src" / "dbnlab").rglob("*.py"))

FORBIDDEN = {
    r"\bimport\s+pickle\b|\bfrom\s+pickle\b|\bpickle\.": "pickle",
    r"\bcloudpickle\b|\bdill\b": "cloudpickle/dill",
    r"\bjoblib\.load\b|\bjoblib\.dump\b|from\s+joblib\s+import[^\n]*\b(load|dump)\b": "joblib.load/dump",
    r"\.read_pickle\(|\.to_pickle\(": "pandas pickle",
    r"allow_pickle\s*=\s*True": "allow_pickle=True",
    r"\btorch\.load\b": "torch.load",
}


def test_sources_never_unpickle():
    assert len(SOURCES) > 20
    found = []
    for path in SOURCES:
        text = path.read_text(encoding="utf-8")
        for pattern, what in FORBIDDEN.items():
            for m in re.finditer(pattern, text):
                line = text[: m.start()].count("\n") + 1
                found.append(f"{path.relative_to(PROJECT)}:{line}: {what}")
    assert not found, found


def test_every_np_load_refuses_pickles():
    calls = []
    for path in SOURCES:
        text = path.read_text(encoding="utf-8")
        for m in re.finditer(r"np\.load\(", text):
            depth, i = 1, m.end()
            while depth and i < len(text):
                depth += {"(": 1, ")": -1}.get(text[i], 0)
                i += 1
            calls.append((path.name, text[m.start():i]))
    assert calls, "expected the model reader to use np.load"
    assert all("allow_pickle=False" in call for _, call in calls), calls


class _Trap:
    """Unpickling this object writes a file: proof that a pickle was executed."""

    def __init__(self, target: str) -> None:
        self.target = target

    def __reduce__(self):
        return (Path(self.target).write_text, ("pwned",))


def _model_with_object_array(model_path: Path, dst: Path, trap: Path) -> Path:
    doc = None
    with zipfile.ZipFile(model_path) as zi, zipfile.ZipFile(dst, "w") as zo:
        doc = json.loads(zi.read("model.json"))
        first = doc["arrays"]["transition"][0]
        for item in zi.infolist():
            data = zi.read(item.filename)
            if item.filename == first:
                buf = io.BytesIO()
                np.save(buf, np.array([_Trap(str(trap))], dtype=object), allow_pickle=True)
                data = buf.getvalue()
            zo.writestr(item.filename, data)
    return dst


def test_a_model_file_with_an_object_array_is_refused_without_running_it(base, tmp_path):
    trap = tmp_path / "pwned.txt"
    bad = _model_with_object_array(base["model"], tmp_path / "evil.dbn", trap)
    with pytest.raises(ModelError, match=r"evil\.dbn.*allow_pickle=False"):
        DBN.load(bad)
    assert not trap.exists()


def test_an_npz_with_an_object_array_is_refused(tmp_path):
    trap = tmp_path / "pwned.txt"
    path = tmp_path / "arrays.npz"
    with path.open("wb") as fh:
        np.savez(fh, transition=np.array([_Trap(str(trap))], dtype=object))
    with zipfile.ZipFile(path, "a") as z:  # make it look like ours on the outside
        z.writestr("model.json", json.dumps({"format": "dbnlab-model", "version": 1, "variables": [],
                                             "parents": {}, "initial_parents": {},
                                             "arrays": {"transition": ["transition.npy"]}}))
    with pytest.raises(ModelError, match="arrays.npz"):
        DBN.load(path)
    assert not trap.exists()


def test_make_lab_binds_localhost_and_keeps_the_token():
    makefile = (PROJECT / "Makefile").read_text()
    lab = re.search(r"^lab:.*?(?=^\S|\Z)", makefile, flags=re.M | re.S)
    assert lab, "no lab target"
    recipe = lab.group(0)
    assert "--ip 127.0.0.1" in recipe or "--ip=127.0.0.1" in recipe
    assert not re.search(r"token\s*=\s*['\"]{2}|password\s*=\s*['\"]{2}|--ip\s*=?\s*0\.0\.0\.0", recipe)
