"""Sampling of runs."""

from __future__ import annotations

from typing import Any


def _pending(*_: Any, **__: Any) -> Any:
    raise NotImplementedError("sampling is being written; see issue 3")


sample = _pending
