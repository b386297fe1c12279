"""Model files: round trip, and clear errors for files that are not valid models."""

import json
import zipfile

import numpy as np
import pandas as pd
import pytest

from dbnlab import DBN
from dbnlab.errors import ModelError

from . import oracle


@pytest.fixture
def fitted():
    rng = np.random.default_rng(0)
    model = oracle.random_tiny_model(rng)
    model.metadata["discretisers"] = {"X1": [0.5, 1.5]}
    df = model.sample([20, 15], rng=rng)
    return model.fit(df, max_iter=3, rng=rng), df


def test_round_trip_keeps_everything(tmp_path, fitted):
    model, df = fitted
    path = tmp_path / "sub" / "m.dbn"
    model.save(path)
    back = DBN.load(path)
    assert back.same_structure(model)
    for n in model.names:
        np.testing.assert_array_equal(back.transition[n], model.transition[n])
        np.testing.assert_array_equal(back.initial[n], model.initial[n])
        np.testing.assert_array_equal(back.confidence_counts_[n], model.confidence_counts_[n])
        np.testing.assert_array_equal(back.initial_confidence_counts_[n],
                                      model.initial_confidence_counts_[n])
    assert back.metadata == model.metadata
    assert back.log_likelihood_history_ == model.log_likelihood_history_
    assert back.n_iter_ == model.n_iter_ and back.converged_ == model.converged_
    assert back.log_likelihood(df) == model.log_likelihood(df)
    assert not list(tmp_path.joinpath("sub").glob("*.tmp"))


def test_unfitted_model_round_trip(tmp_path):
    model = oracle.random_tiny_model(np.random.default_rng(1))
    model.save(tmp_path / "m.dbn")
    back = DBN.load(tmp_path / "m.dbn")
    assert back.confidence_counts_ is None and back.converged_ is None


def _rewrite(src, dst, edit):
    with zipfile.ZipFile(src) as zin, zipfile.ZipFile(dst, "w") as zout:
        for item in zin.namelist():
            data = zin.read(item)
            data = edit(item, data)
            if data is not None:
                zout.writestr(item, data)


def _edit_doc(change):
    """An ``edit`` for :func:`_rewrite` that passes ``model.json``'s document through ``change``
    (which edits it in place)."""

    def edit(item, data):
        if item == "model.json":
            doc = json.loads(data)
            change(doc)
            return json.dumps(doc)
        return data

    return edit


