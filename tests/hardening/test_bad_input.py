"""Bad input at the command line: one clear error line, exit code 2, no traceback, nothing written.

Every case damages a copy of the session's small inputs (or passes a bad parameter), runs
``dbnlab.cli.main`` in this process and checks that

- the exit code is 2 and stderr holds exactly one ``dbnlab <command>: error: ...`` line that
  names the culprit (file, column, value or parameter), and no ``Traceback``;
- the ``--out`` target does not exist afterwards (or, when it existed, is byte for byte as before).

The Python-level checks behind these errors are tested by each part's own tests
(``tests/core``, ``tests/features``, ``tests/navigation``, ...); this file checks the whole path a
user takes.
"""

from __future__ import annotations

import hashlib
import io
import json
import zipfile
from collections.abc import Callable
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from .cliutil import TINY_MAP, copy_tree, error_line, run_cli, write_map

OBS = "max_v"  # an observed control variable: a parent of the hidden state in every structure


# ------------------------------------------------------------------------------------ helpers
def _edit_raw(base, tmp_path, edit: Callable[[pd.DataFrame], pd.DataFrame], run: str = "tiny-000") -> Path:
    raw = copy_tree(base["raw"], tmp_path / "raw")
    f = raw / "raw" / f"{run}.parquet"
    edit(pd.read_parquet(f)).to_parquet(f)
    return raw


def _edit_runs_csv(base, tmp_path, edit: Callable[[pd.DataFrame], pd.DataFrame]) -> Path:
    raw = copy_tree(base["raw"], tmp_path / "raw")
    f = raw / "runs.csv"
    edit(pd.read_csv(f)).to_csv(f, index=False)
    return raw


def _edit_data(base, tmp_path, edit: Callable[[pd.DataFrame], pd.DataFrame]) -> Path:
    data = copy_tree(base["data"], tmp_path / "data")
    f = data / "navigation.parquet"
    edit(pd.read_parquet(f)).to_parquet(f)
    return data


def _as_object(df: pd.DataFrame, col: str) -> pd.DataFrame:
    df[col] = df[col].astype(object)
    return df


def _set(df: pd.DataFrame, col: str, row: int, value) -> pd.DataFrame:
    df = _as_object(df, col)
    df.loc[row, col] = value
    return df


def _one_row_run(df: pd.DataFrame) -> pd.DataFrame:
    first = df["run"].astype(str).iloc[0]
    keep = (df["run"].astype(str) != first).to_numpy().copy()
    keep[0] = True
    return df[keep].reset_index(drop=True)


def _rezip(src: Path, dst: Path, *, doc=None, arrays=None) -> Path:
    """Copy the model file ``src`` to ``dst`` editing ``model.json`` (``doc(dict) -> dict``) or
    the arrays (``arrays(name, ndarray) -> ndarray | None``)."""
    with zipfile.ZipFile(src) as zi, zipfile.ZipFile(dst, "w") as zo:
        for item in zi.infolist():
            data = zi.read(item.filename)
            if item.filename == "model.json" and doc is not None:
                data = json.dumps(doc(json.loads(data))).encode()
            elif item.filename.endswith(".npy") and arrays is not None:
                arr = arrays(item.filename, np.load(io.BytesIO(data), allow_pickle=False))
                if arr is not None:
                    buf = io.BytesIO()
                    np.save(buf, arr, allow_pickle=arr.dtype == object)
                    data = buf.getvalue()
            zo.writestr(item.filename, data)
    return dst


def _variable_index(doc: dict, name: str) -> int:
    return [v["name"] for v in doc["variables"]].index(name)


def _model_doc(base) -> dict:
    with zipfile.ZipFile(base["model"]) as z:
        return json.loads(z.read("model.json"))


def _scaled_root_cpd(base, tmp_path):
    j = _variable_index(_model_doc(base), OBS)
    return _rezip(base["model"], tmp_path / "edited.dbn",
                  arrays=lambda f, a: a * 1.5 if f == f"arrays/transition/{j}.npy" else None)


def _object_array(base, tmp_path):
    j = _variable_index(_model_doc(base), OBS)
    obj = np.array([{"exec": "anything"}], dtype=object)
    return _rezip(base["model"], tmp_path / "object.dbn",
                  arrays=lambda f, a: obj if f == f"arrays/transition/{j}.npy" else None)


def _edit_doc(base, tmp_path, edit):
    def doc(d):
        edit(d)
        return d
    return _rezip(base["model"], tmp_path / "edited.dbn", doc=doc)


