"""Validation and encoding of data frames (dbnlab.model.data.encode)."""

import numpy as np
import pandas as pd
import pytest

from dbnlab import DBN, Variable
from dbnlab.errors import DataError, InputError
from dbnlab.model.data import encode


@pytest.fixture
def model():
    return DBN(
        [Variable("H", ("a", "b"), True), Variable("X", ("x", "y", "z")), Variable("U", ("0", "1"))],
        {"H": [("H", 1), "U"], "X": ["H", ("X", 1)]},
    )


@pytest.fixture
def frame():
    return pd.DataFrame(
        {"X": ["x", "y", None, "z", "x"], "U": [0, 1, np.nan, 1, 0], "run": ["r1", "r1", "r2", "r2", "r2"]}
    )


def test_encode_values_runs_and_missing(model, frame):
    enc = encode(model, frame)
    assert enc.values.dtype == np.int64
    assert enc.values.shape == (5, 3)
    np.testing.assert_array_equal(enc.values[:, 0], -1)  # hidden
    np.testing.assert_array_equal(enc.values[:, 1], [0, 1, -1, 2, 0])
    np.testing.assert_array_equal(enc.values[:, 2], [0, 1, -1, 1, 0])
    np.testing.assert_array_equal(enc.starts, [0, 2])
    np.testing.assert_array_equal(enc.lengths, [2, 3])
    assert list(enc.runs) == ["r1", "r2"]
    assert enc.index.equals(frame.index)
    np.testing.assert_array_equal(enc.time_in_run(), [0, 1, 0, 1, 2])


def test_no_run_column_is_one_run(model, frame):
    enc = encode(model, frame.drop(columns="run"))
    np.testing.assert_array_equal(enc.lengths, [5])


def test_string_categorical_and_integer_columns_agree(model, frame):
    a = encode(model, frame)
    b = encode(model, frame.assign(X=pd.Categorical(frame["X"]), U=frame["U"].astype("Int64")))
    c = encode(model, frame.assign(X=frame["X"].astype("string"), U=frame["U"].map(
        lambda v: None if pd.isna(v) else str(int(v)), na_action=None).astype(object)))
    np.testing.assert_array_equal(a.values, b.values)
    np.testing.assert_array_equal(a.values, c.values)


@pytest.mark.parametrize(
    "edit, words",
    [
        (lambda f: f.drop(columns="X"), ["missing", "'X'"]),
        (lambda f: f.assign(extra=1), ["extra", "'extra'"]),
        (lambda f: f.assign(X=["x", "w", "x", "x", "x"]), ["'X'", "'w'", "row 1"]),
        (lambda f: f.assign(U=[0, 1, 2, 1, 0]), ["'U'", "index 2"]),
        (lambda f: f.assign(U=[0.5, 1, 1, 1, 0]), ["'U'", "non-integer", "0.5"]),
        (lambda f: f.assign(U=[True] * 5), ["'U'", "boolean"]),
        (lambda f: f.assign(U=pd.to_datetime(["2020-01-01"] * 5)), ["'U'", "dtype"]),
        (lambda f: f.assign(H="a"), ["'H'", "hidden"]),
        (lambda f: f.iloc[:0], ["no rows"]),
        (lambda f: f.assign(run=["a", "b", "a", "b", "b"]), ["run 'a'", "contiguous"]),
        (lambda f: f.assign(run=["a", None, "b", "b", "b"]), ["'run'", "missing"]),
    ],
)
def test_bad_input_names_the_culprit(model, frame, edit, words):
    with pytest.raises(DataError) as info:
        encode(model, edit(frame))
    for w in words:
        assert w in str(info.value)
    assert isinstance(info.value, InputError)


def test_short_run_is_named(model, frame):
    with pytest.raises(DataError, match="run 'r1' has 2 row"):
        encode(model, frame, min_length=3)


def test_not_a_frame(model):
    with pytest.raises(DataError, match="DataFrame"):
        encode(model, {"X": ["x"]})


def test_hidden_column_as_evidence(model, frame):
    enc = encode(model, frame.assign(H=["a", None, "b", "b", None]), hidden_evidence=True)
    np.testing.assert_array_equal(enc.values[:, 0], [0, -1, 1, 1, -1])


