"""Pix3D's records: ``pix3d.json`` parsed, validated and selected as the paper does.

Pix3D (Sun et al., CVPR 2018) releases one JSON list; each record names a
photo, its mask, the aligned 3D model and the camera. ``load_records``
parses and validates every record (a bad one raises ``RecordError`` naming
its index, its ``img`` and the field) and keeps the paper's selection
(Table 4): the categories chair, sofa and table, without the records that
are truncated, occluded or slightly occluded. Nothing is dropped silently:
every record left out is listed in ``records.skipped`` with the reason.

The records' camera and frames are here too (``project``,
``PIX3D_TO_SHAPENET``): the synthetic Pix3D writes records with them, and
``lmnet_lib.pix3d`` is the protocol that uses them (preprocessing, ground
truth, Table 4). Taught in notebooks/07_pix3d_evaluation.ipynb, sections 1
to 5.

Conventions (checked on real Pix3D records by ``tests/test_pix3d.py``):

- Camera: a model point X (model frame) is at ``X_cam = rot_mat @ X + trans_mat``
  in camera coordinates (x left, y up, z forward); its pixel is
  ``u = W/2 - f * X_cam[0] / X_cam[2]``, ``v = H/2 - f * X_cam[1] / X_cam[2]``
  with ``f = focal_length * W / 32`` (focal length in mm, 32 mm sensor width).
  ``cam_position = -rot_mat.T @ trans_mat`` is the camera centre in the
  model frame. ``bbox`` is ``[x0, y0, x1, y1]`` with x1, y1 exclusive
  (numpy slicing ``img[y0:y1, x0:x1]``).
- Frames: Pix3D models are Y-up (every camera of the sample sits above the
  object and sees model +Y as image-up) and face -Z (the bed's headboard is
  at +Z, and all three photos are taken from the -Z side, the foot end;
  evidence from one category, bed). Our ShapeNet frame is
  Y-up with the front at +X (``lmnet_lib.synthetic.render``, ``lmnet_lib.synthetic.shapes``).
  See ``PIX3D_TO_SHAPENET`` and ``reference_rotation`` for the rotation and
  why it is not the released code's one.
"""

from __future__ import annotations

import math
import posixpath
from dataclasses import dataclass, field
from pathlib import Path
from typing import NamedTuple

import numpy as np

from lmnet_lib.geometry import rotation_matrix
from lmnet_lib.utils.cli import DataError
from lmnet_lib.utils.fileio import read_json
from lmnet_lib.utils.validation import check_points

# 3D-LMNet's selection (released metrics.py: get_pix3d_models).
PAPER_CATEGORIES = ("chair", "sofa", "table")


FILTER_FLAGS = ("truncated", "occluded", "slightly_occluded")


@dataclass(frozen=True)
class Pix3DRecord:
    """One validated entry of ``pix3d.json``.

    Args (fields):
        index: position in the json list.
        img, mask, model: paths relative to the dataset root.
        category: the category name.
        img_size: (W, H).
        bbox: (x0, y0, x1, y1), x1/y1 exclusive.
        rot_mat (3, 3), trans_mat (3,), cam_position (3,): float64 arrays.
        focal_length: mm (32 mm sensor width).
        inplane_rotation: radians.
        truncated, occluded, slightly_occluded: the selection flags.
        raw: the json record as released (every field, including keypoints,
            voxel and sources).

    Taught in notebooks/07_pix3d_evaluation.ipynb, section 1.
    """

    index: int
    img: str
    category: str
    img_size: tuple
    mask: str
    model: str
    bbox: tuple
    rot_mat: np.ndarray
    trans_mat: np.ndarray
    focal_length: float
    cam_position: np.ndarray
    inplane_rotation: float
    truncated: bool
    occluded: bool
    slightly_occluded: bool
    raw: dict = field(repr=False)


class Skipped(NamedTuple):
    """A record left out.

    Args (fields):
        index: its index in pix3d.json.
        img: its ``img``.
        reason: why it was left out.

    Taught in notebooks/07_pix3d_evaluation.ipynb, section 2.
    """

    index: int
    img: str
    reason: str


