"""Atomic file writes: readers see the old file or the whole new one, never a part.

The new content goes to a uniquely named temporary file next to the target (so that
concurrent writers never share one), which then replaces the target. The temporary
file is created with mode 0666 and the process umask applies, as with ``open()``: the
result has the usual permissions (0644 under umask 022), not ``mkstemp``'s 0600.
"""

from __future__ import annotations

import json
import os
import secrets
from pathlib import Path
from typing import Any

TMP_SUFFIX = ".tmp"


def temp_name(path: Path) -> Path:
    """A fresh, hidden, unique sibling name for a temporary stand-in of ``path``."""
    path = Path(path)
    return path.with_name(f".{path.name}.{secrets.token_hex(8)}{TMP_SUFFIX}")


def atomic_write_bytes(path: Path, data: bytes) -> None:
    """Write a file so that readers see either the old file or the whole new one.

    The file gets mode ``0666 & ~umask``, like a file made by ``open(path, "wb")``.
    """
    path = Path(path)
    while True:
        tmp = temp_name(path)
        try:
            fd = os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o666)
            break
        except FileExistsError:  # pragma: no cover - 64 random bits collided
            continue
    try:
        with os.fdopen(fd, "wb") as f:
            f.write(data)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise


def atomic_write_json(path: Path, obj: Any) -> None:
    """`atomic_write_bytes` of indented, key-sorted JSON."""
    atomic_write_bytes(path, (json.dumps(obj, indent=2, sort_keys=True) + "\n").encode())
