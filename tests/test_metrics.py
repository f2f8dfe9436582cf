"""Tests for lmnet_lib.metrics: Chamfer, EMD, ICP and the evaluation protocol.

Every fast implementation is compared with the brute-force definition on
small inputs (values and gradients), including adversarial ones: duplicated
points, coincident points in the two clouds and very different sizes.
"""

import itertools
import math

import numpy as np
import pytest
import torch
from scipy.optimize import linear_sum_assignment
from scipy.spatial.distance import cdist

from lmnet_lib import metrics
from lmnet_lib.metrics import chamfer_distance, emd, evaluate, exact_assignment, icp, kabsch

FAST_BACKENDS = ["kdtree", "chunked", "auto"]


def reference_chamfer(x, y, squared, reduction):
    """The definition written out with explicit differences (B, N, M, 3), then min."""
    d2 = ((x[:, :, None, :] - y[:, None, :, :]) ** 2).sum(-1)
    d_xy, d_yx = d2.min(dim=2).values, d2.min(dim=1).values
    if not squared:
        d_xy, d_yx = d_xy.sqrt(), d_yx.sqrt()
    reduce = torch.sum if reduction == "sum" else torch.mean
    return reduce(d_xy, dim=1) + reduce(d_yx, dim=1)


def value_and_grads(fn, x, y):
    x = x.detach().clone().requires_grad_(True)
    y = y.detach().clone().requires_grad_(True)
    value = fn(x, y)
    gx, gy = torch.autograd.grad(value.sum(), (x, y))
    return value.detach(), gx, gy


def random_clouds(seed, b, n, m, dtype=torch.float64):
    g = torch.Generator().manual_seed(seed)
    return torch.rand(b, n, 3, generator=g, dtype=dtype), torch.rand(b, m, 3, generator=g, dtype=dtype)


# ---------------------------------------------------------------------------
# Chamfer distance
# ---------------------------------------------------------------------------


@pytest.mark.parametrize("backend", FAST_BACKENDS)
@pytest.mark.parametrize("squared", [True, False])
@pytest.mark.parametrize("reduction", ["sum", "mean"])
def test_chamfer_matches_brute_force_values_and_gradients(backend, squared, reduction):
    x, y = random_clouds(0, b=3, n=40, m=70)
    ours = value_and_grads(
        lambda a, b: chamfer_distance(a, b, squared, reduction, backend=backend, chunk_size=16), x, y
    )
    brute = value_and_grads(lambda a, b: chamfer_distance(a, b, squared, reduction, backend="brute"), x, y)
    ref = value_and_grads(lambda a, b: reference_chamfer(a, b, squared, reduction), x, y)
    assert ours[0].shape == (3,)
    for got, want_brute, want_ref in zip(ours, brute, ref):
        torch.testing.assert_close(got, want_brute, rtol=1e-7, atol=1e-7)
        torch.testing.assert_close(got, want_ref, rtol=1e-10, atol=1e-10)


def test_chamfer_keywords_give_eq1_and_the_table_metric():
    # Two single points at distance 2: Eq. 1 sums squares (4 + 4), the table metric averages |d| (2 + 2).
    x = torch.tensor([[0.0, 0.0, 0.0]], dtype=torch.float64)
    y = torch.tensor([[2.0, 0.0, 0.0], [2.0, 0.0, 0.0]], dtype=torch.float64)
    assert chamfer_distance(x, y).item() == pytest.approx(4.0 + 8.0)  # 1 point of x, 2 of y, squared sum
    assert chamfer_distance(x, y, squared=False, reduction="mean").item() == pytest.approx(2.0 + 2.0)
    assert chamfer_distance(x, y, squared=True, reduction="mean").item() == pytest.approx(4.0 + 4.0)
    assert chamfer_distance(x, y, squared=False, reduction="sum").item() == pytest.approx(2.0 + 4.0)


@pytest.mark.parametrize("backend", ["kdtree", "chunked"])
def test_chamfer_float32_matches_brute_force(backend):
    x, y = random_clouds(1, b=2, n=100, m=80, dtype=torch.float32)
    ours = value_and_grads(lambda a, b: chamfer_distance(a, b, False, "mean", backend=backend, chunk_size=32), x, y)
    brute = value_and_grads(lambda a, b: chamfer_distance(a, b, False, "mean", backend="brute"), x, y)
    assert ours[0].dtype == torch.float32
    for got, want in zip(ours, brute):
        torch.testing.assert_close(got, want, rtol=1e-4, atol=1e-5)