class Records(list):
    """The kept records (a list of Pix3DRecord) plus ``.skipped``, the others.

    Args:
        kept: the kept Pix3DRecord, in order.
        skipped: list of Skipped(index, img, reason) for every record that was
            malformed (only with strict=False) or removed by the selection
            (reason "category 'bed' not selected", "truncated", "occluded" or
            "slightly_occluded").

    Taught in notebooks/07_pix3d_evaluation.ipynb, section 2.
    """

    def __init__(self, kept=(), skipped=()):
        super().__init__(kept)
        self.skipped = list(skipped)


class RecordError(DataError):
    """A malformed record (a ValueError); the message names its index, its img and the field."""


def _fail(index: int, img, name: str, message: str):
    raise RecordError(f"pix3d.json record {index} (img {img!r}): field {name!r}: {message}")


def _is_number(value) -> bool:
    return isinstance(value, (int, float)) and not isinstance(value, bool) and math.isfinite(value)


def _is_int(value) -> bool:
    return isinstance(value, int) and not isinstance(value, bool)


def _check_relative_path(value, index, img, name):
    if not isinstance(value, str) or not value:
        _fail(index, img, name, f"expected a non-empty string path, got {value!r}")
    parts = posixpath.normpath(value).split("/")
    if value.startswith("/") or ".." in parts:
        _fail(index, img, name, f"expected a path inside the dataset root, got {value!r}")
    return value


def _check_vector(value, length, index, img, name):
    if not isinstance(value, list) or len(value) != length or not all(_is_number(v) for v in value):
        _fail(index, img, name, f"expected a list of {length} finite numbers, got {value!r}")
    return np.asarray(value, dtype=np.float64)


def _check_keypoints_2d(value, index, img, name):
    # A list (one entry per annotator) of lists of [x, y] points.
    if not isinstance(value, list):
        _fail(index, img, name, f"expected a list of lists of [x, y], got {type(value).__name__}")
    for annotator in value:
        if not isinstance(annotator, list) or not all(
            isinstance(p, list) and len(p) == 2 and all(_is_number(c) for c in p) for p in annotator
        ):
            _fail(index, img, name, f"expected a list of lists of [x, y] numbers, got an entry {annotator!r:.80}")


# Every field of a released record. Each checker returns nothing; the parsed
# values are made in ``parse_record``.
STRING_FIELDS = ("category", "img_source", "model_source")


PATH_FIELDS = ("img", "mask", "model", "3d_keypoints", "voxel")


BOOL_FIELDS = FILTER_FLAGS


FIELDS = (
    "img",
    "category",
    "img_size",
    "2d_keypoints",
    "mask",
    "img_source",
    "model",
    "model_raw",
    "model_source",
    "3d_keypoints",
    "voxel",
    "rot_mat",
    "trans_mat",
    "focal_length",
    "cam_position",
    "inplane_rotation",
    "truncated",
    "occluded",
    "slightly_occluded",
    "bbox",
)


