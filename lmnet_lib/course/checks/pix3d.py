"""Checks for the exercises of ``notebooks/07_pix3d_evaluation.ipynb``.

- ``check_preprocess``  3D-LMNet's input image from a photo, its mask and
  its bbox: mask -> crop -> resize (longer side 93/128 of the size) -> centre pad;
- ``check_table4``      Table 4 from scratch: the evaluation protocol for one
  (prediction, ground truth) pair (``check_score_pair``: renormalise,
  subsample, ICP or not, Chamfer and EMD x100) and the per-category table
  (``check_category_means``: the mean of the category means).
- ``check_project``     Pix3D's camera: model-frame points -> pixels
  (X_cam = R X + t, u = W/2 - f X_cam/Z_cam, v = H/2 - f Y_cam/Z_cam,
  f = focal_length * W / 32).

Each check calls the student's function on small fixed inputs, compares with
``lmnet_lib.pix3d`` / ``lmnet_lib.metrics.evaluate`` (computed outside the
guard) and with cases worked out by hand, and raises ``ExerciseError`` with
what was expected, on which input and what came back. While the student's
code runs, ``pix3d.preprocess``, ``metrics.evaluate``, ``pix3d.evaluate_pix3d``,
``pix3d.category_means``, ``conventions.score``, ``pix3d_records.project_points``
and ``pix3d_records.project`` raise ``ExerciseError``.
"""

from __future__ import annotations

import math
import tempfile
from pathlib import Path

import numpy as np
from PIL import Image

from lmnet_lib import conventions, metrics, pix3d, pix3d_records
from lmnet_lib.course.checks.common import ExerciseError, _as_numpy, call_student, check_true, passed
from lmnet_lib.geometry import normalize_unit_box, rotation_matrix

PREPROCESS_FUNCTIONS = (pix3d.preprocess, pix3d._resized_shape)
PROTOCOL_FUNCTIONS = (
    metrics.evaluate,
    metrics._evaluate_pair,
    pix3d.evaluate_pix3d,
    pix3d.category_means,
    conventions.score,
    conventions.prepare,
)
# lmnet_lib.pix3d does not re-export these; blocking the functions themselves blocks every name bound to them.
PROJECT_FUNCTIONS = (pix3d_records.project_points, pix3d_records.project)

# --------------------------------------------------------------------------- #
# Exercise 1: preprocessing
# --------------------------------------------------------------------------- #

