"""Save and load models."""

from __future__ import annotations

from typing import Any


def _pending(*_: Any, **__: Any) -> Any:
    raise NotImplementedError("model files are being written; see issue 3")


save = load = _pending
