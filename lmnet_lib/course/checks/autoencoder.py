"""Checks for the exercises of ``notebooks/02_autoencoder.ipynb``.

- ``check_point_autoencoder``  E_P (PointNet: shared per-point MLP + max-pool)
  and D_P (FC layers reshaped to N x 3), built by the student as nn.Modules;
- ``check_chamfer``  Chamfer distance with ``torch.cdist``, in the form of the
  paper's Eq. 1 (sum of squared distances) and in the form of its tables (mean
  of Euclidean distances);
- ``check_emd``      EMD through an assignment solver (the optimal bijection).

Each check calls the student's code on small fixed inputs and raises
``ExerciseError`` with what was expected, on which input and what came back.
While the student's code runs, the library's versions (``models.PointEncoder``,
``metrics.chamfer_distance``, ``metrics.emd``...) raise ``ExerciseError``;
expected values come from the library outside that guard and from cases
worked out by hand.
"""

from __future__ import annotations

import copy
import math

import numpy as np
import torch
from scipy.optimize import linear_sum_assignment
from scipy.spatial.distance import cdist
from torch import nn

from lmnet_lib import conventions, losses, metrics, models
from lmnet_lib.config import course_config, tiny_config
from lmnet_lib.course.checks.common import (
    ExerciseError,
    call_student,
    check_array_close,
    check_close,
    check_true,
    expect_value_error,
    library_unavailable,
    passed,
    single_threaded,
)

AUTOENCODER_CLASSES = (models.PointEncoder, models.PointDecoder)
CHAMFER_FUNCTIONS = (
    metrics.chamfer_distance,
    metrics.chamfer_unchecked,
    losses.chamfer_loss,
    metrics._chamfer_brute,
    metrics._nearest_kdtree,
    metrics._nearest_chunked,
    metrics.nearest_neighbours,
    metrics.nearest_distances,
    conventions.chamfer_terms,
    conventions.score,
)
EMD_FUNCTIONS = (metrics.emd, metrics._auction_assignment, conventions.score)


# ---------------------------------------------------------------- exercise 1: E_P and D_P


def _linear_layers(module: nn.Module) -> list:
    return [m for m in module.modules() if isinstance(m, (nn.Conv1d, nn.Linear))]


def _batch_norms(module: nn.Module) -> list:
    return [m for m in module.modules() if isinstance(m, nn.BatchNorm1d)]


def _make(cls, config, exercise: str, what: str):
    module = call_student(
        lambda: cls(config), exercise, f"{cls.__name__}({config.name}_config())", blocked=AUTOENCODER_CLASSES
    )
    check_true(
        isinstance(module, nn.Module),
        exercise,
        f"{cls.__name__}({config.name}_config()) should build an nn.Module ({what}), got {type(module).__name__}",
    )
    library = [type(m).__name__ for m in module.modules() if isinstance(m, AUTOENCODER_CLASSES)]
    check_true(
        not library,
        exercise,
        f"your {cls.__name__} contains the library's {library[0] if library else ''}: build {what} from "
        "nn.Conv1d / nn.Linear / nn.BatchNorm1d / nn.ReLU yourself",
    )
    return module


def _randomise_batch_norms(module: nn.Module, seed: int) -> None:
    """Non-trivial BatchNorm scale, shift and running statistics, so that eval mode is not the identity."""
    generator = torch.Generator().manual_seed(seed)
    with torch.no_grad():
        for bn in _batch_norms(module):
            n = bn.num_features
            if bn.affine:
                bn.weight.copy_(0.5 + torch.rand(n, generator=generator))
                bn.bias.copy_(0.2 * torch.randn(n, generator=generator))
            if bn.track_running_stats:
                bn.running_mean.copy_(0.3 * torch.randn(n, generator=generator))
                bn.running_var.copy_(0.5 + torch.rand(n, generator=generator))


