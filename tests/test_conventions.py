"""Golden tests of the metric conventions (lmnet_lib.conventions) on pairs computed by hand."""

import numpy as np
import pytest

from lmnet_lib import conventions
from lmnet_lib.geometry import rotation_matrix
from lmnet_lib.metrics import evaluate


def on_x(values):
    return np.array([[v, 0.0, 0.0] for v in values])


# The hand-computed pair: on the x axis, already in the unit box (-0.5 .. 0.5). Nearest-neighbour distances are
# 0, 0.15, 0.15, 0 in each direction (mean 0.075, sum 0.3; squared: mean 0.01125, sum 0.045). The sorted matching
# is the best bijection: EMD = mean(0, 0.15, 0.15, 0) = 0.075. ICP leaves the symmetric pair where it is.
PRED, GT = on_x([-0.5, -0.1, 0.1, 0.5]), on_x([-0.5, -0.25, 0.25, 0.5])
GOLDEN = {
    "paper": (100 * (0.075 + 0.075), 100 * 0.075),  # 15, 7.5
    "released": (0.075 + 0.075, 0.075),  # 0.15, 0.075
    "course": (15.0, 7.5),
    "pix3d": (0.15, 0.075),
    "psgn": ((0.5 * 0.01125 + 1.0 * 0.01125) * 10000, None),  # (gt->pred + pred->gt / 2) x 10^4 = 168.75
    "eq1": (0.045 + 0.045, None),  # 0.09
    "loss": (0.01125 + 0.01125, None),  # 0.0225
}


@pytest.mark.parametrize("name", sorted(GOLDEN))
def test_golden_pair(name):
    chamfer, earth = GOLDEN[name]
    got = conventions.score(PRED, GT, name, subsample=False)
    assert got["chamfer"] == pytest.approx(chamfer, rel=1e-12)
    if earth is None:
        assert got["emd"] is None
    else:
        assert got["emd"] == pytest.approx(earth, rel=1e-9)


def test_every_convention_has_a_golden_value_and_a_source():
    assert set(GOLDEN) == set(conventions.CONVENTIONS)
    for convention in conventions.CONVENTIONS.values():
        assert convention.source and convention.describe().startswith(convention.name + ":")


def test_normalised_conventions_ignore_scale_and_position_the_others_do_not():
    moved = 3.0 * PRED + np.array([7.0, -2.0, 1.0])
    assert conventions.score(moved, GT, "pix3d", subsample=False)["chamfer"] == pytest.approx(0.15)
    assert conventions.score(moved, GT, "loss", subsample=False)["chamfer"] > 1.0


def test_psgn_weights_the_directions_differently():
    # pred has an extra far point: pred -> gt grows, gt -> pred does not.
    pred = on_x([-0.5, 0.5, 2.0])
    gt = on_x([-0.5, 0.5])
    # pred -> gt squared: 0, 0, 1.5^2 = 2.25 (mean 0.75); gt -> pred: 0, 0.
    assert conventions.score(pred, gt, "psgn", subsample=False)["chamfer"] == pytest.approx(0.5 * 0.75 * 10000)
    assert conventions.score(gt, pred, "psgn", subsample=False)["chamfer"] == pytest.approx(1.0 * 0.75 * 10000)


def test_icp_conventions_remove_a_small_motion_and_pix3d_does_not():
    rng = np.random.default_rng(0)
    gt = rng.normal(size=(1024, 3)) * np.array([0.5, 0.3, 0.2])
    pred = gt @ rotation_matrix("y", 8.0).T + 0.01  # turned: its bounding box, so its scale, changes a little
    without = conventions.score(pred, gt, "pix3d")["chamfer"]
    for name in ("course", "paper"):  # x100 conventions: back to Pix3D's units
        assert conventions.score(pred, gt, name)["chamfer"] / 100 < without / 3
    assert conventions.score(gt + 0.3, gt, "course")["chamfer"] < 1e-9  # a shift alone: nothing left


def test_course_convention_is_evaluate():
    rng = np.random.default_rng(1)
    gt = rng.normal(size=(1024, 3))
    pred = gt[rng.permutation(1024)] + rng.normal(size=(1024, 3)) * 0.05
    ours = conventions.score(pred, gt, "course")
    theirs = evaluate([pred], [gt], workers=1)
    assert ours["chamfer"] == pytest.approx(float(theirs["chamfer"][0]), rel=1e-9)
    assert ours["emd"] == pytest.approx(float(theirs["emd"][0]), rel=1e-9)


@pytest.mark.parametrize(
    "source, target, value, n_points, expected",
    [
        ("paper", "released", 5.40, None, 0.054),
        ("released", "paper", 0.0891, None, 8.91),
        ("eq1", "loss", 1.5, 1024, 1.5 / 1024),
        ("loss", "eq1", 0.002, 2048, 4.096),
        ("psgn", "psgn", 12.5, None, 12.5),
    ],
)
def test_convert(source, target, value, n_points, expected):
    assert conventions.convert(value, source, target, n_points=n_points) == pytest.approx(expected, rel=1e-12)


def test_convert_agrees_with_score_on_the_golden_pair():
    for source, target, n in (("paper", "released", None), ("eq1", "loss", 4), ("loss", "eq1", 4)):
        value = conventions.score(PRED, GT, source, subsample=False)["chamfer"]
        converted = conventions.convert(value, source, target, n_points=n)
        assert converted == pytest.approx(conventions.score(PRED, GT, target, subsample=False)["chamfer"])


@pytest.mark.parametrize(
    "source, target, n_points, message",
    [
        ("pix3d", "paper", None, "differ in align"),
        ("course", "paper", None, "differ in align"),
        ("paper", "eq1", None, "differ in normalize"),
        ("psgn", "loss", None, "weighted"),
        ("eq1", "loss", None, "needs n_points"),
        ("paper", "nope", None, "expected one of"),
    ],
)
def test_convert_refuses_what_must_be_recomputed(source, target, n_points, message):
    with pytest.raises(ValueError, match=message):
        conventions.convert(1.0, source, target, n_points=n_points)


def test_squared_and_euclidean_differ_by_far_more_than_a_factor():
    # The classic "10x off": a mean of distances d against a mean of d^2. Three points in the unit box, the middle
    # one off by d: each direction's distances are 0, d, 0.
    d = 0.05
    pred, gt = on_x([-0.5, 0.0, 0.5]), on_x([-0.5, d, 0.5])
    euclid = conventions.score(pred, gt, "pix3d", subsample=False)["chamfer"]
    squared = conventions.score(pred, gt, "loss", subsample=False)["chamfer"]
    assert euclid == pytest.approx(2 * d / 3) and squared == pytest.approx(2 * d**2 / 3)
    assert euclid / squared == pytest.approx(1 / d)  # 20x here
