"""Geometry: from a triangle mesh to the point clouds the paper trains on.

The paper's ground-truth recipe (supplementary, "Training Dataset Details"):
sample 16,384 points uniformly on the mesh surface, then keep 2048 (and 1024)
of them by farthest point sampling (FPS), so the points are spread evenly.

- ``sample_surface``        area-weighted uniform sampling of a triangle mesh
- ``farthest_point_sample`` greedy FPS (fast C++ by default, numpy for teaching)
- ``normalize_unit_box``    the evaluation's bounding-box renormalisation
- ``ground_truth_clouds``   the whole recipe: 16384 uniform -> FPS 2048, 1024
- ``rotation_matrix``       rotations about x, y or z (Pix3D frame changes)
- ``covering_radius``       how well a subset covers a cloud (FPS vs random)
"""

from __future__ import annotations

import fpsample
import numpy as np
import torch
from scipy.spatial import cKDTree

from lmnet_lib.utils.validation import check_points, check_positive_int, check_seed, to_numpy

# The paper's dense sample: uniform surface points before farthest point sampling.
N_DENSE = 16384
# QuickFPS needs at least 2**3 points (its smallest tree); fewer go to the exact loop.
MIN_POINTS_FOR_BUCKET = 8


def _mesh_arrays(mesh) -> tuple[np.ndarray, np.ndarray]:
    """Vertices (V, 3) float64 and faces (F, 3) int64 of a mesh, validated."""
    if hasattr(mesh, "vertices") and hasattr(mesh, "faces"):
        vertices, faces = mesh.vertices, mesh.faces
    elif isinstance(mesh, (tuple, list)) and len(mesh) == 2:
        vertices, faces = mesh
    else:
        raise ValueError(f"mesh: expected a trimesh.Trimesh or a (vertices, faces) pair, got {type(mesh).__name__}")
    vertices = to_numpy(vertices, dtype=np.float64)  # tensors too, even with requires_grad
    faces = to_numpy(faces)
    check_points(vertices, "mesh.vertices", batched=False)
    if faces.ndim != 2 or faces.shape[1] != 3 or faces.shape[0] == 0:
        raise ValueError(f"mesh.faces: expected shape (F, 3) with F >= 1, got {faces.shape}")
    if not np.issubdtype(faces.dtype, np.integer):
        raise ValueError(f"mesh.faces: expected integer vertex indices, got dtype {faces.dtype}")
    if faces.min() < 0 or faces.max() >= len(vertices):
        raise ValueError(
            f"mesh.faces: expected indices in [0, {len(vertices) - 1}], got values in [{faces.min()}, {faces.max()}]"
        )
    return vertices, faces.astype(np.int64)


