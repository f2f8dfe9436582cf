"""Pix3D: real photographs for testing a model trained on rendered ShapeNet.

The paper (Table 4) evaluates on Pix3D (Sun et al., CVPR 2018): real photos
of furniture with a segmentation mask, a bounding box and an exactly aligned
3D model for every image. This module reads the dataset as it is released and
reproduces 3D-LMNet's protocol:

1. ``load_records``: parse and validate ``pix3d.json``; keep the categories
   chair, sofa and table and drop records that are truncated, occluded or
   slightly occluded. Nothing is dropped silently: every record left out is
   listed in ``records.skipped`` with its index, its ``img`` and the reason.
2. ``preprocess``: image x mask -> crop to the bbox -> resize (longer side 93
   of 128) -> centre-pad with black to 128 x 128.
3. ``ground_truth``: 16384 points on ``model.obj`` -> FPS 1024 -> rotate from
   Pix3D's model frame into our ShapeNet frame, cached as ``.npy``.
4. ``evaluate_pix3d``: predict, score with ``lmnet_lib.metrics.evaluate`` (the
   ShapeNet protocol), and build the per-category table next to the paper's.

Conventions (checked on the real sample in ``shared/fixtures/pix3d-sample``
by ``tests/test_pix3d.py``):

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
  Y-up with the front at +X (``lmnet_lib.render``, ``lmnet_lib.shapes``).
  See ``PIX3D_TO_SHAPENET`` and ``reference_rotation`` for the rotation and
  why it is not the released code's one.
"""

from __future__ import annotations

import json
import math
import posixpath
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable, NamedTuple

import numpy as np
import torch
from PIL import Image

from lmnet_lib.cli import DataError
from lmnet_lib.fileio import save_npy_atomic, write_text_atomic
from lmnet_lib.geometry import farthest_point_sample, rotation_matrix, sample_surface
from lmnet_lib.validation import check_points, check_positive_int

# 3D-LMNet's selection (released metrics.py: get_pix3d_models).
PAPER_CATEGORIES = ("chair", "sofa", "table")
FILTER_FLAGS = ("truncated", "occluded", "slightly_occluded")

# The object's longer side takes 93 of 128 pixels (128 - PAD, PAD = 35).
OBJECT_FRACTION = 93 / 128
SENSOR_WIDTH_MM = 32.0

# Table 4 of the paper: (Chamfer, EMD), both x100. Mean = mean over the three
# categories (test_pix3d checks that every row's mean is exactly that).
PAPER_TABLE4 = {
    "PSGN": {"chair": (8.05, 12.55), "sofa": (8.45, 9.16), "table": (10.82, 15.16), "mean": (9.11, 12.29)},
    "Baseline": {"chair": (7.52, 11.17), "sofa": (8.65, 8.87), "table": (11.23, 15.71), "mean": (9.13, 11.92)},
    "3D-LMNet": {"chair": (7.35, 9.14), "sofa": (8.18, 7.22), "table": (11.20, 12.73), "mean": (8.91, 9.70)},
}


# --------------------------------------------------------------------------- #
# Frames: Pix3D model frame -> our ShapeNet frame
# --------------------------------------------------------------------------- #

def reference_rotation() -> np.ndarray:
    """The released code's Pix3D rotation as one matrix M (3, 3), for ROW vectors.

    The released ``metrics.py`` does ``rotate(rotate(pcl, x=-90, y=-90), x=-90)``
    where ``rotate(xyz, xa, ya) = xyz @ (Rx(xa) @ Ry'(ya))``; its Ry' is the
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
    """
    rx = rotation_matrix("x", -90.0)
    ry_released = rotation_matrix("y", -90.0).T
    return rx @ ry_released @ rx


# Column vectors: p_shapenet = PIX3D_TO_SHAPENET @ p_pix3d (for a cloud (N, 3):
# points @ PIX3D_TO_SHAPENET.T). A -90 degree turn about the up axis: it keeps
# +Y up and sends Pix3D's front (-Z) to our front (+X), and its back (+Z) to -X.
PIX3D_TO_SHAPENET = rotation_matrix("y", -90.0)