def test_truncated_file(tmp_path, fitted):
    model, _ = fitted
    model.save(tmp_path / "m.dbn")
    raw = (tmp_path / "m.dbn").read_bytes()
    (tmp_path / "t.dbn").write_bytes(raw[: len(raw) // 2])
    with pytest.raises(ModelError, match="t.dbn.*(truncated|corrupted)"):
        DBN.load(tmp_path / "t.dbn")


def test_not_ours(tmp_path):
    (tmp_path / "x.dbn").write_text("hello")
    with pytest.raises(ModelError, match="x.dbn"):
        DBN.load(tmp_path / "x.dbn")
    with zipfile.ZipFile(tmp_path / "y.dbn", "w") as zf:
        zf.writestr("other.txt", "x")
    with pytest.raises(ModelError, match="not a dbnlab model"):
        DBN.load(tmp_path / "y.dbn")
    with pytest.raises(ModelError, match="no such"):
        DBN.load(tmp_path / "missing.dbn")


def test_wrong_version(tmp_path, fitted):
    model, _ = fitted
    model.save(tmp_path / "m.dbn")
    _rewrite(tmp_path / "m.dbn", tmp_path / "v.dbn", _edit_doc(lambda doc: doc.update(version=99)))
    with pytest.raises(ModelError, match="version 99"):
        DBN.load(tmp_path / "v.dbn")


def test_edited_cpd_that_no_longer_sums_to_one(tmp_path, fitted):
    model, _ = fitted
    model.save(tmp_path / "m.dbn")
    j = model.index("X1")

    def edit(item, data):
        if item == f"arrays/transition/{j}.npy":
            import io

            arr = np.load(io.BytesIO(data))
            arr = arr * 1.5
            buf = io.BytesIO()
            np.save(buf, arr)
            return buf.getvalue()
        return data

    _rewrite(tmp_path / "m.dbn", tmp_path / "e.dbn", edit)
    with pytest.raises(ModelError, match="'X1'.*sum to one"):
        DBN.load(tmp_path / "e.dbn")


def test_object_array_is_refused(tmp_path, fitted):
    model, _ = fitted
    model.save(tmp_path / "m.dbn")

    def edit(item, data):
        if item == "arrays/initial/0.npy":
            import io

            buf = io.BytesIO()
            np.save(buf, np.array([{"a": 1}], dtype=object), allow_pickle=True)
            return buf.getvalue()
        return data

    _rewrite(tmp_path / "m.dbn", tmp_path / "p.dbn", edit)
    with pytest.raises(ModelError, match=r"p\.dbn: initial CPD of '.*' \(arrays/initial/0\.npy\): an object array, refused unread \(arrays are read with allow_pickle=False"):
        DBN.load(tmp_path / "p.dbn")


def test_metadata_must_be_json(tmp_path):
    model = oracle.random_tiny_model(np.random.default_rng(1))
    model.metadata["bad"] = pd.Timestamp("2020-01-01")
    with pytest.raises(ModelError, match="JSON"):
        model.save(tmp_path / "m.dbn")
    assert not list(tmp_path.iterdir())


def test_same_model_gives_same_bytes(tmp_path):
    """Saving is deterministic: the same model written twice (a second apart) is byte-identical."""
    import time

    import numpy as np

    from dbnlab import DBN, Variable

    model = DBN.random([Variable("a", ("x", "y")), Variable.with_cardinality("h", 2, hidden=True)],
                       {"h": [("h", 1), "a"]}, rng=np.random.default_rng(0))
    model.save(tmp_path / "one.dbn")
    time.sleep(2.1)  # zip timestamps have a 2 s resolution: the clock has moved on
    model.save(tmp_path / "two.dbn")
    assert (tmp_path / "one.dbn").read_bytes() == (tmp_path / "two.dbn").read_bytes()


def _edit_array(name, change):
    """An ``edit`` for :func:`_rewrite` that passes the array ``name`` through ``change``."""
    import io

    def edit(item, data):
        if item == name:
            buf = io.BytesIO()
            np.save(buf, change(np.load(io.BytesIO(data))))
            return buf.getvalue()
        return data

    return edit


@pytest.mark.parametrize("label", ["confidence", "initial_confidence"])
@pytest.mark.parametrize("change, match", [
    (lambda a: a - a.max() - 1.0, "negative or non-finite"),
    (lambda a: np.where(a == a.max(), np.nan, a), "negative or non-finite"),
    (lambda a: np.where(a == a.max(), np.inf, a), "negative or non-finite"),
    (lambda a: np.concatenate([a, a], axis=0), "shape"),  # same number of axes, one too long
])
def test_edited_confidence_counts_are_refused(tmp_path, fitted, label, change, match):
    model, _ = fitted
    model.save(tmp_path / "m.dbn")
    j = model.index("X1")
    _rewrite(tmp_path / "m.dbn", tmp_path / "c.dbn", _edit_array(f"arrays/{label}/{j}.npy", change))
    with pytest.raises(ModelError, match=f"{label} counts of 'X1'.*{match}"):
        DBN.load(tmp_path / "c.dbn")


@pytest.mark.parametrize("key", ["format", "version"])
def test_a_file_without_format_or_version_is_refused(tmp_path, fitted, key):
    model, _ = fitted
    model.save(tmp_path / "m.dbn")
    _rewrite(tmp_path / "m.dbn", tmp_path / "k.dbn", _edit_doc(lambda doc: doc.pop(key)))
    with pytest.raises(ModelError, match="not a dbnlab model" if key == "format" else "version None"):
        DBN.load(tmp_path / "k.dbn")


@pytest.mark.parametrize("label", ["transition", "initial", "confidence"])
def test_an_array_list_shorter_than_the_variables_is_refused(tmp_path, fitted, label):
    model, _ = fitted
    model.save(tmp_path / "m.dbn")
    _rewrite(tmp_path / "m.dbn", tmp_path / "s.dbn", _edit_doc(lambda doc: doc["arrays"][label].pop()))
    with pytest.raises(ModelError, match="malformed"):
        DBN.load(tmp_path / "s.dbn")


def _npy_header(shape, descr="<f8"):
    """A .npy file of format 1.0 holding only a header that claims ``shape``."""
    import io

    buf = io.BytesIO()
    np.lib.format.write_array_header_1_0(buf, {"descr": descr, "fortran_order": False, "shape": shape})
    return buf.getvalue()


@pytest.mark.parametrize("member, match", [
    # a header that claims a huge shape: refused before anything is allocated for it
    (_npy_header((10**7, 10**7)), r"its header claims shape \(10000000, 10000000\) \(800000000000000 bytes\) but it holds 0"),
    (None, "stored as complex128, expected floating-point numbers"),
    (b"\x93NUMPY\x09\x00garbage", r"\.npy format version \(9, 0\)"),
    (b"not an array", "not a readable .npy array"),
])
def test_an_array_whose_header_does_not_hold_is_refused(tmp_path, fitted, member, match):
    import io

    model, _ = fitted
    model.save(tmp_path / "m.dbn")
    if member is None:
        buf = io.BytesIO()
        np.save(buf, model.transition[model.names[1]].astype(complex))
        member = buf.getvalue()
    _rewrite(tmp_path / "m.dbn", tmp_path / "h.dbn",
             lambda item, data: member if item == "arrays/transition/1.npy" else data)
    with pytest.raises(ModelError, match=r"h\.dbn: transition CPD of .* \(arrays/transition/1\.npy\): " + match):
        DBN.load(tmp_path / "h.dbn")


@pytest.mark.parametrize("label", ["transition", "initial"])
def test_a_model_without_its_cpds_is_refused_not_made_uniform(tmp_path, fitted, label):
    model, _ = fitted
    model.save(tmp_path / "m.dbn")

    def drop(doc):
        doc["arrays"][label] = None

    _rewrite(tmp_path / "m.dbn", tmp_path / "n.dbn", _edit_doc(drop))
    with pytest.raises(ModelError, match=rf"n\.dbn: no {label} CPDs \(arrays\.{label} is missing or null\)"):
        DBN.load(tmp_path / "n.dbn")


def test_a_model_json_nested_too_deeply_is_refused(tmp_path, fitted):
    model, _ = fitted
    model.save(tmp_path / "m.dbn")
    deep = b"[" * 200000 + b"]" * 200000
    _rewrite(tmp_path / "m.dbn", tmp_path / "d.dbn", lambda item, data: deep if item == "model.json" else data)
    with pytest.raises(ModelError, match=r"d\.dbn: malformed model file \(JSONDecodeError: nested too deeply to read"):
        DBN.load(tmp_path / "d.dbn")
