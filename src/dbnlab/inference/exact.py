"""Exact inference over the joint hidden state of a DBN conditioned on its observed variables."""

from __future__ import annotations

from typing import Any


def _pending(*_: Any, **__: Any) -> Any:
    raise NotImplementedError("exact inference is being written; see issue 3")


log_likelihood = filter_marginals = smooth_marginals = viterbi = predict_next = _pending
