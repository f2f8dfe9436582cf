"""Chamfer distance, Earth Mover's Distance, ICP and the paper's evaluation protocol.

Two different Chamfer distances appear in 3D-LMNet, and this module gives
both through the keywords of one function:

- Eq. 1 of the paper, the training loss of the auto-encoder: for every point
  the **squared** distance to its nearest neighbour in the other cloud,
  **summed** over the points, the two directions added:
  ``chamfer_distance(x, y, squared=True, reduction="sum")`` (the default).
- What the paper's tables report: the **Euclidean** (square-rooted) nearest
  neighbour distance, **averaged** over the points in each direction, the two
  directions added, times 100:
  ``100 * chamfer_distance(x, y, squared=False, reduction="mean")``.

EMD (Eq. 4) is the mean Euclidean distance between matched points under the
best bijection between two clouds of the same size (``emd``). The tables
compute both metrics after renormalising the clouds, subsampling the
prediction to 1024 points and aligning it with ICP (``icp``): ``evaluate``
runs that whole protocol for many pairs.

Shapes: B batch elements, N points in ``x`` (or the source), M points in ``y``
(or the target), 3 coordinates.
"""

from __future__ import annotations

import math
from concurrent.futures import ThreadPoolExecutor

import numpy as np
import ot
import torch
from scipy.optimize import linear_sum_assignment
from scipy.spatial import cKDTree
from scipy.spatial.distance import cdist

from lmnet_lib.geometry import normalize_unit_box
from lmnet_lib.utils.validation import check_points, check_positive_int, check_same_batch, to_numpy

CHAMFER_BACKENDS = ("auto", "kdtree", "chunked", "brute")
EMD_METHODS = ("exact", "auction")
# The solvers of the exact assignment (``exact_assignment``): both give the optimum; the network simplex is the
# faster on the tables' pairs (benchmarks/bench_reproduce.py measures both side by side).
EXACT_SOLVERS = ("network_simplex", "linear_sum_assignment")
# The metrics of the paper's tables (Tables 1, 3 and 4), in their order: the key of every score and table
# row -> the label a table prints. A new column is one entry here.
TABLE_METRICS = {"chamfer": "Chamfer", "emd": "EMD"}
EVAL_POINTS = 1024  # the points compared in each cloud (Sec. 4): the released 1024-point FPS ground truth


# ---------------------------------------------------------------------------
# Small shared helpers
# ---------------------------------------------------------------------------


def _as_tensor(x, name: str) -> torch.Tensor:
    """Turn a numpy array into a tensor; check the coordinates are floating point."""
    if isinstance(x, np.ndarray) and x.dtype.kind == "f":
        x = torch.from_numpy(np.ascontiguousarray(x))
    if not isinstance(x, torch.Tensor) or not x.is_floating_point():
        kind = x.dtype if isinstance(x, (np.ndarray, torch.Tensor)) else type(x).__name__
        raise ValueError(f"{name}: expected a floating point numpy array or torch tensor of points, got {kind}")
    return x


def _check_cloud_pair(x, y, name_x: str = "x", name_y: str = "y") -> bool:
    """Validate two clouds (N,3)/(M,3) or (B,N,3)/(B,M,3); return True if batched."""
    check_points(x, name_x)
    check_points(y, name_y)
    check_same_batch(x, y, name_x, name_y)
    return len(x.shape) == 3


def _safe_sqrt(squared: torch.Tensor) -> torch.Tensor:
    """sqrt with a zero gradient where the argument is 0.

    d/ds sqrt(s) = 1 / (2 sqrt(s)) is infinite at s = 0 (two coincident
    points), and 0 * inf = NaN would poison the whole backward pass. The
    distance |a - b| has no gradient at a = b; we use the subgradient 0 there.
    """
    positive = squared > 0
    ones = torch.ones_like(squared)
    return torch.where(positive, torch.sqrt(torch.where(positive, squared, ones)), torch.zeros_like(squared))


def _gather_points(points: torch.Tensor, index: torch.Tensor) -> torch.Tensor:
    """points (B, M, 3), index (B, N) -> (B, N, 3) with out[b, i] = points[b, index[b, i]]."""
    return torch.gather(points, 1, index.unsqueeze(-1).expand(-1, -1, points.shape[-1]))


# ---------------------------------------------------------------------------
# Chamfer distance (Eq. 1, and the variant the tables report)
# ---------------------------------------------------------------------------


