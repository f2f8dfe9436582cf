"""Checks for the exercises of ``notebooks/01_point_sampling.ipynb``.

- ``check_sample_triangle``  uniform points inside one triangle (barycentric
  coordinates with the reflection trick);
- ``check_farthest_point_sample``  greedy farthest point sampling in numpy.

Each check calls the student's function on small fixed inputs and raises
``ExerciseError`` with what was expected, on which input and what came back.
While the student's function runs, the library's samplers
(``geometry.sample_surface``, ``geometry.farthest_point_sample[_numpy]`` and
fpsample's functions) raise ``ExerciseError``: the check cannot be passed by
calling them. Expected FPS orders come from the library (outside the guard)
and from a case worked out by hand (``FPS_GOLDEN``).
"""

from __future__ import annotations

import numpy as np
from scipy.stats import chi2

from lmnet_lib import geometry
from lmnet_lib.course.checks.common import ExerciseError, call_student, check_true, passed
from lmnet_lib.geometry import farthest_point_sample_numpy

try:  # the C++ FPS the library wraps: unavailable too while the student's function runs
    import fpsample as _fpsample
except ImportError:  # pragma: no cover - fpsample is a course requirement
    _fpsample = None

SAMPLERS = (geometry.sample_surface,)
FPS_FUNCTIONS = (geometry.farthest_point_sample_numpy, geometry.farthest_point_sample) + tuple(
    getattr(_fpsample, name, None)
    for name in (
        "fps_sampling",
        "fps_npdu_sampling",
        "fps_npdu_kdtree_sampling",
        "bucket_fps_kdtree_sampling",
        "bucket_fps_kdline_sampling",
    )
    if _fpsample is not None
)

# Worked out by hand: five points on the x axis at 0, 1, 2.5, 4 and 10, FPS from index 0.
# Step 1: the farthest from 0 is 10 (index 4). Step 2: distances to {0, 10} are 1, 2.5, 4 -> index 3.
# Step 3: distances to {0, 4, 10} are 1 and 1.5 -> index 2. Step 4: index 1.
FPS_GOLDEN = (np.array([[0.0, 0, 0], [1.0, 0, 0], [2.5, 0, 0], [4.0, 0, 0], [10.0, 0, 0]]), 5, 0, [0, 4, 3, 2, 1])

# A skewed triangle in 3-D, so that a solution that only works in the plane or
# for a right triangle fails.
TRIANGLE = (np.array([0.1, -0.2, 0.3]), np.array([1.3, 0.1, -0.2]), np.array([0.4, 0.9, 0.5]))
SUBDIVISIONS = 4  # each edge cut in 4: 16 congruent sub-triangles of equal area
UNIFORM_SAMPLES = 16000  # 1000 expected per sub-triangle
UNIFORM_P_VALUE = 1e-6  # a correct sampler fails this chi-square test once in a million seeds


def barycentric(points: np.ndarray, a: np.ndarray, b: np.ndarray, c: np.ndarray):
    """(u, v, distance from the plane) of points p = a + u (b - a) + v (c - a) + off-plane part.

    points: (n, 3). Returns u (n,), v (n,), off_plane (n,) (0 for points in the plane).
    """
    basis = np.stack([b - a, c - a], axis=1)  # (3, 2)
    coeffs, *_ = np.linalg.lstsq(basis, (points - a).T, rcond=None)  # (2, n)
    off_plane = np.linalg.norm((points - a).T - basis @ coeffs, axis=0)
    return coeffs[0], coeffs[1], off_plane


def sub_triangle_counts(u: np.ndarray, v: np.ndarray, m: int = SUBDIVISIONS) -> np.ndarray:
    """How many points fall in each of the m^2 equal-area sub-triangles. (m*m,) int.

    Cutting every edge into m equal parts splits the triangle into m^2
    congruent sub-triangles: in the (u, v) grid cell (i, j), i + j < m, the
    lower one (fractional parts summing to < 1) and, when i + j < m - 1, the
    upper one.
    """
    su, sv = np.clip(u, 0, 1) * m, np.clip(v, 0, 1) * m
    i = np.minimum(np.floor(su), m - 1).astype(int)
    j = np.minimum(np.floor(sv), m - 1).astype(int)
    j = np.minimum(j, m - 1 - i)  # a point exactly on the edge u + v = 1 (u = v = 0.5, say)
    upper = (su - i) + (sv - j) > 1
    # table[i, j, upper] -> sub-triangle number, -1 where there is none
    table = np.full((m, m, 2), -1, dtype=np.int64)
    number = 0
    for ii in range(m):
        for jj in range(m - ii):
            table[ii, jj, 0], number = number, number + 1
            if ii + jj < m - 1:
                table[ii, jj, 1], number = number, number + 1
    # On the hypotenuse cells (i + j = m - 1) only rounding can give "upper".
    upper = upper & (table[i, j, 1] >= 0)
    return np.bincount(table[i, j, upper.astype(int)], minlength=number)


