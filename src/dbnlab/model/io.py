"""Model files: one zip holding ``model.json`` and ``.npy`` arrays, versioned, never pickled.

``model.json``::

    {"format": "dbnlab-model", "version": 1,
     "variables": [{"name": ..., "states": [...], "hidden": bool}, ...],
     "parents": {name: [[parent, lag], ...]}, "initial_parents": {name: [parent, ...]},
     "metadata": {...}, "learned": {"log_likelihood_history_": [...], "n_iter_": int,
                                    "converged_": bool | null},
     "arrays": {"transition": [file, ...], "initial": [...],
                "confidence": [...] | null, "initial_confidence": [...] | null}}

Arrays are stored as ``arrays/<table>/<variable index>.npy`` (variable names may hold any
character) and read with ``np.load(allow_pickle=False)``. Files are written atomically (a
temporary file in the same folder, then a rename). Loading re-validates the model (CPD shapes,
normalisation), so a file whose CPDs were edited into an invalid model is refused.
"""

from __future__ import annotations

import io
import json
import os
import zipfile
import zlib
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from dbnlab.errors import ModelError
from dbnlab.fileio import atomic_write, loads_json

if TYPE_CHECKING:
    from dbnlab.model.dbn import DBN

FORMAT = "dbnlab-model"
VERSION = 1

_ZIP_EPOCH = (1980, 1, 1, 0, 0, 0)


def _npy(arr: np.ndarray) -> bytes:
    buf = io.BytesIO()
    np.save(buf, np.ascontiguousarray(arr, dtype=np.float64), allow_pickle=False)
    return buf.getvalue()


def _read_array(data: bytes, what: str) -> np.ndarray:
    """A stored ``.npy`` of floating-point numbers whose header agrees with its size. The header
    is read first: it can claim any shape, and loading would allocate that shape before reading
    (a few bytes could ask for terabytes)."""
    buf = io.BytesIO(data)
    try:
        version = np.lib.format.read_magic(buf)
        if version == (1, 0):
            shape, _, dtype = np.lib.format.read_array_header_1_0(buf)
        elif version == (2, 0):
            shape, _, dtype = np.lib.format.read_array_header_2_0(buf)
        else:
            raise ModelError(f"{what}: .npy format version {version}, expected 1.0 or 2.0")
    except ValueError as e:
        raise ModelError(f"{what}: not a readable .npy array ({e})") from None
    if dtype.hasobject:
        raise ModelError(f"{what}: an object array, refused unread (arrays are read with "
                         "allow_pickle=False, never unpickled)")
    if dtype.kind != "f":
        raise ModelError(f"{what}: stored as {dtype}, expected floating-point numbers")
    size = int(np.prod(shape, dtype=object)) * dtype.itemsize
    if size != len(data) - buf.tell():
        raise ModelError(f"{what}: its header claims shape {tuple(shape)} ({size} bytes) but it holds "
                         f"{len(data) - buf.tell()} bytes")
    return np.load(io.BytesIO(data), allow_pickle=False)


def save(model: DBN, path: str | os.PathLike) -> None:
    """Write ``model`` to ``path`` (see the module docstring)."""
    if not isinstance(path, str | os.PathLike):
        raise ModelError(f"a model file path must be a str or a path, got {path!r}")
    path = Path(path)
    if path.is_dir():
        raise ModelError(f"{path}: is a folder; give the model file's path (e.g. {path / 'model.dbn'})")
    names = list(model.names)
    files: dict[str, bytes] = {}
    arrays: dict[str, list[str] | None] = {}
    tables: list[tuple[str, dict[str, np.ndarray] | None]] = [
        ("transition", model.transition),
        ("initial", model.initial),
        ("confidence", model.confidence_counts_),
        ("initial_confidence", model.initial_confidence_counts_),
    ]
    for label, table in tables:
        if table is None:
            arrays[label] = None
            continue
        arrays[label] = []
        for i, n in enumerate(names):
            fname = f"arrays/{label}/{i}.npy"
            files[fname] = _npy(table[n])
            arrays[label].append(fname)
    doc = {
        "format": FORMAT,
        "version": VERSION,
        "variables": [{"name": v.name, "states": list(v.states), "hidden": v.hidden}
                      for v in model.variables],
        "parents": {n: [[p, lag] for p, lag in model.parents[n]] for n in names},
        "initial_parents": {n: list(model.initial_parents[n]) for n in names},
        "metadata": model.metadata,
        "learned": {
            "log_likelihood_history_": [float(x) for x in model.log_likelihood_history_],
            "n_iter_": int(model.n_iter_),
            "converged_": None if model.converged_ is None else bool(model.converged_),
        },
        "arrays": arrays,
    }
    try:
        text = json.dumps(doc, indent=1, allow_nan=True)
    except (TypeError, ValueError) as e:
        raise ModelError(f"model metadata is not JSON-serialisable: {e}") from None

    def write(tmp: str) -> None:
        with open(tmp, "wb") as fh, zipfile.ZipFile(fh, "w", zipfile.ZIP_DEFLATED) as zf:
            # Fixed member timestamps: the same model gives the same bytes.
            for fname, data in [("model.json", text), *files.items()]:
                info = zipfile.ZipInfo(fname, date_time=_ZIP_EPOCH)
                info.compress_type = zipfile.ZIP_DEFLATED
                zf.writestr(info, data)

    atomic_write(path, write)