def nearest_neighbours(queries: np.ndarray, points, workers: int = 1) -> tuple:
    """Exact nearest neighbours: for each query point, the nearest of ``points``.

    Args:
        queries: (N, 3) float64 array.
        points: (M, 3) float64 array, or a ``scipy.spatial.cKDTree`` of them
            already built (ICP queries one target at every iteration).
        workers: threads of the query.

    Returns:
        (distances (N,) float64 Euclidean, indices (N,) into points).

    One k-d tree (scipy's cKDTree, exact). The building block of the Chamfer
    distance on the CPU, of ``nearest_distances`` (F-score, part recall) and
    of every ICP iteration, as PyTorch3D's ICP reuses its ``knn_points``.
    """
    tree = points if isinstance(points, cKDTree) else cKDTree(points)
    return tree.query(queries, k=1, workers=workers)


def _nearest_kdtree(x: torch.Tensor, y: torch.Tensor, workers: int):
    """Nearest neighbour indices in both directions with one k-d tree per cloud.

    x (B, N, 3), y (B, M, 3) -> idx_xy (B, N) into y, idx_yx (B, M) into x.
    Runs on the CPU in float64 (the trees are exact, not approximate). The
    batch elements are shared among ``workers`` threads (scipy releases the
    GIL while it builds and queries); a single cloud splits its queries.
    """
    xs = x.detach().to("cpu", torch.float64).numpy()
    ys = y.detach().to("cpu", torch.float64).numpy()
    idx_xy = np.empty(xs.shape[:2], dtype=np.int64)
    idx_yx = np.empty(ys.shape[:2], dtype=np.int64)
    batch = xs.shape[0]
    query_workers = workers if batch == 1 else 1

    def one(b):
        idx_xy[b] = nearest_neighbours(xs[b], ys[b], query_workers)[1]
        idx_yx[b] = nearest_neighbours(ys[b], xs[b], query_workers)[1]

    if workers == 1 or batch == 1:
        for b in range(batch):
            one(b)
    else:
        with ThreadPoolExecutor(max_workers=min(workers, batch)) as pool:
            list(pool.map(one, range(batch)))
    return torch.from_numpy(idx_xy).to(x.device), torch.from_numpy(idx_yx).to(x.device)


@torch.no_grad()
def _nearest_chunked(x: torch.Tensor, y: torch.Tensor, chunk_size: int):
    """Nearest neighbour indices in both directions from blocks of distances.

    Only one (B, chunk, chunk) block of distances exists at a time; a running
    minimum over the blocks is kept for each point of x and of y. Works on any
    device (this is the CUDA path).
    """
    B, N, _ = x.shape
    M = y.shape[1]
    best_xy = torch.full((B, N), math.inf, dtype=x.dtype, device=x.device)
    best_yx = torch.full((B, M), math.inf, dtype=x.dtype, device=x.device)
    idx_xy = torch.zeros((B, N), dtype=torch.int64, device=x.device)
    idx_yx = torch.zeros((B, M), dtype=torch.int64, device=x.device)
    for i in range(0, N, chunk_size):
        rows = slice(i, i + chunk_size)
        for j in range(0, M, chunk_size):
            cols = slice(j, j + chunk_size)
            d = torch.cdist(x[:, rows], y[:, cols])  # (B, rows, cols) Euclidean
            row_d, row_i = d.min(dim=2)  # nearest y of this block, per x
            better = row_d < best_xy[:, rows]
            best_xy[:, rows] = torch.where(better, row_d, best_xy[:, rows])
            idx_xy[:, rows] = torch.where(better, row_i + j, idx_xy[:, rows])
            col_d, col_i = d.min(dim=1)  # nearest x of this block, per y
            better = col_d < best_yx[:, cols]
            best_yx[:, cols] = torch.where(better, col_d, best_yx[:, cols])
            idx_yx[:, cols] = torch.where(better, col_i + i, idx_yx[:, cols])
    return idx_xy, idx_yx


def _chamfer_brute(x: torch.Tensor, y: torch.Tensor, squared: bool):
    """The straightforward definition: all B x N x M distances, then min.

    Memory grows as B * N * M (2.5 GiB extra at B=32, N=M=2048 with its
    backward pass): the reference for tests and benchmarks, not for training.
    """
    d = torch.cdist(x, y)  # (B, N, M) Euclidean
    if squared:
        d = d * d
    return d.min(dim=2).values, d.min(dim=1).values  # (B, N), (B, M)


