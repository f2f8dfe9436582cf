"""Tests for lmnet_lib.geometry: sampling, FPS, normalisation, rotations."""

import numpy as np
import pytest
import torch
import trimesh
from scipy import stats

from lmnet_lib.geometry import (
    covering_radius,
    farthest_point_sample,
    farthest_point_sample_numpy,
    ground_truth_clouds,
    normalize_unit_box,
    rotation_matrix,
    sample_surface,
    triangle_areas,
)


def uneven_mesh():
    """Two triangles with areas in ratio 1:9, far apart."""
    vertices = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [5, 0, 0], [8, 0, 0], [5, 3, 0]], dtype=float)
    faces = np.array([[0, 1, 2], [3, 4, 5]])
    return vertices, faces


def test_sample_surface_is_area_weighted():
    """Points land on faces in proportion to face area (chi-square test)."""
    mesh = trimesh.creation.capsule(height=1.0, radius=0.3, count=[8, 8])
    n = 20000
    _, faces = sample_surface(mesh, n, seed=0, return_faces=True)
    areas = triangle_areas(np.asarray(mesh.vertices), np.asarray(mesh.faces))
    observed = np.bincount(faces, minlength=len(areas))
    expected = n * areas / areas.sum()
    _, p_value = stats.chisquare(observed, expected)
    assert p_value > 1e-3, f"face counts do not follow the areas (p={p_value:.2e})"


def test_sample_surface_is_uniform_inside_a_triangle():
    """In the unit right triangle, x + y of a uniform point has density 2t."""
    vertices = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0]], dtype=float)
    points = sample_surface((vertices, np.array([[0, 1, 2]])), 20000, seed=1)
    assert np.all(points[:, 0] + points[:, 1] <= 1 + 1e-12)
    assert np.all(points >= -1e-12)
    # The CDF of t = x + y is t^2 for a uniform point in the triangle.
    _, p_value = stats.kstest(points[:, 0] + points[:, 1], lambda t: np.clip(t, 0, 1) ** 2)
    assert p_value > 1e-3


def test_sample_surface_ratio_on_two_triangles():
    vertices, faces = uneven_mesh()
    points = sample_surface((vertices, faces), 10000, seed=2)
    fraction_big = np.mean(points[:, 0] >= 5)
    assert abs(fraction_big - 0.9) < 0.02


def test_sample_surface_is_seeded():
    mesh = trimesh.creation.box()
    assert np.array_equal(sample_surface(mesh, 100, seed=3), sample_surface(mesh, 100, seed=3))
    assert not np.array_equal(sample_surface(mesh, 100, seed=3), sample_surface(mesh, 100, seed=4))


def test_sample_surface_refuses_meshes_without_area():
    vertices = np.array([[0, 0, 0], [1, 0, 0], [2, 0, 0]], dtype=float)
    with pytest.raises(ValueError, match="mesh: expected a positive surface area"):
        sample_surface((vertices, np.array([[0, 1, 2]])), 10, seed=0)
    with pytest.raises(ValueError, match=r"mesh.faces: expected shape \(F, 3\)"):
        sample_surface((vertices, np.zeros((0, 3), dtype=int)), 10, seed=0)
    with pytest.raises(ValueError, match="mesh.faces: expected indices"):
        sample_surface((vertices, np.array([[0, 1, 7]])), 10, seed=0)
    with pytest.raises(ValueError, match="n: expected an integer >= 1"):
        sample_surface(trimesh.creation.box(), 0, seed=0)
    with pytest.raises(ValueError, match="mesh: expected a trimesh.Trimesh"):
        sample_surface("box", 10, seed=0)


@pytest.mark.parametrize("method", ["bucket", "exact"])
def test_fps_matches_the_plain_loop(method):
    """Each fast method is exact FPS: the numpy loop from the same start agrees."""
    points = np.random.default_rng(5).random((3000, 3))
    indices = farthest_point_sample(points, 300, seed=7, method=method)
    reference = farthest_point_sample_numpy(points.astype(np.float32), 300, int(indices[0]))
    assert indices.dtype == np.int64
    assert np.array_equal(indices, reference)


