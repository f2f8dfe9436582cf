"""The checks of notebook 01's exercises.

For each exercise: the notebook's own solution passes; a submission that
calls the library's version fails (the library is unavailable inside the
check); typical wrong answers fail with a message that says what went wrong.
"""

from pathlib import Path

import fpsample
import numpy as np
import pytest

from lmnet_lib import geometry
from lmnet_lib.course.checks import ExerciseError, sampling
from lmnet_lib.course.exercises import solution_namespace
from lmnet_lib.geometry import farthest_point_sample_numpy

NOTEBOOK = Path(__file__).resolve().parents[1] / "notebooks" / "01_point_sampling.ipynb"


@pytest.fixture(scope="module")
def solutions():
    return solution_namespace(NOTEBOOK, "01_point_sampling_ex1_solution", "01_point_sampling_ex2_solution")


def test_the_notebooks_solutions_pass(solutions, capsys):
    sampling.check_sample_triangle(solutions["sample_triangle"])
    sampling.check_farthest_point_sample(solutions["fps_numpy"])
    assert capsys.readouterr().out.splitlines() == [
        "Exercise 1 (sample_triangle): all checks passed",
        "Exercise 2 (farthest_point_sample): all checks passed",
    ]


def library_triangle(a, b, c, n, seed):
    return geometry.sample_surface((np.stack([a, b, c]), np.array([[0, 1, 2]])), n, seed=seed)


@pytest.mark.parametrize(
    "check, library_call",
    [
        (sampling.check_sample_triangle, library_triangle),
        (sampling.check_farthest_point_sample, lambda p, k, s: farthest_point_sample_numpy(p, k, s)),
        (
            sampling.check_farthest_point_sample,
            lambda p, k, s: np.asarray(fpsample.fps_sampling(p.astype(np.float32), k, start_idx=s)),
        ),
        (
            sampling.check_farthest_point_sample,
            lambda p, k, s: geometry.farthest_point_sample(p, k, seed=0, method="numpy"),
        ),
    ],
)
def test_calling_the_library_fails(check, library_call):
    with pytest.raises(ExerciseError, match="the library's version may not be called here"):
        check(library_call)
    # and the library works again afterwards
    assert farthest_point_sample_numpy(np.eye(3), 2, 0).tolist() == [0, 1]
    assert len(library_triangle(np.zeros(3), np.eye(3)[0], np.eye(3)[1], 5, 0)) == 5


def assert_passes(check, answer, capsys):
    """A right answer: the check returns None and prints that everything passed."""
    assert check(answer) is None
    assert capsys.readouterr().out.strip().endswith("all checks passed")


def triangle_reflection(a, b, c, n, seed):
    """The reference answer: barycentric coordinates with the reflection trick."""
    rng = np.random.default_rng(seed)
    u, v = rng.random(n), rng.random(n)
    flip = u + v > 1
    u[flip], v[flip] = 1 - u[flip], 1 - v[flip]
    return a + u[:, None] * (b - a) + v[:, None] * (c - a)


def triangle_no_reflection(a, b, c, n, seed):
    rng = np.random.default_rng(seed)
    u, v = rng.random(n), rng.random(n)
    return a + u[:, None] * (b - a) + v[:, None] * (c - a)


def triangle_biased(a, b, c, n, seed):
    """v ~ U(0, 1 - u): inside the triangle, but crowded near the vertex b."""
    rng = np.random.default_rng(seed)
    u = rng.random(n)
    v = rng.random(n) * (1 - u)
    return a + u[:, None] * (b - a) + v[:, None] * (c - a)


def triangle_unseeded(a, b, c, n, seed):
    return triangle_reflection(a, b, c, n, None)


def test_sample_triangle_accepts_the_reference_and_a_rejection_sampler(capsys):
    assert_passes(sampling.check_sample_triangle, triangle_reflection, capsys)

    def rejection(a, b, c, n, seed):  # another correct answer: draw, keep those inside
        rng = np.random.default_rng(seed)
        kept = np.empty((0, 2))
        while len(kept) < n:
            uv = rng.random((2 * n, 2))
            kept = np.concatenate([kept, uv[uv.sum(1) <= 1]])
        u, v = kept[:n, 0], kept[:n, 1]
        return a + u[:, None] * (b - a) + v[:, None] * (c - a)

    assert_passes(sampling.check_sample_triangle, rejection, capsys)