def chamfer_distance(
    x,
    y,
    squared: bool = True,
    reduction: str = "sum",
    backend: str = "auto",
    chunk_size: int = 512,
    workers: int | None = None,
) -> torch.Tensor:
    """Chamfer distance between point clouds, per batch element.

    Args:
        x: (B, N, 3) or (N, 3) float tensor (numpy arrays are accepted too).
        y: (B, M, 3) or (M, 3), same dtype and device as x; M may differ from N.
        squared: squared nearest-neighbour distances (p = 2) if True, else
            Euclidean ones (p = 1).
        reduction: "sum" or "mean" over the points of each direction.
        backend: "auto", "kdtree", "chunked" or "brute" (see below).
        chunk_size: block side of the "chunked" backend.
        workers: threads of the "kdtree" backend (None means
            ``torch.get_num_threads()``).

    Returns:
        (B,) tensor or, for unbatched input, a 0-d tensor, in x's dtype/device.

    d(X, Y) = R_x min_y |x - y|^p + R_y min_x |x - y|^p with p = 2 if
    ``squared`` else 1, and R the sum or the mean over the points.

    - ``squared=True, reduction="sum"`` (default) is Eq. 1 of the paper, the
      auto-encoder's training loss (Sec. 3.1):
      d_CD(X, Y) = sum_x min_y ||x - y||^2 + sum_y min_x ||x - y||^2.
    - ``squared=False, reduction="mean"`` is what the paper's tables report
      (after multiplying by 100; see ``evaluate``).

    Differentiable in x and y. The nearest neighbours are found without
    autograd and the distances are then recomputed from the matched points,
    so the values and gradients equal those of the brute-force definition
    (the gradient of a min is the gradient at its argmin). With
    ``squared=False`` the gradient of a zero distance (coincident points) is
    taken as 0 instead of NaN.

    backend: how the nearest neighbours are found.
      "kdtree"  scipy cKDTree per cloud, on the CPU, exact; the batch
                elements are shared among ``workers`` threads.
      "chunked" torch distance blocks of chunk_size x chunk_size points with a
                running minimum: memory O(B * chunk_size^2), any device. The
                blocks use torch.cdist's fast matrix-product form, so of two
                neighbours tied to within rounding it may pick either; the
                distance is then recomputed exactly from the pair.
      "brute"   torch.cdist of all pairs then min (the reference; memory
                O(B * N * M)).
      "auto"    "kdtree" for CPU tensors, "chunked" otherwise.
    Exactly tied neighbours (duplicate points) may be resolved differently by
    different backends: the value is the same, the gradient goes to one copy.

    Taught in notebooks/02_autoencoder.ipynb, section 3.
    """
    if not isinstance(squared, bool):
        raise ValueError(f"squared: expected True or False, got {squared!r}")
    if reduction not in ("sum", "mean"):
        raise ValueError(f"reduction: expected 'sum' or 'mean', got {reduction!r}")
    if backend not in CHAMFER_BACKENDS:
        raise ValueError(f"backend: expected one of {CHAMFER_BACKENDS}, got {backend!r}")
    chunk_size = check_positive_int(chunk_size, "chunk_size")
    if workers is None:
        workers = torch.get_num_threads()
    workers = check_positive_int(workers, "workers")
    x, y = _as_tensor(x, "x"), _as_tensor(y, "y")
    batched = _check_cloud_pair(x, y)
    if x.dtype != y.dtype or x.device != y.device:
        raise ValueError(
            f"x and y: expected the same dtype and device, got {x.dtype} on {x.device} and {y.dtype} on {y.device}"
        )
    if not batched:
        x, y = x.unsqueeze(0), y.unsqueeze(0)
    result = chamfer_unchecked(x, y, squared, reduction, backend, chunk_size, workers)
    return result if batched else result[0]


def chamfer_unchecked(
    x: torch.Tensor,
    y: torch.Tensor,
    squared: bool = True,
    reduction: str = "sum",
    backend: str = "auto",
    chunk_size: int = 512,
    workers: int | None = None,
) -> torch.Tensor:
    """``chamfer_distance`` of batched tensors, without checking them.

    Args:
        x: (B, N, 3) float tensor; y: (B, M, 3), the same dtype and device.
        squared, reduction, backend, chunk_size, workers: as ``chamfer_distance``.

    Returns:
        (B,) tensor.

    The training loss (``losses.chamfer_loss``) calls it after one shape
    check: the training step already checks that the prediction is finite.
    """
    if workers is None:
        workers = torch.get_num_threads()
    if backend == "auto":
        backend = "kdtree" if x.device.type == "cpu" else "chunked"
    if backend == "brute":
        d_xy, d_yx = _chamfer_brute(x, y, squared)
    else:
        if backend == "kdtree":
            idx_xy, idx_yx = _nearest_kdtree(x, y, workers)
        else:
            idx_xy, idx_yx = _nearest_chunked(x, y, chunk_size)
        d_xy = ((x - _gather_points(y, idx_xy)) ** 2).sum(-1)  # (B, N) squared
        d_yx = ((y - _gather_points(x, idx_yx)) ** 2).sum(-1)  # (B, M) squared
        if not squared:
            d_xy, d_yx = _safe_sqrt(d_xy), _safe_sqrt(d_yx)
    reduce = torch.sum if reduction == "sum" else torch.mean
    return reduce(d_xy, dim=1) + reduce(d_yx, dim=1)  # (B,)


