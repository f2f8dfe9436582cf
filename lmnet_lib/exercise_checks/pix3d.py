"""Checks for the exercises of ``notebooks/05_pix3d_evaluation.ipynb``.

- ``check_selection``       the paper's record filter (keep, or the reason to drop);
- ``check_preprocess``      3D-LMNet's input image from a photo, its mask and
  its bbox: mask -> crop -> resize (longer side 93/128 of the size) -> centre pad;
- ``check_category_means``  Table 4's per-category means and their mean.

Each check calls the student's function on small fixed inputs, compares with
``lmnet_lib.pix3d`` (``preprocess``, ``selection_reason``, ``category_means``)
and raises ``ExerciseError`` with what was expected, on which input and what
came back.
"""

from __future__ import annotations

import math
import tempfile
from pathlib import Path

import numpy as np
from PIL import Image

from lmnet_lib import pix3d
from lmnet_lib.exercise_checks.common import ExerciseError, call_student, check_true, passed

# --------------------------------------------------------------------------- #
# Exercise 2: preprocessing
# --------------------------------------------------------------------------- #

# (image width, height, bbox, output size): a wide and a tall object, odd
# margins (so the extra padding pixel must go to the bottom/right), a crop at
# the image border, the course's 64 x 64 and the paper's 128 x 128.
PREPROCESS_CASES = (
    (90, 60, (10, 12, 81, 47), 64),     # wide: 71 x 35
    (70, 96, (20, 5, 47, 90), 64),      # tall: 27 x 85
    (80, 80, (0, 30, 80, 80), 128),     # at the border, wide: 80 x 50
    (50, 70, (7, 3, 40, 66), 37),       # an odd size
)


def _preprocess_input(width: int, height: int, bbox, seed: int):
    """A random photo (H, W, 3) uint8 and an elliptic mask (H, W) bool filling the bbox."""
    rng = np.random.default_rng(seed)
    rgb = rng.integers(0, 256, size=(height, width, 3), dtype=np.uint8)
    x0, y0, x1, y1 = bbox
    y, x = np.mgrid[0:height, 0:width]
    cx, cy = (x0 + x1 - 1) / 2, (y0 + y1 - 1) / 2
    rx, ry = (x1 - x0) / 2, (y1 - y0) / 2
    mask = ((x - cx) / rx) ** 2 + ((y - cy) / ry) ** 2 <= 1.0
    mask &= (x >= x0) & (x < x1) & (y >= y0) & (y < y1)
    return rgb, mask


def _record(index: int, width: int, height: int, bbox) -> pix3d.Pix3DRecord:
    """A minimal record pointing at img/<index>.png and mask/<index>.png."""
    return pix3d.Pix3DRecord(
        index=index, img=f"img/{index}.png", category="chair", img_size=(width, height), mask=f"mask/{index}.png",
        model="model/none/model.obj", bbox=tuple(bbox), rot_mat=np.eye(3), trans_mat=np.zeros(3),
        focal_length=35.0, cam_position=np.zeros(3), inplane_rotation=0.0, truncated=False, occluded=False,
        slightly_occluded=False, raw={},
    )


def reference_preprocess(rgb: np.ndarray, mask: np.ndarray, bbox, size: int) -> np.ndarray:
    """``lmnet_lib.pix3d.preprocess`` on arrays: writes them as PNG files in a temporary folder."""
    height, width = mask.shape
    record = _record(0, width, height, bbox)
    with tempfile.TemporaryDirectory() as folder:
        root = Path(folder)
        (root / "img").mkdir()
        (root / "mask").mkdir()
        Image.fromarray(rgb).save(root / record.img)
        Image.fromarray(mask.astype(np.uint8) * 255).save(root / record.mask)
        return pix3d.preprocess(record, root, size)


def _object_box(image: np.ndarray):
    """(top, left, height, width) of the non-black pixels of an (S, S, 3) image, or None."""
    rows, cols = np.nonzero(image.any(axis=2))
    if rows.size == 0:
        return None
    return int(rows.min()), int(cols.min()), int(rows.max() - rows.min() + 1), int(cols.max() - cols.min() + 1)