def test_subset_keeps_runs(model, frame):
    enc = encode(model, frame).subset([1])
    np.testing.assert_array_equal(enc.starts, [0])
    np.testing.assert_array_equal(enc.lengths, [3])
    assert list(enc.index) == [2, 3, 4]


def test_add_counts_equals_a_full_bincount():
    from dbnlab.model.data import add_counts

    rng = np.random.default_rng(5)
    for size, m in ((10, 40), (100_000, 50)):  # dense, then a large table hit in few entries
        idx = rng.integers(0, size, m)
        w = rng.random(m)
        start = rng.random(size)
        weighted, unweighted = start.copy(), start.copy()
        add_counts(weighted, idx, w)
        add_counts(unweighted, idx)
        np.testing.assert_array_equal(weighted, start + np.bincount(idx, weights=w, minlength=size))
        np.testing.assert_array_equal(unweighted, start + np.bincount(idx, minlength=size))


@pytest.mark.parametrize("column", [
    pd.Series([0, -1, 1, 0, 1]),  # -1 is not a missing-value code in the data
    pd.Series([0, 1, 2, 0, 1]),  # U has two states
    pd.Series([0, 1, 2, 0, 1], dtype=object),
    pd.Series([0, -1, 1, 0, 1], dtype=object),
])
def test_an_integer_code_outside_the_states_is_refused(model, frame, column):
    with pytest.raises(DataError, match="'U' has state index"):
        encode(model, frame.assign(U=column))


def test_every_missing_marker_encodes_as_missing(model, frame):
    for na in (None, np.nan, pd.NA, float("nan")):
        enc = encode(model, frame.assign(X=pd.Series(["x", na, "y", na, "z"], dtype=object)))
        np.testing.assert_array_equal(enc.values[:, 1], [0, -1, 1, -1, 2])


def _runs_frame(lengths):
    rng = np.random.default_rng(sum(lengths))
    n = sum(lengths)
    return pd.DataFrame({"X": rng.choice(["x", "y", "z"], n), "U": rng.integers(0, 2, n),
                         "run": np.repeat([f"r{i}" for i in range(len(lengths))], lengths)})


def test_run_positions_previous_codes_and_subsets_follow_the_runs(model):
    from dbnlab.model.data import previous_codes

    frame = _runs_frame([3, 1, 5, 2])
    enc = encode(model, frame)
    x = enc.values[:, 1]
    run, t, prev = [], [], []  # plain loop over the rows
    for i, label in enumerate(frame["run"]):
        first = i == 0 or frame["run"][i - 1] != label
        run.append(0 if i == 0 else run[-1] + first)
        t.append(0 if first else t[-1] + 1)
        prev.append(-1 if first else x[i - 1])
    np.testing.assert_array_equal(enc.run_of_row(), run)
    np.testing.assert_array_equal(enc.time_in_run(), t)
    for _ in range(3):  # a fresh buffer each time: the first row must not be left uninitialised
        np.testing.assert_array_equal(previous_codes(x, enc.starts), prev)
        np.testing.assert_array_equal(previous_codes(enc.values, enc.starts)[:, 1], prev)
    sub = enc.subset([2, 0])
    assert list(sub.runs) == ["r2", "r0"]
    np.testing.assert_array_equal(sub.lengths, [5, 3])
    np.testing.assert_array_equal(sub.values, np.concatenate([enc.values[4:9], enc.values[0:3]]))


def test_an_encoded_that_does_not_fit_the_model_is_refused(model):
    import dataclasses

    enc = encode(model, _runs_frame([3, 2]))
    bad_value = enc.values.copy()
    bad_value[1, 1] = 3  # X has three states
    cases = {
        "state index 3 for 'X'": dataclasses.replace(enc, values=bad_value),
        "do not tile": dataclasses.replace(enc, starts=np.array([0, 2])),
        "has 0 row": dataclasses.replace(enc, starts=np.array([0, 3, 3]), lengths=np.array([3, 0, 2]),
                                          runs=np.array(["r0", "empty", "r1"], dtype=object)),
    }
    for match, bad in cases.items():
        with pytest.raises(DataError, match=match):
            encode(model, bad, min_length=0)
    assert encode(model, enc) is enc
