"""Atomic file writing, and the file formats several modules share.

Atomic writing: a killed process never leaves a half-written file. Every file
the course writes (dataset images, point clouds, checkpoints, caches) goes to
a temporary name in the same folder first and is then renamed over the final
name; a rename within one file system is atomic, so a reader sees either the
old file, no file, or the complete new one.

Formats: ``png_bytes`` (images, written by both synthetic datasets),
``obj_text`` and ``read_obj`` (Wavefront .obj meshes: written by both
synthetic datasets, read by ``lmnet_lib.pix3d``).
"""

from __future__ import annotations

import contextlib
import hashlib
import io
import json
import os
import tempfile
from pathlib import Path

import numpy as np
from PIL import Image

from lmnet_lib.utils.cli import DataError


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


# --------------------------------------------------------------------------- #
# PNG images
# --------------------------------------------------------------------------- #


def png_bytes(image: np.ndarray, compress_level: int = 6) -> bytes:
    """(H, W) grey, (H, W, 3) RGB or (H, W, 4) RGBA uint8 -> PNG file bytes.

    The same pixels always give the same bytes. compress_level: zlib's level,
    0 (none) to 9 (smallest file); 6 is zlib's default, 1 is faster for about
    the same size.
    """
    image = np.asarray(image)
    if image.dtype != np.uint8 or not (image.ndim == 2 or (image.ndim == 3 and image.shape[2] in (3, 4))):
        raise ValueError(f"image: expected (H, W), (H, W, 3) or (H, W, 4) uint8, got {image.dtype} {image.shape}")
    buffer = io.BytesIO()
    Image.fromarray(image).save(buffer, format="PNG", compress_level=compress_level)
    return buffer.getvalue()


# --------------------------------------------------------------------------- #
# Wavefront .obj meshes
# --------------------------------------------------------------------------- #


def obj_text(vertices: np.ndarray, faces: np.ndarray, header=(), materials=None) -> str:
    """A Wavefront .obj file's text: ``v x y z`` lines (6 decimals), then ``f a b c`` lines.

    Args:
        vertices: (V, 3) floats.
        faces: (F, 3) vertex indices counted from 0 (the file counts from 1).
        header: lines written first (``# a comment``, ``mtllib model.mtl``).
        materials: None, or a list of (material name, indices of its faces):
            each material's faces follow a ``usemtl name`` line, in the order
            given. None writes every face, in order, with no ``usemtl``.

    Returns:
        The text, one line per item, ending with a newline; ``read_obj`` reads it back.
    """
    vertices, faces = np.asarray(vertices), np.asarray(faces)
    if vertices.ndim != 2 or vertices.shape[1] != 3:
        raise ValueError(f"vertices: expected shape (V, 3), got {vertices.shape}")
    if faces.ndim != 2 or faces.shape[1] != 3 or not np.issubdtype(faces.dtype, np.integer):
        raise ValueError(f"faces: expected (F, 3) integer vertex indices, got {faces.dtype} {faces.shape}")
    lines = list(header)
    lines += [f"v {x:.6f} {y:.6f} {z:.6f}" for x, y, z in vertices]
    faces = faces + 1  # OBJ counts vertices from 1
    if materials is None:
        lines += [f"f {a} {b} {c}" for a, b, c in faces]
    else:
        for name, which in materials:
            lines.append(f"usemtl {name}")
            lines += [f"f {a} {b} {c}" for a, b, c in faces[which]]
    return "\n".join(lines) + "\n"


def read_obj(path) -> tuple:
    """Vertices and triangles of a Wavefront .obj file.

    Args:
        path: the .obj file.

    Returns:
        (vertices (V, 3) float64, triangles (F, 3) int64).

    Raises:
        ValueError: a line that cannot be parsed, no faces, or a face that
            refers to a vertex that does not exist.

    Only ``v`` and ``f`` lines matter; polygons are split into a fan of
    triangles; ``f`` indices may be ``i``, ``i/t``, ``i/t/n`` or negative.
    Materials and textures are ignored.

    Taught in notebooks/07_pix3d_evaluation.ipynb, section 4 (as ``lmnet_lib.pix3d.read_obj``).
    """
    path = Path(path)
    vertices, faces = [], []
    with open(path, encoding="utf-8", errors="replace") as handle:
        for number, line in enumerate(handle, 1):
            parts = line.split()
            if not parts:
                continue
            try:
                if parts[0] == "v":
                    vertices.append([float(c) for c in parts[1:4]])
                elif parts[0] == "f":
                    ids = [int(p.split("/")[0]) for p in parts[1:]]
                    ids = [i - 1 if i > 0 else len(vertices) + i for i in ids]
                    faces.extend([ids[0], ids[k], ids[k + 1]] for k in range(1, len(ids) - 1))
            except ValueError:
                raise ValueError(f"{path}: line {number}: cannot parse {line.strip()!r}") from None
    vertices = np.asarray(vertices, dtype=np.float64).reshape(-1, 3)
    faces = np.asarray(faces, dtype=np.int64).reshape(-1, 3)
    if len(faces) == 0:
        raise ValueError(f"{path}: no faces")
    if faces.min() < 0 or faces.max() >= len(vertices):
        raise ValueError(f"{path}: a face refers to a vertex that does not exist ({len(vertices)} vertices)")
    return vertices, faces


def read_json(path, expected: str):
    """The parsed content of a JSON file (the splits, pix3d.json).

    Args:
        path: the file (the caller checks that it exists and names it if not).
        expected: what the file should hold, for the messages (e.g. "a json list of records").

    Returns:
        what ``json.loads`` gives.

    Raises:
        ``lmnet_lib.utils.cli.DataError`` (a ValueError) naming the file and what was expected, for text
        that is not UTF-8 (with the first bad byte and its offset), not JSON, or nested too deeply to parse.
    """
    path = Path(path)
    try:
        text = path.read_text(encoding="utf-8")
    except UnicodeDecodeError as error:
        raise DataError(
            f"{path}: not UTF-8 text (byte {error.object[error.start]:#04x} at offset {error.start}); "
            f"expected {expected}"
        ) from None
    try:
        return json.loads(text)
    except json.JSONDecodeError as error:
        raise DataError(f"{path}: not valid JSON ({error}); expected {expected}") from None
    except RecursionError:
        raise DataError(f"{path}: nested too deeply to parse; expected {expected}") from None
