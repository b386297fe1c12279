"""pgmpy in and out."""

from __future__ import annotations

from typing import Any


def _pending(*_: Any, **__: Any) -> Any:
    raise NotImplementedError("pgmpy conversion is being written; see issue 3")


from_pgmpy = to_pgmpy = _pending