@pytest.mark.parametrize("backend", ["kdtree", "chunked"])
@pytest.mark.parametrize("squared", [True, False])
def test_chamfer_very_different_sizes(backend, squared):
    x, y = random_clouds(2, b=2, n=5, m=300)
    for a, b in ((x, y), (y, x)):
        ours = value_and_grads(
            lambda p, q: chamfer_distance(p, q, squared, "mean", backend=backend, chunk_size=64), a, b
        )
        ref = value_and_grads(lambda p, q: reference_chamfer(p, q, squared, "mean"), a, b)
        for got, want in zip(ours, ref):
            torch.testing.assert_close(got, want, rtol=1e-10, atol=1e-10)


def group_sum(points, grad):
    """Sum gradient rows over exact duplicates: tie-breaking may pick any copy."""
    _, inverse = torch.unique(points, dim=0, return_inverse=True)
    out = torch.zeros(int(inverse.max()) + 1, 3, dtype=grad.dtype)
    return out.index_add_(0, inverse, grad)


@pytest.mark.parametrize("backend", ["kdtree", "chunked"])
@pytest.mark.parametrize("squared", [True, False])
def test_chamfer_duplicates_and_coincident_points(backend, squared):
    g = torch.Generator().manual_seed(3)
    base = torch.rand(30, 3, generator=g, dtype=torch.float64)
    x = torch.cat([base[:20], base[:5], base[:5]])  # x has triplicated points
    y = torch.cat([base[10:30], base[12:16], torch.rand(6, 3, generator=g, dtype=torch.float64)])
    # base[10:20] lie in both clouds: zero distances, where sqrt has no derivative.
    value, gx, gy = value_and_grads(
        lambda a, b: chamfer_distance(a, b, squared, "sum", backend=backend, chunk_size=8), x, y
    )
    ref_value, ref_gx, ref_gy = value_and_grads(lambda a, b: _safe_reference(a, b, squared), x, y)
    assert torch.isfinite(gx).all() and torch.isfinite(gy).all()
    torch.testing.assert_close(value, ref_value, rtol=1e-12, atol=1e-12)
    torch.testing.assert_close(group_sum(x, gx), group_sum(x, ref_gx), rtol=1e-10, atol=1e-10)
    torch.testing.assert_close(group_sum(y, gy), group_sum(y, ref_gy), rtol=1e-10, atol=1e-10)
    brute = chamfer_distance(x, y, squared, "sum", backend="brute")
    torch.testing.assert_close(value, brute, rtol=1e-6, atol=1e-6)


def _safe_reference(x, y, squared):
    """Reference with explicit differences and the zero-gradient-at-zero sqrt choice."""
    d2 = ((x[:, None, :] - y[None, :, :]) ** 2).sum(-1)
    d_xy, d_yx = d2.min(dim=1).values, d2.min(dim=0).values
    if not squared:

        def safe(d):
            return torch.where(d > 0, torch.where(d > 0, d, torch.ones_like(d)).sqrt(), torch.zeros_like(d))

        d_xy, d_yx = safe(d_xy), safe(d_yx)
    return d_xy.sum() + d_yx.sum()


def test_chamfer_identical_clouds_is_zero_with_zero_gradient():
    x = torch.rand(2, 25, 3, dtype=torch.float64)
    value, gx, gy = value_and_grads(lambda a, b: chamfer_distance(a, b, squared=False, reduction="mean"), x, x)
    assert torch.all(value == 0)
    assert torch.all(gx == 0) and torch.all(gy == 0)


@pytest.mark.parametrize("backend", ["kdtree", "chunked"])
@pytest.mark.parametrize("squared", [True, False])
def test_chamfer_gradcheck(backend, squared):
    # Well separated random points: no ties within the finite-difference step.
    x, y = random_clouds(4, b=2, n=5, m=6)
    x.requires_grad_(True)
    y.requires_grad_(True)

    def fn(a, b):
        return chamfer_distance(a, b, squared, "mean", backend=backend, chunk_size=4)

    assert torch.autograd.gradcheck(fn, (x, y), eps=1e-6, atol=1e-6)