# (image width, height, bbox, output size): a wide and a tall object, odd
# margins (so the extra padding pixel must go to the bottom/right), a crop at
# the image border, the course's 64 x 64 and the paper's 128 x 128.
PREPROCESS_CASES = (
    (90, 60, (10, 12, 81, 47), 64),  # wide: 71 x 35
    (70, 96, (20, 5, 47, 90), 64),  # tall: 27 x 85
    (80, 80, (0, 30, 80, 80), 128),  # at the border, wide: 80 x 50
    (50, 70, (7, 3, 40, 66), 37),  # an odd size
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


def _record(index: int, width: int, height: int, bbox) -> pix3d_records.Pix3DRecord:
    """A minimal record pointing at img/<index>.png and mask/<index>.png."""
    return pix3d_records.Pix3DRecord(
        index=index,
        img=f"img/{index}.png",
        category="chair",
        img_size=(width, height),
        mask=f"mask/{index}.png",
        model="model/none/model.obj",
        bbox=tuple(bbox),
        rot_mat=np.eye(3),
        trans_mat=np.zeros(3),
        focal_length=35.0,
        cam_position=np.zeros(3),
        inplane_rotation=0.0,
        truncated=False,
        occluded=False,
        slightly_occluded=False,
        raw={},
    )


def reference_preprocess(rgb: np.ndarray, mask: np.ndarray, bbox, size: int, resize: str = "pillow") -> np.ndarray:
    """``lmnet_lib.pix3d.preprocess`` on arrays: writes them as PNG files in a temporary folder."""
    height, width = mask.shape
    record = _record(0, width, height, bbox)
    with tempfile.TemporaryDirectory() as folder:
        root = Path(folder)
        (root / "img").mkdir()
        (root / "mask").mkdir()
        Image.fromarray(rgb).save(root / record.img)
        Image.fromarray(mask.astype(np.uint8) * 255).save(root / record.mask)
        return pix3d.preprocess(record, root, size, resize=resize)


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
    where = (
        f"the resized crop should be {new_h} x {new_w} pixels at row {top}, column {left}; "
        f"the non-black part of yours is {got_box[2]} x {got_box[3]} at row {got_box[0]}, column {got_box[1]}"
        if got_box
        else ""
    )
    if got_box is None:
        return "your image is all black"
    if got_box[2:] == (size, size):
        return (
            f"{where}: resize so that the LONGER side is round({size} * 93 / 128) = {longer} pixels, "
            "keeping the aspect ratio, then pad with black"
        )
    if got_box != want_box:
        if abs(max(got_box[2:]) - longer) > 1:
            return f"{where}: the longer side should be round({size} * 93 / 128) = {longer} pixels"
        if got_box[2:] == (floor_h, floor_w) and (floor_h, floor_w) != (new_h, new_w):
            return f"{where}: round the new size to the nearest integer with round(), not down with int()"
        if got_box[2:] == (new_h, new_w):
            return (
                f"{where}: the padding: top = (size - new_h) // 2, left = (size - new_w) // 2 "
                "(the extra pixel of an odd margin goes to the bottom/right)"
            )
        return where
    region = got[top : top + new_h, left : left + new_w].astype(np.int64)
    unmasked = np.asarray(Image.fromarray(rgb[y0:y1, x0:x1]).resize((new_w, new_h), Image.BILINEAR), dtype=np.int64)
    if np.abs(region - unmasked).max() <= 1 and not mask[y0:y1, x0:x1].all():
        return "the background of the photo is still there: multiply the image by the mask BEFORE cropping"
    return (
        "the object is in the right place but its pixels differ: mask the full photo, crop, then resize with "
        "PIL's bilinear filter, Image.fromarray(crop).resize((new_w, new_h), Image.BILINEAR) "
        "(note PIL wants (width, height))"
    )


def check_preprocess(preprocess_image) -> None:
    """Exercise 1: ``preprocess_image(rgb, mask, bbox, size) -> (size, size, 3) uint8``.

    rgb (H, W, 3) uint8, mask (H, W) bool, bbox (x0, y0, x1, y1) with x1, y1
    exclusive. Compared pixel by pixel with ``lmnet_lib.pix3d.preprocess`` on
    random photos with elliptic masks: wide and tall crops, odd margins, sizes
    37, 64 and 128. Either resize is accepted:
    Pillow's antialiased BILINEAR (up to 1 grey level), or the released code's
    ``cv2.resize`` without antialiasing (``pix3d.resize_bilinear_no_antialias``;
    up to 2 levels: OpenCV blends in fixed point).
    """
    exercise = "Exercise 1 (preprocess)"
    for seed, (width, height, bbox, size) in enumerate(PREPROCESS_CASES):
        rgb, mask = _preprocess_input(width, height, bbox, seed)
        on_input = (
            f"a {width}x{height} photo with bbox {list(bbox)} "
            f"(crop {bbox[2] - bbox[0]}x{bbox[3] - bbox[1]}), size={size}"
        )
        got = call_student(
            lambda: preprocess_image(rgb.copy(), mask.copy(), tuple(bbox), size),
            exercise,
            on_input,
            blocked=PREPROCESS_FUNCTIONS,
        )
        got = np.asarray(got)
        check_true(
            got.shape == (size, size, 3),
            exercise,
            f"on {on_input}, expected an image of shape ({size}, {size}, 3), got shape {got.shape}",
        )
        check_true(
            got.dtype == np.uint8, exercise, f"on {on_input}, expected dtype uint8 (like the photo), got {got.dtype}"
        )
        expected = reference_preprocess(rgb, mask, bbox, size)
        difference = np.abs(got.astype(np.int64) - expected.astype(np.int64))
        released = np.abs(
            got.astype(np.int64) - reference_preprocess(rgb, mask, bbox, size, "released").astype(np.int64)
        )
        if difference.max() > 1 and released.max() > 2:  # neither Pillow's resize nor the released cv2 one
            row, col, _ = np.unravel_index(int(np.argmax(difference)), difference.shape)
            raise ExerciseError(
                f"{exercise}: on {on_input}, pixel (row {row}, column {col}) should be {expected[row, col].tolist()}, "
                f"yours is {got[row, col].tolist()} "
                f"({int((difference.max(axis=2) > 1).sum())} pixels differ from Pillow's BILINEAR resize, "
                f"{int((released.max(axis=2) > 2).sum())} from the released cv2.resize). Hint: "
                + _diagnose_preprocess(got, rgb, mask, bbox, size)
            )
    passed(exercise)


# --------------------------------------------------------------------------- #
# Exercise 3: Table 4 from scratch
# --------------------------------------------------------------------------- #


def _rows() -> list:
    """Per-record scores with unequal category sizes, so a mean over records differs from Table 4's."""
    rng = np.random.default_rng(5)
    rows = []
    for category, count, level in (("chair", 5, 7.0), ("sofa", 2, 8.0), ("table", 1, 11.0)):
        for _ in range(count):
            rows.append(
                {
                    "category": category,
                    "chamfer": float(level + rng.normal(0, 0.5)),
                    "emd": float(level + 2 + rng.normal(0, 0.5)),
                }
            )
    order = rng.permutation(len(rows))
    return [rows[i] for i in order]


def check_category_means(
    category_table, exercise: str = "Exercise 3 (Table 4: category means)", announce: bool = True
) -> None:
    """Part 2 of exercise 2: ``category_table(rows, categories) -> {cat: {"chamfer", "emd", "n"}, "mean": {...}}``.

    rows: [{"category", "chamfer", "emd"}, ...]. Compared with
    ``lmnet_lib.pix3d.category_means``: each category's mean and count, and
    "mean" = the mean of the category means (not of all records).
    """
    rows = _rows()
    categories = pix3d_records.PAPER_CATEGORIES
    on_input = "8 records (5 chairs, 2 sofas, 1 table)"
    got = call_student(
        lambda: category_table([dict(r) for r in rows], categories), exercise, on_input, blocked=PROTOCOL_FUNCTIONS
    )
    expected = pix3d.category_means(rows, categories)
    for key in list(categories) + ["mean"]:
        check_true(
            isinstance(got, dict) and key in got,
            exercise,
            f"on {on_input}, expected a row {key!r} in the table, "
            f"got keys {sorted(got) if isinstance(got, dict) else type(got).__name__}",
        )
        for metric in ("chamfer", "emd", "n"):
            check_true(metric in got[key], exercise, f"on {on_input}, row {key!r} has no {metric!r} entry")
        if got[key]["n"] != expected[key]["n"]:
            raise ExerciseError(
                f"{exercise}: on {on_input}, row {key!r}: expected n = {expected[key]['n']}, got {got[key]['n']}"
            )
        for metric in ("chamfer", "emd"):
            value, want = got[key][metric], expected[key][metric]
            if isinstance(value, (int, float, np.floating)) and math.isclose(value, want, rel_tol=1e-9, abs_tol=1e-12):
                continue
            hint = ""
            over_records = float(np.mean([r[metric] for r in rows]))
            if (
                key == "mean"
                and isinstance(value, (int, float, np.floating))
                and math.isclose(value, over_records, rel_tol=1e-9)
            ):
                hint = (
                    ": that is the mean over all 8 records; Table 4's mean is the mean of the three category "
                    "means, so each category counts the same however many records it has"
                )
            raise ExerciseError(
                f"{exercise}: on {on_input}, row {key!r}: expected {metric} = {want:.6f}, got {value!r}{hint}"
            )
    if announce:
        passed(exercise)


# Worked out by hand (all on the x axis, already in the unit box): pred at -0.5, -0.1, 0.1, 0.5 and gt at
# -0.5, -0.25, 0.25, 0.5. Each direction's nearest-neighbour distances are 0, 0.15, 0.15, 0 (mean 0.075), so
# Chamfer = 100 (0.075 + 0.075) = 15; the sorted matching is the best bijection, EMD = 100 x 0.075 = 7.5.
# ICP leaves this symmetric pair where it is.
SCORE_GOLDEN = (
    np.array([[-0.5, 0, 0], [-0.1, 0, 0], [0.1, 0, 0], [0.5, 0, 0]]),
    np.array([[-0.5, 0, 0], [-0.25, 0, 0], [0.25, 0, 0], [0.5, 0, 0]]),
    4,
    15.0,
    7.5,
)


def _protocol_pair(seed: int):
    """A prediction-like pair: gt (256 points) and a turned, shifted, rescaled noisy copy with 300 points."""
    rng = np.random.default_rng(seed)
    gt = rng.normal(size=(256, 3)) * np.array([0.5, 0.3, 0.2])
    extra = gt[rng.integers(0, 256, size=44)] + rng.normal(size=(44, 3)) * 0.05
    pred = np.concatenate([gt, extra]) + rng.normal(size=(300, 3)) * 0.03
    pred = (pred @ rotation_matrix("y", 8.0).T) * 1.7 + np.array([0.4, -0.2, 0.1])
    return pred, gt


def _score_variants(pred, gt, seed, align, n_points) -> dict:
    """What typical mistakes give, for the hints."""

    def finish(p, g, aligned_gt=False, squared=False, scale=100.0):
        if align:
            if aligned_gt:
                g = metrics.icp(g, p)[0]
            else:
                p = metrics.icp(p, g)[0]
        cd = metrics.chamfer_distance(p, g, squared=squared, reduction="mean")
        return scale * float(cd), scale * float(metrics.emd(p, g))

    def cut(cloud, rng):
        return cloud[rng.permutation(len(cloud))[:n_points]] if len(cloud) > n_points else cloud

    rng = np.random.default_rng([seed, 0])
    p_norm, g_norm = normalize_unit_box(pred), normalize_unit_box(gt)
    p_cut, g_cut = cut(p_norm, rng), cut(g_norm, rng)
    rng = np.random.default_rng([seed, 0])
    late_p, late_g = cut(pred, rng), cut(gt, rng)
    return {
        "your scores are not multiplied by 100 (the tables report x100)": finish(p_cut, g_cut, scale=1.0),
        (
            "you normalised after subsampling: renormalise the full clouds first, then cut the prediction to n_points"
        ): finish(normalize_unit_box(late_p), normalize_unit_box(late_g)),
        "your Chamfer uses squared distances; the tables use Euclidean ones (squared=False)": finish(
            p_cut, g_cut, squared=True
        ),
        (
            "your ICP moved the ground truth onto the prediction; the course moves the prediction onto the ground truth"
        ): finish(p_cut, g_cut, aligned_gt=True),
        "you did not renormalise the clouds (bounding box centred, longest side 1)": finish(late_p, late_g),
    }


def check_score_pair(score_pair, exercise: str = "Exercise 3 (Table 4: score one pair)", announce: bool = True) -> None:
    """Part 1 of exercise 2: ``score_pair(pred, gt, rng, align=True, n_points=1024) -> (chamfer, emd)``.

    The protocol of ``lmnet_lib.metrics.evaluate`` for one pair: renormalise
    both clouds (bounding box centred, longest side 1), cut each cloud larger
    than n_points to n_points with ``cloud[rng.permutation(len(cloud))[:n_points]]``
    (the prediction first), ICP the prediction onto the ground truth if
    ``align``, then the tables' Chamfer (Euclidean, mean per direction,
    summed) and the exact EMD, both x100. Checked on a pair worked out by
    hand (Chamfer 15, EMD 7.5) and on prediction-like pairs against
    ``evaluate`` with and without ICP (3D-LMNet's protocol and Pix3D's own).
    """
    pred, gt, n, chamfer, earth = SCORE_GOLDEN
    for align in (True, False):
        on_input = f"pred x = [-0.5, -0.1, 0.1, 0.5], gt x = [-0.5, -0.25, 0.25, 0.5], n_points=4, align={align}"
        got = call_student(
            lambda: score_pair(pred.copy(), gt.copy(), np.random.default_rng(0), align=align, n_points=n),
            exercise,
            on_input,
            blocked=PROTOCOL_FUNCTIONS,
        )
        values = _pair(got, exercise, on_input)
        if not (math.isclose(values[0], chamfer, rel_tol=1e-6) and math.isclose(values[1], earth, rel_tol=1e-6)):
            hint = ""
            if math.isclose(values[0], chamfer / 100, rel_tol=1e-6):
                hint = "; the tables report x100"
            elif math.isclose(values[0], 100 * 0.0225, rel_tol=1e-6):
                hint = "; 2.25 is the Chamfer of squared distances: take Euclidean ones"
            raise ExerciseError(
                f"{exercise}: on {on_input}, expected (Chamfer, EMD) = ({chamfer}, {earth}): every "
                f"nearest-neighbour distance is 0 or 0.15, got ({values[0]:.6g}, {values[1]:.6g}){hint}"
            )
    for seed, align in ((0, True), (1, False)):
        pred, gt = _protocol_pair(seed)
        on_input = (
            f"a prediction of 300 points and a ground truth of 256 (seed {seed}), rng = "
            f"np.random.default_rng([{seed}, 0]), align={align}, n_points=256"
        )
        got = call_student(
            lambda: score_pair(pred.copy(), gt.copy(), np.random.default_rng([seed, 0]), align=align, n_points=256),
            exercise,
            on_input,
            blocked=PROTOCOL_FUNCTIONS,
        )
        values = _pair(got, exercise, on_input)
        expected = metrics.evaluate([pred], [gt], n_points=256, align=align, seed=seed, workers=1)
        want = (float(expected["chamfer"][0]), float(expected["emd"][0]))
        if not all(math.isclose(a, b, rel_tol=1e-6, abs_tol=1e-9) for a, b in zip(values, want)):
            hint = ""
            for text, variant in _score_variants(pred, gt, seed, align, 256).items():
                if all(math.isclose(a, b, rel_tol=1e-6) for a, b in zip(values, variant)):
                    hint = f": {text}"
                    break
            raise ExerciseError(
                f"{exercise}: on {on_input}, expected (Chamfer, EMD) = ({want[0]:.4f}, {want[1]:.4f}) "
                f"x100, got ({values[0]:.4f}, {values[1]:.4f}){hint}"
            )
    if announce:
        passed(exercise)


def _pair(got, exercise: str, on_input: str) -> tuple:
    check_true(
        isinstance(got, (tuple, list)) and len(got) == 2,
        exercise,
        f"on {on_input}, expected a pair (chamfer, emd), got {type(got).__name__}",
    )
    try:
        return tuple(float(np.asarray(v.detach() if hasattr(v, "detach") else v)) for v in got)
    except (TypeError, ValueError):
        raise ExerciseError(f"{exercise}: on {on_input}, expected two numbers, got {got!r}") from None


def check_table4(score_pair, category_table) -> None:
    """Exercise 3: Table 4 from scratch: ``check_score_pair`` then ``check_category_means``."""
    check_score_pair(score_pair, announce=False)
    check_category_means(category_table, announce=False)
    passed("Exercise 3 (Table 4)")


# --------------------------------------------------------------------------- #
# Exercise 2: the camera projection
# --------------------------------------------------------------------------- #

# Worked out by hand: R = I, t = 0, focal_length 32 mm on a 100 x 60 image, so f = 32 * 100 / 32 = 100 pixels.
# (0, 0, 5) is on the optical axis: the image centre (50, 30); (1, 0, 2): u = 50 - 100 * 1/2 = 0;
# (0, 1, 4): v = 30 - 100 * 1/4 = 5.
PROJECT_GOLDEN = (
    np.array([[0.0, 0.0, 5.0], [1.0, 0.0, 2.0], [0.0, 1.0, 4.0]]),
    np.array([[50.0, 30.0], [0.0, 30.0], [50.0, 5.0]]),
)

# (rotations applied in order, trans_mat, focal_length in mm, img_size (W, H)): none of the images is square (so
# W and H cannot be mixed up unnoticed), none of the rotations but the first is symmetric (so R and R^T differ).
PROJECT_CAMERAS = (
    ((("y", 30.0), ("x", -15.0)), (0.1, -0.2, 2.5), 50.0, (90, 160)),  # tall
    ((("x", 20.0), ("y", -140.0), ("z", 10.0)), (-0.05, 0.1, 3.2), 35.0, (320, 240)),  # wide, like Pix3D's photos
    (None, (0.3, 0.2, 4.0), 28.0, (137, 101)),  # a random rotation, odd sizes
)
N_PROJECT_POINTS = 50


def _camera_rotation(turns, seed: int) -> np.ndarray:
    """The product of the turns (the first applied first), or a random rotation when turns is None."""
    if turns is None:
        q, r = np.linalg.qr(np.random.default_rng(seed).normal(size=(3, 3)))
        q = q * np.sign(np.diag(r))
        return q if np.linalg.det(q) > 0 else -q
    rotation = np.eye(3)
    for axis, degrees in turns:
        rotation = rotation_matrix(axis, degrees) @ rotation
    return rotation


def _points_in_front(rot_mat, trans_mat, n: int, seed: int) -> np.ndarray:
    """n model-frame points that the camera sees at depths 1.5 to 5, inside a 60 degree cone."""
    rng = np.random.default_rng([seed, 3])
    depth = rng.uniform(1.5, 5.0, size=n)
    camera = np.stack([rng.uniform(-0.5, 0.5, n) * depth, rng.uniform(-0.5, 0.5, n) * depth, depth], axis=1)
    return (camera - np.asarray(trans_mat)) @ rot_mat  # X = R^T (X_cam - t), for row vectors


def _projection_variants(points, rot_mat, trans_mat, focal_length, img_size) -> dict:
    """What the usual mistakes give, for the hints: {hint: (N, 2) pixels}."""
    width, height = img_size
    points, rot_mat, trans_mat = np.asarray(points, float), np.asarray(rot_mat, float), np.asarray(trans_mat, float)

    def pixels(rotate="R", f=None, centre=(width / 2, height / 2), signs=(-1, -1), divide=True):
        if rotate == "R":
            camera = points @ rot_mat.T + trans_mat
        elif rotate == "R^T":
            camera = points @ rot_mat + trans_mat
        else:  # the translation before the rotation
            camera = (points + trans_mat) @ rot_mat.T
        f = focal_length * width / pix3d_records.SENSOR_WIDTH_MM if f is None else f
        depth = camera[:, 2] if divide else 1.0
        return np.stack(
            [centre[0] + signs[0] * f * camera[:, 0] / depth, centre[1] + signs[1] * f * camera[:, 1] / depth], axis=1
        )

    right = pixels()
    return {
        "the sign of u: u = W/2 - f X_cam/Z_cam (the camera's x axis points LEFT, image u grows to the right)": pixels(
            signs=(1, -1)
        ),
        "the sign of v: v = H/2 - f Y_cam/Z_cam (the camera's y axis points UP, image v grows DOWNWARDS)": pixels(
            signs=(-1, 1)
        ),
        "the signs of u and v: both have a minus, u = W/2 - f X_cam/Z_cam and v = H/2 - f Y_cam/Z_cam": pixels(
            signs=(1, 1)
        ),
        (
            "the focal length is in mm: convert it to pixels first, f = focal_length * W / 32 "
            "(a 32 mm wide sensor spans the W pixels of the image)"
        ): pixels(f=focal_length),
        (
            "f in pixels scales with the image WIDTH: f = focal_length * W / 32, not focal_length * H / 32 "
            "(the 32 mm are the sensor's width)"
        ): pixels(f=focal_length * height / pix3d_records.SENSOR_WIDTH_MM),
        ("img_size is (W, H), the width first (as in pix3d.json and PIL), not (H, W) like an array's shape"): pixels(
            f=focal_length * height / pix3d_records.SENSOR_WIDTH_MM, centre=(height / 2, width / 2)
        ),
        (
            "rot_mat is transposed: X_cam = rot_mat @ X + trans_mat for each point; with one point per row that is "
            "points @ rot_mat.T + trans_mat, not points @ rot_mat"
        ): pixels(rotate="R^T"),
        "u and v are swapped: return the columns (u, v), u (the column, from W) first": right[:, ::-1],
        "rotate first, then translate: X_cam = rot_mat @ X + trans_mat, not rot_mat @ (X + trans_mat)": pixels(
            rotate="t first"
        ),
        "the perspective divide is missing: divide X_cam and Y_cam by Z_cam": pixels(divide=False),
        (
            "the principal point: add W/2 to u and H/2 to v (a point on the optical axis lands on the image centre)"
        ): pixels(centre=(0.0, 0.0)),
    }


def _project_shape(got, n: int, exercise: str, on_input: str) -> np.ndarray:
    try:
        array = _as_numpy(got).astype(np.float64)
    except (TypeError, ValueError):
        raise ExerciseError(f"{exercise}: on {on_input}, expected an (N, 2) array, got {type(got).__name__}") from None
    if array.shape != (n, 2):
        if array.shape == (2, n):
            hint = "one row (u, v) per point: stack the columns with np.stack([u, v], axis=1), not axis=0"
        elif array.shape == (n, 3):
            hint = "return only (u, v), two columns, not three"
        else:
            hint = "one row (u, v) per point of the input"
        raise ExerciseError(
            f"{exercise}: on {on_input}, expected an array of shape ({n}, 2), got shape {array.shape}. Hint: {hint}"
        )
    if not np.all(np.isfinite(array)):
        raise ExerciseError(f"{exercise}: on {on_input}, your pixels contain NaN or inf")
    return array


def _compare_projection(got, expected, points, camera, exercise: str, on_input: str) -> None:
    """Raise ExerciseError unless got matches expected; name the worst point and the mistake it looks like."""
    wrong = ~np.isclose(got, expected, rtol=1e-6, atol=1e-6).all(axis=1)
    if not wrong.any():
        return
    worst = int(np.argmax(np.abs(got - expected).max(axis=1)))
    hint = next(
        (
            text
            for text, variant in _projection_variants(points, *camera).items()
            if np.allclose(got, variant, rtol=1e-6, atol=1e-6)
        ),
        "follow the formula step by step: X_cam = rot_mat @ X + trans_mat, f = focal_length * W / 32, "
        "u = W/2 - f X_cam/Z_cam, v = H/2 - f Y_cam/Z_cam",
    )
    raise ExerciseError(
        f"{exercise}: on {on_input}, point {worst} {np.round(points[worst], 4).tolist()} should land on pixel "
        f"(u, v) = ({expected[worst, 0]:.4f}, {expected[worst, 1]:.4f}), yours is "
        f"({got[worst, 0]:.4f}, {got[worst, 1]:.4f}) ({int(wrong.sum())} of {len(points)} points differ). "
        f"Hint: {hint}"
    )


def check_project(project_points) -> None:
    """Exercise 2: ``project_points(points, rot_mat, trans_mat, focal_length, img_size) -> (N, 2)`` pixels.

    Pix3D's camera: X_cam = rot_mat @ X + trans_mat, u = W/2 - f X_cam/Z_cam,
    v = H/2 - f Y_cam/Z_cam with f = focal_length * W / 32 and img_size = (W, H).
    Checked on three points worked out by hand, then on random points in
    front of three cameras (turned about two or three axes or at random,
    shifted, 28 to 50 mm, tall, wide and odd-sized images) against
    ``pix3d_records.project_points``. A wrong answer that matches a usual
    mistake (a sign of u or v, f left in mm or scaled by H, img_size read as
    (H, W), rot_mat transposed, u and v swapped, the translation before the
    rotation, no perspective divide, no image centre) is named.
    """
    exercise = "Exercise 2 (camera projection)"
    points, want = PROJECT_GOLDEN
    camera = (np.eye(3), np.zeros(3), 32.0, (100, 60))
    on_input = (
        "points [[0, 0, 5], [1, 0, 2], [0, 1, 4]], rot_mat = identity, trans_mat = 0, focal_length = 32 mm, "
        "img_size = (100, 60) (so f = 100 pixels)"
    )
    got = call_student(
        lambda: project_points(points.copy(), camera[0].copy(), camera[1].copy(), camera[2], camera[3]),
        exercise,
        on_input,
        blocked=PROJECT_FUNCTIONS,
    )
    _compare_projection(_project_shape(got, len(points), exercise, on_input), want, points, camera, exercise, on_input)
    for seed, (turns, trans_mat, focal_length, img_size) in enumerate(PROJECT_CAMERAS):
        rot_mat = _camera_rotation(turns, seed)
        trans_mat = np.array(trans_mat)
        points = _points_in_front(rot_mat, trans_mat, N_PROJECT_POINTS, seed)
        expected = pix3d_records.project_points(points, rot_mat, trans_mat, focal_length, img_size)
        turned = (
            "a random rotation"
            if turns is None
            else "a camera turned " + ", then ".join(f"{degrees:g} deg about {axis}" for axis, degrees in turns)
        )
        on_input = (
            f"{N_PROJECT_POINTS} points in front of {turned}, trans_mat = {trans_mat.tolist()}, "
            f"focal_length = {focal_length:g} mm, img_size = {img_size}"
        )
        got = call_student(
            lambda: project_points(points.copy(), rot_mat.copy(), trans_mat.copy(), focal_length, img_size),
            exercise,
            on_input,
            blocked=PROJECT_FUNCTIONS,
        )
        got = _project_shape(got, len(points), exercise, on_input)
        _compare_projection(got, expected, points, (rot_mat, trans_mat, focal_length, img_size), exercise, on_input)
    passed(exercise)
