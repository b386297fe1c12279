"""Atomic file writes: a temporary file beside the target, then a rename.

A reader never sees a half-written file, and an error or a kill while writing leaves the previous
file (or none) in place. And :func:`loads_json`, the JSON reading of every file the package reads.
"""

from __future__ import annotations

import json
import os
import tempfile
from collections.abc import Callable
from pathlib import Path

MAX_NAME_CHARS = 120
"""Longest run id: it becomes a file name with a suffix and a temporary prefix, within the 255
bytes most file systems allow."""

MAX_MAP_NAME_CHARS = 100
"""Longest map name (its runs are named ``<map>-NNN``)."""


def loads_json(text: str | bytes) -> object:
    """:func:`json.loads`, every failure of which is a :class:`json.JSONDecodeError`: also
    nesting too deep for the parser (a ``RecursionError``) and an integer too long to convert
    (a ``ValueError``), so that a caller's message for invalid JSON covers them."""
    try:
        return json.loads(text)
    except json.JSONDecodeError:
        raise
    except RecursionError:
        raise json.JSONDecodeError("nested too deeply to read", "", 0) from None
    except ValueError as err:  # e.g. "Exceeds the limit (4300 digits) for integer string conversion"
        raise json.JSONDecodeError(str(err).split(";")[0], "", 0) from None


def name_problem(name: object, max_len: int = MAX_NAME_CHARS) -> str | None:
    """What makes ``name`` unusable as a plain file name (map names, run ids, prefixes), or
    ``None``: it must be a non-empty string of at most ``max_len`` characters without
    whitespace, slashes, backslashes or control characters, not starting with a dot."""
    if not isinstance(name, str) or not name:
        return "must be a non-empty string"
    if len(name) > max_len:
        return f"has {len(name)} characters, more than {max_len}"
    if any(ch in "/\\" or ch.isspace() or not ch.isprintable() for ch in name):
        return "must not hold whitespace, slashes, backslashes or control characters"
    if name.startswith("."):
        return "must not start with a dot"
    return None


def listed_files(folder: str | os.PathLike, suffix: str) -> list[Path]:
    """The files directly in ``folder`` whose name ends with ``suffix`` (``".json"``), in any
    case (``Map.JSON`` too), sorted; hidden files (a name starting with ``.``, such as the
    ``._map.json`` a macOS copy leaves beside every file) are not listed."""
    want = suffix.lower()
    return sorted(p for p in Path(folder).iterdir()
                  if not p.name.startswith(".") and p.name.lower().endswith(want) and p.is_file())


def _file_mode() -> int:
    """The mode ``open`` gives a new file under the process's umask (0o644 under 022)."""
    mask = os.umask(0)
    os.umask(mask)
    return 0o666 & ~mask


def make_parents(folder: Path) -> list[Path]:
    """Create ``folder`` and its missing parents; return the ones created, deepest first, for
    :func:`remove_created` to take back."""
    created = []
    p = folder
    while not p.exists() and p != p.parent:
        created.append(p)
        p = p.parent
    folder.mkdir(parents=True, exist_ok=True)
    return created


def remove_created(created: list[Path]) -> None:
    """Remove the folders :func:`make_parents` created, deepest first, as long as they are empty
    (a failed command leaves no folder of its own behind, and nothing else is touched)."""
    for p in created:
        try:
            p.rmdir()
        except OSError:
            return


def atomic_write(path: str | os.PathLike, write: Callable[[str], object]) -> Path:
    """Call ``write(tmp_path)`` on a temporary file beside ``path``, then rename it to ``path``
    (with the permissions a plain ``open`` would give it, not the temporary file's 0600). On an
    error or an interrupt, the temporary file goes, and so do the folders made for ``path``."""
    path = Path(path)
    created = make_parents(path.parent)
    try:
        fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    except BaseException:
        remove_created(created)
        raise
    os.close(fd)
    try:
        write(tmp)
        os.chmod(tmp, _file_mode())
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        remove_created(created)
        raise
    return path


def atomic_write_text(path: str | os.PathLike, text: str) -> Path:
    """Write ``text`` (UTF-8) to ``path`` atomically."""

    def write(tmp: str) -> None:
        with open(tmp, "w", encoding="utf-8") as fh:
            fh.write(text)

    return atomic_write(path, write)