def test_chamfer_unbatched_gives_a_scalar_and_numpy_is_accepted():
    x, y = random_clouds(5, b=1, n=10, m=12)
    batched = chamfer_distance(x, y)
    single = chamfer_distance(x[0], y[0])
    assert single.shape == () and batched.shape == (1,)
    assert single.item() == pytest.approx(batched.item())
    assert chamfer_distance(x[0].numpy(), y[0].numpy()).item() == pytest.approx(single.item())


def test_chamfer_is_symmetric_and_order_invariant():
    x, y = random_clouds(6, b=2, n=30, m=20)
    perm = torch.randperm(30, generator=torch.Generator().manual_seed(0))
    a = chamfer_distance(x, y, squared=False, reduction="mean")
    torch.testing.assert_close(a, chamfer_distance(y, x, squared=False, reduction="mean"))
    torch.testing.assert_close(a, chamfer_distance(x[:, perm], y, squared=False, reduction="mean"))


@pytest.mark.skipif(not torch.cuda.is_available(), reason="needs a CUDA device")
@pytest.mark.parametrize("backend", ["auto", "chunked", "kdtree"])
def test_chamfer_on_cuda_matches_cpu(backend):
    x, y = random_clouds(12, b=2, n=300, m=200, dtype=torch.float32)
    cpu = value_and_grads(lambda a, b: chamfer_distance(a, b, False, "mean", backend="kdtree"), x, y)
    gpu = value_and_grads(
        lambda a, b: chamfer_distance(a, b, False, "mean", backend=backend, chunk_size=128), x.cuda(), y.cuda()
    )
    assert gpu[0].device.type == "cuda"
    for got, want in zip(gpu, cpu):
        torch.testing.assert_close(got.cpu(), want, rtol=1e-4, atol=1e-5)


@pytest.mark.parametrize(
    "x, y, argument",
    [
        (torch.zeros(2, 0, 3), torch.rand(2, 5, 3), "x"),  # empty cloud
        (torch.rand(5, 3), torch.zeros(0, 3), "y"),
        (torch.tensor([[0.0, math.nan, 0.0]]), torch.rand(5, 3), "x"),  # NaN
        (torch.rand(5, 3), torch.tensor([[0.0, math.inf, 0.0]]), "y"),  # inf
        (torch.rand(5), torch.rand(5, 3), "x"),  # wrong rank
        (torch.rand(1, 2, 5, 3), torch.rand(5, 3), "x"),
        (torch.rand(5, 2), torch.rand(5, 3), "x"),  # last dim != 3
        (torch.rand(5, 3), torch.rand(5, 4), "y"),
        (torch.rand(2, 5, 3), torch.rand(3, 5, 3), "x and y"),  # mismatched batch
        (torch.rand(5, 3), torch.rand(1, 5, 3), "x and y"),  # no broadcasting
        (torch.rand(5, 3), torch.rand(5, 3, dtype=torch.float64), "x and y"),  # mixed dtypes
        (torch.zeros(5, 3, dtype=torch.int64), torch.rand(5, 3), "x"),  # integer coordinates
        ([[0.0, 0.0, 0.0]], torch.rand(5, 3), "x"),  # not an array
    ],
)
def test_chamfer_bad_input_names_the_argument(x, y, argument):
    with pytest.raises(ValueError) as info:
        chamfer_distance(x, y)
    message = str(info.value)
    assert message.startswith(argument + ":")
    assert "expected" in message


def test_chamfer_bad_shapes_are_in_the_message():
    with pytest.raises(ValueError, match=r"x: expected shape .*\(5, 2\)"):
        chamfer_distance(torch.rand(5, 2), torch.rand(5, 3))
    with pytest.raises(ValueError, match=r"\(2, 5, 3\) and \(3, 5, 3\)"):
        chamfer_distance(torch.rand(2, 5, 3), torch.rand(3, 5, 3))


