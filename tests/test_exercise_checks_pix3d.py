"""The checks of notebook 07's exercises.

For each exercise: the notebook's own solution passes; a submission that
calls the library's version fails (the library is unavailable inside the
check); typical wrong answers fail with a message that says what went wrong.
"""

import dataclasses
from pathlib import Path

import numpy as np
import pytest
import torch
from PIL import Image

from lmnet_lib import metrics, pix3d, pix3d_records
from lmnet_lib.course.checks import pix3d as checks
from lmnet_lib.course.checks.common import ExerciseError
from lmnet_lib.course.exercises import solution_namespace
from lmnet_lib.geometry import normalize_unit_box

NOTEBOOK = Path(__file__).resolve().parents[1] / "notebooks" / "07_pix3d_evaluation.ipynb"


@pytest.fixture(scope="module")
def solutions():
    return solution_namespace(
        NOTEBOOK,
        "07_pix3d_evaluation_ex1_solution",
        "07_pix3d_evaluation_ex3_solution",
        "07_pix3d_evaluation_ex2_solution",
    )


def test_the_notebooks_solutions_pass(solutions, capsys):
    checks.check_preprocess(solutions["preprocess_image"])
    checks.check_table4(solutions["score_pair"], solutions["category_table"])
    checks.check_project(solutions["project_points"])
    assert capsys.readouterr().out.splitlines() == [
        "Exercise 1 (preprocess): all checks passed",
        "Exercise 3 (Table 4): all checks passed",
        "Exercise 2 (camera projection): all checks passed",
    ]


def library_score(pred, gt, rng, align=True, n_points=1024):
    scores = metrics.evaluate([pred], [gt], n_points=n_points, align=align, workers=1)
    return float(scores["chamfer"][0]), float(scores["emd"][0])


@pytest.mark.parametrize(
    "check, arguments",
    [
        (checks.check_preprocess, (checks.reference_preprocess,)),
        (checks.check_table4, (library_score, lambda rows, categories: None)),
        (checks.check_category_means, (pix3d.category_means,)),
        (checks.check_project, (pix3d_records.project_points,)),
    ],
)
def test_calling_the_library_fails(check, arguments):
    with pytest.raises(ExerciseError, match="the library's version may not be called here"):
        check(*arguments)
    assert pix3d.category_means([{"category": "chair", "chamfer": 1.0, "emd": 2.0}], ("chair",))["mean"]["n"] == 1


# ----------------------------------------------------------------- Exercise 1 (preprocess)


def preprocess_image(
    rgb, mask, bbox, size, rounding=round, mask_first=True, pad="centre", fraction=93 / 128, resize="pillow"
):
    """The notebook's solution, with switches for the usual mistakes (and the released code's resize)."""
    x0, y0, x1, y1 = bbox
    image = rgb * mask[:, :, None] if mask_first else rgb
    crop = image[y0:y1, x0:x1]
    height, width = crop.shape[:2]
    longer = round(size * fraction)
    ratio = longer / max(height, width)
    new_h, new_w = max(1, rounding(height * ratio)), max(1, rounding(width * ratio))
    if resize == "pillow":
        resized = np.asarray(Image.fromarray(crop).resize((new_w, new_h), Image.BILINEAR))
    elif resize == "released":  # cv2.resize(crop, (new_w, new_h)) in the released code: no antialiasing
        resized = pix3d.resize_bilinear_no_antialias(crop, new_w, new_h)
    else:  # nearest neighbour: neither
        resized = np.asarray(Image.fromarray(crop).resize((new_w, new_h), Image.NEAREST))
    out = np.zeros((size, size, 3), dtype=np.uint8)
    if pad == "centre":
        top, left = (size - new_h) // 2, (size - new_w) // 2
    else:  # the extra pixel at the top/left
        top, left = (size - new_h + 1) // 2, (size - new_w + 1) // 2
    out[top : top + new_h, left : left + new_w] = resized
    return out


def test_preprocess_reference_passes(capsys):
    checks.check_preprocess(preprocess_image)
    assert "all checks passed" in capsys.readouterr().out