@pytest.mark.parametrize(
    "wrong, message",
    [
        (triangle_no_reflection, "outside the triangle"),
        (triangle_biased, "not uniform"),
        (triangle_unseeded, "seed=0 gave different points"),
        (lambda a, b, c, n, seed: None, "returned None"),
        (lambda a, b, c, n, seed: np.zeros((n, 2)), "shape"),
        (lambda a, b, c, n, seed: triangle_reflection(a, b, c, n, seed) + np.cross(b - a, c - a), "plane"),
    ],
)
def test_sample_triangle_rejects_wrong_answers(wrong, message):
    with pytest.raises(ExerciseError, match=message):
        sampling.check_sample_triangle(wrong)


def test_sub_triangle_counts_are_equal_for_the_centroids():
    # The centroid of every one of the 16 sub-triangles falls in its own bin.
    m = 4
    u, v = [], []
    for i in range(m):
        for j in range(m - i):
            u.append((i + 1 / 3) / m), v.append((j + 1 / 3) / m)
            if i + j < m - 1:
                u.append((i + 2 / 3) / m), v.append((j + 2 / 3) / m)
    counts = sampling.sub_triangle_counts(np.array(u), np.array(v), m)
    assert counts.tolist() == [1] * 16
    # Points on the edge u + v = 1 are counted, not lost.
    assert sampling.sub_triangle_counts(np.array([0.5, 1.0]), np.array([0.5, 0.0]), m).sum() == 2


def fps_reference(points, k, start):
    """A right answer (the library's own is unavailable inside the check)."""
    chosen = np.empty(k, dtype=np.int64)
    chosen[0] = start
    nearest = ((points - points[start]) ** 2).sum(1)
    for i in range(1, k):
        chosen[i] = np.argmax(nearest)
        nearest = np.minimum(nearest, ((points - points[chosen[i]]) ** 2).sum(1))
    return chosen


def fps_distance_to_last(points, k, start):
    """Wrong: the distance to the last chosen point instead of to the nearest chosen one."""
    chosen = [start]
    for _ in range(k - 1):
        chosen.append(int(np.argmax(((points - points[chosen[-1]]) ** 2).sum(1))))
    return np.array(chosen)


def fps_sum_of_distances(points, k, start):
    """Wrong: the sum of the distances to the chosen points."""
    chosen = [start]
    total = np.zeros(len(points))
    for _ in range(k - 1):
        total += np.sqrt(((points - points[chosen[-1]]) ** 2).sum(1))
        masked = total.copy()
        masked[chosen] = -1
        chosen.append(int(np.argmax(masked)))
    return np.array(chosen)


def test_farthest_point_sample_check(capsys):
    assert_passes(sampling.check_farthest_point_sample, fps_reference, capsys)
    with pytest.raises(
        ExerciseError, match=r"the points x = 0, 1, 2.5, 4, 10 on a line.*expected the indices \[0, 4, 3, 2, 1\]"
    ):
        sampling.check_farthest_point_sample(fps_distance_to_last)
    with pytest.raises(ExerciseError, match="at step"):
        sampling.check_farthest_point_sample(
            lambda p, k, s: fps_sum_of_distances(p, k, s) if len(p) > 5 else fps_reference(p, k, s)
        )
    with pytest.raises(ExerciseError, match="chosen twice"):
        sampling.check_farthest_point_sample(
            lambda p, k, s: fps_distance_to_last(p, k, s) if len(p) > 5 else fps_reference(p, k, s)
        )
    with pytest.raises(ExerciseError, match="first chosen index must be the start"):
        sampling.check_farthest_point_sample(lambda p, k, s: fps_reference(p, k, 0 if s or len(p) == 5 else 1))
    with pytest.raises(ExerciseError, match="integer indices"):
        sampling.check_farthest_point_sample(lambda p, k, s: fps_reference(p, k, s).astype(float))


def test_not_implemented_propagates():
    def stub(*args):
        raise NotImplementedError("Exercise: replace this line with your code")

    for check in (sampling.check_sample_triangle, sampling.check_farthest_point_sample):
        with pytest.raises(NotImplementedError):
            check(stub)
