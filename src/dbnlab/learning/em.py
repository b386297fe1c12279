"""Exact EM for DBNs with hidden variables."""

from __future__ import annotations

from typing import Any


def fit_em(*_: Any, **__: Any) -> Any:
    raise NotImplementedError("exact EM is being written; see issue 3")
