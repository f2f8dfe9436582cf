"""Checks for the exercises of ``notebooks/03_evaluation_protocol.ipynb``.

- ``check_kabsch``   the best rotation and translation between corresponding
  points, with the reflection fix (the inner step of ICP);
- ``check_icp``      ICP around a Kabsch step (the student's own);
- ``check_convert``  converting a reported Chamfer number between the metric
  conventions of ``lmnet_lib.conventions``.

They work as ``lmnet_lib.course.checks`` describes; while the student's code
runs, ``metrics.kabsch``, ``metrics.icp`` and ``conventions.convert`` (and
what calls them) are the library's versions made unavailable.
"""

from __future__ import annotations

import numpy as np
from scipy.spatial import cKDTree

from lmnet_lib import conventions, metrics
from lmnet_lib.course.checks.common import (
    ExerciseError,
    call_student,
    check_array_close,
    check_close,
    check_true,
    expect_value_error,
    passed,
)
from lmnet_lib.geometry import rotation_matrix

CONVENTION_FUNCTIONS = (conventions.convert,)


# ---------------------------------------------------------------- exercise 1: Kabsch


def _kabsch_reference(source: np.ndarray, target: np.ndarray):
    """The checks' own Kabsch (SVD with the reflection fix); unavailable to the Kabsch exercise."""
    source_mean, target_mean = source.mean(axis=0), target.mean(axis=0)
    u, _, vt = np.linalg.svd((source - source_mean).T @ (target - target_mean))
    d = np.sign(np.linalg.det(vt.T @ u.T)) or 1.0
    r = vt.T @ np.diag([1.0, 1.0, d]) @ u.T
    return r, target_mean - r @ source_mean


ICP_FUNCTIONS = (metrics.kabsch, metrics.icp, conventions.prepare, conventions._released_icp)
KABSCH_FUNCTIONS = ICP_FUNCTIONS + (_kabsch_reference,)

# Worked out by hand: the unit axes and the origin, turned 90 degrees about z and shifted by (1, 2, 3).
KABSCH_GOLDEN = (
    np.array([[0.0, 0, 0], [1.0, 0, 0], [0, 1.0, 0], [0, 0, 1.0]]),
    np.array([[1.0, 2, 3], [1.0, 3, 3], [0.0, 2, 3], [1.0, 2, 4]]),
    np.array([[0.0, -1, 0], [1.0, 0, 0], [0, 0, 1.0]]),
    np.array([1.0, 2.0, 3.0]),
)


def _kabsch_cases():
    """(name, source, target) triples: exact rigid motion, noisy motion, mirrored target."""
    rng = np.random.default_rng(0)
    source = rng.normal(size=(30, 3)) * np.array([1.0, 0.6, 0.3])
    rotation = rotation_matrix("z", 35.0) @ rotation_matrix("x", -70.0) @ rotation_matrix("y", 120.0)
    translation = np.array([0.3, -1.2, 0.5])
    moved = source @ rotation.T + translation
    noisy = moved + rng.normal(size=moved.shape) * 0.05
    mirrored = source * np.array([1.0, 1.0, -1.0]) + translation  # no rotation does this: the best one has det +1
    return [
        ("a rotated and shifted copy of a 30-point cloud", source, moved),
        ("the same with noise (sigma 0.05)", source, noisy),
        ("a mirrored copy (z -> -z) of the cloud, where the plain SVD answer is a reflection", source, mirrored),
    ]


def _rotation_and_translation(result, exercise: str, on_input: str):
    check_true(
        isinstance(result, tuple) and len(result) == 2,
        exercise,
        f"on {on_input}, expected a tuple (R, t), got {type(result).__name__}",
    )
    r, t = (np.asarray(part, dtype=np.float64) for part in result)
    check_true(
        r.shape == (3, 3) and t.shape == (3,),
        exercise,
        f"on {on_input}, expected R of shape (3, 3) and t of shape (3,), got {r.shape} and {t.shape}",
    )
    return r, t