def _copy_weights(student: nn.Module, reference: nn.Module, exercise: str, name: str) -> None:
    """Copy the student's layers (in order) into the reference; say what does not fit."""
    mine, theirs = _linear_layers(student), _linear_layers(reference)
    check_true(
        len(mine) == len(theirs),
        exercise,
        f"your {name} has {len(mine)} Conv1d/Linear layers, expected {len(theirs)} "
        f"({[tuple(m.weight.shape) for m in theirs]})",
    )
    bns, ref_bns = _batch_norms(student), _batch_norms(reference)
    check_true(
        len(bns) == len(ref_bns),
        exercise,
        f"your {name} has {len(bns)} BatchNorm1d layers, expected {len(ref_bns)} (one after each "
        + (
            "layer, the last one too)"
            if isinstance(reference, models.PointEncoder)
            else "hidden layer, none on the output)"
        ),
    )
    with torch.no_grad():
        for index, (a, b) in enumerate(zip(mine, theirs)):
            if a.weight.numel() != b.weight.numel() or (a.bias is None) != (b.bias is None):
                raise ExerciseError(
                    f"{exercise}: layer {index} of your {name} has a weight of shape {tuple(a.weight.shape)}"
                    f"{' and no bias' if a.bias is None else ''}, expected {tuple(b.weight.shape)} with a bias"
                )
            b.weight.copy_(a.weight.reshape(b.weight.shape))
            if b.bias is not None:
                b.bias.copy_(a.bias.reshape(b.bias.shape))
        for index, (a, b) in enumerate(zip(bns, ref_bns)):
            check_true(
                a.num_features == b.num_features and a.affine and a.track_running_stats,
                exercise,
                f"BatchNorm {index} of your {name}: expected BatchNorm1d({b.num_features}) with its default "
                f"affine scale/shift and running statistics, got {a}",
            )
            for key in ("weight", "bias", "running_mean", "running_var"):
                getattr(b, key).copy_(getattr(a, key))


def _forward(module, x, exercise, on_input, expected_shape):
    got = call_student(lambda: module(x), exercise, on_input, blocked=AUTOENCODER_CLASSES)
    check_true(isinstance(got, torch.Tensor), exercise, f"on {on_input}, expected a tensor, got {type(got).__name__}")
    check_true(
        tuple(got.shape) == expected_shape,
        exercise,
        f"on {on_input}, expected an output of shape {expected_shape}, got {tuple(got.shape)}",
    )
    return got


def _count_hint(got: int, config, kind: str) -> str:
    reference = models.PointEncoder(config) if kind == "encoder" else models.PointDecoder(config)
    no_bn = sum(p.numel() for m in _linear_layers(reference) for p in m.parameters())
    biases = sum(m.bias.numel() for m in _linear_layers(reference))
    expected = models.count_parameters(reference)
    if got == no_bn:
        return "; that is the Conv1d/Linear layers alone: add a BatchNorm1d (scale and shift per channel) after each"
    if got == expected - biases:
        return "; that is without the biases of the Conv1d/Linear layers (keep them, as the released code does)"
    if kind == "decoder" and got == expected + 2 * 3 * config.n_points:
        return "; the output layer must be linear: no BatchNorm (nor ReLU) on it, coordinates can be negative"
    return (
        f"; expected widths {config.point_encoder_widths} from 3 input coordinates"
        if kind == "encoder"
        else f"; expected FC {config.latent_dim} -> "
        + " -> ".join(map(str, config.decoder_widths))
        + f" -> {config.n_points} x 3, BatchNorm on the hidden layers"
    )