def to_shapenet_frame(points, rotation: np.ndarray = PIX3D_TO_SHAPENET) -> np.ndarray:
    """Rotate a cloud (N, 3) from Pix3D's model frame into the ShapeNet frame.

    rotation: (3, 3), acting on column vectors (p' = R @ p). Returns (N, 3) float64.
    """
    check_points(points, "points", batched=False)
    rotation = np.asarray(rotation, dtype=np.float64)
    if rotation.shape != (3, 3):
        raise ValueError(f"rotation: expected a (3, 3) matrix, got shape {rotation.shape}")
    return np.asarray(points, dtype=np.float64) @ rotation.T


def project_points(points, rot_mat, trans_mat, focal_length: float, img_size) -> np.ndarray:
    """Pixel coordinates (N, 2) of model-frame points (N, 3) seen by a Pix3D camera.

    X_cam = rot_mat @ X + trans_mat (camera x left, y up, z forward), then
    u = W/2 - f X_cam/Z_cam, v = H/2 - f Y_cam/Z_cam, f = focal_length * W / 32
    (focal length in mm, 32 mm sensor width); img_size = (W, H).
    """
    check_points(points, "points", batched=False)
    camera = np.asarray(points, dtype=np.float64) @ np.asarray(rot_mat).T + np.asarray(trans_mat)
    width, height = img_size
    f = focal_length * width / SENSOR_WIDTH_MM
    u = width / 2 - f * camera[:, 0] / camera[:, 2]
    v = height / 2 - f * camera[:, 1] / camera[:, 2]
    return np.stack([u, v], axis=1)


def project(points, record) -> np.ndarray:
    """``project_points`` with a record's camera: pixels (N, 2) of model-frame points (N, 3)."""
    return project_points(points, record.rot_mat, record.trans_mat, record.focal_length, record.img_size)


# --------------------------------------------------------------------------- #
# Records
# --------------------------------------------------------------------------- #

@dataclass(frozen=True)
class Pix3DRecord:
    """One validated entry of ``pix3d.json``.

    index: position in the json list. img, mask, model: paths relative to the
    dataset root. img_size: (W, H). bbox: (x0, y0, x1, y1), x1/y1 exclusive.
    rot_mat (3, 3), trans_mat (3,), cam_position (3,): float64 arrays.
    focal_length: mm (32 mm sensor width). inplane_rotation: radians.
    raw: the json record as released (every field, including keypoints,
    voxel and sources).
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
    """A record left out: its index in pix3d.json, its ``img`` and why."""

    index: int
    img: str
    reason: str


class Records(list):
    """The kept records (a list of Pix3DRecord) plus ``.skipped``, the others.

    skipped: list of Skipped(index, img, reason) for every record that was
    malformed (only with strict=False) or removed by the selection (reason
    "category 'bed' not selected", "truncated", "occluded" or
    "slightly_occluded").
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
                isinstance(p, list) and len(p) == 2 and all(_is_number(c) for c in p) for p in annotator):
            _fail(index, img, name, f"expected a list of lists of [x, y] numbers, got an entry {annotator!r:.80}")


# Every field of a released record. Each checker returns nothing; the parsed
# values are made in ``parse_record``.
STRING_FIELDS = ("category", "img_source", "model_source")
PATH_FIELDS = ("img", "mask", "model", "3d_keypoints", "voxel")
BOOL_FIELDS = FILTER_FLAGS
FIELDS = ("img", "category", "img_size", "2d_keypoints", "mask", "img_source", "model", "model_raw",
          "model_source", "3d_keypoints", "voxel", "rot_mat", "trans_mat", "focal_length", "cam_position",
          "inplane_rotation", "truncated", "occluded", "slightly_occluded", "bbox")