def _cycle(d):  # hidden_state -> v at lag 0 already; v -> hidden_state at lag 0 closes a cycle
    d["parents"]["hidden_state"].append(["v", 0])


def _unknown_parent(d):
    d["parents"]["v"].append(["battery", 1])


def _cardinality(d):  # one more state for v than its CPD tensors have
    d["variables"][_variable_index(d, "v")]["states"].append("extra")


def _no_discretisers(d):
    d["metadata"].pop("discretisers")


def _not_ours(tmp_path):
    p = tmp_path / "archive.dbn"
    with zipfile.ZipFile(p, "w") as z:
        z.writestr("readme.txt", "hello")
    return p


def _npz(tmp_path):
    p = tmp_path / "arrays.dbn"
    with p.open("wb") as fh:
        np.savez(fh, a=np.arange(3))
    return p


def _truncated(base, tmp_path):
    raw = base["model"].read_bytes()
    p = tmp_path / "truncated.dbn"
    p.write_bytes(raw[: len(raw) // 2])
    return p


def _text(tmp_path, name, text):
    p = tmp_path / name
    p.write_text(text)
    return p


def _edit_discretisers(base, tmp_path, edit) -> Path:
    data = copy_tree(base["data"], tmp_path / "data")
    f = data / "discretisers.json"
    doc = json.loads(f.read_text())
    edit(doc)
    f.write_text(json.dumps(doc))
    return data


def _discretiser(doc: dict, name: str) -> dict:
    return next(d for d in doc["variables"] if d["name"] == name)


def _one_log(base, tmp_path, **columns) -> Path:
    """One raw-log file of the session's runs, with ``columns`` overwritten."""
    log = pd.read_parquet(base["raw"] / "raw" / "tiny-000.parquet").assign(**columns)
    p = tmp_path / "logs" / "one.parquet"
    p.parent.mkdir(parents=True, exist_ok=True)
    log.to_parquet(p)
    return p


def _explain(logs_fn, extra=()):
    return lambda base, tmp, out: ["explain", "--model", base["model"], "--logs", logs_fn(base, tmp),
                                   "--out", out, *extra]


# ------------------------------------------------------------------------------------ cases
# kind -> (function(base, tmp_path, out) -> argv, words the error line must contain)
def _dataset(edit_raw):
    return lambda base, tmp, out: ["dataset", "--raw", edit_raw(base, tmp), "--out", out]


def _learn(edit_data):
    return lambda base, tmp, out: ["learn", "--data", edit_data(base, tmp), "--out", out / "m.dbn",
                                   "--max-iter", "1"]


def _simulate(doc, extra=()):
    return lambda base, tmp, out: ["simulate", "--maps", write_map(tmp / "maps", doc).parent,
                                   "--out", out, "--n-jobs", "1", *extra]


def _behaviors(model_fn):
    return lambda base, tmp, out: ["behaviors", "--model", model_fn(base, tmp), "--maps", base["maps"],
                                   "--behaviors", "random,efficient", "--n-jobs", "1", "--out", out]


def _map(**over):
    doc = json.loads(json.dumps(TINY_MAP))
    doc.update(over)
    return doc


CASES = {
    # raw logs (dbnlab dataset)
    "raw: missing column": (
        _dataset(lambda b, t: _edit_raw(b, t, lambda df: df.drop(columns=["v"]))),
        ["tiny-000.parquet", "missing column(s) ['v']"]),
    "raw: wrong dtype": (
        _dataset(lambda b, t: _edit_raw(b, t, lambda df: df.assign(v=df["v"].astype(str)))),
        ["tiny-000.parquet", "column 'v' must be numeric"]),
    "raw: unknown categorical value": (
        _dataset(lambda b, t: _edit_raw(b, t, lambda df: _set(df, "status", 2, "flying"))),
        ["tiny-000.parquet", "'status'", "'flying'", "row 2"]),
    "raw: NaN in the time column": (
        _dataset(lambda b, t: _edit_raw(b, t, lambda df: df.assign(t=df["t"].where(df.index != 4)))),
        ["tiny-000.parquet", "'t'", "row 4"]),
    "raw: a column without one finite value in a run": (
        _dataset(lambda b, t: _edit_raw(b, t, lambda df: df.assign(v=np.nan))),
        ["tiny-000.parquet", "'v'", "no finite value"]),
    "raw: empty run": (
        _dataset(lambda b, t: _edit_raw(b, t, lambda df: df.iloc[:0])),
        ["tiny-000.parquet", "empty raw log"]),
    "raw: not a parquet file": (
        _dataset(lambda b, t: _write_into(copy_tree(b["raw"], t / "raw"), "raw/tiny-000.parquet", "hello")),
        ["tiny-000.parquet", "not a readable parquet file"]),
    "raw: a listed run has no log": (
        _dataset(lambda b, t: _unlink(copy_tree(b["raw"], t / "raw"), "raw/tiny-001.parquet")),
        ["tiny-001.parquet", "no such raw log"]),
    "raw: duplicated run in runs.csv": (
        _dataset(lambda b, t: _edit_runs_csv(b, t, lambda r: pd.concat([r, r.iloc[:1]]))),
        ["runs.csv", "'tiny-000' listed again"]),
    "raw: runs.csv missing a column": (
        _dataset(lambda b, t: _edit_runs_csv(b, t, lambda r: r.drop(columns=["status"]))),
        ["runs.csv", "missing column(s) ['status']"]),
    "raw: runs.csv not a table": (
        _dataset(lambda b, t: _write_into(copy_tree(b["raw"], t / "raw"), "runs.csv", "")),
        ["runs.csv", "not a readable runs table"]),
    "raw: a log holding another run": (
        _dataset(lambda b, t: _edit_raw(b, t, lambda df: df.assign(run_id="other"))),
        ["tiny-000.parquet", "'run_id' holds ['other']", "expected 'tiny-000'"]),
    "raw: a log holding another run (explain)": (
        _explain(lambda b, t: _edit_raw(b, t, lambda df: df.assign(run_id="other"))),
        ["tiny-000.parquet", "'run_id' holds ['other']", "expected 'tiny-000'"]),
    "raw: runs.csv without fail_cause": (
        _dataset(lambda b, t: _edit_runs_csv(b, t, lambda r: r.drop(columns=["fail_cause"]))),
        ["runs.csv", "missing column(s) ['fail_cause']"]),
    "raw: a run_id in runs.csv that is a path": (
        _dataset(lambda b, t: _edit_runs_csv(b, t, lambda r: _set(r, "run_id", 0, "../escaped"))),
        ["runs.csv", "'../escaped'", "slashes"]),
    "raw: negative parameter in force": (
        _dataset(lambda b, t: _edit_raw(b, t, lambda df: _set(df, "max_v", 3, -5.0).astype({"max_v": float}))),
        ["tiny-000.parquet", "'max_v'", "negative value -5", "row 3"]),
    "raw: a parameter off its levels": (
        _dataset(lambda b, t: _edit_raw(b, t, lambda df: _set(df, "max_v", 3, 1e9).astype({"max_v": float}))),
        ["tiny-000.parquet", "'max_v'", "1e+09 at row 3 is not one of its levels"]),
    "raw: folder absent": (
        lambda b, t, out: ["dataset", "--raw", t / "nowhere", "--out", out],
        ["nowhere", "no such folder"]),
    # discrete data frames and files (dbnlab learn)
    "data: missing column": (
        _learn(lambda b, t: _edit_data(b, t, lambda df: df.drop(columns=["max_w"]))),
        ["navigation.parquet", "'max_w'"]),
    "data: unknown state": (
        _learn(lambda b, t: _edit_data(b, t, lambda df: _set(df, OBS, 5, "bogus"))),
        ["navigation.parquet", f"'{OBS}'", "'bogus'", "row 5"]),
    "data: NaN run label": (
        _learn(lambda b, t: _edit_data(b, t, lambda df: _set(df, "run", 5, None))),
        ["'run'", "missing at row 5"]),
    "data: state index out of range": (
        _learn(lambda b, t: _edit_data(b, t, lambda df: df.assign(**{OBS: 7}))),
        [f"'{OBS}'", "state index 7", "outside 0.."]),
    "data: wrong dtype (float)": (
        _learn(lambda b, t: _edit_data(b, t, lambda df: df.assign(**{OBS: 0.5}))),
        [f"'{OBS}'", "non-integer numeric value 0.5"]),
    "data: wrong dtype (bool)": (
        _learn(lambda b, t: _edit_data(b, t, lambda df: df.assign(**{OBS: True}))),
        [f"'{OBS}'", "boolean dtype"]),
    "data: no run column": (
        _learn(lambda b, t: _edit_data(b, t, lambda df: df.drop(columns=["run"]))),
        ["navigation.parquet", "'run'"]),
    "data: empty": (
        _learn(lambda b, t: _edit_data(b, t, lambda df: df.iloc[:0])),
        ["navigation.parquet", "no rows"]),
    "data: one-row run": (
        _learn(lambda b, t: _edit_data(b, t, _one_row_run)),
        ["run 'tiny-000'", "1 row"]),
    "data: duplicated run (rows in separate blocks)": (
        _learn(lambda b, t: _edit_data(b, t, lambda df: pd.concat([df, df], ignore_index=True))),
        ["run 'tiny-000'", "separate blocks"]),
    "data: not a parquet file": (
        _learn(lambda b, t: _write_into(copy_tree(b["data"], t / "data"), "navigation.parquet", "xx")),
        ["navigation.parquet", "not a readable parquet file"]),
    "data: discretisers not JSON": (
        _learn(lambda b, t: _write_into(copy_tree(b["data"], t / "data"), "discretisers.json", "{oops")),
        ["discretisers.json", "not valid JSON"]),
    "data: discretisers nested too deeply to read": (
        _learn(lambda b, t: _write_into(copy_tree(b["data"], t / "data"), "discretisers.json",
                                        "[" * 200_000 + "]" * 200_000)),
        ["discretisers.json", "not valid JSON", "nested too deeply"]),
    "data: discretisers of another format": (
        _learn(lambda b, t: _write_into(copy_tree(b["data"], t / "data"), "discretisers.json", "{}")),
        ["discretisers.json", "expected format 'dbnlab-discretisers/1'"]),
    "data: discretisers with a NaN boundary": (
        _learn(lambda b, t: _edit_discretisers(b, t, lambda d: _discretiser(d, "v")["boundaries"].__setitem__(0, None))),
        ["discretisers.json", "'v'"]),
    "data: discretisers with an absurd window": (
        _learn(lambda b, t: _edit_discretisers(b, t, lambda d: d.update(window=10**9))),
        ["discretisers.json", "window", "1000000000"]),
    "data: discretisers with a fractional window": (
        _learn(lambda b, t: _edit_discretisers(b, t, lambda d: d.update(window=2.5))),
        ["discretisers.json", "window", "2.5"]),
    "data: discretisers without one of the dataset's variables": (
        _learn(lambda b, t: _edit_discretisers(
            b, t, lambda d: d["variables"].remove(_discretiser(d, "v")))),
        ["discretisers.json", "no discretiser for the dataset's column(s) ['v']"]),
    "data: discretisers of an unknown variable": (
        _learn(lambda b, t: _edit_discretisers(
            b, t, lambda d: d["variables"].append({**_discretiser(d, "v"), "name": "bogus"}))),
        ["discretisers.json", "unknown variable(s) ['bogus']"]),
    "data: discretisers listing a variable twice": (
        _learn(lambda b, t: _edit_discretisers(b, t, lambda d: d["variables"].append(_discretiser(d, "v")))),
        ["discretisers.json", "['v'] listed more than once"]),
    "learn: --calibrate maps absent (refused before EM)": (
        lambda b, t, out: ["learn", "--data", b["data"], "--out", out / "m.dbn", "--calibrate", t / "nomaps"],
        ["nomaps", "no such map"]),
    # raw logs read by dbnlab explain
    "explain: a run_id that is a path": (
        _explain(lambda b, t: _one_log(b, t, run_id="../escaped")), ["one.parquet", "'run_id'", "slashes"]),
    "explain: --maps absent": (
        _explain(lambda b, t: b["raw"], extra=("--maps", "/nonexistent/maps")), ["--maps", "no such map"]),
    "explain: a simulate folder without runs.csv": (
        _explain(lambda b, t: _unlink(copy_tree(b["raw"], t / "raw"), "runs.csv")), ["without its runs.csv"]),
    # maps (dbnlab simulate)
    "map: not JSON": (_simulate("{oops"), ["m.json", "not valid JSON"]),
    "map: JSON nested too deeply to read": (
        _simulate("[" * 200_000 + "]" * 200_000), ["m.json", "not valid JSON", "nested too deeply"]),
    "map: an integer too long to read": (
        _simulate('{"format": "dbnlab-map/1", "time_limit_s": ' + "9" * 5000 + "}"),
        ["m.json", "not valid JSON", "4300 digits"]),
    "map: unknown format": (_simulate(_map(format="dbnlab-map/9")), ["m.json", "unknown format 'dbnlab-map/9'"]),
    "map: missing key": (_simulate({k: v for k, v in TINY_MAP.items() if k != "goal"}), ["m.json", "missing key 'goal'"]),
    "map: NaN": (_simulate(_map(start=[float("nan"), 1.5, 0.0])), ["m.json", "start[0] is nan"]),
    "map: negative radius": (_simulate(_map(obstacles=[{"circle": [3, 1, -0.2]}])), ["m.json", "radius -0.2"]),
    "map: start inside an obstacle": (_simulate(_map(start=[3.5, 2.2, 0.0])), ["m.json", "start [3.5, 2.2] inside"]),
    "map: goal outside the bounds": (_simulate(_map(goal=[9.5, 1.5])), ["m.json", "goal [9.5, 1.5] outside the bounds"]),
    "map: unreachable goal": (_simulate(_map(walls=TINY_MAP["walls"] + [[4, 0, 4, 3]])), ["m.json", "unreachable"]),
    "map: goal walled into a pocket": (
        _simulate(_map(walls=TINY_MAP["walls"] + [[5.7, 1.2, 6.3, 1.2], [6.3, 1.2, 6.3, 1.8], [6.3, 1.8, 5.7, 1.8],
                                                  [5.7, 1.8, 5.7, 1.2]])),
        ["m.json", "goal [6.0, 1.5] unreachable", "beyond the goal tolerance"]),
    "map: a person on the robot at the start": (
        _simulate(_map(people=[{"waypoints": [[1.2, 1.5], [7, 1.5]]}])), ["m.json", "people[0] starts at [1.2, 1.5]"]),
    "map: a wall 10^9 m long": (
        _simulate(_map(walls=TINY_MAP["walls"] + [[-1e9, 2.8, 1e9, 2.8]])), ["m.json", "walls[4] reaches", "outside the bounds"]),
    "map: 10^5 walls": (_simulate(_map(walls=[[0, 0, 1, 0]] * 100_000)), ["m.json", "walls has 100000 entries"]),
    "map: a number too large for a float": (_simulate(_map(time_limit_s=10**400)), ["m.json", "time_limit_s", "too large"]),
    "map: a name too long for a file": (_simulate(_map(name="a" * 300)), ["m.json", "300 characters"]),
    "map: a name with a space": (_simulate(_map(name="my map")), ["m.json", "'my map'", "whitespace"]),
    "param: --prefix with a space (maps)": (
        lambda b, t, out: ["maps", "--n", "1", "--prefix", "has space", "--out", out], ["--prefix", "whitespace"]),
    "map: folder absent": (
        lambda b, t, out: ["simulate", "--maps", t / "nomaps", "--out", out], ["nomaps", "no such map"]),
    "map: folder without maps": (
        lambda b, t, out: ["simulate", "--maps", _mkdir(t / "empty"), "--out", out], ["empty", "no *.json map"]),
    # saved models (dbnlab behaviors)
    "model: file absent": (_behaviors(lambda b, t: t / "none.dbn"), ["none.dbn", "no such model file"]),
    "model: truncated": (_behaviors(_truncated), ["truncated.dbn", "truncated or corrupted"]),
    "model: not a zip (text)": (_behaviors(lambda b, t: _text(t, "text.dbn", "hello")), ["text.dbn", "truncated or corrupted"]),
    "model: a zip that is not ours": (_behaviors(lambda b, t: _not_ours(t)), ["archive.dbn", "not a dbnlab model"]),
    "model: an npz that is not ours": (_behaviors(lambda b, t: _npz(t)), ["arrays.dbn", "not a dbnlab model"]),
    "model: wrong version": (
        _behaviors(lambda b, t: _edit_doc(b, t, lambda d: d.update(version=7))), ["edited.dbn", "version 7"]),
    "model: edited CPD no longer sums to one": (
        _behaviors(_scaled_root_cpd), ["edited.dbn", f"'{OBS}'", "does not sum to one"]),
    "model: object array inside (pickle)": (_behaviors(_object_array), ["object.dbn", "allow_pickle=False"]),
    "model: no discretisers": (
        _behaviors(lambda b, t: _edit_doc(b, t, _no_discretisers)), ["edited.dbn", "discretisers"]),
    "model: unusable discretisers": (
        _behaviors(lambda b, t: _edit_doc(b, t, lambda d: d["metadata"].update(discretisers="nonsense"))),
        ["edited.dbn", "discretisers", "not JSON"]),
    "model: 'learned' not an object": (
        _behaviors(lambda b, t: _edit_doc(b, t, lambda d: d.update(learned=[1]))), ["edited.dbn", "'learned'"]),
    "model: 'learned' with a non-number": (
        _behaviors(lambda b, t: _edit_doc(b, t, lambda d: d["learned"].update(n_iter_="abc"))),
        ["edited.dbn", "'learned.n_iter_' must be a whole number >= 0, got 'abc'"]),
    "model: 'learned' with a fractional iteration count": (
        _behaviors(lambda b, t: _edit_doc(b, t, lambda d: d["learned"].update(n_iter_=2.7))),
        ["edited.dbn", "'learned.n_iter_' must be a whole number >= 0, got 2.7"]),
    "model: a hidden variable flagged observed": (
        _behaviors(lambda b, t: _edit_doc(b, t, _observed_flag("hidden_state"))),
        ["edited.dbn", "no discretiser for the model's variable(s) ['hidden_state']"]),
    "model: arrays null": (
        _behaviors(lambda b, t: _edit_doc(b, t, lambda d: d.update(arrays=None))), ["edited.dbn", "malformed model file"]),
    "model: no initial_parents": (
        _behaviors(lambda b, t: _edit_doc(b, t, lambda d: d.pop("initial_parents"))),
        ["edited.dbn", "malformed model file", "initial_parents"]),
    "model: metadata not an object": (
        _behaviors(lambda b, t: _edit_doc(b, t, lambda d: d.update(metadata=[1]))), ["edited.dbn", "'metadata'"]),
    "model: states that are not its discretisers'": (
        _behaviors(lambda b, t: _edit_doc(b, t, _rename_states("max_v"))),
        ["edited.dbn", "discretiser of 'max_v' gives the states", "the model has ['a', 'b'"]),
    "model: a folder": (_behaviors(lambda b, t: _mkdir(t / "folder.dbn")), ["folder.dbn", "is a folder"]),
    "model: discretisers without variables (explain)": (
        lambda b, t, out: ["explain", "--model", _edit_doc(b, t, lambda d: d["metadata"]["discretisers"].pop("variables")),
                           "--logs", b["raw"], "--out", out], ["edited.dbn", "discretisers", "'variables'"]),
    "model: bad map given to behaviors": (
        lambda b, t, out: ["behaviors", "--model", b["model"], "--maps", write_map(t / "maps", "{").parent,
                           "--out", out], ["m.json", "not valid JSON"]),
    # structures inside a model file
    "structure: cycle": (_behaviors(lambda b, t: _edit_doc(b, t, _cycle)), ["edited.dbn", "cycle"]),
    "structure: unknown parent": (
        _behaviors(lambda b, t: _edit_doc(b, t, _unknown_parent)), ["edited.dbn", "'battery'"]),
    "structure: cardinality mismatch": (
        _behaviors(lambda b, t: _edit_doc(b, t, _cardinality)), ["edited.dbn", "'v'", "shape"]),
    # parameters
    "param: negative runs": (
        lambda b, t, out: ["simulate", "--maps", b["maps"], "--runs", "-1", "--out", out], ["--runs", "-1"]),
    "param: zero runs (behaviors)": (
        lambda b, t, out: ["behaviors", "--model", b["model"], "--maps", b["maps"], "--runs", "0", "--out", out],
        ["--runs", "0"]),
    "param: negative seed": (
        lambda b, t, out: ["simulate", "--maps", b["maps"], "--seed", "-3", "--out", out], ["--seed", "-3"]),
    "param: --n-jobs 0": (
        lambda b, t, out: ["behaviors", "--model", b["model"], "--maps", b["maps"], "--n-jobs", "0", "--out", out],
        ["--n-jobs", "0"]),
    "param: unknown schedule": (
        lambda b, t, out: ["simulate", "--maps", b["maps"], "--schedule", "fastest", "--out", out],
        ["--schedule", "'fastest'"]),
    "param: static schedule with 2 values": (
        lambda b, t, out: ["simulate", "--maps", b["maps"], "--schedule", "static:1,2", "--out", out],
        ["static", "expected 5 values"]),
    "param: static schedule value outside the levels": (
        lambda b, t, out: ["simulate", "--maps", b["maps"], "--schedule", "static:9,0.35,0.55,0.9,1", "--out", out],
        ["size_growing=9", "outside its levels"]),
    "param: static schedule not numbers": (
        lambda b, t, out: ["simulate", "--maps", b["maps"], "--schedule", "static:a,b,c,d,e", "--out", out],
        ["'a,b,c,d,e'", "must be numbers"]),
    "param: unknown behaviour": (
        lambda b, t, out: ["behaviors", "--model", b["model"], "--maps", b["maps"], "--behaviors", "sneaky",
                           "--out", out], ["'sneaky'"]),
    "param: unknown profile": (
        lambda b, t, out: ["report", "--profile", "fast", "--out", out], ["unknown profile 'fast'"]),
    "param: notebook folder absent": (
        lambda b, t, out: ["report", "--profile", "smoke", "--notebooks", t / "nonb", "--out", out],
        ["nonb", "does not exist"]),
    "param: notebook folder without notebooks": (
        lambda b, t, out: ["report", "--profile", "smoke", "--notebooks", _mkdir(t / "nonb"), "--out", out],
        ["no notebooks", "nonb"]),
    "param: no behaviour named": (
        lambda b, t, out: ["behaviors", "--model", b["model"], "--maps", b["maps"], "--behaviors", ",",
                           "--out", out], ["no behaviour named"]),
    "param: unknown structure variant": (
        lambda b, t, out: ["learn", "--data", b["data"], "--variant", "nope", "--out", out / "m.dbn"],
        ["variant 'nope'"]),
    "param: unknown EM method": (
        lambda b, t, out: ["learn", "--data", b["data"], "--method", "magic", "--out", out / "m.dbn"],
        ["--method", "'magic'"]),
    "param: --out is a file (simulate)": (
        lambda b, t, out: ["simulate", "--maps", b["maps"], "--out", _text(t, "out.txt", "") / "sub"],
        ["out.txt is a file, not a folder"]),
    "param: --out is a file (dataset)": (
        lambda b, t, out: ["dataset", "--raw", b["raw"], "--out", _text(t, "out.txt", "")],
        ["out.txt", "is a file"]),
    "param: --out is a folder (learn)": (
        lambda b, t, out: ["learn", "--data", b["data"], "--out", _mkdir(t / "models")],
        ["models", "is a folder"]),
    "param: --out under a file (behaviors)": (
        lambda b, t, out: ["behaviors", "--model", b["model"], "--maps", b["maps"], "--behaviors", "random",
                           "--out", _text(t, "out.txt", "") / "b"], ["out.txt is a file"]),
    "param: zero EM iterations": (
        lambda b, t, out: ["learn", "--data", b["data"], "--max-iter", "0", "--out", out / "m.dbn"],
        ["--max-iter", "0"]),
}


def _rename_states(name: str):
    """A ``model.json`` edit: the states of ``name`` renamed a, b, c, ... (the CPDs still fit)."""

    def edit(doc):
        var = next(v for v in doc["variables"] if v["name"] == name)
        var["states"] = [chr(ord("a") + i) for i in range(len(var["states"]))]

    return edit


def _observed_flag(name: str):
    """A ``model.json`` edit: the hidden variable ``name`` flagged as observed."""

    def edit(doc):
        next(v for v in doc["variables"] if v["name"] == name)["hidden"] = False

    return edit


def _write_into(root: Path, rel: str, text: str) -> Path:
    (root / rel).write_text(text)
    return root


def _unlink(root: Path, rel: str) -> Path:
    (root / rel).unlink()
    return root


def _mkdir(p: Path) -> Path:
    p.mkdir(parents=True, exist_ok=True)
    return p


@pytest.mark.parametrize("kind", list(CASES))
def test_bad_input_is_refused_in_one_line_with_exit_2(kind, base, tmp_path):
    build, words = CASES[kind]
    out = tmp_path / "out"
    argv = build(base, tmp_path, out)
    code, _, err = run_cli(argv)
    assert code == 2, f"{kind}: exit {code}\n{err}"
    assert "Traceback" not in err
    line = error_line(err)
    for w in words:
        assert w in line, f"{kind}: {w!r} not in {line!r}"
    assert not out.exists(), f"{kind}: {out} was (partly) written: {sorted(out.rglob('*'))}"


# ------------------------------------------------------------------------------------ more
def _digest(folder: Path) -> dict[str, str]:
    return {str(p.relative_to(folder)): hashlib.sha256(p.read_bytes()).hexdigest()
            for p in sorted(folder.rglob("*")) if p.is_file()}


def test_a_bad_map_leaves_an_existing_out_folder_unchanged(base, tmp_path):
    out = copy_tree(base["raw"], tmp_path / "out")
    before = _digest(out)
    maps = tmp_path / "maps"
    write_map(maps, TINY_MAP, "a.json")
    write_map(maps, _map(name="b", obstacles=[{"circle": [3, 1, float("inf")]}]), "b.json")
    code, _, err = run_cli(["simulate", "--maps", maps, "--out", out, "--n-jobs", "1"])
    assert code == 2 and "b.json" in error_line(err)
    assert _digest(out) == before


def test_bad_data_leaves_an_existing_model_unchanged(base, tmp_path):
    model = tmp_path / "navigation.dbn"
    model.write_bytes(base["model"].read_bytes())
    data = _edit_data(base, tmp_path, lambda df: _set(df, OBS, 3, "bogus"))
    code, _, err = run_cli(["learn", "--data", data, "--out", model, "--max-iter", "1"])
    assert code == 2 and "'bogus'" in error_line(err)
    assert model.read_bytes() == base["model"].read_bytes()
    assert [p.name for p in tmp_path.iterdir() if p.name.startswith(".")] == []  # no temp file left


def test_debug_shows_the_traceback_instead(base, tmp_path):
    from dbnlab import cli
    from dbnlab.errors import MapError

    maps = write_map(tmp_path / "maps", "{oops").parent
    with pytest.raises(MapError, match="m.json"):
        cli.main(["--debug", "simulate", "--maps", str(maps), "--out", str(tmp_path / "out")])
    assert not (tmp_path / "out").exists()


def test_nan_burst_and_short_runs_are_tolerated_as_documented(base, tmp_path):
    """A NaN burst in a measured column is kept as missing features (never filled in); a run
    shorter than the feature window is kept; a one-row run is left out and listed in the card."""
    raw = copy_tree(base["raw"], tmp_path / "raw")
    f0, f1 = raw / "raw" / "tiny-000.parquet", raw / "raw" / "tiny-001.parquet"
    df = pd.read_parquet(f0)
    df.loc[3:12, "v"] = np.nan
    df.to_parquet(f0)
    pd.read_parquet(f1).iloc[:1].to_parquet(f1)
    code, out, err = run_cli(["dataset", "--raw", raw, "--out", tmp_path / "data"])
    assert code == 0, err
    assert "1 run(s) too short to learn from left out" in out  # said, not only in the card
    data = pd.read_parquet(tmp_path / "data" / "navigation.parquet")
    assert set(data["run"].astype(str)) == {"tiny-000"}
    assert data["v"].isna().any()
    card = json.loads((tmp_path / "data" / "datacard.json").read_text())
    assert "tiny-001" in json.dumps(card)


def test_missing_values_in_the_data_are_marginalised_by_learn(base, tmp_path):
    """NA in an observed column is not an error: exact EM marginalises it (also where a present
    value depends on it)."""
    data = _edit_data(base, tmp_path, lambda df: _set(_set(df, OBS, 5, np.nan), "v", 9, None))
    code, _, err = run_cli(["learn", "--data", data, "--out", tmp_path / "m.dbn", "--max-iter", "1"])
    assert code == 0, err
    assert (tmp_path / "m.dbn").is_file()


def _notebook_calls(base, tmp_path):
    from dbnlab.decision.behaviors import parse_behaviors, run_behaviors
    from dbnlab.navigation.schedules import schedule_factory
    from dbnlab.navigation.sim import simulate_many
    from dbnlab.report import run_report

    maps = str(base["maps"])
    return {
        "n_runs": lambda: simulate_many(maps, -1, "random", 0, out=tmp_path / "out"),
        "runs": lambda: run_behaviors(maps, runs=0, seed=0, behaviors="random", out=tmp_path / "out"),
        "fastest": lambda: schedule_factory("fastest"),
        "sneaky": lambda: parse_behaviors("sneaky"),
        "profile 'fast'": lambda: run_report("fast", out_dir=tmp_path / "out"),
        "99-nope": lambda: run_report("smoke", only=["99-nope"], out_dir=tmp_path / "out"),
    }


@pytest.mark.parametrize("culprit", ["n_runs", "runs", "fastest", "sneaky", "profile 'fast'", "99-nope"])
def test_notebook_parameters_out_of_domain_are_refused_by_name(culprit, base, tmp_path):
    """What the notebooks call with their parameters: a ParameterError naming the parameter or
    value, raised before anything is written."""
    from dbnlab.errors import ParameterError

    with pytest.raises(ParameterError) as info:
        _notebook_calls(base, tmp_path)[culprit]()
    assert culprit in str(info.value) and "\n" not in str(info.value)
    assert not (tmp_path / "out").exists()