def nearest_distances(x, y) -> tuple:
    """Euclidean distance of every point to its nearest neighbour in the other cloud.

    Args:
        x: (B, N, 3) or (N, 3) float array or tensor.
        y: (B, M, 3) or (M, 3).

    Returns:
        (d_xy, d_yx): float64 numpy arrays (B, N) and (B, M) ((N,) and (M,)
        unbatched): d_xy[b, i] = min_j |x_bi - y_bj|, d_yx the other way.

    Exact (one k-d tree per cloud, in float64); no gradients. The building
    block of ``f_score`` and ``part_recall``.
    """
    x, y = _as_tensor(x, "x"), _as_tensor(y, "y")
    batched = _check_cloud_pair(x, y)
    xs = x.detach().to("cpu", torch.float64).numpy().reshape(-1, x.shape[-2], 3)
    ys = y.detach().to("cpu", torch.float64).numpy().reshape(-1, y.shape[-2], 3)
    d_xy = np.stack([nearest_neighbours(a, b)[0] for a, b in zip(xs, ys)])
    d_yx = np.stack([nearest_neighbours(b, a)[0] for a, b in zip(xs, ys)])
    return (d_xy, d_yx) if batched else (d_xy[0], d_yx[0])


def _check_tau(tau) -> float:
    if isinstance(tau, bool) or not isinstance(tau, (int, float)) or not math.isfinite(tau) or tau <= 0:
        raise ValueError(f"tau: expected a positive finite distance (a share of the unit box's side), got {tau!r}")
    return float(tau)


def f_score(pred, gt, tau: float = 0.01, normalize: bool = True) -> dict:
    """F-score at the distance threshold ``tau`` (Tatarchenko et al., CVPR 2019).

    Args:
        pred: (B, N, 3) or (N, 3) predicted clouds.
        gt: (B, M, 3) or (M, 3) ground-truth clouds.
        tau: the threshold, as a share of the unit box's side (0.01 and 0.02
            are the ones we report).
        normalize: box-normalise both clouds first (longest side 1), as the
            tables do, so that tau is a share of the object's size.

    Returns:
        {"precision", "recall", "f"}: float64 numpy arrays (B,) (floats for
        unbatched input). precision = share of predicted points within tau
        of the ground truth, recall = share of ground-truth points within tau
        of the prediction, f = 2 p r / (p + r) (0 when both are 0).

    Not one of the paper's metrics: Chamfer and EMD average distances, so a
    smooth blob near the mean shape scores well, while the F-score counts
    how much of the surface is actually hit, thin parts included.
    Taught in notebooks/03_evaluation_protocol.ipynb, section 3.
    """
    tau = _check_tau(tau)
    if normalize:
        pred, gt = normalize_unit_box(_as_tensor(pred, "pred")), normalize_unit_box(_as_tensor(gt, "gt"))
    d_pred, d_gt = nearest_distances(pred, gt)
    precision = (d_pred <= tau).mean(axis=-1)
    recall = (d_gt <= tau).mean(axis=-1)
    total = precision + recall
    f = np.where(total > 0, 2 * precision * recall / np.where(total > 0, total, 1.0), 0.0)
    if np.ndim(f) == 0:
        return {"precision": float(precision), "recall": float(recall), "f": float(f)}
    return {"precision": precision, "recall": recall, "f": f}


def part_recall(pred, gt, gt_parts, tau: float = 0.02, normalize: bool = True) -> dict:
    """Recall of each part of the ground truth at the threshold ``tau``.

    Args:
        pred: (B, N, 3) or (N, 3) predicted clouds.
        gt: (B, M, 3) or (M, 3) ground-truth clouds.
        gt_parts: (B, M) or (M,) the part of every ground-truth point: names
            (strings, e.g. "legs") or integer labels.
        tau, normalize: as in ``f_score``.

    Returns:
        {part: (B,) float64 array}: the share of that part's ground-truth
        points with a predicted point within tau; NaN for a cloud without
        that part. Unbatched input gives floats.

    "Did the network get the legs?" in one number per part: only a synthetic
    benchmark, whose generator knows which part every point was sampled
    from, can give it.
    """
    tau = _check_tau(tau)
    if normalize:
        pred, gt = normalize_unit_box(_as_tensor(pred, "pred")), normalize_unit_box(_as_tensor(gt, "gt"))
    _, d_gt = nearest_distances(pred, gt)
    parts = np.asarray(gt_parts)
    if parts.shape != d_gt.shape:
        raise ValueError(f"gt_parts: expected one part per ground-truth point, shape {d_gt.shape}, got {parts.shape}")
    hit = d_gt <= tau
    result = {}
    for part in sorted(set(parts.ravel().tolist())):
        mine = parts == part
        count = mine.sum(axis=-1)
        share = np.where(count > 0, (hit & mine).sum(axis=-1) / np.maximum(count, 1), np.nan)
        result[part] = float(share) if np.ndim(share) == 0 else share
    return result