def parse_record(raw, index: int) -> Pix3DRecord:
    """Validate one json record and return it as a Pix3DRecord.

    Raises RecordError (a ValueError) naming the index, the img and the field.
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
        _fail(index, img, "bbox", f"expected 0 <= x0 < x1 <= {width} and 0 <= y0 < y1 <= {height} "
                                  f"(img_size {size}), got {bbox}")
    return Pix3DRecord(
        index=index, img=raw["img"], category=raw["category"], img_size=(width, height), mask=raw["mask"],
        model=raw["model"], bbox=(x0, y0, x1, y1), rot_mat=rot_mat, trans_mat=trans_mat,
        focal_length=float(raw["focal_length"]), cam_position=cam_position,
        inplane_rotation=float(raw["inplane_rotation"]), truncated=raw["truncated"], occluded=raw["occluded"],
        slightly_occluded=raw["slightly_occluded"], raw=raw,
    )


def selection_reason(record: Pix3DRecord, categories, drop_flags=FILTER_FLAGS) -> str | None:
    """Why the paper's selection drops this record, or None when it is kept."""
    if record.category not in categories:
        return f"category {record.category!r} not selected"
    for flag in drop_flags:
        if getattr(record, flag):
            return flag
    return None


def read_json_list(path) -> list:
    """The list of raw records in a pix3d.json file.

    Raises FileNotFoundError, or ``lmnet_lib.cli.DataError`` (a ValueError)
    naming the file for text that is not UTF-8, not json, nested too deeply
    to parse, not a list, or an empty list.
    """
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"pix3d.json: {path} does not exist")
    try:
        data = json.loads(path.read_text(encoding="utf-8"))
    except UnicodeDecodeError as error:
        raise DataError(f"{path}: not UTF-8 text (byte {error.object[error.start]:#04x} at offset {error.start}); "
                        f"expected the json of the Pix3D release") from None
    except json.JSONDecodeError as error:
        raise DataError(f"{path}: not valid json ({error})") from None
    except RecursionError:
        raise DataError(f"{path}: nested too deeply to parse; expected a json list of flat records") from None
    if not isinstance(data, list):
        raise DataError(f"{path}: expected a json list of records, got {type(data).__name__}")
    if not data:
        raise DataError(f"{path}: holds no records (an empty list); expected a json list of records")
    return data