def parse_record(raw, index: int) -> Pix3DRecord:
    """Validate one json record and return it as a Pix3DRecord.

    Args:
        raw: the json record, a dict with every field of a released record.
        index: its position in the json list.

    Returns:
        A ``Pix3DRecord``.

    Raises:
        RecordError (a ValueError) naming the index, the img and the field.
    """
    img = raw.get("img") if isinstance(raw, dict) else None
    if not isinstance(raw, dict):
        _fail(index, img, "<record>", f"expected a json object, got {type(raw).__name__}")
    for name in FIELDS:
        if name not in raw:
            _fail(index, img, name, "missing")
    for name in PATH_FIELDS:
        _check_relative_path(raw[name], index, img, name)
    for name in STRING_FIELDS:
        if not isinstance(raw[name], str) or not raw[name]:
            _fail(index, img, name, f"expected a non-empty string, got {raw[name]!r}")
    if raw["model_raw"] is not None and not isinstance(raw["model_raw"], str):
        _fail(index, img, "model_raw", f"expected a string or null, got {raw['model_raw']!r}")
    for name in BOOL_FIELDS:
        if not isinstance(raw[name], bool):
            _fail(index, img, name, f"expected a json boolean (true/false), got {raw[name]!r}")
    size = raw["img_size"]
    if not isinstance(size, list) or len(size) != 2 or not all(_is_int(s) and s > 0 for s in size):
        _fail(index, img, "img_size", f"expected [width, height], two positive integers, got {size!r}")
    _check_keypoints_2d(raw["2d_keypoints"], index, img, "2d_keypoints")
    rows = raw["rot_mat"]
    if not isinstance(rows, list) or len(rows) != 3:
        _fail(index, img, "rot_mat", f"expected a 3x3 list of lists, got {rows!r}")
    rot_mat = np.stack([_check_vector(row, 3, index, img, "rot_mat") for row in rows])
    trans_mat = _check_vector(raw["trans_mat"], 3, index, img, "trans_mat")
    cam_position = _check_vector(raw["cam_position"], 3, index, img, "cam_position")
    for name in ("focal_length", "inplane_rotation"):
        if not _is_number(raw[name]):
            _fail(index, img, name, f"expected a finite number, got {raw[name]!r}")
    if raw["focal_length"] <= 0:
        _fail(index, img, "focal_length", f"expected a positive number (mm), got {raw['focal_length']!r}")
    bbox = raw["bbox"]
    if not isinstance(bbox, list) or len(bbox) != 4 or not all(_is_int(b) for b in bbox):
        _fail(index, img, "bbox", f"expected [x0, y0, x1, y1], four integers, got {bbox!r}")
    x0, y0, x1, y1 = bbox
    width, height = size
    if not (0 <= x0 < x1 <= width and 0 <= y0 < y1 <= height):
        _fail(
            index,
            img,
            "bbox",
            f"expected 0 <= x0 < x1 <= {width} and 0 <= y0 < y1 <= {height} (img_size {size}), got {bbox}",
        )
    return Pix3DRecord(
        index=index,
        img=raw["img"],
        category=raw["category"],
        img_size=(width, height),
        mask=raw["mask"],
        model=raw["model"],
        bbox=(x0, y0, x1, y1),
        rot_mat=rot_mat,
        trans_mat=trans_mat,
        focal_length=float(raw["focal_length"]),
        cam_position=cam_position,
        inplane_rotation=float(raw["inplane_rotation"]),
        truncated=raw["truncated"],
        occluded=raw["occluded"],
        slightly_occluded=raw["slightly_occluded"],
        raw=raw,
    )


def selection_reason(record: Pix3DRecord, categories, drop_flags=FILTER_FLAGS) -> str | None:
    """Why the paper's selection drops this record, or None when it is kept.

    Args:
        record: a ``Pix3DRecord``.
        categories: the categories kept.
        drop_flags: which of truncated / occluded / slightly_occluded drop a
            record.

    Returns:
        The reason (str), or None.

    Sec. 4.2 of the paper: only categories that co-occur in the training set,
    and no images with occlusion or truncation.
    """
    if record.category not in categories:
        return f"category {record.category!r} not selected"
    for flag in drop_flags:
        if getattr(record, flag):
            return flag
    return None


def read_json_list(path) -> list:
    """The list of raw records in a pix3d.json file.

    Args:
        path: the pix3d.json file.

    Returns:
        list of dict, the raw records.

    Raises:
        FileNotFoundError, or ``lmnet_lib.utils.cli.DataError`` (a ValueError)
        naming the file for text that is not UTF-8, not json, nested too deeply
        to parse, not a list, or an empty list.
    """
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"pix3d.json: {path} does not exist")
    data = read_json(path, "a json list of flat records, as in the Pix3D release")
    if not isinstance(data, list):
        raise DataError(f"{path}: expected a json list of records, got {type(data).__name__}")
    if not data:
        raise DataError(f"{path}: holds no records (an empty list); expected a json list of records")
    return data