def load(path: str | os.PathLike) -> DBN:
    """Read a model written by :func:`save`; :class:`ModelError` names the file and the fault."""
    from dbnlab.model.dbn import Variable

    if not isinstance(path, str | os.PathLike):
        raise ModelError(f"a model file path must be a str or a path, got {path!r}")
    path = Path(path)
    if path.is_dir():
        raise ModelError(f"{path}: is a folder; expected a model file (a .dbn written by `dbnlab learn`)")
    if not path.is_file():
        raise ModelError(f"{path}: no such model file")
    try:
        with zipfile.ZipFile(path) as zf:
            try:
                doc = loads_json(zf.read("model.json").decode("utf-8"))
            except KeyError:
                raise ModelError(f"{path}: not a dbnlab model (no model.json inside)") from None
            if not isinstance(doc, dict) or doc.get("format") != FORMAT:
                raise ModelError(f"{path}: not a dbnlab model (format {doc.get('format')!r})"
                                 if isinstance(doc, dict) else f"{path}: not a dbnlab model")
            if doc.get("version") != VERSION:
                raise ModelError(
                    f"{path}: model format version {doc.get('version')!r}; this dbnlab reads "
                    f"version {VERSION}"
                )

            def read(label: str) -> dict[str, np.ndarray] | None:
                files = doc["arrays"].get(label)
                if files is None:
                    if label in ("transition", "initial"):
                        raise ModelError(f"no {label} CPDs (arrays.{label} is missing or null)")
                    return None
                out = {}
                for v, fname in zip(doc["variables"], files, strict=True):
                    out[v["name"]] = _read_array(zf.read(fname), f"{label} CPD of {v['name']!r} ({fname})")
                return out

            variables = [Variable(v["name"], v["states"], v["hidden"]) for v in doc["variables"]]
            parents = {n: [tuple(r) for r in refs] for n, refs in doc["parents"].items()}
            transition, initial = read("transition"), read("initial")
            confidence, initial_confidence = read("confidence"), read("initial_confidence")
    except ModelError as e:
        if str(e).startswith(f"{path}: "):
            raise
        raise ModelError(f"{path}: {e}") from None
    except (zipfile.BadZipFile, zlib.error, EOFError, OSError) as e:
        raise ModelError(f"{path}: truncated or corrupted model file ({e})") from None
    except (KeyError, ValueError, TypeError, AttributeError, json.JSONDecodeError, UnicodeDecodeError) as e:
        raise ModelError(f"{path}: malformed model file ({type(e).__name__}: {e})") from None
    try:
        return _build(doc, variables, parents, transition, initial, confidence, initial_confidence)
    except ModelError as e:
        raise ModelError(f"{path}: {e}") from None
    except (KeyError, ValueError, TypeError, AttributeError) as e:
        raise ModelError(f"{path}: malformed model file ({type(e).__name__}: {e})") from None


def _build(doc: dict[str, Any], variables: list[Any], parents: dict[str, Any], transition: Any,
           initial: Any, confidence: Any, initial_confidence: Any) -> DBN:
    """The model of a read ``model.json`` and its arrays (the fields' checks; errors unprefixed)."""
    from dbnlab.model.dbn import DBN

    metadata = doc.get("metadata") or {}
    if not isinstance(metadata, dict):
        raise ModelError(f"'metadata' must be an object, got {type(metadata).__name__}")
    learned = doc.get("learned") or {}
    if not isinstance(learned, dict):
        raise ModelError(f"'learned' must be an object, got {type(learned).__name__}")
    model = DBN(variables, parents, doc["initial_parents"], transition, initial, metadata)
    for label, table in (("confidence", confidence), ("initial_confidence", initial_confidence)):
        if table is None:
            continue
        for n, arr in table.items():
            want = model.transition[n].shape if label == "confidence" else model.initial[n].shape
            if arr.shape != want:
                raise ModelError(f"{label} counts of {n!r} have shape {arr.shape}, expected {want}")
            if not np.all(np.isfinite(arr)) or np.any(arr < 0):
                raise ModelError(f"{label} counts of {n!r} hold negative or non-finite values")
    model.confidence_counts_ = confidence
    model.initial_confidence_counts_ = initial_confidence
    model.log_likelihood_history_ = [float(x) for x in learned.get("log_likelihood_history_", [])]
    n_iter = learned.get("n_iter_", 0)
    if isinstance(n_iter, bool) or not isinstance(n_iter, int) or n_iter < 0:
        raise ModelError(f"'learned.n_iter_' must be a whole number >= 0, got {n_iter!r}")
    model.n_iter_ = n_iter
    conv = learned.get("converged_")
    model.converged_ = None if conv is None else bool(conv)
    return model
