"""The checks of notebook 05's exercises: the reference solutions pass, wrong ones fail with a useful message."""

import numpy as np
import pytest
from PIL import Image

from lmnet_lib import pix3d
from lmnet_lib.exercise_checks import pix3d as checks
from lmnet_lib.exercise_checks.common import ExerciseError


# ----------------------------------------------------------------- Exercise 2 (preprocess)


def preprocess_image(rgb, mask, bbox, size, rounding=round, mask_first=True, pad="centre", fraction=93 / 128):
    """The notebook's solution, with switches for the usual mistakes."""
    x0, y0, x1, y1 = bbox
    image = rgb * mask[:, :, None] if mask_first else rgb
    crop = image[y0:y1, x0:x1]
    height, width = crop.shape[:2]
    longer = round(size * fraction)
    ratio = longer / max(height, width)
    new_h, new_w = max(1, rounding(height * ratio)), max(1, rounding(width * ratio))
    resized = np.asarray(Image.fromarray(crop).resize((new_w, new_h), Image.BILINEAR))
    out = np.zeros((size, size, 3), dtype=np.uint8)
    if pad == "centre":
        top, left = (size - new_h) // 2, (size - new_w) // 2
    else:  # the extra pixel at the top/left
        top, left = (size - new_h + 1) // 2, (size - new_w + 1) // 2
    out[top:top + new_h, left:left + new_w] = resized
    return out


def test_preprocess_reference_passes(capsys):
    checks.check_preprocess(preprocess_image)
    assert "all checks passed" in capsys.readouterr().out


def test_reference_preprocess_is_lmnet_lib_preprocess_on_arrays():
    rgb, mask = checks._preprocess_input(90, 60, (10, 12, 81, 47), 0)
    image = checks.reference_preprocess(rgb, mask, (10, 12, 81, 47), 64)
    assert image.shape == (64, 64, 3) and image.dtype == np.uint8
    rows, cols = np.nonzero(image.any(axis=2))
    assert cols.max() - cols.min() + 1 == round(64 * 93 / 128)   # the wide crop's longer side


@pytest.mark.parametrize("wrong, message", [
    (lambda r, m, b, s: preprocess_image(r, m, b, s, mask_first=False), "multiply the image by the mask"),
    (lambda r, m, b, s: preprocess_image(r, m, b, s, rounding=int), "nearest integer"),
    (lambda r, m, b, s: preprocess_image(r, m, b, s, pad="top-left"), "bottom/right"),
    (lambda r, m, b, s: preprocess_image(r, m, b, s, fraction=1.0), "round("),
    (lambda r, m, b, s: preprocess_image(r, m, b, s)[:-1], "expected an image of shape"),
    (lambda r, m, b, s: preprocess_image(r, m, b, s).astype(np.float32), "uint8"),
    (lambda r, m, b, s: None, "returned None"),
])
def test_preprocess_wrong_solutions_fail_with_a_hint(wrong, message):
    with pytest.raises(ExerciseError, match="Exercise 2") as error:
        checks.check_preprocess(wrong)
    assert message in str(error.value)
    assert "bbox" in str(error.value)   # names the input


def test_preprocess_stub_raises_not_implemented():
    def stub(rgb, mask, bbox, size):
        raise NotImplementedError
    with pytest.raises(NotImplementedError):
        checks.check_preprocess(stub)


# ----------------------------------------------------------------- Exercise 1 (selection)


def selection(raw, categories):
    if raw["category"] not in categories:
        return f"category {raw['category']!r} not selected"
    for flag in ("truncated", "occluded", "slightly_occluded"):
        if raw[flag]:
            return flag
    return None


def test_selection_reference_passes(capsys):
    checks.check_selection(selection)
    assert "all checks passed" in capsys.readouterr().out


def test_selection_cases_are_valid_records_covering_every_reason():
    reasons = {pix3d.selection_reason(pix3d.parse_record(checks._raw_record(*case), 0), pix3d.PAPER_CATEGORIES)
               for case in checks.SELECTION_CASES}
    assert reasons == {None, "truncated", "occluded", "slightly_occluded",
                       "category 'bed' not selected", "category 'desk' not selected"}


def test_selection_flags_before_category_fails():
    def flags_first(raw, categories):
        for flag in ("truncated", "occluded", "slightly_occluded"):
            if raw[flag]:
                return flag
        return selection(raw, categories)
    with pytest.raises(ExerciseError, match="check the category first"):
        checks.check_selection(flags_first)


def test_selection_wrong_flag_order_fails():
    def reversed_flags(raw, categories):
        if raw["category"] not in categories:
            return f"category {raw['category']!r} not selected"
        for flag in ("slightly_occluded", "occluded", "truncated"):
            if raw[flag]:
                return flag
        return None
    with pytest.raises(ExerciseError, match="several flags are set"):
        checks.check_selection(reversed_flags)


def test_selection_keeping_everything_fails():
    with pytest.raises(ExerciseError, match="you kept it"):
        checks.check_selection(lambda raw, categories: None)


# ----------------------------------------------------------------- Exercise 3


def category_table(rows, categories):
    table = {}
    for category in categories:
        picked = [r for r in rows if r["category"] == category]
        table[category] = {"chamfer": float(np.mean([r["chamfer"] for r in picked])),
                           "emd": float(np.mean([r["emd"] for r in picked])), "n": len(picked)}
    table["mean"] = {"chamfer": float(np.mean([table[c]["chamfer"] for c in categories])),
                     "emd": float(np.mean([table[c]["emd"] for c in categories])),
                     "n": sum(table[c]["n"] for c in categories)}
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
