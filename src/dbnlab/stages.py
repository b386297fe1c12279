"""Reusable pipeline stages: build a folder atomically, and reuse it while its inputs are unchanged.

A stage is a function that writes its outputs into a folder. :func:`run_stage` gives it a fresh
temporary folder beside the target, and renames it into place only when the function returned, so
an interrupted or failing stage never leaves a half-written output. The target keeps a
``.stage.json`` stamp with a key made of the stage's parameters and the content of its input
files; the next call with the same key reuses the folder instead of recomputing it.
"""

from __future__ import annotations

import contextlib
import hashlib
import json
import os
import shutil
from collections.abc import Callable, Iterable, Iterator, Mapping
from pathlib import Path
from typing import Any, TypeVar

from dbnlab.fileio import make_parents, remove_created

STAMP = ".stage.json"
T = TypeVar("T")


def _file_digest(path: Path, h: Any) -> None:
    with path.open("rb") as fh:
        for block in iter(lambda: fh.read(1 << 20), b""):
            h.update(block)


def stage_key(params: Mapping[str, Any], inputs: Iterable[str | os.PathLike] = ()) -> str:
    """SHA-256 over the JSON of ``params`` and the bytes of every input file (folders recursed)."""
    h = hashlib.sha256()
    h.update(json.dumps(params, sort_keys=True, default=str).encode())
    for item in inputs:
        root = Path(item)
        if not root.exists():
            h.update(f"missing:{root}".encode())
            continue
        files = [root] if root.is_file() else sorted(
            p for p in root.rglob("*")
            if p.is_file() and p.name != STAMP and "__pycache__" not in p.parts and p.suffix != ".pyc"
        )
        for f in files:
            h.update(str(f.relative_to(root) if root.is_dir() else f.name).encode())
            _file_digest(f, h)
    return h.hexdigest()


def is_fresh(out_dir: str | os.PathLike, key: str) -> bool:
    stamp = Path(out_dir) / STAMP
    if not stamp.is_file():
        return False
    try:
        return json.loads(stamp.read_text()).get("key") == key
    except (OSError, ValueError):
        return False


def run_stage(
    out_dir: str | os.PathLike,
    build: Callable[[Path], Any],
    *,
    params: Mapping[str, Any],
    inputs: Iterable[str | os.PathLike] = (),
    force: bool = False,
) -> tuple[Path, bool]:
    """Build ``out_dir`` with ``build(tmp_dir)`` unless an identical build exists.

    Returns ``(out_dir, reused)``. On an exception in ``build`` the temporary folder is removed
    and ``out_dir`` is left as it was.
    """
    out = Path(out_dir).resolve()
    inputs = list(inputs)
    key = stage_key(params, inputs)
    if not force and is_fresh(out, key):
        return out, True
    out.parent.mkdir(parents=True, exist_ok=True)
    for stale in out.parent.glob(f".{out.name}.tmp-*"):
        shutil.rmtree(stale, ignore_errors=True)
    tmp = out.with_name(f".{out.name}.tmp-{os.getpid()}")
    tmp.mkdir()
    try:
        build(tmp)
        (tmp / STAMP).write_text(json.dumps({"key": key, "params": params}, sort_keys=True, default=str, indent=1))
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    old = out.with_name(f".{out.name}.old-{os.getpid()}")
    if out.exists():
        os.replace(out, old)
    os.replace(tmp, out)
    shutil.rmtree(old, ignore_errors=True)
    return out, False


def reuse_or_build(
    out_dir: str | os.PathLike,
    build: Callable[[Path], Any],
    load: Callable[[Path], T],
    *,
    params: Mapping[str, Any],
    inputs: Iterable[str | os.PathLike] = (),
    force: bool = False,
) -> tuple[T, bool]:
    """:func:`run_stage`, then ``load(out_dir)``: ``(result, reused)``.

    The result is always read back from the stage's files, whether they were just built or
    reused, so a reused stage and a recomputed one hand the same objects to what follows."""
    out, reused = run_stage(out_dir, build, params=params, inputs=inputs, force=force)
    return load(out), reused


