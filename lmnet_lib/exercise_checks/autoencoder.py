"""Checks for the exercises of ``notebooks/02_autoencoder.ipynb``.

- ``check_chamfer``  Chamfer distance with ``torch.cdist``, in the form of the
  paper's Eq. 1 (sum of squared distances) and in the form of its tables (mean
  of Euclidean distances);
- ``check_kabsch``   the best rotation and translation between corresponding
  points, with the reflection fix (the inner step of ICP).

Each check calls the student's function on small fixed inputs, compares with
``lmnet_lib.metrics`` and raises ``ExerciseError`` with what was expected, on
which input and what came back.
"""

from __future__ import annotations

import numpy as np
import torch

from lmnet_lib.exercise_checks.common import ExerciseError, call_student, check_array_close, check_true, passed
from lmnet_lib.geometry import rotation_matrix
from lmnet_lib.metrics import chamfer_distance, kabsch


def _chamfer_inputs():
    """Two fixed clouds of different sizes (N = 40, M = 25), float64, so that mixing up the directions shows."""
    generator = torch.Generator().manual_seed(0)
    x = torch.rand(40, 3, generator=generator, dtype=torch.float64)
    y = torch.rand(25, 3, generator=generator, dtype=torch.float64) * 0.8 + 0.1
    return x, y


def _one_direction(x, y, squared, reduction):
    d = torch.cdist(x, y).min(dim=1).values
    d = d * d if squared else d
    return float(d.sum() if reduction == "sum" else d.mean())


def _diagnose(got: float, x, y, squared: bool, reduction: str) -> None:
    """A hint when the answer equals a typical wrong variant."""
    hints = []
    for sq in (True, False):
        for red in ("sum", "mean"):
            if (sq, red) == (squared, reduction):
                continue
            if np.isclose(got, float(chamfer_distance(x, y, squared=sq, reduction=red)), rtol=1e-6):
                hints.append(f"your value is the one for squared={sq}, reduction={red!r}")
    if np.isclose(got, _one_direction(x, y, squared, reduction), rtol=1e-6):
        hints.append("your value is only the x -> y direction; add the y -> x one")
    if np.isclose(got, _one_direction(y, x, squared, reduction), rtol=1e-6):
        hints.append("your value is only the y -> x direction; add the x -> y one")
    if reduction == "mean":
        d = torch.cdist(x, y)
        d = d * d if squared else d
        pooled = float(torch.cat([d.min(dim=1).values, d.min(dim=0).values]).mean())
        if np.isclose(got, pooled, rtol=1e-6):
            hints.append("you averaged over all N + M distances at once; average each direction on its own, then add")
    return ("; " + "; ".join(hints)) if hints else ""


def check_chamfer(chamfer) -> None:
    """Exercise 1: ``chamfer(x, y, squared, reduction) -> 0-d tensor`` for x (N, 3), y (M, 3).

    Compared with ``lmnet_lib.metrics.chamfer_distance`` for the four
    combinations of squared (True/False) and reduction ("sum"/"mean") on fixed
    clouds of 40 and 25 points; the result must also be differentiable.
    """
    exercise = "Exercise 1 (chamfer)"
    x, y = _chamfer_inputs()
    for squared, reduction in ((True, "sum"), (False, "mean"), (True, "mean"), (False, "sum")):
        on_input = f"x (40, 3), y (25, 3) with squared={squared}, reduction={reduction!r}"
        got = call_student(lambda: chamfer(x.clone(), y.clone(), squared=squared, reduction=reduction), exercise, on_input)
        check_true(isinstance(got, torch.Tensor) and got.ndim == 0, exercise,
                   f"on {on_input}, expected a 0-d torch tensor, got "
                   f"{type(got).__name__} of shape {tuple(getattr(got, 'shape', ()))}")
        expected = chamfer_distance(x, y, squared=squared, reduction=reduction)
        if not np.isclose(float(got), float(expected), rtol=1e-6, atol=1e-9):
            raise ExerciseError(
                f"{exercise}: on {on_input}, expected {float(expected):.6f}, got {float(got):.6f}"
                + _diagnose(float(got), x, y, squared, reduction)
            )
    x_grad = x.clone().requires_grad_(True)
    value = chamfer(x_grad, y, squared=True, reduction="sum")
    check_true(value.requires_grad, exercise,
               "the result has no gradient: compute it with torch operations only (no .numpy(), .item() or .detach())")
    value.backward()
    expected_grad = x.clone().requires_grad_(True)
    chamfer_distance(expected_grad, y, squared=True, reduction="sum").backward()
    check_array_close(x_grad.grad, expected_grad.grad, exercise, "the gradient of Eq. 1 with respect to x", rtol=1e-6, atol=1e-9)
    passed(exercise)  # prints "<exercise>: all checks passed"