def test_fps_is_greedy_prefix_and_seeded():
    points = np.random.default_rng(6).random((2000, 3))
    long = farthest_point_sample(points, 400, seed=1)
    short = farthest_point_sample(points, 100, seed=1)
    assert np.array_equal(long[:100], short)
    assert len(set(long.tolist())) == 400
    assert not np.array_equal(farthest_point_sample(points, 100, seed=2), short)


def test_fps_covers_better_than_random():
    mesh = trimesh.creation.annulus(r_min=0.2, r_max=0.5, height=0.3)
    dense = sample_surface(mesh, 8000, seed=0)
    fps = dense[farthest_point_sample(dense, 256, seed=0)]
    random = dense[np.random.default_rng(0).choice(len(dense), 256, replace=False)]
    assert covering_radius(dense, fps) < 0.7 * covering_radius(dense, random)


def test_fps_bad_input():
    points = np.zeros((10, 3))
    with pytest.raises(ValueError, match="k: expected at most the number of points"):
        farthest_point_sample(points, 11, seed=0)
    with pytest.raises(ValueError, match=r"points: expected shape \(N, 3\)"):
        farthest_point_sample(np.zeros((10, 2)), 5, seed=0)
    with pytest.raises(ValueError, match="points: expected finite"):
        farthest_point_sample(np.full((10, 3), np.nan), 5, seed=0)
    with pytest.raises(ValueError, match="method"):
        farthest_point_sample(np.random.rand(10, 3), 5, seed=0, method="fast")


def test_normalize_unit_box_numpy_and_torch():
    rng = np.random.default_rng(0)
    points = rng.random((4, 100, 3)) * [2.0, 0.5, 1.0] + 3.0
    out = normalize_unit_box(points)
    extent = out.max(axis=1) - out.min(axis=1)
    assert np.allclose(extent.max(axis=1), 1.0)
    assert np.allclose(out.max(axis=1) + out.min(axis=1), 0.0)
    # Each batch element alone gives the same answer as in the batch.
    assert np.allclose(normalize_unit_box(points[2]), out[2])
    tensor_out = normalize_unit_box(torch.from_numpy(points))
    assert isinstance(tensor_out, torch.Tensor)
    assert torch.allclose(tensor_out, torch.from_numpy(out))


def test_normalize_unit_box_bad_input():
    with pytest.raises(ValueError, match="non-zero bounding box"):
        normalize_unit_box(np.ones((5, 3)))
    with pytest.raises(ValueError, match=r"points: expected shape"):
        normalize_unit_box(np.ones((2, 5, 3, 1)))
    with pytest.raises(ValueError, match="at least 1 points"):
        normalize_unit_box(np.ones((0, 3)))


def test_ground_truth_clouds():
    clouds = ground_truth_clouds(trimesh.creation.box(), seed=0, n_dense=4096)
    assert clouds[2048].shape == (2048, 3) and clouds[1024].shape == (1024, 3)
    assert clouds[2048].dtype == np.float32
    assert np.array_equal(clouds[2048][:1024], clouds[1024])
    assert np.abs(clouds[2048]).max() <= 0.5 + 1e-6
    with pytest.raises(ValueError, match="sizes"):
        ground_truth_clouds(trimesh.creation.box(), seed=0, n_dense=100)


def test_rotation_matrix():
    for axis in "xyz":
        r = rotation_matrix(axis, 37.0)
        assert np.allclose(r @ r.T, np.eye(3))
        assert np.isclose(np.linalg.det(r), 1.0)
    # Right-handed: +90 degrees about z takes +x to +y; about x takes +y to +z.
    assert np.allclose(rotation_matrix("z", 90) @ [1, 0, 0], [0, 1, 0])
    assert np.allclose(rotation_matrix("x", 90) @ [0, 1, 0], [0, 0, 1])
    assert np.allclose(rotation_matrix("y", 90) @ [0, 0, 1], [1, 0, 0])
    with pytest.raises(ValueError, match="axis"):
        rotation_matrix("w", 10)