# ---------------------------------------------------------------------------
# Earth Mover's Distance (Eq. 4)
# ---------------------------------------------------------------------------


def _auction_assignment(cost: np.ndarray, eps: float, scaling: float = 5.0) -> np.ndarray:
    """Min-cost perfect matching by Bertsekas' auction with epsilon scaling.

    cost (N, N) -> assignment (N,), row i matched with column assignment[i].

    Rows ("persons") bid for columns ("objects"). An unassigned person i
    bids for its best object j (value -cost[i, j] - price[j]) and raises the
    price by (best value - second best value + eps); each object goes to its
    highest bidder, whose previous owner becomes unassigned. All unassigned
    persons bid at once (Jacobi version, vectorised with numpy). The auction
    ends with every person within eps of its best value (eps-complementary
    slackness), which bounds the total cost by optimal + N * eps. Starting
    with a large eps and dividing it by ``scaling`` (keeping the prices)
    avoids long price wars; only the last eps matters for the bound.
    """
    n = cost.shape[0]
    if n == 1:
        return np.zeros(1, dtype=np.int64)
    benefit = -cost
    prices = np.zeros(n)
    current = max(float(cost.max()) / scaling, eps)
    while True:
        owner = np.full(n, -1, dtype=np.int64)  # object -> person
        assigned = np.full(n, -1, dtype=np.int64)  # person -> object
        unassigned = np.arange(n)
        while unassigned.size:
            values = benefit[unassigned] - prices  # (u, N)
            rows = np.arange(unassigned.size)
            best = values.argmax(axis=1)
            best_value = values[rows, best]
            values[rows, best] = -np.inf
            second_value = values.max(axis=1)
            bids = prices[best] + (best_value - second_value) + current
            # Each object keeps its highest bid: sort by object, then bid descending.
            order = np.lexsort((-bids, best))
            first = np.ones(order.size, dtype=bool)
            first[1:] = best[order[1:]] != best[order[:-1]]
            winners = order[first]
            objects, persons = best[winners], unassigned[winners]
            previous = owner[objects]
            assigned[previous[previous >= 0]] = -1
            owner[objects] = persons
            assigned[persons] = objects
            prices[objects] = bids[winners]
            unassigned = np.flatnonzero(assigned < 0)
        if current <= eps:
            return assigned
        current = max(current / scaling, eps)


def exact_assignment(cost: np.ndarray, solver: str = "network_simplex") -> np.ndarray:
    """The optimal bijection of a square cost matrix.

    Args:
        cost: (N, N) float array, cost[i, j] the price of matching row i with column j.
        solver: "network_simplex" (POT's ``ot.emd``, the default) or "linear_sum_assignment" (scipy).

    Returns:
        (N,) int64 array: row i is matched with column assignment[i], with the smallest total cost.

    The assignment problem is an optimal transport problem with unit masses, and the network simplex
    (``ot.emd``, POT) solves it exactly: with integer masses every basic solution is integral, so its plan is a
    permutation matrix. On the tables' pairs (a prediction against its ground truth, clustered points) it is
    several times faster than scipy's shortest augmenting paths, whose time grows with the number of near ties.
    Both find the optimal total; where several bijections share it they may pick different ones (the same
    EMD). Should the simplex stop before optimality (its iteration cap) or return a plan that is not a
    permutation, ``linear_sum_assignment`` solves the pair instead.
    """
    if solver not in EXACT_SOLVERS:
        raise ValueError(f"solver: expected one of {EXACT_SOLVERS}, got {solver!r}")
    cost = np.ascontiguousarray(cost, dtype=np.float64)
    n = cost.shape[0]
    if solver == "network_simplex" and n > 1:
        ones = np.ones(n)
        plan, log = ot.emd(ones, ones, cost, numItermax=max(100_000, 100 * n * n), log=True)
        rows, cols = np.nonzero(plan > 0.5)
        if log["warning"] is None and len(rows) == n and np.array_equal(rows, np.arange(n)):
            if len(np.unique(cols)) == n:
                return cols.astype(np.int64)
    rows, cols = linear_sum_assignment(cost)
    assignment = np.empty(n, dtype=np.int64)
    assignment[rows] = cols
    return assignment