def check_kabsch(kabsch_fn) -> None:
    """Exercise 1: ``kabsch(source, target) -> (R (3, 3), t (3,))`` minimising sum |R s_i + t - t_i|^2.

    Checked on the unit axes turned by 90 degrees (worked out by hand), then
    compared with ``lmnet_lib.metrics.kabsch`` on a rigid motion, a noisy one
    and a mirrored target (which needs the reflection fix: det(R) must be
    +1). The library's Kabsch and ICP are unavailable while yours runs.
    """
    exercise = "Exercise 1 (kabsch)"
    source, target, rotation, translation = KABSCH_GOLDEN
    on_input = "the origin and the unit axes, turned 90 degrees about z and shifted by (1, 2, 3)"
    r, t = _rotation_and_translation(
        call_student(lambda: kabsch_fn(source.copy(), target.copy()), exercise, on_input, blocked=KABSCH_FUNCTIONS),
        exercise,
        on_input,
    )
    if np.allclose(r, rotation.T, atol=1e-8):
        raise ExerciseError(
            f"{exercise}: on {on_input}, your R is the transpose of the right one {rotation.tolist()}: "
            "with H = S^T T = U Sigma V^T, the rotation is R = V U^T"
        )
    check_array_close(r, rotation, exercise, f"{on_input} (R = [[0, -1, 0], [1, 0, 0], [0, 0, 1]])", atol=1e-8)
    check_array_close(t, translation, exercise, f"{on_input} (t = (1, 2, 3))", atol=1e-8)
    for name, source, target in _kabsch_cases():
        on_input = name
        result = call_student(
            lambda: kabsch_fn(source.copy(), target.copy()), exercise, on_input, blocked=KABSCH_FUNCTIONS
        )
        r, t = _rotation_and_translation(result, exercise, on_input)
        check_true(
            np.allclose(r @ r.T, np.eye(3), atol=1e-8),
            exercise,
            f"on {on_input}, R is not orthogonal (R R^T != I): build it from the SVD factors, R = V U^T",
        )
        determinant = float(np.linalg.det(r))
        check_true(
            determinant > 0,
            exercise,
            f"on {on_input}, det(R) = {determinant:.3f}: your R is a reflection, not a rotation. When "
            "det(V U^T) < 0, flip the sign of the last row of V^T (the axis of the smallest singular value)",
        )
        expected_r, expected_t = metrics.kabsch(source, target)
        if np.allclose(r.T, expected_r, atol=1e-6) and not np.allclose(r, expected_r, atol=1e-6):
            raise ExerciseError(
                f"{exercise}: on {on_input}, your R is the transpose of the right one: with H = S^T T "
                "(source rows times target rows) = U Sigma V^T, the rotation is R = V U^T"
            )
        check_array_close(r, expected_r, exercise, f"{on_input} (R)", rtol=1e-6, atol=1e-6)
        check_array_close(
            t, expected_t, exercise, f"{on_input} (t; t = mean(target) - R mean(source))", rtol=1e-6, atol=1e-6
        )
    passed(exercise)  # prints "<exercise>: all checks passed"


# ---------------------------------------------------------------- exercise 2: ICP


class _KabschSpy:
    """A Kabsch step that counts its calls and checks what it is given."""

    def __init__(self, step, n_source: int):
        self.step, self.n_source, self.calls, self.bad = step, n_source, 0, None

    def __call__(self, source, target):
        self.calls += 1
        source, target = np.asarray(source, dtype=np.float64), np.asarray(target, dtype=np.float64)
        if self.bad is None and (source.shape != (self.n_source, 3) or target.shape != (self.n_source, 3)):
            self.bad = (source.shape, target.shape)
        return self.step(source, target)