@contextlib.contextmanager
def staged_output(out_dir: str | os.PathLike, *, replaces: Iterable[str] = ()) -> Iterator[Path]:
    """Write a command's outputs into a temporary sibling folder, then move them into ``out_dir``.

    Yields the temporary folder. When the block ends normally, each top-level entry written there
    replaces the entry of the same name in ``out_dir`` by renames (other entries of ``out_dir`` are
    kept, but for those matching a glob pattern of ``replaces``: the command's own outputs, which
    an earlier run may have written and this one did not, such as recordings, are removed, so
    that ``out_dir`` holds no stale output beside the new); on an exception or an interrupt the
    temporary folder is removed and ``out_dir`` is left exactly as it was (the parent folders
    made for it are removed too). An error or an
    interrupt among the final renames rolls them back (the previous entries are put back).
    Leftovers of a process killed outright (a staging folder, an entry moved aside) are cleaned
    up, or put back, by the next call on ``out_dir``.
    """
    out = Path(out_dir).resolve()
    created = make_parents(out.parent)
    for stale in out.parent.glob(f".{out.name}.staged-*"):
        shutil.rmtree(stale, ignore_errors=True)
    _recover_moved_aside(out)
    tmp = out.with_name(f".{out.name}.staged-{os.getpid()}")
    tmp.mkdir()
    try:
        yield tmp
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        remove_created(created)
        raise
    _commit(tmp, out, tuple(replaces))


_ASIDE = ".old-"


def _remove(path: Path) -> None:
    if path.is_dir() and not path.is_symlink():
        shutil.rmtree(path, ignore_errors=True)
    elif path.exists() or path.is_symlink():
        path.unlink()


def _recover_moved_aside(out: Path) -> None:
    """Entries ``.NAME.old-PID`` left in ``out`` by a killed commit: put back where ``NAME`` is
    missing (the kill came between its two renames), removed otherwise."""
    if not out.is_dir():
        return
    for aside in out.glob(f".*{_ASIDE}*"):
        name, pid = aside.name[1:].rsplit(_ASIDE, 1)
        if not pid.isdigit():
            continue
        target = out / name
        if target.exists() or target.is_symlink():
            _remove(aside)
        else:
            os.replace(aside, target)


def _commit(tmp: Path, out: Path, replaces: tuple[str, ...] = ()) -> None:
    """Move every entry of ``tmp`` into ``out`` (tables last), and remove the entries of ``out``
    matching ``replaces`` that ``tmp`` does not hold; all or nothing."""
    out.mkdir(parents=True, exist_ok=True)
    entries = sorted(tmp.iterdir(), key=lambda p: p.suffix in (".csv", ".json"))  # tables last
    written = {e.name for e in entries}
    stale = sorted({p for pattern in replaces for p in out.glob(pattern)
                    if p.name not in written and _ASIDE not in p.name})
    done: list[tuple[Path, Path | None, bool]] = []  # (target, moved-aside previous, new in place)
    try:
        for target in stale:  # moved aside like a replaced entry, removed at the end
            old = out / f".{target.name}{_ASIDE}{os.getpid()}"
            os.replace(target, old)
            done.append((target, old, False))
        for entry in entries:
            target = out / entry.name
            old = None
            if target.exists() or target.is_symlink():
                old = out / f".{entry.name}{_ASIDE}{os.getpid()}"
                os.replace(target, old)
            done.append((target, old, False))
            os.replace(entry, target)
            done[-1] = (target, old, True)
    except BaseException:
        for target, old, placed in reversed(done):
            if placed:
                _remove(target)
            if old is not None:
                os.replace(old, target)
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    for _, old, _ in done:
        if old is not None:
            _remove(old)
    tmp.rmdir()