def triangle_areas(vertices: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """Area of each triangle of a mesh.

    Args:
        vertices: (V, 3) float array of vertex positions.
        faces: (F, 3) int array of vertex indices.

    Returns:
        (F,) areas: half the norm of the cross product of two edges.

    Taught in notebooks/01_point_sampling.ipynb, section 2.
    """
    a, b, c = vertices[faces[:, 0]], vertices[faces[:, 1]], vertices[faces[:, 2]]
    return 0.5 * np.linalg.norm(np.cross(b - a, c - a), axis=1)


def sample_surface(mesh, n: int, seed: int, return_faces: bool = False):
    """Sample ``n`` points uniformly (by area) on the surface of a triangle mesh.

    Args:
        mesh: a ``trimesh.Trimesh`` or a ``(vertices (V, 3), faces (F, 3))`` pair.
        n: number of points.
        seed: the random seed (same seed, same points).
        return_faces: also return the face index of each point.

    Returns:
        points (n, 3) float64; with ``return_faces``, (points, face index of
        each point (n,) int64).

    Raises:
        ValueError: a mesh whose surface area is not positive.

    The first step of the paper's ground truth (supplementary, "Training
    Dataset Details"): 16,384 points sampled uniformly on the mesh surface.

    A uniform point on the surface is found in two steps:
    1. pick a triangle with probability proportional to its area;
    2. pick a uniform point inside it with barycentric coordinates: draw
       u, v ~ U[0, 1); if u + v > 1, reflect to (1 - u, 1 - v) so the point
       falls in the triangle, not the parallelogram; then p = a + u(b-a) + v(c-a).

    Taught in notebooks/01_point_sampling.ipynb, section 2.
    """
    n = check_positive_int(n, "n")
    seed = check_seed(seed)
    vertices, faces = _mesh_arrays(mesh)
    areas = triangle_areas(vertices, faces)
    total = areas.sum()
    if not np.isfinite(total) or total <= 0:
        raise ValueError(f"mesh: expected a positive surface area, got {total} over {len(faces)} faces")
    rng = np.random.default_rng(seed)
    face_index = rng.choice(len(faces), size=n, p=areas / total)
    u, v = rng.random(n), rng.random(n)
    outside = u + v > 1.0
    u[outside], v[outside] = 1.0 - u[outside], 1.0 - v[outside]
    a, b, c = (vertices[faces[face_index, k]] for k in range(3))
    points = a + u[:, None] * (b - a) + v[:, None] * (c - a)
    return (points, face_index) if return_faces else points


def farthest_point_sample_numpy(points: np.ndarray, k: int, start: int) -> np.ndarray:
    """Plain numpy farthest point sampling, for teaching and as the benchmark reference.

    Args:
        points: (N, 3) float array.
        k: number of points to choose.
        start: index of the first chosen point.

    Returns:
        (k,) int64 indices into ``points``, in selection order.

    The FPS of the paper's ground truth (supplementary, "Training Dataset
    Details"). Keep, for every point, its distance to the nearest chosen point;
    repeatedly choose the point whose distance is largest, then update the
    distances.

    Taught in notebooks/01_point_sampling.ipynb, section 3.
    """
    chosen = np.empty(k, dtype=np.int64)
    chosen[0] = start
    nearest = np.sum((points - points[start]) ** 2, axis=1)
    for i in range(1, k):
        chosen[i] = int(np.argmax(nearest))
        nearest = np.minimum(nearest, np.sum((points - points[chosen[i]]) ** 2, axis=1))
    return chosen


def farthest_point_sample(points, k: int, seed: int, method: str = "bucket") -> np.ndarray:
    """Indices of ``k`` points chosen by farthest point sampling.

    Args:
        points: (N, 3) numpy array or tensor (requires_grad is fine: only the
            values are read).
        k: 1 <= k <= N, and at most the number of distinct points.
        seed: draws the start index.
        method: "bucket" (fpsample's QuickFPS, a KD-tree with buckets: exact
            FPS, fast; fewer than 8 points use "exact"), "exact" (fpsample's
            vanilla C++ loop) or "numpy" (the plain loop,
            ``farthest_point_sample_numpy``).

    Returns:
        (k,) int64 indices into ``points``, in selection order, so the first m
        indices are exactly FPS with m points from the same start.

    Raises:
        ValueError: k larger than the number of points, or than the number of
            distinct points (FPS would have to repeat points).

    The FPS of the paper's ground truth (supplementary, "Training Dataset
    Details"): FPS starts from one point (drawn with ``seed``) and greedily adds
    the point farthest from all points chosen so far.

    The seed draws a start index. fpsample 1.0's QuickFPS reads that index in
    its own KD-tree order, so "bucket" starts from a different (but still
    seeded, uniformly chosen) point than "exact" and "numpy"; each result is
    exact FPS from its first index, which the tests check by restarting the
    numpy loop there.

    Taught in notebooks/01_point_sampling.ipynb, section 3.
    """
    check_points(points, "points", batched=False)
    if method not in ("bucket", "exact", "numpy"):
        raise ValueError(f"method: expected 'bucket', 'exact' or 'numpy', got {method!r}")
    points = np.ascontiguousarray(to_numpy(points, dtype=np.float32 if method != "numpy" else np.float64))
    n_points = len(points)
    k = check_positive_int(k, "k")
    if k > n_points:
        raise ValueError(f"k: expected at most the number of points ({n_points}), got {k}")
    start = int(np.random.default_rng(check_seed(seed)).integers(n_points))
    if method == "numpy":
        indices = farthest_point_sample_numpy(points, k, start)
    elif method == "bucket" and n_points >= MIN_POINTS_FOR_BUCKET:
        # Tree height: about log2(N / 64) leaves of 2**h points, as QuickFPS suggests.
        height = int(np.clip(np.log2(max(n_points, 2)) - 6, 3, 9))
        indices = fpsample.bucket_fps_kdline_sampling(points, k, h=height, start_idx=start)
    else:  # "exact", and "bucket" on tiny clouds
        indices = fpsample.fps_sampling(points, k, start_idx=start)
    indices = np.asarray(indices, dtype=np.int64)
    # Exact FPS only picks a point equal to one already chosen when no other is
    # left: then the cloud has fewer distinct points than k. Say so.
    if len(np.unique(points[indices], axis=0)) < k:
        distinct = len(np.unique(points, axis=0))
        raise ValueError(
            f"k: expected at most the number of distinct points ({distinct} of {n_points} points "
            f"are distinct), got {k}; FPS would repeat points"
        )
    return indices


def normalize_unit_box(points):
    """Centre the axis-aligned bounding box at the origin, scale its longest side to 1.

    Args:
        points: (N, 3) or (B, N, 3) float array or tensor, numpy or torch.

    Returns:
        The same type and shape; each cloud normalised independently.

    Raises:
        ValueError: a cloud whose box has no extent (all points equal), which
            cannot be scaled.

    Sec. 4 of the paper (Evaluation Methodology): "we renormalize both the
    ground truth and predicted point clouds within a bounding box of length 1
    unit"; this is the evaluation's renormalisation of the released metrics.py.

    Taught in notebooks/01_point_sampling.ipynb, section 4.
    """
    shape = check_points(points, "points")
    lib = torch if isinstance(points, torch.Tensor) else np
    if lib is torch:
        low, high = points.amin(dim=-2, keepdim=True), points.amax(dim=-2, keepdim=True)
    else:
        low, high = points.min(axis=-2, keepdims=True), points.max(axis=-2, keepdims=True)
    centre = (low + high) / 2
    longest = (high - low).max(-1, keepdims=True) if lib is np else (high - low).amax(-1, keepdim=True)
    if bool((longest <= 0).any()):
        raise ValueError(
            f"points: expected a cloud with a non-zero bounding box, got all points equal in shape {shape}"
        )
    return (points - centre) / longest


def ground_truth_clouds(mesh, seed: int, n_dense: int = N_DENSE, sizes=(2048, 1024), return_faces: bool = False):
    """The paper's ground truth: dense uniform sample -> FPS to each size.

    Args:
        mesh: a ``trimesh.Trimesh`` or a ``(vertices (V, 3), faces (F, 3))`` pair.
        seed: the seed of both the uniform sample and the FPS start.
        n_dense: points of the uniform sample (``N_DENSE`` = 16384 in the paper).
        sizes: the cloud sizes to keep, each at most ``n_dense``.
        return_faces: also return the face each point was sampled on.

    Returns:
        {size: (size, 3) float32} in the mesh's own (canonical) frame; with
        ``return_faces``, (that dict, {size: (size,) int64 face indices}).

    Supplementary, "Training Dataset Details" (16,384 uniform points on the
    surface, then farthest point sampling); 2048 is the paper's N (Sec. 3.4),
    1024 the points the evaluation compares (Sec. 4).
    Because FPS is greedy, one FPS run to max(sizes) gives every smaller size
    as a prefix, so the 1024-point cloud is a subset of the 2048-point one.

    Taught in notebooks/01_point_sampling.ipynb, section 3.
    """
    sizes = [check_positive_int(s, "sizes") for s in sizes]
    if max(sizes) > n_dense:
        raise ValueError(f"sizes: expected sizes up to n_dense={n_dense}, got {sizes}")
    dense, faces = sample_surface(mesh, n_dense, seed, return_faces=True)
    order = farthest_point_sample(dense, max(sizes), seed)
    clouds = {size: dense[order[:size]].astype(np.float32) for size in sizes}
    return (clouds, {size: faces[order[:size]] for size in sizes}) if return_faces else clouds


def rotation_matrix(axis: str, degrees: float) -> np.ndarray:
    """Right-handed rotation by ``degrees`` about ``axis``.

    Args:
        axis: "x", "y" or "z" (ValueError otherwise).
        degrees: the angle in degrees.

    Returns:
        (3, 3) float64 matrix R acting on column vectors, p' = R @ p; for a
        cloud of row vectors (N, 3) write ``points @ R.T``.

    Taught in notebooks/03_evaluation_protocol.ipynb, section 1.
    """
    theta = np.radians(degrees)
    c, s = np.cos(theta), np.sin(theta)
    matrices = {
        "x": [[1, 0, 0], [0, c, -s], [0, s, c]],
        "y": [[c, 0, s], [0, 1, 0], [-s, 0, c]],
        "z": [[c, -s, 0], [s, c, 0], [0, 0, 1]],
    }
    if axis not in matrices:
        raise ValueError(f"axis: expected 'x', 'y' or 'z', got {axis!r}")
    return np.array(matrices[axis], dtype=np.float64)


def covering_radius(points, sample) -> float:
    """Largest distance from any point of ``points`` to its nearest point in ``sample``.

    Args:
        points: (N, 3) the cloud.
        sample: (k, 3) the subset.

    Returns:
        The covering radius, a float.

    A small covering radius means the subset leaves no region of the cloud
    uncovered; FPS minimises it greedily (within a factor 2 of the optimum),
    random subsets leave holes.

    Taught in notebooks/01_point_sampling.ipynb, section 3.
    """
    check_points(points, "points", batched=False)
    check_points(sample, "sample", batched=False)
    distances, _ = cKDTree(to_numpy(sample, dtype=np.float64)).query(to_numpy(points, dtype=np.float64))
    return float(distances.max())