@pytest.mark.parametrize(
    "keywords, argument",
    [
        ({"reduction": "max"}, "reduction"),
        ({"squared": 1}, "squared"),
        ({"backend": "faiss"}, "backend"),
        ({"chunk_size": 0}, "chunk_size"),
        ({"workers": 0}, "workers"),
    ],
)
def test_chamfer_bad_keywords(keywords, argument):
    with pytest.raises(ValueError, match=f"^{argument}:"):
        chamfer_distance(torch.rand(4, 3), torch.rand(4, 3), **keywords)


# ---------------------------------------------------------------------------
# EMD
# ---------------------------------------------------------------------------


def brute_force_emd(x, y):
    """Mean matched distance minimised over all N! bijections."""
    cost = np.linalg.norm(x[:, None] - y[None], axis=-1)
    n = len(x)
    return min(cost[np.arange(n), list(p)].mean() for p in itertools.permutations(range(n)))


@pytest.mark.parametrize("n", [1, 2, 4, 6])
def test_emd_exact_matches_all_permutations(n):
    rng = np.random.default_rng(n)
    for _ in range(3):
        x, y = rng.random((n, 3)), rng.random((n, 3))
        value, assignment = emd(x, y, method="exact", return_assignment=True)
        assert value.shape == () and value.dtype == torch.float64
        assert sorted(assignment.tolist()) == list(range(n))
        assert value.item() == pytest.approx(brute_force_emd(x, y), abs=1e-12)
        assert value.item() == pytest.approx(np.linalg.norm(x - y[assignment], axis=1).mean(), abs=1e-12)