@single_threaded
def check_point_autoencoder(encoder_class, decoder_class) -> None:
    """Exercise 1: ``encoder_class(config)`` is E_P, ``decoder_class(config)`` is D_P.

    E_P: (B, N, 3) -> (B, k). Checks: the parameter count of the released
    layout (tiny and course configurations); the output shape for any N; z >= 0;
    the same z for the points in any order; max-pooling (z equals the
    coordinate-wise max of the features of the single points); and, with your
    weights copied into the library's E_P, the same outputs in eval and
    training mode. D_P: (B, k) -> (B, N, 3): the parameter count, the shape,
    and the same outputs as the library's D_P with your weights.
    The library's PointEncoder and PointDecoder are unavailable
    while your classes are built and run.
    """
    exercise = "Exercise 1 (point autoencoder)"
    for config in (tiny_config(), course_config()):
        for cls, kind, reference_cls in (
            (encoder_class, "encoder", models.PointEncoder),
            (decoder_class, "decoder", models.PointDecoder),
        ):
            module = _make(cls, config, exercise, "E_P" if kind == "encoder" else "D_P")
            got = sum(p.numel() for p in module.parameters())
            expected = models.count_parameters(reference_cls(config))
            if got != expected:
                raise ExerciseError(
                    f"{exercise}: {cls.__name__}({config.name}_config()) has {got:,d} parameters, "
                    f"expected {expected:,d}" + _count_hint(got, config, kind)
                )

    config = tiny_config()
    torch.manual_seed(0)
    encoder = _make(encoder_class, config, exercise, "E_P")
    _randomise_batch_norms(encoder, 1)
    encoder.eval()
    generator = torch.Generator().manual_seed(2)
    x = torch.rand(4, 200, 3, generator=generator) * 2 - 1
    k = config.latent_dim
    on_input = f"a batch of 4 clouds of 200 points (tiny_config(): k = {k}), eval mode"
    with torch.no_grad():
        z = _forward(encoder, x.clone(), exercise, on_input, (4, k))
        check_true(
            bool((z >= 0).all()),
            exercise,
            f"on {on_input}, z has negative entries (min {float(z.min()):.3g}): every layer, the last one "
            "too, ends in a ReLU before the pool, so z >= 0",
        )
        perm = torch.randperm(200, generator=generator)
        z_perm = _forward(encoder, x[:, perm].clone(), exercise, on_input + " with the points shuffled", (4, k))
        if not torch.allclose(z, z_perm, atol=1e-5):
            raise ExerciseError(
                f"{exercise}: on {on_input}, shuffling the points changed z by up to "
                f"{float((z - z_perm).abs().max()):.3g}: apply the same MLP to every point (kernel-1 Conv1d over the "
                "points axis) and pool with a symmetric function (the max over the points)"
            )
        singles = _forward(
            encoder, x[0].unsqueeze(1).clone(), exercise, "the 200 points of cloud 0, one per cloud", (200, k)
        )
        pooled = singles.amax(dim=0)
        if not torch.allclose(z[0], pooled, atol=1e-5):
            hint = ""
            if torch.allclose(z[0], singles.mean(dim=0), atol=1e-5):
                hint = ": your z is the MEAN of the per-point features; PointNet (and 3D-LMNet) max-pools"
            elif torch.allclose(z[0], singles.sum(dim=0), atol=1e-4):
                hint = ": your z is the SUM of the per-point features; PointNet (and 3D-LMNet) max-pools"
            raise ExerciseError(
                f"{exercise}: on cloud 0 of {on_input}, expected z = the coordinate-wise max over the points of "
                f"E_P(one point) (max {float(pooled.max()):.4f}), got values up to {float(z[0].max()):.4f}, largest "
                f"difference {float((z[0] - pooled).abs().max()):.3g}{hint}"
            )
    reference = models.PointEncoder(config)
    _copy_weights(encoder, reference, exercise, "PointNetEncoder")
    for mode in ("eval", "train"):
        mine, theirs = copy.deepcopy(encoder), copy.deepcopy(reference)
        getattr(mine, mode)(), getattr(theirs, mode)()
        with torch.no_grad():
            got = _forward(mine, x.clone(), exercise, f"a batch of 4 clouds of 200 points in {mode} mode", (4, k))
            want = theirs(x.clone())
        if not torch.allclose(got, want, atol=1e-5, rtol=1e-4):
            raise ExerciseError(
                f"{exercise}: with your weights copied into the library's E_P, on a batch of 4 clouds of 200 points in "
                f"{mode} mode, expected z[0, :3] = {want[0, :3].tolist()}, got {got[0, :3].tolist()} "
                f"(largest difference {float((got - want).abs().max()):.3g}): "
                "each layer is Conv1d(kernel 1) -> BatchNorm1d -> ReLU over "
                "the points axis of a (B, 3, N) tensor, then the max over the points"
            )

    torch.manual_seed(0)
    decoder = _make(decoder_class, config, exercise, "D_P")
    _randomise_batch_norms(decoder, 3)
    z_in = torch.randn(4, k, generator=generator)
    reference = models.PointDecoder(config)
    _copy_weights(decoder, reference, exercise, "PointNetDecoder")
    for mode in ("eval", "train"):
        mine, theirs = copy.deepcopy(decoder), copy.deepcopy(reference)
        getattr(mine, mode)(), getattr(theirs, mode)()
        on_input = f"z of shape (4, {k}) in {mode} mode"
        with torch.no_grad():
            got = _forward(mine, z_in.clone(), exercise, on_input, (4, config.n_points, 3))
            want = theirs(z_in.clone())
        if not torch.allclose(got, want, atol=1e-5, rtol=1e-4):
            flat = theirs.layers(z_in.clone()) if mode == "eval" else None
            hint = ""
            if flat is not None and torch.allclose(got, flat.view(4, 3, config.n_points).transpose(1, 2), atol=1e-5):
                hint = (
                    ": you reshaped the N*3 outputs as (B, 3, N) and transposed; reshape them as (B, N, 3), so that "
                    "point i is outputs 3i, 3i+1, 3i+2"
                )
            default_hint = (
                ": hidden layers are Linear -> BatchNorm1d -> ReLU, the output layer is a plain Linear to N*3, "
                "reshaped to (B, N, 3)"
            )
            raise ExerciseError(
                f"{exercise}: with your weights copied into the library's D_P, on {on_input}, expected point 0 = "
                f"{[round(v, 5) for v in want[0, 0].tolist()]}, got {[round(v, 5) for v in got[0, 0].tolist()]} "
                f"(largest difference {float((got - want).abs().max()):.3g})"
                f"{hint or default_hint}"
            )
    passed(exercise)