def _diagnose_preprocess(got: np.ndarray, rgb, mask, bbox, size: int) -> str:
    """Say which step went wrong, from where the object sits in the student's image."""
    x0, y0, x1, y1 = bbox
    crop_h, crop_w = y1 - y0, x1 - x0
    longer = round(size * pix3d.OBJECT_FRACTION)
    ratio = longer / max(crop_h, crop_w)
    new_h, new_w = max(1, round(crop_h * ratio)), max(1, round(crop_w * ratio))
    floor_h, floor_w = max(1, int(crop_h * ratio)), max(1, int(crop_w * ratio))
    top, left = (size - new_h) // 2, (size - new_w) // 2
    want_box, got_box = (top, left, new_h, new_w), _object_box(got)
    where = (f"the resized crop should be {new_h} x {new_w} pixels at row {top}, column {left}; "
             f"the non-black part of yours is {got_box[2]} x {got_box[3]} at row {got_box[0]}, column {got_box[1]}"
             if got_box else "")
    if got_box is None:
        return "your image is all black"
    if got_box[2:] == (size, size):
        return (f"{where}: resize so that the LONGER side is round({size} * 93 / 128) = {longer} pixels, "
                "keeping the aspect ratio, then pad with black")
    if got_box != want_box:
        if abs(max(got_box[2:]) - longer) > 1:
            return f"{where}: the longer side should be round({size} * 93 / 128) = {longer} pixels"
        if got_box[2:] == (floor_h, floor_w) and (floor_h, floor_w) != (new_h, new_w):
            return f"{where}: round the new size to the nearest integer with round(), not down with int()"
        if got_box[2:] == (new_h, new_w):
            return (f"{where}: the padding: top = (size - new_h) // 2, left = (size - new_w) // 2 "
                    "(the extra pixel of an odd margin goes to the bottom/right)")
        return where
    region = got[top:top + new_h, left:left + new_w].astype(np.int64)
    unmasked = np.asarray(Image.fromarray(rgb[y0:y1, x0:x1]).resize((new_w, new_h), Image.BILINEAR), dtype=np.int64)
    if np.abs(region - unmasked).max() <= 1 and not mask[y0:y1, x0:x1].all():
        return "the background of the photo is still there: multiply the image by the mask BEFORE cropping"
    return ("the object is in the right place but its pixels differ: mask the full photo, crop, then resize with "
            "PIL's bilinear filter, Image.fromarray(crop).resize((new_w, new_h), Image.BILINEAR) "
            "(note PIL wants (width, height))")


def check_preprocess(preprocess_image) -> None:
    """Exercise 2: ``preprocess_image(rgb, mask, bbox, size) -> (size, size, 3) uint8``.

    rgb (H, W, 3) uint8, mask (H, W) bool, bbox (x0, y0, x1, y1) with x1, y1
    exclusive. Compared pixel by pixel (up to 1 grey level) with
    ``lmnet_lib.pix3d.preprocess`` on random photos with elliptic masks: wide
    and tall crops, odd margins, sizes 37, 64 and 128.
    """
    exercise = "Exercise 2 (preprocess)"
    for seed, (width, height, bbox, size) in enumerate(PREPROCESS_CASES):
        rgb, mask = _preprocess_input(width, height, bbox, seed)
        on_input = f"a {width}x{height} photo with bbox {list(bbox)} (crop {bbox[2] - bbox[0]}x{bbox[3] - bbox[1]}), size={size}"
        got = call_student(lambda: preprocess_image(rgb.copy(), mask.copy(), tuple(bbox), size), exercise, on_input)
        got = np.asarray(got)
        check_true(got.shape == (size, size, 3), exercise,
                   f"on {on_input}, expected an image of shape ({size}, {size}, 3), got shape {got.shape}")
        check_true(got.dtype == np.uint8, exercise,
                   f"on {on_input}, expected dtype uint8 (like the photo), got {got.dtype}")
        expected = reference_preprocess(rgb, mask, bbox, size)
        difference = np.abs(got.astype(np.int64) - expected.astype(np.int64))
        if difference.max() > 1:
            row, col, _ = np.unravel_index(int(np.argmax(difference)), difference.shape)
            raise ExerciseError(
                f"{exercise}: on {on_input}, pixel (row {row}, column {col}) should be {expected[row, col].tolist()}, "
                f"yours is {got[row, col].tolist()} ({int((difference.max(axis=2) > 1).sum())} pixels differ). Hint: "
                + _diagnose_preprocess(got, rgb, mask, bbox, size)
            )
    passed(exercise)


# --------------------------------------------------------------------------- #
# Exercise 1: the record filter
# --------------------------------------------------------------------------- #

def _raw_record(category: str, truncated: bool, occluded: bool, slightly_occluded: bool) -> dict:
    """A complete, valid pix3d.json record (a chair of the synthetic set's kind)."""
    return {
        "img": f"img/{category}/0001.png", "category": category, "img_size": [400, 300],
        "2d_keypoints": [[[100.0, 120.0], [-1.0, -1.0]]], "mask": f"mask/{category}/0001.png",
        "img_source": "synthetic", "model": f"model/{category}/M/model.obj", "model_raw": None,
        "model_source": "synthetic", "3d_keypoints": f"model/{category}/M/3d_keypoints.txt",
        "voxel": f"model/{category}/M/voxel.mat", "rot_mat": [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]],
        "trans_mat": [0.0, 0.0, 2.5], "focal_length": 35.0, "cam_position": [0.0, 0.0, -2.5],
        "inplane_rotation": 0.0, "truncated": truncated, "occluded": occluded,
        "slightly_occluded": slightly_occluded, "bbox": [120, 60, 280, 250],
    }