def _call_points(sample_triangle, a, b, c, n, seed, exercise):
    points = call_student(
        lambda: sample_triangle(a.copy(), b.copy(), c.copy(), n, seed),
        exercise,
        f"sample_triangle(a, b, c, n={n}, seed={seed})",
        blocked=SAMPLERS,
    )
    points = np.asarray(points, dtype=np.float64)
    check_true(
        points.shape == (n, 3),
        exercise,
        f"sample_triangle(a, b, c, n={n}, seed={seed}): expected an array of shape ({n}, 3), got shape {points.shape}",
    )
    check_true(
        bool(np.all(np.isfinite(points))), exercise, f"sample_triangle(..., n={n}, seed={seed}) returned NaN or inf"
    )
    return points


def check_sample_triangle(sample_triangle) -> None:
    """Exercise 1: ``sample_triangle(a, b, c, n, seed) -> (n, 3)`` uniform points in triangle abc.

    Checks, on a skewed 3-D triangle: the shape; every point lies in the plane
    of the triangle and inside it (barycentric u, v >= 0, u + v <= 1); the same
    seed gives the same points and another seed other points; and the points
    are uniform: a chi-square test of the counts in 16 equal-area
    sub-triangles (p-value above 1e-6).
    """
    exercise = "Exercise 1 (sample_triangle)"
    a, b, c = TRIANGLE
    scale = float(np.linalg.norm(b - a))
    points = _call_points(sample_triangle, a, b, c, UNIFORM_SAMPLES, 0, exercise)
    u, v, off_plane = barycentric(points, a, b, c)
    worst = int(np.argmax(off_plane))
    check_true(
        off_plane[worst] < 1e-9 * scale,
        exercise,
        f"point {worst} = {np.round(points[worst], 4).tolist()} is {off_plane[worst]:.3g} away from the plane "
        "of the triangle; a point of the triangle is a + u (b - a) + v (c - a)",
    )
    tol = 1e-9
    outside = (u < -tol) | (v < -tol) | (u + v > 1 + tol)
    if outside.any():
        k = int(np.flatnonzero(outside)[0])
        raise ExerciseError(
            f"{exercise}: {int(outside.sum())} of {UNIFORM_SAMPLES} points are outside the triangle, "
            f"e.g. point {k} with barycentric u = {u[k]:.3f}, v = {v[k]:.3f}, u + v = {u[k] + v[k]:.3f} "
            "(inside: u, v >= 0 and u + v <= 1). "
            "Two uniform numbers fill the parallelogram a, b, b + c - a, c: "
            "reflect (u, v) -> (1 - u, 1 - v) when u + v > 1"
        )
    again = _call_points(sample_triangle, a, b, c, UNIFORM_SAMPLES, 0, exercise)
    check_true(
        np.array_equal(points, again),
        exercise,
        "two calls with seed=0 gave different points: draw every random number from np.random.default_rng(seed)",
    )
    other = _call_points(sample_triangle, a, b, c, UNIFORM_SAMPLES, 1, exercise)
    check_true(
        not np.array_equal(points, other),
        exercise,
        "seed=0 and seed=1 gave the same points: use the seed argument for the random generator",
    )

    counts = sub_triangle_counts(u, v)
    expected = UNIFORM_SAMPLES / len(counts)
    statistic = float(((counts - expected) ** 2 / expected).sum())
    p_value = float(chi2.sf(statistic, df=len(counts) - 1))
    if p_value < UNIFORM_P_VALUE:
        busiest, emptiest = int(np.argmax(counts)), int(np.argmin(counts))
        raise ExerciseError(
            f"{exercise}: the points are not uniform over the triangle (n={UNIFORM_SAMPLES}, seed=0). Cutting it into "
            f"{len(counts)} sub-triangles of equal area, each should get about {expected:.0f} points; "
            f"they got between {counts[emptiest]} and {counts[busiest]} "
            f"(chi-square {statistic:.1f}, p = {p_value:.2g}). Points crowd in one region: "
            "drawing v from U(0, 1 - u), or rescaling (u, v) by their sum, is not uniform; the reflection trick is"
        )
    passed(exercise)  # prints "<exercise>: all checks passed"