# ---------------------------------------------------------------- exercise 2: Chamfer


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


def _diagnose(got: float, x, y, squared: bool, reduction: str) -> str:
    """A hint when the answer equals a typical wrong variant."""
    hints = []
    for sq in (True, False):
        for red in ("sum", "mean"):
            if (sq, red) == (squared, reduction):
                continue
            if np.isclose(got, float(metrics.chamfer_distance(x, y, squared=sq, reduction=red)), rtol=1e-6):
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


# Worked out by hand: x = {(0,0,0), (1,0,0)}, y = {(0,0,0.5)}. x -> y: 0.5 and sqrt(1.25); y -> x: 0.5.
CHAMFER_GOLDEN = (
    torch.tensor([[0.0, 0.0, 0.0], [1.0, 0.0, 0.0]], dtype=torch.float64),
    torch.tensor([[0.0, 0.0, 0.5]], dtype=torch.float64),
    {
        (True, "sum"): 0.25 + 1.25 + 0.25,
        (True, "mean"): (0.25 + 1.25) / 2 + 0.25,
        (False, "sum"): 0.5 + math.sqrt(1.25) + 0.5,
        (False, "mean"): (0.5 + math.sqrt(1.25)) / 2 + 0.5,
    },
)


@single_threaded
def check_chamfer(chamfer) -> None:
    """Exercise 2: ``chamfer(x, y, squared, reduction) -> 0-d tensor`` for x (N, 3), y (M, 3).

    Checked on a pair worked out by hand, then compared with
    ``lmnet_lib.metrics.chamfer_distance`` for the four combinations of
    squared (True/False) and reduction ("sum"/"mean") on fixed clouds of 40
    and 25 points; the result must also be differentiable. The library's
    Chamfer functions are unavailable while yours runs.
    """
    exercise = "Exercise 2 (chamfer)"
    gx, gy, golden = CHAMFER_GOLDEN
    x, y = _chamfer_inputs()
    for squared, reduction in ((True, "sum"), (False, "mean"), (True, "mean"), (False, "sum")):
        on_golden = f"x = [(0,0,0), (1,0,0)], y = [(0,0,0.5)] with squared={squared}, reduction={reduction!r}"
        got = call_student(
            lambda: chamfer(gx.clone(), gy.clone(), squared=squared, reduction=reduction),
            exercise,
            on_golden,
            blocked=CHAMFER_FUNCTIONS,
        )
        check_true(
            isinstance(got, torch.Tensor) and got.ndim == 0,
            exercise,
            f"on {on_golden}, expected a 0-d torch tensor, got "
            f"{type(got).__name__} of shape {tuple(getattr(got, 'shape', ()))}",
        )
        check_close(
            got,
            golden[(squared, reduction)],
            exercise,
            on_golden,
            rel=1e-6,
            hint=_diagnose(float(got), gx, gy, squared, reduction),
        )
        on_input = f"x (40, 3), y (25, 3) with squared={squared}, reduction={reduction!r}"
        got = call_student(
            lambda: chamfer(x.clone(), y.clone(), squared=squared, reduction=reduction),
            exercise,
            on_input,
            blocked=CHAMFER_FUNCTIONS,
        )
        check_true(
            isinstance(got, torch.Tensor) and got.ndim == 0,
            exercise,
            f"on {on_input}, expected a 0-d torch tensor, got "
            f"{type(got).__name__} of shape {tuple(getattr(got, 'shape', ()))}",
        )
        expected = metrics.chamfer_distance(x, y, squared=squared, reduction=reduction)
        if not np.isclose(float(got), float(expected), rtol=1e-6, atol=1e-9):
            raise ExerciseError(
                f"{exercise}: on {on_input}, expected {float(expected):.6f}, got {float(got):.6f}"
                + _diagnose(float(got), x, y, squared, reduction)
            )
    x_grad = x.clone().requires_grad_(True)
    value = call_student(
        lambda: chamfer(x_grad, y, squared=True, reduction="sum"),
        exercise,
        "x (40, 3) with requires_grad, y (25, 3)",
        blocked=CHAMFER_FUNCTIONS,
    )
    check_true(
        value.requires_grad,
        exercise,
        "the result has no gradient: compute it with torch operations only (no .numpy(), .item() or .detach())",
    )
    with library_unavailable(exercise, *CHAMFER_FUNCTIONS):
        value.backward()
    expected_grad = x.clone().requires_grad_(True)
    metrics.chamfer_distance(expected_grad, y, squared=True, reduction="sum").backward()
    check_array_close(
        x_grad.grad, expected_grad.grad, exercise, "the gradient of Eq. 1 with respect to x", rtol=1e-6, atol=1e-9
    )
    passed(exercise)  # prints "<exercise>: all checks passed"