def emd(
    x,
    y,
    method: str = "exact",
    eps: float | None = None,
    return_assignment: bool = False,
    solver: str = "network_simplex",
):
    """Earth Mover's Distance as the paper's tables report it: the MEAN matched distance.

    Args:
        x, y: (N, 3) or (B, N, 3), numpy arrays or torch tensors, the SAME
            number of points N (a bijection needs it).
        method: "exact" or "auction" (see below).
        eps: the auction's epsilon (None: the default below).
        return_assignment: also return the matching.
        solver: the exact method's solver (``exact_assignment``): "network_simplex" or
            "linear_sum_assignment"; the same optimal EMD either way.

    Returns:
        A torch tensor (B,), or 0-d for unbatched input: in x's dtype and
        device for tensor input (differentiable: the matching is held fixed, the
        distances are recomputed with autograd), float64 for numpy input.
        With ``return_assignment=True``, (distance, assignment) where the int64
        numpy array assignment (B, N) or (N,) matches x[i] with y[assignment[i]].

    Eq. 4 of the paper: d_EMD(X, Y) = min over bijections phi: X -> Y of
    sum_x ||x - phi(x)||_2. Here: the mean Euclidean distance between matched
    points under the best bijection, (1/N) sum_x |x - phi(x)|_2 (Eq. 4 writes
    the sum; the tables divide by N and then multiply by 100).

    method:
      "exact"   the optimal bijection of the N x N Euclidean cost matrix
                (``exact_assignment``: POT's network simplex, or scipy's
                linear_sum_assignment, shortest augmenting paths of the
                Jonker-Volgenant type).
      "auction" Bertsekas' auction algorithm with epsilon scaling (the
                released code used an approximate auction matching).
                Bound: the total matched distance is at most the optimal
                total + N * eps, so the returned mean is at most the exact
                EMD + eps (and never below it). Default eps = (largest
                pairwise distance) / 1000; the actual error is usually far
                below the bound (benchmarks/bench_metrics.py measures it).

    Taught in notebooks/02_autoencoder.ipynb, section 4.
    """
    if method not in EMD_METHODS:
        raise ValueError(f"method: expected one of {EMD_METHODS}, got {method!r}")
    if solver not in EXACT_SOLVERS:
        raise ValueError(f"solver: expected one of {EXACT_SOLVERS}, got {solver!r}")
    if eps is not None and not (isinstance(eps, (int, float)) and eps > 0 and math.isfinite(eps)):
        raise ValueError(f"eps: expected a positive finite number, got {eps!r}")
    x, y = _as_tensor(x, "x"), _as_tensor(y, "y")
    batched = _check_cloud_pair(x, y)
    if x.shape[-2] != y.shape[-2]:
        raise ValueError(
            f"x and y: EMD needs the same number of points N in both clouds, "
            f"got shapes {tuple(x.shape)} and {tuple(y.shape)}"
        )
    if x.dtype != y.dtype or x.device != y.device:
        raise ValueError(
            f"x and y: expected the same dtype and device, got {x.dtype} on {x.device} and {y.dtype} on {y.device}"
        )
    if not batched:
        x, y = x.unsqueeze(0), y.unsqueeze(0)

    xs = x.detach().to("cpu", torch.float64).numpy()
    ys = y.detach().to("cpu", torch.float64).numpy()
    assignment = np.empty(xs.shape[:2], dtype=np.int64)
    for b in range(xs.shape[0]):
        cost = cdist(xs[b], ys[b])  # (N, N) Euclidean
        if method == "exact":
            assignment[b] = exact_assignment(cost, solver)
        else:
            step = eps if eps is not None else max(float(cost.max()), 1e-12) / 1000.0
            assignment[b] = _auction_assignment(cost, step)

    matched = _gather_points(y, torch.from_numpy(assignment).to(y.device))
    distance = _safe_sqrt(((x - matched) ** 2).sum(-1)).mean(dim=1)  # (B,)
    if not batched:
        distance, assignment = distance[0], assignment[0]
    return (distance, assignment) if return_assignment else distance


# ---------------------------------------------------------------------------
# ICP (rigid, point to point)
# ---------------------------------------------------------------------------


def kabsch(source: np.ndarray, target: np.ndarray):
    """Best rotation and translation taking source[i] onto target[i] (least squares).

    Args:
        source: (N, 3) points.
        target: (N, 3) corresponding points.

    Returns:
        (R, t): R (3, 3) with det(R) = +1 and t (3,) minimising
        sum |R source[i] + t - target[i]|^2.

    The step of the ICP alignment of Sec. 4 of the paper. SVD of the
    cross-covariance H = U S V^T gives R = V U^T; when that is a reflection
    (det = -1) the axis of the smallest singular value is flipped.

    Taught in notebooks/03_evaluation_protocol.ipynb, section 1.
    """
    source_mean, target_mean = source.mean(axis=0), target.mean(axis=0)
    h = (source - source_mean).T @ (target - target_mean)  # (3, 3)
    u, _, vt = np.linalg.svd(h)
    r = vt.T @ u.T
    if np.linalg.det(r) < 0:  # reflection: flip the last axis
        vt[-1] *= -1
        r = vt.T @ u.T
    t = target_mean - r @ source_mean
    return r, t