def load_records(root, categories=PAPER_CATEGORIES, strict: bool = True,
                 drop_flags=FILTER_FLAGS) -> Records:
    """Read ``root/pix3d.json`` and apply 3D-LMNet's selection.

    root: the Pix3D folder (holding pix3d.json, img/, mask/, model/).
    categories: the categories to keep (default: the paper's chair, sofa, table).
    strict: True raises ValueError at the first malformed record (naming its
        index, img and field); False skips it and lists it in ``.skipped``.
    drop_flags: which of truncated / occluded / slightly_occluded remove a
        record (default all three, as the paper; () keeps every record).
    Returns Records: a list of the kept Pix3DRecord, in json order, with
    ``.skipped`` = [Skipped(index, img, reason), ...] for every other record.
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
            skipped.append(Skipped(index, raw.get("img") if isinstance(raw, dict) else None,
                                   f"malformed: {error}"))
            continue
        reason = selection_reason(record, categories, drop_flags)
        if reason is None:
            kept.append(record)
        else:
            skipped.append(Skipped(index, record.img, reason))
    return Records(kept, skipped)


def count_reasons(skipped) -> dict:
    """{reason: count} over Skipped entries (malformed ones grouped as 'malformed')."""
    counts = {}
    for entry in skipped:
        key = "malformed" if entry.reason.startswith("malformed") else entry.reason
        counts[key] = counts.get(key, 0) + 1
    return counts


def find_root(folder) -> Path:
    """The folder holding pix3d.json: ``folder`` itself or its only subfolder that has one."""
    folder = Path(folder)
    if (folder / "pix3d.json").is_file():
        return folder
    candidates = sorted(p.parent for p in folder.glob("*/pix3d.json"))
    if len(candidates) == 1:
        return candidates[0]
    raise FileNotFoundError(f"{folder}: no pix3d.json in it or in exactly one subfolder "
                            f"(found {[str(c) for c in candidates]})")


def check_layout(root, categories=PAPER_CATEGORIES) -> dict:
    """Check a Pix3D folder: pix3d.json parses and every referenced file exists.

    Returns {"records": total, "categories": {cat: count}, "selected": number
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
                problems.append(f"pix3d.json record {index} (img {record.img!r}): field {name!r}: "
                                f"file {raw[name]} does not exist")
        selected += selection_reason(record, categories) is None
    return {"records": len(raws), "categories": per_category, "selected": selected, "problems": problems}


# --------------------------------------------------------------------------- #
# Images
# --------------------------------------------------------------------------- #

def read_rgb(path) -> np.ndarray:
    """An image file (png/jpg; gray, RGB, RGBA or palette) as (H, W, 3) uint8 RGB."""
    with Image.open(path) as image:
        return np.asarray(image.convert("RGB"), dtype=np.uint8)


def read_mask(path) -> np.ndarray:
    """A mask file as a boolean (H, W) array: True where any channel is non-zero."""
    with Image.open(path) as image:
        mask = np.asarray(image)
    return mask.any(axis=2) if mask.ndim == 3 else mask != 0


def _resized_shape(height: int, width: int, longer: int) -> tuple:
    """(h, w) with the longer side = ``longer`` and the aspect ratio kept."""
    ratio = longer / max(height, width)
    return max(1, round(height * ratio)), max(1, round(width * ratio))


def resize_bilinear_no_antialias(image: np.ndarray, width: int, height: int) -> np.ndarray:
    """(H, W, C) uint8 -> (height, width, C) uint8, as the released code's
    ``cv2.resize(..., interpolation=INTER_LINEAR)``.

    Each output pixel centre maps to ``(j + 0.5) * W / width - 0.5`` in the
    input (clamped to the border) and is the bilinear blend of its 4
    neighbours. Pillow's BILINEAR (what ``preprocess`` uses) instead widens
    its filter when it shrinks, averaging every input pixel under the output
    pixel (antialiasing); OpenCV's samples only 4 pixels whatever the scale,
    so on a shrink by 2x or more it skips pixels and thin stripes alias. On a
    smooth photo the two differ by a few grey levels; on noise, by a lot.
    """
    image = np.asarray(image)
    in_h, in_w = image.shape[:2]

    def taps(n_out, n_in):
        centre = (np.arange(n_out) + 0.5) * (n_in / n_out) - 0.5
        centre = np.clip(centre, 0, n_in - 1)
        low = np.floor(centre).astype(int)
        high = np.minimum(low + 1, n_in - 1)
        return low, high, centre - low

    y0, y1, fy = taps(height, in_h)
    x0, x1, fx = taps(width, in_w)
    img = image.astype(np.float64)
    top = img[y0][:, x0] * (1 - fx)[None, :, None] + img[y0][:, x1] * fx[None, :, None]
    bottom = img[y1][:, x0] * (1 - fx)[None, :, None] + img[y1][:, x1] * fx[None, :, None]
    out = top * (1 - fy)[:, None, None] + bottom * fy[:, None, None]
    return np.clip(np.rint(out), 0, 255).astype(np.uint8)


def preprocess(record, root, size: int = 128, resize: str = "pillow") -> np.ndarray:
    """3D-LMNet's Pix3D input image, (size, size, 3) uint8.

    1. RGB x (mask != 0): the background becomes black;
    2. crop to the bbox ``img[y0:y1, x0:x1]``;
    3. resize, keeping the aspect ratio, so the longer side is
       round(size * 93 / 128) (93 at 128; bilinear);
    4. centre-pad with black to size x size (the extra pixel of an odd margin
       goes to the bottom/right, as the reference's copyMakeBorder).

    The reference rounds the new size down (``int()``); we round to nearest.
    resize: "pillow" (Pillow's antialiased bilinear, the default) or
    "released" (``resize_bilinear_no_antialias``, the released code's
    cv2.resize).
    Raises ValueError naming the record and the file for an image whose size
    is not ``img_size``, a mask of another size, an empty mask, or a bbox
    outside the image or with no mask pixel inside.
    """
    size = check_positive_int(size, "size", minimum=8)
    if resize not in ("pillow", "released"):
        raise ValueError(f"resize: expected 'pillow' or 'released', got {resize!r}")
    root = Path(root)
    name = f"record {record.index} (img {record.img!r})"
    image_path, mask_path = root / record.img, root / record.mask
    rgb = read_rgb(image_path)
    mask = read_mask(mask_path)
    height, width = rgb.shape[:2]
    if (width, height) != tuple(record.img_size):
        raise ValueError(f"{name}: {image_path} is {width}x{height}, but img_size says "
                         f"{record.img_size[0]}x{record.img_size[1]}")
    if mask.shape != (height, width):
        raise ValueError(f"{name}: mask {mask_path} is {mask.shape[1]}x{mask.shape[0]}, "
                         f"expected the image's size {width}x{height}")
    if not mask.any():
        raise ValueError(f"{name}: mask {mask_path} is empty (no non-zero pixel)")
    x0, y0, x1, y1 = record.bbox
    if not (0 <= x0 < x1 <= width and 0 <= y0 < y1 <= height):
        raise ValueError(f"{name}: bbox {list(record.bbox)} is not inside the image {image_path} "
                         f"({width}x{height})")
    if not mask[y0:y1, x0:x1].any():
        raise ValueError(f"{name}: bbox {list(record.bbox)} holds no pixel of the mask {mask_path}")
    crop = (rgb * mask[:, :, None])[y0:y1, x0:x1]
    new_h, new_w = _resized_shape(*crop.shape[:2], round(size * OBJECT_FRACTION))
    if resize == "pillow":
        resized = np.asarray(Image.fromarray(crop).resize((new_w, new_h), Image.BILINEAR))
    else:
        resized = resize_bilinear_no_antialias(crop, new_w, new_h)
    out = np.zeros((size, size, 3), dtype=np.uint8)
    top, left = (size - new_h) // 2, (size - new_w) // 2
    out[top:top + new_h, left:left + new_w] = resized
    return out


def to_tensor(images) -> torch.Tensor:
    """(B, H, W, 3) uint8 images -> (B, 3, H, W) float32 in [0, 1] (the network input)."""
    images = np.asarray(images)
    if images.ndim != 4 or images.shape[3] != 3:
        raise ValueError(f"images: expected (B, H, W, 3), got shape {images.shape}")
    return torch.from_numpy(images).permute(0, 3, 1, 2).float().div_(255.0).contiguous()


# --------------------------------------------------------------------------- #
# Ground truth
# --------------------------------------------------------------------------- #

def read_obj(path) -> tuple:
    """Vertices (V, 3) float64 and triangles (F, 3) int64 of a Wavefront .obj file.

    Only ``v`` and ``f`` lines matter; polygons are split into a fan of
    triangles; ``f`` indices may be ``i``, ``i/t``, ``i/t/n`` or negative.
    Materials and textures are ignored.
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


def model_cloud(model_path, n_points: int = 1024, n_dense: int = 16384, seed: int = 0) -> np.ndarray:
    """The paper's GT recipe on one model: n_dense uniform points -> FPS n_points.

    In the model's own (Pix3D) frame. Returns (n_points, 3) float32.
    """
    n_points = check_positive_int(n_points, "n_points")
    n_dense = check_positive_int(n_dense, "n_dense", minimum=n_points)
    dense = sample_surface(read_obj(model_path), n_dense, seed)
    return dense[farthest_point_sample(dense, n_points, seed)].astype(np.float32)


def cache_path(cache_dir, record, n_points: int, n_dense: int, seed: int) -> Path:
    """Where the GT cloud of a record's model is cached (one file per model)."""
    model = Path(record.model)
    return Path(cache_dir) / model.parent / f"{model.stem}_fps{n_points}_dense{n_dense}_seed{seed}.npy"


def ground_truth(record, root, cache_dir, n_points: int = 1024, n_dense: int = 16384, seed: int = 0,
                 rotation: np.ndarray = PIX3D_TO_SHAPENET) -> np.ndarray:
    """The GT cloud of a record, (n_points, 3) float32, in the ShapeNet frame.

    The cloud is sampled in the model frame once per model and cached (atomic
    write) under ``cache_dir``; the rotation is applied after reading, so the
    cache does not depend on it. Records sharing a model share the file.
    """
    path = cache_path(cache_dir, record, n_points, n_dense, seed)
    if path.exists():
        cloud = np.load(path, allow_pickle=False)
        if cloud.shape != (n_points, 3):
            raise ValueError(f"{path}: cached cloud has shape {cloud.shape}, expected ({n_points}, 3); delete it")
    else:
        cloud = model_cloud(Path(root) / record.model, n_points, n_dense, seed)
        save_npy_atomic(path, cloud)
    return to_shapenet_frame(cloud, rotation).astype(np.float32)


# --------------------------------------------------------------------------- #
# Evaluation: the Table 4 protocol
# --------------------------------------------------------------------------- #

def _predict(predict_fn, images: np.ndarray, name: str) -> list:
    """Run a predict_fn on (B, H, W, 3) uint8 images; return B clouds (N, 3) float64."""
    with torch.no_grad():
        clouds = predict_fn(to_tensor(images))
    if isinstance(clouds, torch.Tensor):
        clouds = clouds.detach().cpu().numpy()
    clouds = np.asarray(clouds, dtype=np.float64)
    if clouds.ndim != 3 or clouds.shape[0] != len(images) or clouds.shape[2] != 3:
        raise ValueError(f"predict_fns[{name!r}]: expected (B={len(images)}, N, 3) clouds, got shape {clouds.shape}")
    return list(clouds)


def evaluate_pix3d(records, root, predict_fns: dict, size: int = 128, cache_dir=None, batch_size: int = 16,
                   n_points: int = 1024, seed: int = 0, align: bool = True, emd_method: str = "exact",
                   workers: int = 2, rotation: np.ndarray = PIX3D_TO_SHAPENET,
                   categories=PAPER_CATEGORIES) -> dict:
    """Table 4: predict every record with every model and score them.

    records: Pix3DRecord list (``load_records``; its ``.skipped`` are carried
        into the result). root: the dataset folder. cache_dir: where GT clouds
        are cached (required).
    predict_fns: {name: fn}, fn((B, 3, size, size) float32 in [0, 1]) ->
        (B, N, 3) clouds (tensor or array), N >= n_points.
    The scores are ``lmnet_lib.metrics.evaluate`` (box renormalisation, 1024
    points, ICP when ``align``, Chamfer and EMD x100), the ShapeNet protocol.
    A record whose image, mask or model cannot be used is skipped and listed
    with the reason; nothing is dropped silently.

    Returns a json-ready dict:
    ``{"categories": [...], "models": {name: {cat: {"chamfer", "emd", "n"}, "mean": {...}}},
    "paper": PAPER_TABLE4, "per_record": {name: [{"index", "img", "category", "chamfer", "emd"}]},
    "skipped": [[index, img, reason], ...], "protocol": {...}}``.
    "mean" is the mean over the categories (not over records), like the paper.
    """
    from lmnet_lib.metrics import evaluate  # the same protocol as ShapeNet

    if cache_dir is None:
        raise ValueError("cache_dir: expected a folder for the ground-truth clouds, got None")
    if not isinstance(predict_fns, dict) or not predict_fns:
        raise ValueError(f"predict_fns: expected a non-empty dict name -> callable, got {predict_fns!r:.80}")
    batch_size = check_positive_int(batch_size, "batch_size")
    categories = tuple(categories)
    skipped = [list(s) for s in getattr(records, "skipped", [])]
    used, images, gts = [], [], []
    for record in records:
        try:
            image = preprocess(record, root, size)
            gt = ground_truth(record, root, cache_dir, n_points=n_points, seed=seed, rotation=rotation)
        except (ValueError, OSError) as error:
            skipped.append([record.index, record.img, f"unusable: {error}"])
            continue
        used.append(record)
        images.append(image)
        gts.append(gt)
    if not used:
        raise ValueError(f"records: none of the {len(records)} records could be used; see {skipped[:3]}")
    images = np.stack(images)

    models, per_record = {}, {}
    for name, fn in predict_fns.items():
        preds = []
        for start in range(0, len(images), batch_size):
            preds.extend(_predict(fn, images[start:start + batch_size], name))
        scores = evaluate(preds, gts, n_points=n_points, align=align, seed=seed, emd_method=emd_method,
                          workers=workers)
        per_record[name] = [
            {"index": r.index, "img": r.img, "category": r.category,
             "chamfer": float(c), "emd": float(e)}
            for r, c, e in zip(used, scores["chamfer"], scores["emd"])
        ]
        models[name] = category_means(per_record[name], categories)
    return {
        "categories": list(categories),
        "models": models,
        "paper": {name: {k: list(v) for k, v in row.items()} for name, row in PAPER_TABLE4.items()},
        "per_record": per_record,
        "skipped": skipped,
        "protocol": {"size": size, "n_points": n_points, "seed": seed, "align": align,
                     "emd_method": emd_method, "mean": "mean over categories", "scale": "x100"},
    }


def category_means(rows, categories=PAPER_CATEGORIES) -> dict:
    """Per-category means of per-record scores and their mean over categories.

    rows: [{"category", "chamfer", "emd"}, ...]. A category without records
    gets n = 0 and None scores, and the mean is then over the others (its
    "categories" entry says which).
    """
    table = {}
    for category in categories:
        picked = [r for r in rows if r["category"] == category]
        table[category] = {
            "chamfer": float(np.mean([r["chamfer"] for r in picked])) if picked else None,
            "emd": float(np.mean([r["emd"] for r in picked])) if picked else None,
            "n": len(picked),
        }
    present = [c for c in categories if table[c]["n"] > 0]
    table["mean"] = {
        "chamfer": float(np.mean([table[c]["chamfer"] for c in present])) if present else None,
        "emd": float(np.mean([table[c]["emd"] for c in present])) if present else None,
        "n": sum(table[c]["n"] for c in present),
        "categories": present,
    }
    return table


def _cell(value) -> str:
    return "-" if value is None else f"{value:.2f}"


def format_table_markdown(table: dict, paper: bool = True) -> str:
    """The table as markdown: one row per model, Chamfer / EMD (x100) per category.

    paper: add the paper's Table 4 rows (PSGN, Baseline, 3D-LMNet) below ours.
    """
    columns = list(table["categories"]) + ["mean"]
    header = "| model | " + " | ".join(f"{c} CD | {c} EMD" for c in columns) + " |"
    lines = [header, "|" + " --- |" * (1 + 2 * len(columns))]
    for name, row in table["models"].items():
        cells = [f"{_cell(row[c]['chamfer'])} | {_cell(row[c]['emd'])}" for c in columns]
        counts = ", ".join(f"{c} {row[c]['n']}" for c in table["categories"])
        lines.append(f"| {name} (ours; {counts}) | " + " | ".join(cells) + " |")
    if paper:
        for name, row in table["paper"].items():
            cells = [f"{row[c][0]:.2f} | {row[c][1]:.2f}" if c in row else "- | -" for c in columns]
            lines.append(f"| {name} (paper) | " + " | ".join(cells) + " |")
    lines.append("")
    lines.append("Chamfer (CD) and EMD x100; mean = mean over the categories.")
    if table.get("skipped"):
        lines.append(f"{len(table['skipped'])} records skipped (see the json's \"skipped\").")
    return "\n".join(lines) + "\n"


def save_table(table: dict, out_dir, stem: str = "pix3d_table") -> tuple:
    """Write ``stem.json`` and ``stem.md`` atomically; return their paths."""
    out_dir = Path(out_dir)
    json_path, md_path = out_dir / f"{stem}.json", out_dir / f"{stem}.md"
    write_text_atomic(json_path, json.dumps(table, indent=2) + "\n")
    write_text_atomic(md_path, format_table_markdown(table))
    return json_path, md_path


def predict_fn_from_checkpoint(path, device: str = "cpu") -> Callable:
    """A predict_fn for ``evaluate_pix3d`` from a checkpoint of ``lmnet_lib.train``.

    ``lmnet_lib.train.load_model`` rebuilds the model (eval mode) and
    ``lmnet_lib.train.predict`` runs it: images (B, 3, H, W) -> clouds
    (B, N, 3); for the probabilistic model that is the mean prediction z = mu.
    """
    from lmnet_lib.train import load_model, predict  # imported here: training code is not needed otherwise

    model = load_model(path, device=device)
    if model.stage == "ae":
        raise ValueError(f"checkpoint: {path} is an autoencoder (stage 'ae'); Pix3D needs an image model")

    def predict_fn(images: torch.Tensor) -> torch.Tensor:
        return predict(model, images).cpu()

    predict_fn.image_size = model.config.image_size   # the input size the model was trained on
    return predict_fn


def main(argv=None) -> int:
    """``python -m lmnet_lib.pix3d --root DIR --model NAME=CHECKPOINT ... --cache DIR --out DIR``.

    Exit status: 0 done, 1 a data problem (pix3d.json, a record, a
    checkpoint), 2 a usage error; each reported in one line.
    """
    from lmnet_lib.cli import EXIT_OK, ArgumentParser, check_input_folder, check_output_folder, positive_int, report

    parser = ArgumentParser(description="Evaluate trained models on Pix3D (the paper's Table 4).")
    parser.add_argument("--root", required=True, help="Pix3D folder (holds pix3d.json)")
    parser.add_argument("--model", action="append", required=True, metavar="NAME=CHECKPOINT",
                        help="a model to evaluate, e.g. Baseline=runs/baseline/best.pt (repeatable)")
    parser.add_argument("--cache", required=True, help="folder for the ground-truth clouds")
    parser.add_argument("--out", required=True, help="folder for pix3d_table.json and .md")
    parser.add_argument("--size", type=positive_int, default=None,
                        help="input image size (default: the models' own, e.g. 128 paper, 64 course)")
    parser.add_argument("--categories", default=",".join(PAPER_CATEGORIES))
    parser.add_argument("--emd", default="exact", choices=("exact", "auction"))
    parser.add_argument("--points", type=positive_int, default=1024, help="points per cloud in the metrics (paper: 1024)")
    parser.add_argument("--workers", type=positive_int, default=2)
    parser.add_argument("--device", default="cpu")
    args = parser.parse_args(argv)
    try:
        check_input_folder(args.root, "--root")
        check_output_folder(args.cache, "--cache")
        check_output_folder(args.out, "--out")
        fns = {}
        for item in args.model:
            name, sep, path = item.partition("=")
            if not sep or not name or not path:
                parser.error(f"--model: expected NAME=CHECKPOINT, got {item!r}")
            fns[name] = predict_fn_from_checkpoint(path, device=args.device)
        sizes = {fn.image_size for fn in fns.values()}
        if args.size is None and len(sizes) != 1:
            parser.error(f"--size: the models take different image sizes {sorted(sizes)}; evaluate them separately")
        size = args.size if args.size is not None else sizes.pop()
        categories = tuple(args.categories.split(","))
        records = load_records(args.root, categories=categories, strict=False)
        table = evaluate_pix3d(records, args.root, fns, size=size, cache_dir=args.cache, n_points=args.points,
                               emd_method=args.emd, workers=args.workers, categories=categories)
        json_path, md_path = save_table(table, args.out)
    except (ValueError, OSError) as error:  # one line; 1 for data problems, 2 for usage errors
        return report(error)
    print(format_table_markdown(table), end="")
    print(f"wrote {json_path} and {md_path}")
    return EXIT_OK


if __name__ == "__main__":
    raise SystemExit(main())
