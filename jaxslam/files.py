"""Writing output files atomically, and strict JSON.

Every file jaxslam writes goes through `atomic_write`: the content is written
to a temporary file in the same directory (a hidden name ending in `.tmp`),
flushed to disk and renamed over the target, so a reader, or a process
killed half-way, finds either the old file or the complete new one.
"""

from __future__ import annotations

import contextlib
import json
import math
import os
import secrets
from collections.abc import Iterator
from typing import Any, BinaryIO

import numpy as np


@contextlib.contextmanager
def atomic_write(path: str | os.PathLike) -> Iterator[BinaryIO]:
    """Open a binary file object whose content replaces `path` when the block ends.

    On an exception the temporary file is removed and `path` is left as it
    was; an OSError names `path` (not the temporary).
    """
    path = os.fspath(path)
    directory = os.path.dirname(path) or "."
    tmp = os.path.join(directory, f".{os.path.basename(path)}.{secrets.token_hex(4)}.tmp")
    try:
        fd = os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o666)
        try:
            with os.fdopen(fd, "wb") as f:
                yield f
                f.flush()
                os.fsync(f.fileno())
            os.replace(tmp, path)
        except BaseException:
            with contextlib.suppress(FileNotFoundError):
                os.remove(tmp)
            raise
    except OSError as err:
        if err.errno is None:
            raise
        raise OSError(err.errno, err.strerror, path) from err
    _sync_directory(directory)


def _sync_directory(directory: str) -> None:
    """Flush a rename in `directory` to disk (where the platform allows it)."""
    with contextlib.suppress(OSError):
        fd = os.open(directory, os.O_RDONLY)
        try:
            os.fsync(fd)
        finally:
            os.close(fd)


def json_ready(obj: Any) -> Any:
    """`obj` with NaN and infinite floats replaced by None and NumPy scalars and
    arrays turned into Python numbers and lists (dicts, lists and tuples walked)."""
    if isinstance(obj, dict):
        return {k: json_ready(v) for k, v in obj.items()}
    if isinstance(obj, np.ndarray):
        return json_ready(obj.tolist())
    if isinstance(obj, (list, tuple)):
        return [json_ready(v) for v in obj]
    if isinstance(obj, np.generic):
        obj = obj.item()
    if isinstance(obj, float) and not math.isfinite(obj):
        return None
    return obj


def json_text(obj: Any, indent: int | None = 2) -> str:
    """`obj` as strict JSON text (no NaN or Infinity tokens: they are written as null)."""
    return json.dumps(json_ready(obj), indent=indent, allow_nan=False)


def write_json(path: str | os.PathLike, obj: Any, indent: int | None = 2) -> None:
    """Write `obj` to `path` atomically as strict JSON (see `json_text`)."""
    with atomic_write(path) as f:
        f.write(json_text(obj, indent).encode())


def write_npz(path: str | os.PathLike, arrays: dict, compressed: bool = False) -> None:
    """Write `arrays` (name -> array) to `path` atomically as an `.npz` archive
    (exactly at `path`: no `.npz` suffix is added)."""
    save = np.savez_compressed if compressed else np.savez
    with atomic_write(path) as f:
        save(f, **arrays)