# ---------------------------------------------------------------- exercise 3: EMD


# Worked out by hand: x = {0, 1}, y = {0.9, 2} on the x axis. The bijections: (0-0.9, 1-2) costs 0.9 + 1 = 1.9,
# (0-2, 1-0.9) costs 2 + 0.1 = 2.1, so EMD = 1.9 / 2 = 0.95. Each point's nearest neighbour alone gives
# (0.9 + 0.1) / 2 = 0.5: not a bijection (0.9 is used twice).
EMD_GOLDEN = (np.array([[0.0, 0, 0], [1.0, 0, 0]]), np.array([[0.9, 0, 0], [2.0, 0, 0]]), 0.95, 0.5)


def _emd_variants(x: np.ndarray, y: np.ndarray) -> dict:

    cost = cdist(x, y)
    rows, cols = linear_sum_assignment(cost)
    rows_sq, cols_sq = linear_sum_assignment(cost**2)
    return {
        "the sum of the matched distances; the tables report the MEAN (divide by N)": float(cost[rows, cols].sum()),
        "the mean of the SQUARED matched distances; take the Euclidean distances": float(
            (cost[rows, cols] ** 2).mean()
        ),
        "the matching that minimises the squared distances; Eq. 4 minimises the sum of the Euclidean distances "
        "(give the solver cdist(x, y), not its square)": float(cost[rows_sq, cols_sq].mean()),
        "the mean distance of each point of x to its nearest point of y: that is half a Chamfer distance, not a "
        "bijection; use scipy.optimize.linear_sum_assignment on the N x N cost matrix": float(cost.min(axis=1).mean()),
    }


def check_emd(emd_fn) -> None:
    """Exercise 3: ``emd_fn(x, y) -> float``, the mean matched distance under the optimal bijection.

    x, y: (N, 3) numpy arrays. Checked on a pair worked out by hand (where the
    nearest neighbours are not a bijection), on random clouds against
    ``lmnet_lib.metrics.emd`` (exact), and that clouds of different sizes
    raise ValueError. The library's EMD is unavailable while yours runs.
    """
    exercise = "Exercise 3 (emd)"
    gx, gy, expected, nearest = EMD_GOLDEN
    on_input = "x = [0, 1], y = [0.9, 2] on the x axis"
    got = call_student(lambda: emd_fn(gx.copy(), gy.copy()), exercise, on_input, blocked=EMD_FUNCTIONS)
    hint = ""
    if isinstance(got, (float, int, np.floating, np.ndarray, torch.Tensor)) and np.size(got) == 1:
        if math.isclose(float(got), nearest, rel_tol=1e-9):
            hint = (
                "; 0.5 is every point's nearest neighbour, but 0.9 cannot be matched twice: the bijection "
                "(0 -> 0.9, 1 -> 2) costs (0.9 + 1) / 2"
            )
        elif math.isclose(float(got), 1.9, rel_tol=1e-9):
            hint = "; 1.9 is the total; the tables report the mean over the N points"
    check_close(got, expected, exercise, on_input, rel=1e-9, hint=hint)
    rng = np.random.default_rng(4)
    for n, seed in ((12, 0), (80, 1)):
        x = rng.normal(size=(n, 3))
        y = rng.normal(size=(n, 3)) * np.array([1.0, 0.5, 2.0]) + 0.3
        on_input = f"two random clouds of {n} points (seed {seed})"
        got = call_student(lambda: emd_fn(x.copy(), y.copy()), exercise, on_input, blocked=EMD_FUNCTIONS)
        want = float(metrics.emd(x, y, method="exact"))
        hint = ""
        if isinstance(got, (float, int, np.floating, np.ndarray, torch.Tensor)) and np.size(got) == 1:
            for text, value in _emd_variants(x, y).items():
                if math.isclose(float(got), value, rel_tol=1e-7):
                    hint = f"; your value is {text}"
                    break
        check_close(got, want, exercise, on_input, rel=1e-7, hint=hint)
    expect_value_error(
        lambda: emd_fn(np.zeros((5, 3)), np.ones((6, 3))),
        exercise,
        "clouds of 5 and 6 points",
        "a bijection needs the same number of points",
        blocked=EMD_FUNCTIONS,
    )
    passed(exercise)