def _icp_cases():
    """(name, source, target): a turned copy (exact answer), a noisy partial overlap (compared with the library)."""
    rng = np.random.default_rng(7)
    target = rng.normal(size=(150, 3)) * np.array([1.0, 0.5, 0.25])
    motion = rotation_matrix("z", 12.0) @ rotation_matrix("x", 6.0)
    shift = np.array([0.15, -0.1, 0.05])
    source = (target - shift) @ motion  # target = source @ motion.T + shift
    noisy = (target[:120] + rng.normal(size=(120, 3)) * 0.02 - shift) @ motion
    return [
        ("a copy of a 150-point cloud turned by 12 and 6 degrees and shifted", source, target, True),
        ("a noisy copy of 120 of its points, turned and shifted the same way", noisy, target, False),
    ]


def _call_icp(icp_fn, source, target, step, exercise, on_input):
    spy = _KabschSpy(step, len(source))
    result = call_student(lambda: icp_fn(source.copy(), target.copy(), spy), exercise, on_input, blocked=ICP_FUNCTIONS)
    check_true(
        isinstance(result, tuple) and len(result) == 3,
        exercise,
        f"on {on_input}, expected a tuple (aligned (N, 3), R (3, 3), t (3,)), got {type(result).__name__}",
    )
    aligned, r, t = (np.asarray(part, dtype=np.float64) for part in result)
    check_true(
        aligned.shape == source.shape and r.shape == (3, 3) and t.shape == (3,),
        exercise,
        f"on {on_input}, expected aligned {source.shape}, R (3, 3), t (3,), got {aligned.shape}, {r.shape}, {t.shape}",
    )
    check_true(
        spy.calls > 0,
        exercise,
        f"on {on_input}, your icp never called kabsch_step: each iteration matches "
        "every point with its nearest target point and calls kabsch_step(current, target[nearest])",
    )
    check_true(
        spy.bad is None,
        exercise,
        f"on {on_input}, kabsch_step got arrays of shapes {spy.bad and spy.bad[0]} and {spy.bad and spy.bad[1]}, "
        f"expected ({len(source)}, 3) twice: the current source points and, for each, its nearest target point",
    )
    check_true(
        np.allclose(aligned, source @ r.T + t, atol=1e-8),
        exercise,
        f"on {on_input}, the returned aligned points are not source @ R.T + t (largest difference "
        f"{np.abs(aligned - (source @ r.T + t)).max():.3g}): compose each step with the transform so far, "
        "R <- R_step R and t <- R_step t + t_step",
    )
    return aligned, r, t, spy.calls


def check_icp(icp_fn, kabsch_fn) -> None:
    """Exercise 2: ``icp_fn(source, target, kabsch_step) -> (aligned, R, t)``.

    Rigid point-to-point ICP of source (N, 3) onto target (M, 3) around the
    given Kabsch step: aligned = source @ R.T + t. Run first with a correct
    Kabsch step (the check's own), on a turned copy (ICP must find the motion
    exactly) and a noisy partial copy (compared with ``lmnet_lib.metrics.icp``),
    then with your ``kabsch`` from Exercise 1. The library's ICP and Kabsch are
    unavailable while yours runs.
    """
    exercise = "Exercise 2 (icp)"
    for name, source, target, exact in _icp_cases():
        aligned, r, t, calls = _call_icp(icp_fn, source, target, _kabsch_reference, exercise, name)
        check_true(
            np.allclose(r @ r.T, np.eye(3), atol=1e-8) and np.linalg.det(r) > 0,
            exercise,
            f"on {name}, R is not a rotation (det {np.linalg.det(r):.3f})",
        )
        expected, _ = metrics.icp(source, target)
        error = float(cKDTree(target).query(aligned)[0].mean())
        want = float(cKDTree(target).query(expected)[0].mean())
        if exact and not np.allclose(aligned, target, atol=1e-6):
            hint = ""
            if calls == 1:
                hint = (
                    ": it stopped after one Kabsch step; iterate (match again, solve again) "
                    "until the mean distance stops changing"
                )
            raise ExerciseError(
                f"{exercise}: on {name}, expected ICP to bring every point onto its original (mean distance 0), got a "
                f"mean distance of {error:.4g} to the target after {calls} Kabsch step(s){hint}"
            )
        if not exact and not (error <= want + 1e-6 and np.allclose(aligned, expected, atol=1e-4)):
            raise ExerciseError(
                f"{exercise}: on {name}, expected a mean nearest-neighbour distance of {want:.5f} after ICP "
                f"(the library's icp), got {error:.5f} after {calls} Kabsch step(s): "
                "match each CURRENT source point with its nearest "
                "target point (not the other way round), iterate until the mean distance changes by less than "
                "tolerance"
            )
    name, source, target, _ = _icp_cases()[0]
    try:
        aligned, *_ = _call_icp(icp_fn, source, target, kabsch_fn, exercise, name + ", with your kabsch")
    except ExerciseError as error:
        raise ExerciseError(
            f"{error} (your icp passed with a correct Kabsch step: check Exercise 1's kabsch)"
        ) from None
    if not np.allclose(aligned, target, atol=1e-6):
        raise ExerciseError(
            f"{exercise}: on {name}, with your kabsch as the step ICP does not find the motion (mean distance "
            f"{float(cKDTree(target).query(aligned)[0].mean()):.4g}), while it does with a correct step: "
            "fix Exercise 1 first"
        )
    passed(exercise)


