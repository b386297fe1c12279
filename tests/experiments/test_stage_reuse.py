"""Learning and cross-validation as reusable stages: results saved without pickle, read back by
an identical later call, recomputed when an input changes; the CVResult file round trip."""

from __future__ import annotations

import numpy as np
import pandas as pd
import pytest

from dbnlab.experiments import crossval as C
from dbnlab.experiments import learning as L
from dbnlab.experiments import table1 as T1
from dbnlab.model.dbn import DBN

OPTIONS = {"max_iter": 3, "hmm_states": 3}


def _assert_same_cv(a: C.CVResult, b: C.CVResult, *, seconds: bool = True) -> None:
    assert a.variables == b.variables and a.predictors == b.predictors
    assert a.runs.dtype == b.runs.dtype and a.runs.tolist() == b.runs.tolist()
    np.testing.assert_array_equal(a.fold, b.fold)
    for name in ("correct", "changed_correct", "log_prob") + (("seconds",) if seconds else ()):
        x, y = getattr(a, name), getattr(b, name)
        assert list(x) == list(y), name
        for p in x:
            assert x[p].dtype == y[p].dtype and x[p].shape == y[p].shape, (name, p)
            np.testing.assert_array_equal(x[p], y[p])
    for name in ("counted", "changed_counted"):
        x, y = getattr(a, name), getattr(b, name)
        assert x.dtype == y.dtype
        np.testing.assert_array_equal(x, y)
    assert a.info == b.info


def test_cvresult_save_load_round_trip(template, sticky_data, tmp_path):
    cv = C.cross_validate(sticky_data, template, n_folds=3, seed=1, **OPTIONS)
    folder = cv.save(tmp_path / "cv")
    assert sorted(p.name for p in folder.iterdir()) == ["cv.json", "cv.npz"]
    back = C.CVResult.load(folder)
    _assert_same_cv(back, cv)
    pd.testing.assert_frame_equal(back.accuracy(), cv.accuracy())
    pd.testing.assert_frame_equal(back.change_accuracy(), cv.change_accuracy())
    pd.testing.assert_frame_equal(back.log_loss(), cv.log_loss())
    with np.load(folder / "cv.npz", allow_pickle=False) as npz:  # no object arrays inside
        assert all(npz[k].dtype != object for k in npz.files)
    (folder / "cv.json").write_text('{"format": "something else"}')
    from dbnlab.errors import DataError

    with pytest.raises(DataError, match="not a dbnlab-cv/1 file"):
        C.CVResult.load(folder)


def test_cross_validation_stage_is_reused_until_an_input_changes(template, sticky_data, tmp_path):
    stage = tmp_path / "stage"
    first, reused = C.cross_validate_stage(stage, sticky_data, template, n_folds=2, seed=4, **OPTIONS)
    assert not reused and (stage / ".stage.json").is_file()
    again, reused = C.cross_validate_stage(stage, sticky_data, template, n_folds=2, seed=4, **OPTIONS)
    assert reused
    _assert_same_cv(again, first)
    # recomputed: the same counts (wall-clock seconds apart), hence the same Table 1
    fresh, reused = C.cross_validate_stage(stage, sticky_data, template, n_folds=2, seed=4,
                                           force=True, **OPTIONS)
    assert not reused
    _assert_same_cv(fresh, first, seconds=False)
    pd.testing.assert_frame_equal(T1.build_table1(fresh, rng=np.random.default_rng(0), n_boot=50),
                                  T1.build_table1(first, rng=np.random.default_rng(0), n_boot=50))
    # any input changed: recomputed
    changed = sticky_data.copy()
    changed.loc[changed.index[5], "x"] = "q2" if changed.loc[changed.index[5], "x"] != "q2" else "q0"
    for kwargs, data in (({"seed": 5}, sticky_data), ({"max_iter": 2}, sticky_data), ({}, changed)):
        opts = {**OPTIONS, **{k: v for k, v in kwargs.items() if k != "seed"}}
        _, reused = C.cross_validate_stage(stage, data, template, n_folds=2,
                                           seed=kwargs.get("seed", 4), **opts)
        assert not reused, kwargs


