"""The library's entry points refuse what they cannot use with a dbnlab error naming it, rather
than a numpy exception from deep inside or a silently wrong result."""

from __future__ import annotations

import warnings

import numpy as np
import pandas as pd
import pytest

from dbnlab import DBN, Variable
from dbnlab.errors import DataError, ModelError, ParameterError
from dbnlab.model.data import encode

G = np.random.default_rng


def _toy(seed: int = 0, y_states=("low", "high")) -> DBN:
    u = Variable("u", ("off", "on"))
    h = Variable("h", ("calm", "busy", "stuck"), hidden=True)
    y = Variable("y", y_states)
    return DBN.random([u, h, y], parents={"h": [("h", 1), "u"], "y": ["h", ("y", 1)]}, rng=G(seed))


@pytest.mark.parametrize("make, match", [
    (lambda: Variable("run", ("a", "b")), "'run' is the run column"),
    (lambda: Variable("switch", "on"), "sequence of state names"),
    (lambda: Variable("a", None), "sequence of state names"),
    (lambda: Variable("o", ("x", "y"), hidden="no"), "True or False"),
    (lambda: Variable.with_cardinality("a", 2.7), "whole number"),
])
def test_variables_refuse_what_would_be_read_otherwise(make, match):
    with pytest.raises(ModelError, match=match):
        make()


@pytest.mark.parametrize("kwargs, match", [
    ({"rng": 0}, "numpy Generator"),
    ({"rng": G(0), "concentration": np.nan}, "concentration must be finite"),
    ({"rng": G(0), "concentration": -1.0}, "positive number"),
])
def test_random_models_need_a_generator_and_a_positive_concentration(kwargs, match):
    with pytest.raises(ParameterError, match=match):
        DBN.random([Variable("a", ("x", "y"))], **kwargs)


def test_encoded_data_of_another_model_is_refused():
    other = DBN.random([Variable("u", ("a", "b", "c")), Variable("h", ("x", "y"), hidden=True),
                        Variable("y", ("low", "high"))], {"h": [("h", 1), "u"], "y": ["h"]}, rng=G(0))
    enc = encode(other, other.sample([4, 3], rng=G(1)))
    model = _toy()
    with pytest.raises(DataError, match=r"state index 2 for 'u'.*another model"):
        model.filter(enc)
    own = encode(model, model.sample([4, 3], rng=G(1)))
    bad = type(own)(own.values, own.starts, own.lengths + 1, own.runs, own.index)
    with pytest.raises(DataError, match="do not tile"):
        model.log_likelihood(bad)


def test_the_particle_filter_says_when_every_particle_died():
    h, y = Variable("h", ("a", "b"), hidden=True), Variable("y", ("lo", "hi"))
    m = DBN([h, y], {"h": [("h", 1)], "y": ["h"]},
            transition={"h": np.eye(2), "y": np.array([[1.0, 0.0], [1.0, 0.0]])},
            initial={"h": np.array([1.0, 0.0]), "y": np.array([[1.0, 0.0], [1.0, 0.0]])})
    data = pd.DataFrame({"y": ["lo", "hi", "lo"]})
    with pytest.raises(DataError, match="probability zero"):
        m.filter(data)
    with pytest.warns(RuntimeWarning, match="every particle was impossible"):
        m.filter(data, method="particle", rng=G(0), n_particles=20)
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # possible data: no warning
        m.filter(pd.DataFrame({"y": ["lo", "lo"]}), method="particle", rng=G(0), n_particles=20)


def test_every_random_draw_needs_a_generator():
    from dbnlab.inference.particle import ParticleFilter

    model = _toy()
    data = model.sample([5], rng=G(1))
    with pytest.raises(ParameterError, match="numpy Generator"):
        model.filter(data, method="particle", rng=0)
    with pytest.raises(ParameterError, match="numpy Generator"):
        ParticleFilter(model, 10, rng=0)
    pf = ParticleFilter(model, 10, rng=G(0))
    pf.start(np.array([0, -1, 1]))
    with pytest.raises(ParameterError, match="numpy Generator"):
        pf.sample(3, rng=0)


@pytest.mark.parametrize("kwargs, match", [
    ({"tol": None}, "tol must be a number"),
    ({"tol": "0.1"}, "tol must be a number"),
    ({"pseudo_count": None}, "pseudo_count must be a number"),
    ({"max_iter": True}, "max_iter must be a whole number"),
    ({"method": "particle", "n_particles": 2.5}, "n_particles must be a whole number"),
    ({"method": "particle", "n_init": 3}, "n_init=3 is available for method='exact' only"),
])
def test_fit_parameters_are_checked_by_type(kwargs, match):
    model = _toy()
    data = model.sample([6, 6], rng=G(1))
    with pytest.raises(ParameterError, match=match):
        model.fit(data, rng=G(2), **kwargs)


def test_fit_documents_that_the_map_objective_not_the_likelihood_is_monotone():
    """With ``pseudo_count=0`` (maximum likelihood) the log-likelihood history never falls."""
    model = _toy(5)
    data = model.sample([10, 10], rng=G(5))
    model.fit(data, rng=G(0), max_iter=30, tol=0.0, pseudo_count=0.0)
    hist = np.asarray(model.log_likelihood_history_)
    assert np.all(np.diff(hist) >= -1e-9 * np.abs(hist[1:]))
    assert "MAP" in DBN.fit.__doc__


def test_construction_files_and_sampling_check_their_arguments(tmp_path):
    a = Variable("a", ("x", "y"))
    with pytest.raises(ModelError, match="not an array of numbers"):
        DBN([a], transition={"a": ["p", "q"]})
    with pytest.raises(ModelError, match="lag True"):
        DBN([a, Variable("b", ("x", "y"))], {"b": [("a", True)]})
    with pytest.raises(ModelError, match="list of names"):
        DBN([a, Variable("b", ("x", "y"))], {"b": "a"})
    model = _toy()
    with pytest.raises(ModelError, match="is a folder"):
        model.save(tmp_path)
    with pytest.raises(ModelError, match="str or a path"):
        DBN.load(None)
    for lengths in ([2.5], ["a"], [True]):
        with pytest.raises(ParameterError, match="lengths must be"):
            model.sample(lengths, rng=G(0))
    assert len(model.sample((2, 1), rng=G(0))) == 3


@pytest.mark.parametrize("frame, match", [
    (pd.DataFrame({"a": [0.0, np.inf]}), r"state index inf at row 1"),
    (pd.DataFrame({"a": [0.0, 1e30]}), r"state index 1e\+30 at row 1"),
    (pd.DataFrame({"a": ["x", "y", "x"], "run": [0, 1, 0]}), r"^run 0 appears in separate blocks"),
])
def test_data_errors_show_the_values_as_given(frame, match):
    model = DBN.random([Variable("a", ("x", "y"))], rng=G(0))
    with pytest.raises(DataError, match=match):
        model.log_likelihood(frame)