SELECTION_CASES = (
    ("chair", False, False, False),
    ("sofa", False, False, False),
    ("table", False, False, False),
    ("bed", False, False, False),
    ("desk", True, True, True),
    ("chair", True, False, False),
    ("sofa", False, True, False),
    ("table", False, False, True),
    ("chair", True, True, False),
    ("sofa", False, True, True),
    ("table", True, False, True),
)


def check_selection(selection) -> None:
    """Exercise 1: ``selection(raw, categories) -> None`` (kept) or the reason (str) to drop it.

    raw: one pix3d.json record (a dict). Compared with
    ``lmnet_lib.pix3d.selection_reason`` on every combination of category and
    flags: "category '<name>' not selected" first, then the first set flag
    among truncated, occluded, slightly_occluded (in that order).
    """
    exercise = "Exercise 1 (selection)"
    categories = pix3d.PAPER_CATEGORIES
    for index, case in enumerate(SELECTION_CASES):
        raw = _raw_record(*case)
        category, truncated, occluded, slightly = case
        on_input = (f"a {category!r} record with truncated={truncated}, occluded={occluded}, "
                    f"slightly_occluded={slightly} and categories={categories}")
        expected = pix3d.selection_reason(pix3d.parse_record(raw, index), categories)
        try:
            got = selection(dict(raw), categories)
        except NotImplementedError:
            raise
        except Exception as error:
            raise ExerciseError(f"{exercise}: on {on_input}, your function raised {type(error).__name__}: {error}") from error
        if got == expected:
            continue
        if expected is None:
            raise ExerciseError(f"{exercise}: on {on_input}, the record should be kept (return None), you returned {got!r}")
        if got is None:
            raise ExerciseError(f"{exercise}: on {on_input}, the record should be dropped with reason {expected!r}, "
                                "you kept it (returned None)")
        hint = ""
        if expected.startswith("category") and got in pix3d.FILTER_FLAGS:
            hint = ": check the category first, then the flags"
        elif got in pix3d.FILTER_FLAGS and expected in pix3d.FILTER_FLAGS:
            hint = f": several flags are set; report the first of {pix3d.FILTER_FLAGS} that is true"
        raise ExerciseError(f"{exercise}: on {on_input}, expected the reason {expected!r}, got {got!r}{hint}")
    passed(exercise)


# --------------------------------------------------------------------------- #
# Exercise 3: the per-category table
# --------------------------------------------------------------------------- #

def _rows() -> list:
    """Per-record scores with unequal category sizes, so a mean over records differs from Table 4's."""
    rng = np.random.default_rng(5)
    rows = []
    for category, count, level in (("chair", 5, 7.0), ("sofa", 2, 8.0), ("table", 1, 11.0)):
        for _ in range(count):
            rows.append({"category": category, "chamfer": float(level + rng.normal(0, 0.5)),
                         "emd": float(level + 2 + rng.normal(0, 0.5))})
    order = rng.permutation(len(rows))
    return [rows[i] for i in order]


def check_category_means(category_table) -> None:
    """Exercise 3: ``category_table(rows, categories) -> {cat: {"chamfer", "emd", "n"}, "mean": {...}}``.

    rows: [{"category", "chamfer", "emd"}, ...]. Compared with
    ``lmnet_lib.pix3d.category_means``: each category's mean and count, and
    "mean" = the mean of the category means (not of all records).
    """
    exercise = "Exercise 3 (category means)"
    rows = _rows()
    categories = pix3d.PAPER_CATEGORIES
    on_input = "8 records (5 chairs, 2 sofas, 1 table)"
    got = call_student(lambda: category_table([dict(r) for r in rows], categories), exercise, on_input)
    expected = pix3d.category_means(rows, categories)
    for key in list(categories) + ["mean"]:
        check_true(isinstance(got, dict) and key in got, exercise, f"on {on_input}, expected a row {key!r} in the table, "
                   f"got keys {sorted(got) if isinstance(got, dict) else type(got).__name__}")
        for metric in ("chamfer", "emd", "n"):
            check_true(metric in got[key], exercise, f"on {on_input}, row {key!r} has no {metric!r} entry")
        if got[key]["n"] != expected[key]["n"]:
            raise ExerciseError(f"{exercise}: on {on_input}, row {key!r}: expected n = {expected[key]['n']}, "
                                f"got {got[key]['n']}")
        for metric in ("chamfer", "emd"):
            value, want = got[key][metric], expected[key][metric]
            if isinstance(value, (int, float, np.floating)) and math.isclose(value, want, rel_tol=1e-9, abs_tol=1e-12):
                continue
            hint = ""
            over_records = float(np.mean([r[metric] for r in rows]))
            if key == "mean" and isinstance(value, (int, float, np.floating)) and math.isclose(value, over_records, rel_tol=1e-9):
                hint = (": that is the mean over all 8 records; Table 4's mean is the mean of the three category "
                        "means, so each category counts the same however many records it has")
            raise ExerciseError(f"{exercise}: on {on_input}, row {key!r}: expected {metric} = {want:.6f}, "
                                f"got {value!r}{hint}")
    passed(exercise)