# ---------------------------------------------------------------- exercise 3: conventions


def _convention_cases():
    """(source, target, value, n_points, expected or None for ValueError, what it teaches)."""
    return [
        ("paper", "released", 5.40, None, 0.054, "the paper's tables are the released code's numbers x100"),
        ("released", "paper", 0.0891, None, 8.91, "x100"),
        ("paper", "paper", 7.0, None, 7.0, "a convention into itself"),
        ("eq1", "loss", 1.5, 1024, 1.5 / 1024, "a sum over 1024 points is 1024 x the mean"),
        ("loss", "eq1", 0.002, 2048, 0.002 * 2048, "mean -> sum multiplies by N"),
        ("psgn", "psgn", 12.5, None, 12.5, "a convention into itself"),
        ("eq1", "loss", 1.5, None, None, "mean vs sum needs the number of points"),
        ("pix3d", "paper", 0.119, None, None, "Pix3D's evaluation has no ICP, 3D-LMNet's has: recompute"),
        ("course", "paper", 5.40, None, None, "the ICP directions differ: recompute"),
        ("psgn", "loss", 30.0, None, None, "PSGN weights the two directions 1 and 1/2: recompute"),
        ("paper", "eq1", 5.40, None, None, "squared vs Euclidean distances, and the normalisation: recompute"),
    ]


def check_convert(convert_fn) -> None:
    """Exercise 3: ``convert_fn(value, source, target, n_points=None) -> float``.

    source, target: ``lmnet_lib.conventions.Convention`` objects. Checked on
    conversions worked out by hand (paper <-> released, eq1 <-> loss with
    n_points, a convention into itself) and on pairs that cannot be converted
    (a different alignment, normalisation, squared or not, direction weights,
    or a missing n_points), which must raise ValueError.
    ``conventions.convert`` is unavailable while yours runs.
    """
    exercise = "Exercise 3 (convert)"
    for source_name, target_name, value, n_points, expected, lesson in _convention_cases():
        source, target = conventions.CONVENTIONS[source_name], conventions.CONVENTIONS[target_name]
        on_input = f"convert({value}, {source_name!r}, {target_name!r}, n_points={n_points})"
        if expected is None:
            expect_value_error(
                lambda: convert_fn(value, source, target, n_points=n_points),
                exercise,
                on_input,
                lesson,
                blocked=CONVENTION_FUNCTIONS,
            )
            continue
        got = call_student(
            lambda: convert_fn(value, source, target, n_points=n_points),
            exercise,
            on_input,
            blocked=CONVENTION_FUNCTIONS,
        )
        check_close(got, expected, exercise, on_input, rel=1e-9, hint=f" ({lesson})")
    passed(exercise)