def _kabsch_cases():
    """(name, source, target) triples: exact rigid motion, noisy motion, mirrored target."""
    rng = np.random.default_rng(0)
    source = rng.normal(size=(30, 3)) * np.array([1.0, 0.6, 0.3])
    rotation = rotation_matrix("z", 35.0) @ rotation_matrix("x", -70.0) @ rotation_matrix("y", 120.0)
    translation = np.array([0.3, -1.2, 0.5])
    moved = source @ rotation.T + translation
    noisy = moved + rng.normal(size=moved.shape) * 0.05
    mirrored = source * np.array([1.0, 1.0, -1.0]) + translation   # no rotation does this: the best one has det +1
    return [
        ("a rotated and shifted copy of a 30-point cloud", source, moved),
        ("the same with noise (sigma 0.05)", source, noisy),
        ("a mirrored copy (z -> -z) of the cloud, where the plain SVD answer is a reflection", source, mirrored),
    ]


def check_kabsch(kabsch_fn) -> None:
    """Exercise 2: ``kabsch(source, target) -> (R (3, 3), t (3,))`` minimising sum |R s_i + t - t_i|^2.

    Compared with ``lmnet_lib.metrics.kabsch`` on a rigid motion, a noisy one
    and a mirrored target (which needs the reflection fix: det(R) must be +1).
    """
    exercise = "Exercise 2 (kabsch)"
    for name, source, target in _kabsch_cases():
        on_input = name
        result = call_student(lambda: kabsch_fn(source.copy(), target.copy()), exercise, on_input)
        check_true(isinstance(result, tuple) and len(result) == 2, exercise,
                   f"on {on_input}, expected a tuple (R, t), got {type(result).__name__}")
        r, t = (np.asarray(part, dtype=np.float64) for part in result)
        check_true(r.shape == (3, 3) and t.shape == (3,), exercise,
                   f"on {on_input}, expected R of shape (3, 3) and t of shape (3,), got {r.shape} and {t.shape}")
        check_true(np.allclose(r @ r.T, np.eye(3), atol=1e-8), exercise,
                   f"on {on_input}, R is not orthogonal (R R^T != I): build it from the SVD factors, R = V U^T")
        determinant = float(np.linalg.det(r))
        check_true(determinant > 0, exercise,
                   f"on {on_input}, det(R) = {determinant:.3f}: your R is a reflection, not a rotation. When "
                   "det(V U^T) < 0, flip the sign of the last row of V^T (the axis of the smallest singular value)")
        expected_r, expected_t = kabsch(source, target)
        if np.allclose(r.T, expected_r, atol=1e-6) and not np.allclose(r, expected_r, atol=1e-6):
            raise ExerciseError(
                f"{exercise}: on {on_input}, your R is the transpose of the right one: with H = S^T T "
                "(source rows times target rows) = U Sigma V^T, the rotation is R = V U^T"
            )
        check_array_close(r, expected_r, exercise, f"{on_input} (R)", rtol=1e-6, atol=1e-6)
        check_array_close(t, expected_t, exercise, f"{on_input} (t; t = mean(target) - R mean(source))",
                          rtol=1e-6, atol=1e-6)
    passed(exercise)  # prints "<exercise>: all checks passed"