def _fps_cloud(seed: int, n: int) -> np.ndarray:
    """A fixed test cloud: an anisotropic Gaussian blob plus a far-away cluster (FPS must reach it early)."""
    rng = np.random.default_rng(seed)
    blob = rng.normal(size=(n - 20, 3)) * np.array([1.0, 0.5, 0.2])
    cluster = rng.normal(size=(20, 3)) * 0.05 + np.array([4.0, 0.0, 0.0])
    return np.concatenate([blob, cluster])


def check_farthest_point_sample(farthest_point_sample) -> None:
    """Exercise 2: ``farthest_point_sample(points, k, start) -> (k,) int indices``.

    First a case worked out by hand (five points on a line), then fixed
    random clouds compared with ``lmnet_lib.geometry.farthest_point_sample_numpy``
    from the same start: the indices must agree in order (FPS is
    deterministic once the start is fixed, and the test clouds have no ties).
    The library's FPS functions are unavailable while yours runs.
    """
    exercise = "Exercise 2 (farthest_point_sample)"
    line, k, start, order = FPS_GOLDEN
    on_input = "the points x = 0, 1, 2.5, 4, 10 on a line, k=5, start=0"
    got = np.asarray(
        call_student(lambda: farthest_point_sample(line.copy(), k, start), exercise, on_input, blocked=FPS_FUNCTIONS)
    )
    if got.shape != (k,) or [int(i) for i in got] != order:
        raise ExerciseError(
            f"{exercise}: on {on_input}, expected the indices {order} (10 is farthest from 0; then 4 is farthest "
            f"from both 0 and 10; then 2.5; then 1), got {got.tolist()}"
        )
    for seed, n, k, start in ((0, 300, 24, 0), (1, 500, 64, 137), (2, 50, 50, 49)):
        points = _fps_cloud(seed, n)
        on_input = f"a {n}-point cloud (seed {seed}), k={k}, start={start}"
        got = call_student(
            lambda: farthest_point_sample(points.copy(), k, start), exercise, on_input, blocked=FPS_FUNCTIONS
        )
        got = np.asarray(got)
        expected = farthest_point_sample_numpy(points, k, start)
        check_true(
            got.shape == expected.shape,
            exercise,
            f"on {on_input}, expected {k} indices (shape {expected.shape}), got shape {got.shape}",
        )
        check_true(
            np.issubdtype(got.dtype, np.integer),
            exercise,
            f"on {on_input}, expected integer indices, got dtype {got.dtype}",
        )
        check_true(
            int(got[0]) == start,
            exercise,
            f"on {on_input}, the first chosen index must be the start {start}, got {int(got[0])}",
        )
        if len(np.unique(got)) != len(got):
            raise ExerciseError(
                f"{exercise}: on {on_input}, an index was chosen twice; after choosing a point its distance to the "
                "chosen set is 0, so keep the running minimum distance of every point to ALL chosen points"
            )
        mismatch = np.flatnonzero(got != expected)
        if mismatch.size:
            i = int(mismatch[0])
            chosen = points[expected[:i]]
            distance = np.sqrt(((points[:, None, :] - chosen[None, :, :]) ** 2).sum(-1).min(axis=1))
            raise ExerciseError(
                f"{exercise}: on {on_input}, the first {i} indices agree "
                f"but at step {i} expected index {int(expected[i])} "
                f"(distance {distance[expected[i]]:.4f} to the chosen set, the largest) and got {int(got[i])} "
                f"(distance {distance[got[i]]:.4f}). Each step takes the argmax over points of the distance to the "
                "NEAREST chosen point (a running minimum), not to the last one or to the sum"
            )
    passed(exercise)  # prints "<exercise>: all checks passed"