def load_records(root, categories=PAPER_CATEGORIES, strict: bool = True, drop_flags=FILTER_FLAGS) -> Records:
    """Read ``root/pix3d.json`` and apply 3D-LMNet's selection.

    Args:
        root: the Pix3D folder (holding pix3d.json, img/, mask/, model/).
        categories: the categories to keep (default: the paper's chair, sofa, table).
        strict: True raises ValueError at the first malformed record (naming its
            index, img and field); False skips it and lists it in ``.skipped``.
        drop_flags: which of truncated / occluded / slightly_occluded remove a
            record (default all three, as the paper; () keeps every record).

    Returns:
        Records: a list of the kept Pix3DRecord, in json order, with
        ``.skipped`` = [Skipped(index, img, reason), ...] for every other record.

    Sec. 4.2 of the paper: the categories that co-occur in the training set,
    without the images having occlusion and truncation (the released
    metrics.py: chair, sofa, table).

    Taught in notebooks/07_pix3d_evaluation.ipynb, section 1.
    """
    if isinstance(categories, str):
        categories = (categories,)
    categories = tuple(categories)
    unknown = [flag for flag in drop_flags if flag not in FILTER_FLAGS]
    if unknown:
        raise ValueError(f"drop_flags: expected a subset of {FILTER_FLAGS}, got {tuple(drop_flags)}")
    raws = read_json_list(Path(root) / "pix3d.json")
    kept, skipped = [], []
    for index, raw in enumerate(raws):
        try:
            record = parse_record(raw, index)
        except RecordError as error:
            if strict:
                raise
            skipped.append(Skipped(index, raw.get("img") if isinstance(raw, dict) else None, f"malformed: {error}"))
            continue
        reason = selection_reason(record, categories, drop_flags)
        if reason is None:
            kept.append(record)
        else:
            skipped.append(Skipped(index, record.img, reason))
    return Records(kept, skipped)


def count_reasons(skipped) -> dict:
    """How many records were skipped for each reason.

    Args:
        skipped: a sequence of Skipped entries.

    Returns:
        {reason: count}, malformed ones grouped as 'malformed'.

    Taught in notebooks/07_pix3d_evaluation.ipynb, section 2.
    """
    counts = {}
    for entry in skipped:
        key = "malformed" if entry.reason.startswith("malformed") else entry.reason
        counts[key] = counts.get(key, 0) + 1
    return counts


def find_root(folder) -> Path:
    """The folder holding pix3d.json: ``folder`` itself or its only subfolder that has one.

    Args:
        folder: where to look.

    Returns:
        Path of the folder holding pix3d.json.

    Raises:
        FileNotFoundError: none, or several subfolders, hold one.
    """
    folder = Path(folder)
    if (folder / "pix3d.json").is_file():
        return folder
    candidates = sorted(p.parent for p in folder.glob("*/pix3d.json"))
    if len(candidates) == 1:
        return candidates[0]
    raise FileNotFoundError(
        f"{folder}: no pix3d.json in it or in exactly one subfolder (found {[str(c) for c in candidates]})"
    )


def check_layout(root, categories=PAPER_CATEGORIES) -> dict:
    """Check a Pix3D folder: pix3d.json parses and every referenced file exists.

    Args:
        root: the Pix3D folder.
        categories: the categories of the paper's selection to count.

    Returns:
        {"records": total, "categories": {cat: count}, "selected": number
        kept by the paper's selection of ``categories``, "problems": [str, ...]};
        each problem names the record (index and img) and the field or file.
    """
    root = Path(root)
    try:
        raws = read_json_list(root / "pix3d.json")
    except (ValueError, OSError) as error:
        return {"records": 0, "categories": {}, "selected": 0, "problems": [str(error)]}
    problems, per_category, selected = [], {}, 0
    for index, raw in enumerate(raws):
        try:
            record = parse_record(raw, index)
        except RecordError as error:
            problems.append(str(error))
            continue
        per_category[record.category] = per_category.get(record.category, 0) + 1
        for name in ("img", "mask", "model"):
            if not (root / raw[name]).is_file():
                problems.append(
                    f"pix3d.json record {index} (img {record.img!r}): field {name!r}: file {raw[name]} does not exist"
                )
        selected += selection_reason(record, categories) is None
    return {"records": len(raws), "categories": per_category, "selected": selected, "problems": problems}


SENSOR_WIDTH_MM = 32.0  # Pix3D's focal lengths are in mm on a 32 mm wide sensor


# --------------------------------------------------------------------------- #
# Frames: Pix3D model frame -> our ShapeNet frame
# --------------------------------------------------------------------------- #