def test_preprocess_accepts_the_released_resize_too(capsys):
    """The released code resizes with cv2.resize (bilinear, no antialiasing): accepted, within 2 grey levels."""
    checks.check_preprocess(lambda r, m, b, s: preprocess_image(r, m, b, s, resize="released"))
    assert "all checks passed" in capsys.readouterr().out
    # The two resizes really differ on these inputs (noise, shrunk): accepting one is not accepting anything.
    rgb, mask = checks._preprocess_input(90, 60, (10, 12, 81, 47), 0)
    pillow = checks.reference_preprocess(rgb, mask, (10, 12, 81, 47), 64).astype(int)
    released = checks.reference_preprocess(rgb, mask, (10, 12, 81, 47), 64, "released").astype(int)
    assert np.abs(pillow - released).max() > 20
    with pytest.raises(ExerciseError, match="from the released cv2.resize"):
        checks.check_preprocess(lambda r, m, b, s: preprocess_image(r, m, b, s, resize="nearest"))


def test_released_resize_samples_four_neighbours_at_half_pixel_centres():
    image = np.arange(16, dtype=np.uint8).reshape(4, 4, 1) * 10
    half = pix3d.resize_bilinear_no_antialias(image, 2, 2)
    # Output pixel (0, 0) maps to input (0.5, 0.5): the mean of rows 0-1 x columns 0-1.
    assert half[0, 0, 0] == round((0 + 10 + 40 + 50) / 4)
    assert pix3d.resize_bilinear_no_antialias(image, 4, 4).tolist() == image.tolist()  # same size: unchanged
    up = pix3d.resize_bilinear_no_antialias(image, 8, 8)
    assert up[0, 0, 0] == 0 and up[-1, -1, 0] == 150  # clamped at the borders


def test_reference_preprocess_is_lmnet_lib_preprocess_on_arrays():
    rgb, mask = checks._preprocess_input(90, 60, (10, 12, 81, 47), 0)
    image = checks.reference_preprocess(rgb, mask, (10, 12, 81, 47), 64)
    assert image.shape == (64, 64, 3) and image.dtype == np.uint8
    rows, cols = np.nonzero(image.any(axis=2))
    assert cols.max() - cols.min() + 1 == round(64 * 93 / 128)  # the wide crop's longer side


@pytest.mark.parametrize(
    "wrong, message",
    [
        (lambda r, m, b, s: preprocess_image(r, m, b, s, mask_first=False), "multiply the image by the mask"),
        (lambda r, m, b, s: preprocess_image(r, m, b, s, rounding=int), "nearest integer"),
        (lambda r, m, b, s: preprocess_image(r, m, b, s, pad="top-left"), "bottom/right"),
        (lambda r, m, b, s: preprocess_image(r, m, b, s, fraction=1.0), "round("),
        (lambda r, m, b, s: preprocess_image(r, m, b, s)[:-1], "expected an image of shape"),
        (lambda r, m, b, s: preprocess_image(r, m, b, s).astype(np.float32), "uint8"),
        (lambda r, m, b, s: None, "returned None"),
    ],
)
def test_preprocess_wrong_solutions_fail_with_a_hint(wrong, message):
    with pytest.raises(ExerciseError, match="Exercise 1") as error:
        checks.check_preprocess(wrong)
    assert message in str(error.value)
    assert "bbox" in str(error.value)  # names the input


def test_preprocess_white_photo_is_hand_computed(solutions):
    # A white 20 x 10 photo at size 64: the longer side becomes round(46.5) = 46 (halves to even), the crop 46 x 23,
    # at row (64 - 23) // 2 = 20 and column (64 - 46) // 2 = 9 (the notebook's hidden test).
    white = solutions["preprocess_image"](
        np.full((10, 20, 3), 255, np.uint8), np.ones((10, 20), bool), (0, 0, 20, 10), 64
    )
    assert (white[20:43, 9:55] == 255).all() and white.sum() == 255 * 3 * 46 * 23


def test_preprocess_stub_raises_not_implemented():
    def stub(rgb, mask, bbox, size):
        raise NotImplementedError

    with pytest.raises(NotImplementedError):
        checks.check_preprocess(stub)


# ----------------------------------------------------------------- Exercise 3 (Table 4): category means