def clustered_pair(seed, n=300):
    """A prediction-like pair: half the predicted points in a tight clump (many near ties), the rest near y."""
    rng = np.random.default_rng(seed)
    y = rng.random((n, 3))
    x = y + 0.02 * rng.standard_normal((n, 3))
    x[: n // 2] = 0.5 + 0.01 * rng.standard_normal((n // 2, 3))
    return x, y


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_exact_solvers_find_the_same_optimum(seed):
    # The network simplex and scipy's shortest augmenting paths: the same optimal total, each a bijection.
    for x, y in (clustered_pair(seed), np.random.default_rng(seed).random((2, 200, 3))):
        cost = cdist(x, y)
        rows, cols = linear_sum_assignment(cost)
        best = cost[rows, cols].sum()
        for solver in metrics.EXACT_SOLVERS:
            assignment = exact_assignment(cost, solver)
            assert assignment.dtype == np.int64 and sorted(assignment.tolist()) == list(range(len(x)))
            assert cost[np.arange(len(x)), assignment].sum() == pytest.approx(best, rel=1e-12, abs=1e-12)
        by_solver = [emd(x, y, solver=solver).item() for solver in metrics.EXACT_SOLVERS]
        assert by_solver[0] == pytest.approx(by_solver[1], rel=1e-12, abs=1e-12)


def test_exact_assignment_falls_back_when_the_simplex_stops_early(monkeypatch):
    # A simplex that stops at its iteration cap reports a warning: the pair is solved by scipy instead.
    x, y = clustered_pair(3, n=60)
    cost = cdist(x, y)

    def capped(a, b, m, numItermax, log):
        return np.eye(len(a))[::-1], {"warning": "numItermax reached before optimality"}

    monkeypatch.setattr(metrics.ot, "emd", capped)
    assignment = exact_assignment(cost)
    rows, cols = linear_sum_assignment(cost)
    assert cost[np.arange(60), assignment].sum() == pytest.approx(cost[rows, cols].sum(), rel=1e-12)


def test_exact_solver_bad_name():
    with pytest.raises(ValueError, match=r"^solver: expected one of \('network_simplex', 'linear_sum_assignment'\)"):
        exact_assignment(np.eye(3), "hungarian")
    with pytest.raises(ValueError, match=r"^solver:"):
        emd(np.random.rand(4, 3), np.random.rand(4, 3), solver="hungarian")
    with pytest.raises(ValueError, match=r"^emd_solver:"):
        evaluate(np.random.rand(1, 8, 3), np.random.rand(1, 8, 3), n_points=8, emd_solver="hungarian")


def test_evaluate_is_the_same_with_either_solver():
    x, y = clustered_pair(4, n=1024)
    pairs = (np.stack([x, y[::-1]]), np.stack([y, x]))
    by_solver = [evaluate(*pairs, seed=0, workers=2, emd_solver=solver) for solver in metrics.EXACT_SOLVERS]
    np.testing.assert_array_equal(by_solver[0]["chamfer"], by_solver[1]["chamfer"])
    np.testing.assert_allclose(by_solver[0]["emd"], by_solver[1]["emd"], rtol=1e-12)


@pytest.mark.parametrize("n", [2, 5, 6])
def test_emd_auction_matches_permutations_on_tiny_sets(n):
    rng = np.random.default_rng(10 + n)
    x, y = rng.random((n, 3)), rng.random((n, 3))
    value = emd(x, y, method="auction", eps=1e-9).item()
    assert value == pytest.approx(brute_force_emd(x, y), abs=2e-9)


@pytest.mark.parametrize("eps", [0.05, 0.01, 1e-3])
def test_emd_auction_within_its_bound(eps):
    # Total auction cost <= optimal total + N * eps, i.e. mean <= exact + eps.
    rng = np.random.default_rng(7)
    x = rng.random((3, 96, 3))
    y = np.concatenate([rng.random((2, 96, 3)), x[2:] + 0.01 * rng.standard_normal((1, 96, 3))])
    exact = emd(x, y, method="exact").numpy()
    auction, assignment = emd(x, y, method="auction", eps=eps, return_assignment=True)
    auction = auction.numpy()
    assert all(sorted(a.tolist()) == list(range(96)) for a in assignment)
    assert np.all(auction >= exact - 1e-12)
    assert np.all(auction - exact <= eps + 1e-12)


def test_emd_default_auction_is_close_to_exact():
    rng = np.random.default_rng(8)
    x, y = rng.random((256, 3)), rng.random((256, 3))
    exact, auction = emd(x, y).item(), emd(x, y, method="auction").item()
    assert exact <= auction + 1e-12
    assert auction <= exact + np.linalg.norm(x[:, None] - y[None], axis=-1).max() / 1000 + 1e-12
    assert (auction - exact) / exact < 0.01


def test_emd_of_a_permuted_copy_is_zero_and_batched_shapes():
    rng = np.random.default_rng(9)
    x = rng.random((2, 50, 3))
    y = x[:, rng.permutation(50)]
    value = emd(torch.from_numpy(x), torch.from_numpy(y))
    assert value.shape == (2,)
    assert torch.all(value.abs() < 1e-12)


def test_emd_is_differentiable_for_tensors():
    x, y = random_clouds(11, b=2, n=8, m=8)
    x.requires_grad_(True)
    value, assignment = emd(x, y, return_assignment=True)
    value.sum().backward()
    diff = x.detach() - torch.gather(y, 1, torch.from_numpy(assignment)[..., None].expand(-1, -1, 3))
    expected = diff / diff.norm(dim=-1, keepdim=True) / 8
    torch.testing.assert_close(x.grad, expected)


def test_emd_bad_input():
    with pytest.raises(ValueError, match=r"x and y: EMD needs the same number of points.*\(10, 3\) and \(12, 3\)"):
        emd(np.random.rand(10, 3), np.random.rand(12, 3))
    with pytest.raises(ValueError, match=r"^x and y: expected the same batch size"):
        emd(np.random.rand(2, 10, 3), np.random.rand(3, 10, 3))
    with pytest.raises(ValueError, match=r"^y: expected finite"):
        emd(np.random.rand(4, 3), np.full((4, 3), np.nan))
    with pytest.raises(ValueError, match=r"^x: expected at least 1 points"):
        emd(np.zeros((0, 3)), np.zeros((0, 3)))
    with pytest.raises(ValueError, match=r"^method:"):
        emd(np.random.rand(4, 3), np.random.rand(4, 3), method="sinkhorn")
    with pytest.raises(ValueError, match=r"^eps:"):
        emd(np.random.rand(4, 3), np.random.rand(4, 3), method="auction", eps=0.0)


# ---------------------------------------------------------------------------
# ICP
# ---------------------------------------------------------------------------


def axis_angle_matrix(axis, degrees):
    """Rodrigues' formula, written independently of lmnet_lib."""
    axis = np.asarray(axis, dtype=np.float64)
    axis = axis / np.linalg.norm(axis)
    k = np.array([[0, -axis[2], axis[1]], [axis[2], 0, -axis[0]], [-axis[1], axis[0], 0]])
    a = math.radians(degrees)
    return np.eye(3) + math.sin(a) * k + (1 - math.cos(a)) * k @ k


@pytest.mark.parametrize("seed, degrees", [(0, 20.0), (1, 25.0), (2, 30.0)])
def test_icp_recovers_a_known_rigid_motion(seed, degrees):
    rng = np.random.default_rng(seed)
    target = rng.standard_normal((300, 3)) * np.array([1.0, 0.5, 0.25])  # anisotropic: no symmetry
    rotation = axis_angle_matrix(rng.standard_normal(3), degrees)
    translation = rng.uniform(-0.1, 0.1, 3)
    # source = target moved by the inverse motion and shuffled; ICP must undo it.
    source = ((target - translation) @ rotation)[rng.permutation(300)]
    aligned, transform = icp(source, target)
    np.testing.assert_allclose(transform[:3, :3], rotation, atol=1e-6)
    np.testing.assert_allclose(transform[:3, 3], translation, atol=1e-6)
    np.testing.assert_allclose(transform[3], [0, 0, 0, 1])
    homogeneous = np.c_[source, np.ones(300)] @ transform.T
    np.testing.assert_allclose(aligned, homogeneous[:, :3], atol=1e-12)
    assert np.linalg.det(transform[:3, :3]) == pytest.approx(1.0)


def test_icp_of_identical_clouds_is_identity():
    rng = np.random.default_rng(3)
    cloud = rng.random((100, 3))
    aligned, transform = icp(torch.from_numpy(cloud), cloud)
    np.testing.assert_allclose(transform, np.eye(4), atol=1e-12)
    np.testing.assert_allclose(aligned, cloud, atol=1e-12)


def test_kabsch_reflection_fix():
    # A mirrored, nearly planar cloud: plain SVD returns the mirror (det = -1).
    rng = np.random.default_rng(4)
    source = rng.standard_normal((50, 3)) * np.array([1.0, 0.7, 0.01])
    target = source * np.array([1.0, 1.0, -1.0])
    u, _, vt = np.linalg.svd((source - source.mean(0)).T @ (target - target.mean(0)))
    assert np.linalg.det(vt.T @ u.T) < 0  # the case the fix exists for
    rotation, translation = kabsch(source, target)
    assert np.linalg.det(rotation) == pytest.approx(1.0)
    np.testing.assert_allclose(rotation @ rotation.T, np.eye(3), atol=1e-12)
    # The best proper rotation is close to the identity (only the thin z axis
    # cannot be matched) and fits at least as well as the identity does.
    np.testing.assert_allclose(rotation, np.eye(3), atol=0.05)
    fit = ((source @ rotation.T + translation - target) ** 2).sum()
    identity_fit = ((source - source.mean(0) - (target - target.mean(0))) ** 2).sum()
    assert fit <= identity_fit + 1e-12


def test_icp_bad_input():
    with pytest.raises(ValueError, match=r"^source: expected shape \(N, 3\), got \(2, 5, 3\)"):
        icp(np.random.rand(2, 5, 3), np.random.rand(5, 3))
    with pytest.raises(ValueError, match=r"^target: expected finite"):
        icp(np.random.rand(5, 3), np.full((5, 3), np.inf))
    with pytest.raises(ValueError, match=r"^max_iterations:"):
        icp(np.random.rand(5, 3), np.random.rand(5, 3), max_iterations=0)
    with pytest.raises(ValueError, match=r"^tolerance:"):
        icp(np.random.rand(5, 3), np.random.rand(5, 3), tolerance=-1.0)


# ---------------------------------------------------------------------------
# Evaluation protocol
# ---------------------------------------------------------------------------


def test_evaluate_identical_clouds_is_zero_and_scale_free():
    rng = np.random.default_rng(5)
    gt = rng.random((3, 128, 3))
    pred = gt * 7.0 + 3.0  # renormalisation removes scale and offset
    for align in (True, False):
        scores = evaluate(pred, gt, n_points=128, align=align, workers=1)
        assert set(scores) == {"chamfer", "emd"}
        assert scores["chamfer"].shape == (3,) and scores["chamfer"].dtype == np.float64
        np.testing.assert_allclose(scores["chamfer"], 0.0, atol=1e-9)
        np.testing.assert_allclose(scores["emd"], 0.0, atol=1e-9)


def test_evaluate_matches_the_pieces_and_is_permutation_invariant():
    rng = np.random.default_rng(6)
    gt = [rng.random((64, 3)) for _ in range(3)]
    pred = [g + 0.05 * rng.standard_normal(g.shape) for g in gt]
    scores = evaluate(pred, gt, n_points=64, align=False, workers=1)
    from lmnet_lib.geometry import normalize_unit_box

    p, g = normalize_unit_box(pred[0]), normalize_unit_box(gt[0])
    assert scores["chamfer"][0] == pytest.approx(100 * chamfer_distance(p, g, squared=False, reduction="mean").item())
    assert scores["emd"][0] == pytest.approx(100 * emd(p, g).item())
    shuffled = [c[rng.permutation(64)] for c in pred]
    again = evaluate(shuffled, gt, n_points=64, align=True, workers=1)
    aligned = evaluate(pred, gt, n_points=64, align=True, workers=1)
    np.testing.assert_allclose(again["chamfer"], aligned["chamfer"], rtol=1e-9)
    np.testing.assert_allclose(again["emd"], aligned["emd"], rtol=1e-9)
    assert np.all(aligned["chamfer"] <= scores["chamfer"] + 1e-9)  # ICP does not make Chamfer worse here


def test_evaluate_subsamples_with_seeds_independent_of_workers():
    rng = np.random.default_rng(7)
    gt = rng.random((4, 100, 3)).astype(np.float32)
    pred = np.concatenate([gt, gt], axis=1) + 0.02 * rng.standard_normal((4, 200, 3))  # 200 -> 100 points
    one = evaluate(pred, gt, n_points=100, seed=3, workers=1, emd_method="auction")
    two = evaluate(torch.from_numpy(pred), list(gt), n_points=100, seed=3, workers=2, emd_method="auction")
    np.testing.assert_array_equal(one["chamfer"], two["chamfer"])
    np.testing.assert_array_equal(one["emd"], two["emd"])
    other = evaluate(pred, gt, n_points=100, seed=4, workers=1, emd_method="auction")
    assert not np.array_equal(one["emd"], other["emd"])


def test_evaluate_bad_input():
    good = [np.random.rand(20, 3)]
    with pytest.raises(ValueError, match=r"^pred and gt: expected the same number of clouds, got 2 and 1"):
        evaluate(good * 2, good, n_points=20)
    with pytest.raises(ValueError, match=r"^gt\[0\]: expected at least n_points=32 points, got shape \(20, 3\)"):
        evaluate([np.random.rand(40, 3)], good, n_points=32)
    with pytest.raises(ValueError, match=r"^pred\[1\]: expected finite"):
        evaluate([good[0], np.full((20, 3), np.nan)], good * 2, n_points=20)
    with pytest.raises(ValueError, match=r"^pred: expected a \(P, N, 3\) array"):
        evaluate(np.random.rand(20, 3), np.random.rand(20, 3), n_points=20)
    with pytest.raises(ValueError, match=r"^pred: expected at least one cloud"):
        evaluate([], [], n_points=20)
    with pytest.raises(ValueError, match=r"^workers:"):
        evaluate(good, good, n_points=20, workers=0)
    with pytest.raises(ValueError, match=r"^emd_method:"):
        evaluate(good, good, n_points=20, emd_method="fast")


# ---------------------------------------------------------------- F-score and part recall


def brute_nearest(a, b):
    """(N,) distances of each point of a to its nearest point of b, by all pairs (float64)."""
    a, b = np.asarray(a, dtype=np.float64), np.asarray(b, dtype=np.float64)
    return np.sqrt(((a[:, None, :] - b[None, :, :]) ** 2).sum(-1)).min(axis=1)


def test_f_score_matches_brute_force():
    from lmnet_lib.geometry import normalize_unit_box
    from lmnet_lib.metrics import f_score

    rng = np.random.default_rng(3)
    pred, gt = rng.normal(size=(4, 300, 3)), rng.normal(size=(4, 250, 3))
    for tau in (0.01, 0.02, 0.05):
        ours = f_score(pred, gt, tau=tau)
        for b in range(4):
            p, g = normalize_unit_box(pred[b]), normalize_unit_box(gt[b])
            precision = (brute_nearest(p, g) <= tau).mean()
            recall = (brute_nearest(g, p) <= tau).mean()
            f = 0.0 if precision + recall == 0 else 2 * precision * recall / (precision + recall)
            assert ours["precision"][b] == pytest.approx(precision)
            assert ours["recall"][b] == pytest.approx(recall)
            assert ours["f"][b] == pytest.approx(f)
    assert np.all(
        f_score(pred, gt, tau=0.05)["f"] >= f_score(pred, gt, tau=0.01)["f"]
    )  # a looser threshold never scores less


def test_f_score_of_known_clouds():
    from lmnet_lib.metrics import f_score

    gt = torch.tensor([[0.0, 0, 0], [1.0, 0, 0]])
    assert f_score(gt, gt, tau=1e-6) == {"precision": 1.0, "recall": 1.0, "f": 1.0}
    # The prediction hits one of the two ground-truth points and adds a far one: p = r = 1/2.
    pred = torch.tensor([[0.0, 0, 0], [0.5, 0, 0]])
    scores = f_score(pred, gt, tau=0.01, normalize=False)
    assert scores == {"precision": 0.5, "recall": 0.5, "f": 0.5}
    # A blob at the centre: no point within tau, F = 0 (not NaN).
    blob = torch.full((10, 3), 0.5) + torch.linspace(0, 1e-3, 10)[:, None]
    assert f_score(blob, gt, tau=0.01, normalize=False)["f"] == 0.0


def test_f_score_and_part_recall_refuse_bad_input():
    from lmnet_lib.metrics import f_score, part_recall

    x = torch.rand(2, 10, 3)
    for tau in (0, -0.1, float("nan"), "0.01", True):
        with pytest.raises(ValueError, match="tau"):
            f_score(x, x, tau=tau)
    with pytest.raises(ValueError, match="both"):
        f_score(x, x[0])
    with pytest.raises(ValueError, match="batch size"):
        f_score(x, torch.rand(3, 10, 3))
    with pytest.raises(ValueError, match="gt_parts"):
        part_recall(x, x, np.zeros((2, 9), dtype=int))


def test_part_recall_matches_brute_force():
    from lmnet_lib.geometry import normalize_unit_box
    from lmnet_lib.metrics import part_recall

    rng = np.random.default_rng(5)
    pred, gt = rng.normal(size=(3, 200, 3)), rng.normal(size=(3, 240, 3))
    parts = rng.choice(np.array(["legs", "seat", "back"]), size=(3, 240))
    parts[2][parts[2] == "back"] = "seat"  # the third cloud has no back
    ours = part_recall(pred, gt, parts, tau=0.05)
    assert sorted(ours) == ["back", "legs", "seat"]
    for b in range(3):
        hit = brute_nearest(normalize_unit_box(gt[b]), normalize_unit_box(pred[b])) <= 0.05
        for part in ("legs", "seat", "back"):
            mine = parts[b] == part
            if mine.any():
                assert ours[part][b] == pytest.approx(hit[mine].mean())
            else:
                assert np.isnan(ours[part][b])


def test_nearest_neighbours_is_brute_force_and_takes_a_built_tree():
    from scipy.spatial import cKDTree

    from lmnet_lib.metrics import chamfer_unchecked, nearest_neighbours

    rng = np.random.default_rng(3)
    queries, points = rng.normal(size=(50, 3)), rng.normal(size=(70, 3))
    distances, indices = nearest_neighbours(queries, points)
    all_pairs = np.linalg.norm(queries[:, None] - points[None], axis=-1)  # (50, 70)
    np.testing.assert_array_equal(indices, all_pairs.argmin(axis=1))
    np.testing.assert_allclose(distances, all_pairs.min(axis=1), rtol=1e-12)
    again = nearest_neighbours(queries, cKDTree(points))
    np.testing.assert_array_equal(again[1], indices)
    x, y = torch.from_numpy(queries[None]).float(), torch.from_numpy(points[None]).float()
    for squared in (True, False):
        for reduction in ("sum", "mean"):
            assert torch.equal(
                chamfer_unchecked(x, y, squared, reduction),
                chamfer_distance(x, y, squared=squared, reduction=reduction),
            )
