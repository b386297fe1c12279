"""Experiments reused as pipeline stages: what keys them, and where they live.

An experiment run through :func:`dbnlab.stages.reuse_or_build` writes its results (parquet,
JSON, npz, ``.dbn`` model files; never pickle) into a stage folder stamped with a key. The key
here is made of the experiment's own arguments: its parameters, a digest of every data frame
(:func:`frame_digest`) and model (:func:`model_digest`) it is given, and the package code its
results depend on (:func:`code_inputs`). The next call with the same key reads the results back
instead of computing them again; a call with anything different recomputes them.
"""

from __future__ import annotations

import hashlib
import json
import os
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from dbnlab.model.dbn import DBN

STAGES_DIR = Path("interim") / "stages"
"""Where the experiments' stage folders go, relative to the data folder."""

_CODE = ("model", "inference", "learning", "experiments", "parallel.py",
         "features/structure.py", "features/variables.py")


def stage_dir(data_dir: str | os.PathLike, name: str) -> Path:
    """``<data_dir>/interim/stages/<name>``."""
    return Path(data_dir) / STAGES_DIR / name


def code_inputs() -> list[Path]:
    """The parts of the package whose code the learning and cross-validation results depend
    on (a change there recomputes the stages)."""
    root = Path(__file__).resolve().parents[1]
    return [root / part for part in _CODE]


def frame_digest(df: pd.DataFrame) -> str:
    """SHA-256 of a data frame: its columns, dtypes, index and values."""
    h = hashlib.sha256()
    h.update(json.dumps([[str(c), str(t)] for c, t in df.dtypes.items()]).encode())
    h.update(pd.util.hash_pandas_object(df, index=True).to_numpy().tobytes())
    return h.hexdigest()


def model_digest(model: DBN) -> str:
    """SHA-256 of a model: variables, states, graph, metadata and CPD tensors."""
    h = hashlib.sha256()
    doc = {
        "variables": [[v.name, list(v.states), bool(v.hidden)] for v in model.variables],
        "parents": {n: [list(p) for p in model.parents[n]] for n in model.names},
        "initial_parents": {n: list(model.initial_parents[n]) for n in model.names},
        "metadata": model.metadata,
    }
    h.update(json.dumps(doc, sort_keys=True, default=str).encode())
    for table in (model.transition, model.initial):
        for n in model.names:
            h.update(np.ascontiguousarray(table[n], dtype=np.float64).tobytes())
    return h.hexdigest()


def jsonable(obj: Any) -> Any:
    """``obj`` with numpy scalars and arrays turned into Python values (for JSON files)."""
    if isinstance(obj, dict):
        return {str(k): jsonable(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [jsonable(v) for v in obj]
    if isinstance(obj, np.ndarray):
        return jsonable(obj.tolist())
    if isinstance(obj, np.generic):
        return obj.item()
    return obj