def icp(source, target, max_iterations: int = 1000, tolerance: float = 1e-10):
    """Rigid point-to-point ICP (Besl and McKay) aligning source onto target.

    Args:
        source: (N, 3) (in the paper's protocol: the prediction), numpy array
            or torch tensor.
        target: (M, 3) (the ground truth), numpy array or torch tensor.
        max_iterations: the most iterations.
        tolerance: stop when the mean nearest-neighbour distance changes by
            less than this.

    Returns:
        (aligned_source (N, 3) float64, transform (4, 4) float64) with
        aligned_source = source @ R.T + t exactly what transform = [[R, t], [0, 1]]
        does to homogeneous points.

    Sec. 4 of the paper: "we apply the iterative closest point algorithm (ICP)
    on the ground truth and predicted point clouds for finer alignment".
    Each iteration matches every source point with its nearest target point
    (cKDTree) and applies the Kabsch rotation/translation of those pairs;
    it stops when the mean nearest-neighbour distance changes by less than
    ``tolerance`` or after ``max_iterations``.

    The released evaluation estimated the transform taking the ground truth
    onto the prediction and applied it to the prediction as ``pred @ R - t``,
    which is not its inverse (``(pred - t) @ R`` would be). Here the
    prediction is aligned onto the ground truth directly.

    Taught in notebooks/03_evaluation_protocol.ipynb, section 1.
    """
    check_points(source, "source", batched=False)
    check_points(target, "target", batched=False)
    max_iterations = check_positive_int(max_iterations, "max_iterations")
    if not (isinstance(tolerance, (int, float)) and tolerance >= 0):
        raise ValueError(f"tolerance: expected a number >= 0, got {tolerance!r}")
    src = to_numpy(source, np.float64)
    dst = to_numpy(target, np.float64)
    tree = cKDTree(dst)
    rotation, translation = np.eye(3), np.zeros(3)
    current = src
    previous_error = math.inf
    for _ in range(max_iterations):
        distances, index = nearest_neighbours(current, tree)
        error = float(distances.mean())
        if abs(previous_error - error) < tolerance:
            break
        previous_error = error
        r, t = kabsch(current, dst[index])
        rotation, translation = r @ rotation, r @ translation + t  # compose with what we had
        current = src @ rotation.T + translation
    transform = np.eye(4)
    transform[:3, :3], transform[:3, 3] = rotation, translation
    return src @ rotation.T + translation, transform


# ---------------------------------------------------------------------------
# The paper's evaluation protocol
# ---------------------------------------------------------------------------


def _as_cloud_list(clouds, name: str) -> list:
    """A (P, N, 3) array/tensor or a sequence of (N_i, 3) clouds -> list of float64 arrays."""
    if isinstance(clouds, (np.ndarray, torch.Tensor)):
        if clouds.ndim != 3:
            raise ValueError(
                f"{name}: expected a (P, N, 3) array or a sequence of (N, 3) clouds, got shape {tuple(clouds.shape)}"
            )
        clouds = list(clouds)
    elif not isinstance(clouds, (list, tuple)):
        raise ValueError(
            f"{name}: expected a (P, N, 3) array or a sequence of (N, 3) clouds, got {type(clouds).__name__}"
        )
    if len(clouds) == 0:
        raise ValueError(f"{name}: expected at least one cloud, got an empty sequence")
    result = []
    for i, cloud in enumerate(clouds):
        check_points(cloud, f"{name}[{i}]", batched=False)
        result.append(to_numpy(cloud, np.float64))
    return result


def _subsample(points: np.ndarray, n_points: int, rng: np.random.Generator, name: str) -> np.ndarray:
    """Keep n_points of points, chosen by a random permutation (the paper's protocol)."""
    if len(points) < n_points:
        raise ValueError(f"{name}: expected at least n_points={n_points} points, got shape {points.shape}")
    if len(points) == n_points:
        return points
    return points[rng.permutation(len(points))[:n_points]]