def test_learning_stages_reuse_and_recompute_to_the_same_model_file(template, sticky_data, tmp_path):
    train, heldout = L.heldout_split(sticky_data, 0.25, seed=0)
    small = template.copy()
    small.metadata.update(variant="tiny", n_env=3, n_state=0)
    candidates = {"tiny": small}
    outputs = []
    for force in (False, False, True):
        comparison, r1 = L.compare_structures_stage(tmp_path / "s", candidates, train, heldout,
                                                    seed=0, max_iter=3, force=force)
        history, summary, models, r2 = L.compare_em_stage(
            tmp_path / "em", small, train, heldout, seed=1,
            max_iter={"exact": 3, "particle": 2}, n_particles=50, force=force)
        model, info, r3 = L.learn_navigation_stage(tmp_path / "final", small, sticky_data, seed=2,
                                                   max_iter=3, discretisers={"window": 5},
                                                   force=force)
        path = L.save_navigation_model(model, tmp_path / f"navigation-{len(outputs)}.dbn")
        outputs.append(((r1, r2, r3), comparison, history, summary, models, info, path.read_bytes()))
    (first, again, fresh) = outputs
    assert first[0] == (False, False, False) and again[0] == (True, True, True)
    assert fresh[0] == (False, False, False)
    # reused: identical objects and model file
    pd.testing.assert_frame_equal(again[1], first[1])
    pd.testing.assert_frame_equal(again[2], first[2])
    pd.testing.assert_frame_equal(again[3], first[3])
    assert again[5] == first[5] and again[6] == first[6]
    assert set(again[4]) == {"exact", "particle"}
    for m in ("exact", "particle"):
        for n in small.names:
            np.testing.assert_array_equal(again[4][m].transition[n], first[4][m].transition[n])
    # recomputed: the same numbers but the wall-clock ones, the same model file byte for byte
    clock = ["seconds", "seconds_per_iter"]
    pd.testing.assert_frame_equal(fresh[1].drop(columns=["seconds"]), first[1].drop(columns=["seconds"]))
    pd.testing.assert_frame_equal(fresh[2], first[2])
    pd.testing.assert_frame_equal(fresh[3].drop(columns=clock), first[3].drop(columns=clock))
    assert fresh[6] == first[6]
    reloaded = DBN.load(tmp_path / "navigation-0.dbn")
    assert reloaded.metadata["discretisers"] == {"window": 5}
    assert reloaded.confidence_counts_ is not None


def test_frame_digest_tells_apart_values_names_dtypes_and_index(sticky_data):
    from dbnlab.experiments.reuse import frame_digest

    key = frame_digest(sticky_data)
    assert frame_digest(sticky_data.copy()) == key
    changed = sticky_data.copy()
    changed.loc[changed.index[0], "x"] = "q2" if changed.loc[changed.index[0], "x"] != "q2" else "q0"
    variants = [changed, sticky_data.rename(columns={"x": "x2"}), sticky_data.astype({"x": "category"}),
                sticky_data.set_axis(sticky_data.index + 1)]
    digests = [frame_digest(v) for v in variants]
    assert key not in digests and len(set(digests)) == len(variants)


def test_model_digest_tells_apart_hidden_flags_cpds_and_metadata(template):
    from dbnlab.experiments.reuse import model_digest

    model = DBN.random(template.variables, template.parents, rng=np.random.default_rng(0))
    key = model_digest(model)
    assert model_digest(model.copy()) == key
    shown = DBN([v if v.name != "h" else type(v)(v.name, v.states, False) for v in model.variables],
                model.parents, model.initial_parents, model.transition, model.initial)
    initial = model.copy()
    initial.initial["y"] = initial.initial["y"][..., ::-1].copy()
    transition = model.copy()
    transition.transition["z"] = transition.transition["z"][..., ::-1].copy()
    meta = model.copy()
    meta.metadata["variant"] = "other"
    digests = [model_digest(m) for m in (shown, initial, transition, meta)]
    assert key not in digests and len(set(digests)) == 4


def test_code_inputs_name_existing_parts_of_the_package():
    from dbnlab.experiments.reuse import code_inputs

    parts = code_inputs()
    assert parts and all(p.exists() for p in parts), [p for p in parts if not p.exists()]


def test_jsonable_turns_numpy_values_into_python_ones():
    import json

    from dbnlab.experiments.reuse import jsonable

    got = jsonable({1: np.int64(2), "f": (np.float32(1.5), [np.bool_(True)]), "a": np.arange(3).reshape(1, 3)})
    assert got == {"1": 2, "f": [1.5, [True]], "a": [[0, 1, 2]]}
    assert type(got["1"]) is int and type(got["f"][1][0]) is bool
    assert json.loads(json.dumps(got)) == got