def category_table(rows, categories):
    table = {}
    for category in categories:
        picked = [r for r in rows if r["category"] == category]
        table[category] = {
            "chamfer": float(np.mean([r["chamfer"] for r in picked])),
            "emd": float(np.mean([r["emd"] for r in picked])),
            "n": len(picked),
        }
    table["mean"] = {
        "chamfer": float(np.mean([table[c]["chamfer"] for c in categories])),
        "emd": float(np.mean([table[c]["emd"] for c in categories])),
        "n": sum(table[c]["n"] for c in categories),
    }
    return table


def test_category_means_reference_passes(capsys):
    checks.check_category_means(category_table)
    assert "all checks passed" in capsys.readouterr().out


def test_category_means_over_records_fails_with_the_reason():
    def over_records(rows, categories):
        table = category_table(rows, categories)
        table["mean"]["chamfer"] = float(np.mean([r["chamfer"] for r in rows]))
        table["mean"]["emd"] = float(np.mean([r["emd"] for r in rows]))
        return table

    with pytest.raises(ExerciseError, match="mean of the three category means"):
        checks.check_category_means(over_records)


def test_category_means_missing_row_fails():
    def no_mean(rows, categories):
        table = category_table(rows, categories)
        del table["mean"]
        return table

    with pytest.raises(ExerciseError, match="expected a row 'mean'"):
        checks.check_category_means(no_mean)


# ----------------------------------------------------------------- Exercise 3 (Table 4): one pair


def score_pair(pred, gt, rng, align=True, n_points=1024, normalise_first=True, scale=100.0, squared=False):
    """The protocol for one pair, with switches for the usual mistakes."""
    if normalise_first:
        pred, gt = normalize_unit_box(pred), normalize_unit_box(gt)
    if len(pred) > n_points:
        pred = pred[rng.permutation(len(pred))[:n_points]]
    if len(gt) > n_points:
        gt = gt[rng.permutation(len(gt))[:n_points]]
    if not normalise_first:
        pred, gt = normalize_unit_box(pred), normalize_unit_box(gt)
    if align:
        pred = metrics.icp(pred, gt)[0]
    p, g = torch.from_numpy(pred), torch.from_numpy(gt)
    return (
        scale * float(metrics.chamfer_distance(p, g, squared=squared, reduction="mean")),
        scale * float(metrics.emd(p, g)),
    )


def test_score_pair_reference_passes(capsys):
    checks.check_table4(score_pair, category_table)
    assert capsys.readouterr().out == "Exercise 3 (Table 4): all checks passed\n"


@pytest.mark.parametrize(
    "options, message",
    [
        ({"scale": 1.0}, "the tables report x100"),
        ({"normalise_first": False}, "you normalised after subsampling"),
        ({"squared": True}, "squared distances"),
    ],
)
def test_score_pair_wrong_solutions_fail_with_a_hint(options, message):
    with pytest.raises(ExerciseError, match=message):
        checks.check_score_pair(lambda *args, **kwargs: score_pair(*args, **{**kwargs, **options}))


def test_score_pair_ignoring_align_fails():
    with pytest.raises(ExerciseError, match="align=False"):
        checks.check_score_pair(
            lambda pred, gt, rng, align=True, n_points=1024: score_pair(pred, gt, rng, True, n_points)
        )


# ----------------------------------------------------------------- Exercise 2 (camera projection)


def project_points(points, rot_mat, trans_mat, focal_length, img_size, mistake=None):
    """Pix3D's projection, with switches for the usual mistakes."""
    width, height = img_size
    if mistake == "(H, W)":
        height, width = img_size
    rot_mat = np.asarray(rot_mat)
    if mistake == "R transposed":
        camera = points @ rot_mat + trans_mat
    elif mistake == "t first":
        camera = (points + trans_mat) @ rot_mat.T
    else:
        camera = points @ rot_mat.T + trans_mat
    f = {"f in mm": focal_length, "f from H": focal_length * height / 32}.get(mistake, focal_length * width / 32)
    depth = 1.0 if mistake == "no divide" else camera[:, 2]
    sign_u = 1 if mistake in ("u sign", "both signs") else -1
    sign_v = 1 if mistake in ("v sign", "both signs") else -1
    centre_u, centre_v = (0.0, 0.0) if mistake == "no centre" else (width / 2, height / 2)
    u = centre_u + sign_u * f * camera[:, 0] / depth
    v = centre_v + sign_v * f * camera[:, 1] / depth
    if mistake == "u and v swapped":
        return np.stack([v, u], axis=1)
    if mistake == "(2, N)":
        return np.stack([u, v])
    if mistake == "homogeneous":
        return np.stack([u, v, np.ones_like(u)], axis=1)
    return np.stack([u, v], axis=1)


