"""Atomic file writing: a killed process never leaves a half-written file.

Every file the course writes (dataset images, point clouds, checkpoints,
caches) goes to a temporary name in the same folder first and is then renamed
over the final name; a rename within one file system is atomic, so a reader
sees either the old file, no file, or the complete new one.
"""

from __future__ import annotations

import contextlib
import hashlib
import io
import os
import tempfile
from pathlib import Path

import numpy as np


@contextlib.contextmanager
def atomic_open(path, mode: str = "wb", durable: bool = True):
    """Open a temporary file next to ``path``; on success rename it to ``path``.

    On any exception the temporary file is removed and ``path`` is untouched.
    durable: fsync before the rename, so a power cut cannot leave ``path``
    empty. Writers that verify their files by hash on the next run (the
    synthetic dataset's per-model marker) may skip it: it is a fifth of the
    time of writing a model.
    """
    if mode not in ("wb", "w"):
        raise ValueError(f"mode: expected 'wb' or 'w', got {mode!r}")
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".part", dir=path.parent)
    try:
        with os.fdopen(fd, mode) as handle:
            yield handle
            handle.flush()
            if durable:
                os.fsync(handle.fileno())
        os.replace(tmp, path)
    except BaseException:
        with contextlib.suppress(FileNotFoundError):
            os.remove(tmp)
        raise


def write_bytes_atomic(path, data: bytes, durable: bool = True) -> None:
    """Write ``data`` to ``path`` atomically (``durable``: see ``atomic_open``)."""
    with atomic_open(path, "wb", durable=durable) as handle:
        handle.write(data)


def write_text_atomic(path, text: str, durable: bool = True) -> None:
    """Write ``text`` (UTF-8) to ``path`` atomically."""
    write_bytes_atomic(path, text.encode("utf-8"), durable=durable)


def save_npy_atomic(path, array: np.ndarray, durable: bool = True) -> None:
    """Save ``array`` in .npy format to ``path`` atomically."""
    buffer = io.BytesIO()
    np.save(buffer, np.asarray(array), allow_pickle=False)
    write_bytes_atomic(path, buffer.getvalue(), durable=durable)


def sha256_file(path, chunk_size: int = 1 << 20) -> str:
    """Hex SHA-256 of a file, read in chunks."""
    digest = hashlib.sha256()
    with open(path, "rb") as handle:
        for chunk in iter(lambda: handle.read(chunk_size), b""):
            digest.update(chunk)
    return digest.hexdigest()