def _evaluate_pair(
    pred: np.ndarray,
    gt: np.ndarray,
    n_points: int,
    align: bool,
    seed: int,
    index: int,
    emd_method: str,
    emd_solver: str = "network_simplex",
):
    """One pair of the protocol; returns (chamfer x100, emd x100)."""
    rng = np.random.default_rng([seed, index])  # per pair: independent of the worker count
    pred = _subsample(normalize_unit_box(pred), n_points, rng, f"pred[{index}]")
    gt = _subsample(normalize_unit_box(gt), n_points, rng, f"gt[{index}]")
    if align:
        pred, _ = icp(pred, gt)
    pred_t, gt_t = torch.from_numpy(pred), torch.from_numpy(gt)
    chamfer = chamfer_distance(pred_t, gt_t, squared=False, reduction="mean", backend="kdtree", workers=1)
    earth = emd(pred_t, gt_t, method=emd_method, solver=emd_solver)
    return 100.0 * float(chamfer), 100.0 * float(earth)


def table_chamfer(a: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
    """The tables' Chamfer without ICP.

    Args:
        a: (P, N, 3) tensor of clouds.
        b: (P, M, 3) tensor of clouds.

    Returns:
        (P,) Chamfer distances x100.

    The Chamfer of the paper's tables (Sec. 4): both clouds box-normalised,
    Euclidean nearest-neighbour distances, mean per direction, the two
    directions summed (``evaluate`` adds the subsampling and ICP).

    Taught in notebooks/02_autoencoder.ipynb, section 6.
    """
    return chamfer_distance(normalize_unit_box(a), normalize_unit_box(b), squared=False, reduction="mean") * 100


def evaluate(
    pred,
    gt,
    n_points: int = EVAL_POINTS,
    align: bool = True,
    seed: int = 0,
    emd_method: str = "exact",
    workers: int = 2,
    emd_solver: str = "network_simplex",
    first_index: int = 0,
) -> dict:
    """The paper's evaluation protocol for P (prediction, ground truth) pairs.

    Args:
        pred, gt: (P, N, 3) arrays/tensors or sequences of P clouds (N_i, 3).
        n_points: points compared in each cloud (1024 in the paper).
        align: ICP the prediction onto the ground truth first.
        seed: the random permutations of pair i come from the seed sequence
            (seed, i), so results do not depend on ``workers``.
        emd_method: "exact" or "auction" (``emd``).
        workers: threads evaluating pairs at once (the k-d tree queries and
            linear_sum_assignment release the GIL); 1 runs in this thread.
        emd_solver: the exact EMD's solver (``exact_assignment``); the same numbers either way.
        first_index: pair i draws from (seed, first_index + i): a long evaluation scored in chunks (pairs
            s..s+n with ``first_index=s``) gets the same numbers as in one call.

    Returns:
        {"chamfer": (P,) float64, "emd": (P,) float64} numpy arrays, both x100.

    Sec. 4 of the paper (Evaluation Methodology), the protocol of its Tables 1,
    3 and 4. For each pair:
    1. renormalise both clouds independently (bounding box centred at the
       origin, longest side 1: ``geometry.normalize_unit_box``);
    2. keep n_points of each cloud by a random permutation (the prediction,
       2048 points, is cut to 1024; a ground truth of exactly n_points, as the
       released 1024-point FPS clouds, is kept as is; fewer than n_points is
       an error, since EMD needs a bijection);
    3. if ``align``, ICP the prediction onto the ground truth (``icp``);
    4. Chamfer as the tables report it (``squared=False, reduction="mean"``)
       and EMD (Eq. 4, mean matched distance, ``emd_method``), both times 100.

    Taught in notebooks/03_evaluation_protocol.ipynb, section 2.
    """
    n_points = check_positive_int(n_points, "n_points")
    seed = check_positive_int(seed, "seed", minimum=0)
    workers = check_positive_int(workers, "workers")
    first_index = check_positive_int(first_index, "first_index", minimum=0)
    if not isinstance(align, bool):
        raise ValueError(f"align: expected True or False, got {align!r}")
    if emd_method not in EMD_METHODS:
        raise ValueError(f"emd_method: expected one of {EMD_METHODS}, got {emd_method!r}")
    if emd_solver not in EXACT_SOLVERS:
        raise ValueError(f"emd_solver: expected one of {EXACT_SOLVERS}, got {emd_solver!r}")
    preds, gts = _as_cloud_list(pred, "pred"), _as_cloud_list(gt, "gt")
    if len(preds) != len(gts):
        raise ValueError(f"pred and gt: expected the same number of clouds, got {len(preds)} and {len(gts)}")

    def one(i):
        return _evaluate_pair(preds[i], gts[i], n_points, align, seed, first_index + i, emd_method, emd_solver)

    if workers == 1:
        results = [one(i) for i in range(len(preds))]
    else:
        with ThreadPoolExecutor(max_workers=workers) as pool:
            results = list(pool.map(one, range(len(preds))))
    scores = np.asarray(results, dtype=np.float64).reshape(len(preds), 2)
    return {"chamfer": scores[:, 0].copy(), "emd": scores[:, 1].copy()}