def test_project_reference_passes(capsys):
    checks.check_project(project_points)
    checks.check_project(lambda *args: torch.from_numpy(project_points(*args)))  # a tensor is fine too
    assert capsys.readouterr().out == "Exercise 2 (camera projection): all checks passed\n" * 2


def test_project_golden_case_is_the_library_and_by_hand():
    points, want = checks.PROJECT_GOLDEN
    assert np.allclose(pix3d_records.project_points(points, np.eye(3), np.zeros(3), 32.0, (100, 60)), want)
    # The cameras' points are all in front of the camera, and every image is non-square.
    for seed, (turns, trans_mat, _, img_size) in enumerate(checks.PROJECT_CAMERAS):
        rot_mat = checks._camera_rotation(turns, seed)
        assert np.allclose(rot_mat @ rot_mat.T, np.eye(3)) and np.isclose(np.linalg.det(rot_mat), 1.0)
        assert not np.allclose(rot_mat, rot_mat.T)
        points = checks._points_in_front(rot_mat, np.array(trans_mat), 50, seed)
        assert ((points @ rot_mat.T + np.array(trans_mat))[:, 2] >= 1.5).all()
        assert img_size[0] != img_size[1]


@pytest.mark.parametrize(
    "mistake, message",
    [
        ("u sign", "the sign of u"),
        ("v sign", "the sign of v"),
        ("both signs", "the signs of u and v"),
        ("f in mm", "the focal length is in mm"),
        ("f from H", "scales with the image WIDTH"),
        ("(H, W)", "img_size is (W, H)"),
        ("R transposed", "rot_mat is transposed"),
        ("u and v swapped", "u and v are swapped"),
        ("t first", "rotate first, then translate"),
        ("no divide", "the perspective divide is missing"),
        ("no centre", "the principal point"),
        ("(2, N)", "got shape (2, 3)"),
        ("homogeneous", "got shape (3, 3)"),
    ],
)
def test_project_wrong_solutions_fail_with_a_hint(mistake, message):
    with pytest.raises(ExerciseError, match=r"Exercise 2 \(camera projection\): on ") as error:
        checks.check_project(lambda *args: project_points(*args, mistake=mistake))
    assert message in str(error.value)
    assert "Hint: " in str(error.value) and "img_size" in str(error.value)  # names the input


def test_project_transposed_rotation_passes_the_identity_but_not_a_turned_camera():
    with pytest.raises(ExerciseError, match="a camera turned 30 deg about y"):
        checks.check_project(lambda *args: project_points(*args, mistake="R transposed"))


def test_project_unknown_mistake_gets_the_formula():
    with pytest.raises(ExerciseError, match="follow the formula step by step"):
        checks.check_project(lambda *args: project_points(*args) + 0.5)


def test_project_calling_the_record_projection_fails():
    def through_a_record(points, rot_mat, trans_mat, focal_length, img_size):
        record = dataclasses.replace(
            checks._record(0, img_size[0], img_size[1], (0, 0, 1, 1)),
            rot_mat=rot_mat,
            trans_mat=trans_mat,
            focal_length=focal_length,
        )
        return pix3d_records.project(points, record)

    with pytest.raises(ExerciseError, match=r"called lmnet_lib\.pix3d_records\.project, .*may not be called here"):
        checks.check_project(through_a_record)
    # Restored afterwards.
    points, want = checks.PROJECT_GOLDEN
    assert np.allclose(pix3d_records.project_points(points, np.eye(3), np.zeros(3), 32.0, (100, 60)), want)


def test_project_errors_and_stub():
    with pytest.raises(ExerciseError, match="returned None"):
        checks.check_project(lambda *args: None)
    with pytest.raises(ExerciseError, match="your function raised ZeroDivisionError"):
        checks.check_project(lambda *args: 1 / 0)
    with pytest.raises(ExerciseError, match="NaN or inf"):
        checks.check_project(lambda *args: project_points(*args) * np.nan)

    def stub(points, rot_mat, trans_mat, focal_length, img_size):
        raise NotImplementedError

    with pytest.raises(NotImplementedError):
        checks.check_project(stub)