def reference_rotation() -> np.ndarray:
    """The released code's Pix3D rotation as one matrix M, for ROW vectors.

    Returns:
        (3, 3) float64 M, used as ``p_new = p @ M``.

    Sec. 4.2 of the paper (Pix3D) as the released ``metrics.py`` does it:
    ``rotate(rotate(pcl, x=-90, y=-90), x=-90)`` where
    ``rotate(xyz, xa, ya) = xyz @ (Rx(xa) @ Ry'(ya))``; its Ry' is the
    transpose of the right-handed y rotation. Written out:
    ``p_new = p @ M`` with M = Rx(-90) @ Ry(-90).T @ Rx(-90), which sends
    (x, y, z) to (-y, -x, -z).

    That sends Pix3D's up axis (+Y) to -X, so applied to ``model.obj`` it lays
    the object on its side. The authors sampled their clouds with a script
    they never released, so the frame those clouds were in is unknown; this
    matrix is kept to show what the released code does, not used by default.
    M is symmetric (M == M.T), so it also reads as a column-vector matrix:
    ``ground_truth(..., rotation=reference_rotation())`` reproduces the
    released code's clouds from model.obj.

    Taught in notebooks/07_pix3d_evaluation.ipynb, section 5.
    """
    rx = rotation_matrix("x", -90.0)
    ry_released = rotation_matrix("y", -90.0).T
    return rx @ ry_released @ rx


# Column vectors: p_shapenet = PIX3D_TO_SHAPENET @ p_pix3d (for a cloud (N, 3):
# points @ PIX3D_TO_SHAPENET.T). A -90 degree turn about the up axis: it keeps
# +Y up and sends Pix3D's front (-Z) to our front (+X), and its back (+Z) to -X.
PIX3D_TO_SHAPENET = rotation_matrix("y", -90.0)


def to_shapenet_frame(points, rotation: np.ndarray = PIX3D_TO_SHAPENET) -> np.ndarray:
    """Rotate a cloud from Pix3D's model frame into the ShapeNet frame.

    Args:
        points: (N, 3) cloud in Pix3D's model frame.
        rotation: (3, 3), acting on column vectors (p' = R @ p); default
            ``PIX3D_TO_SHAPENET``.

    Returns:
        (N, 3) float64 in the ShapeNet frame.

    Taught in notebooks/07_pix3d_evaluation.ipynb, section 5.
    """
    check_points(points, "points", batched=False)
    rotation = np.asarray(rotation, dtype=np.float64)
    if rotation.shape != (3, 3):
        raise ValueError(f"rotation: expected a (3, 3) matrix, got shape {rotation.shape}")
    return np.asarray(points, dtype=np.float64) @ rotation.T


def project_points(points, rot_mat, trans_mat, focal_length: float, img_size) -> np.ndarray:
    """Pixel coordinates of model-frame points seen by a Pix3D camera.

    Args:
        points: (N, 3) in the model frame.
        rot_mat: (3, 3) the camera rotation.
        trans_mat: (3,) the camera translation.
        focal_length: in mm (32 mm sensor width).
        img_size: (W, H) in pixels.

    Returns:
        (N, 2) pixel coordinates (u, v).

    X_cam = rot_mat @ X + trans_mat (camera x left, y up, z forward), then
    u = W/2 - f X_cam/Z_cam, v = H/2 - f Y_cam/Z_cam, f = focal_length * W / 32.

    Taught in notebooks/07_pix3d_evaluation.ipynb, section 4.
    """
    check_points(points, "points", batched=False)
    camera = np.asarray(points, dtype=np.float64) @ np.asarray(rot_mat).T + np.asarray(trans_mat)
    width, height = img_size
    f = focal_length * width / SENSOR_WIDTH_MM
    u = width / 2 - f * camera[:, 0] / camera[:, 2]
    v = height / 2 - f * camera[:, 1] / camera[:, 2]
    return np.stack([u, v], axis=1)


def project(points, record) -> np.ndarray:
    """``project_points`` with a record's camera.

    Args:
        points: (N, 3) in the model frame.
        record: a ``Pix3DRecord``.

    Returns:
        (N, 2) pixel coordinates.

    Taught in notebooks/07_pix3d_evaluation.ipynb, section 4.
    """
    return project_points(points, record.rot_mat, record.trans_mat, record.focal_length, record.img_size)
