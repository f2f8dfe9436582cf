"""Checks for the exercises of ``notebooks/03_latent_matching.ipynb``.

- ``check_parameter_count``  E_I's parameters counted by hand from the layer
  list of a ``ModelConfig`` (conv weights + biases, then the FC);
- ``check_latent_losses``    the latent matching losses L1 = |z_I - z_P| and
  L2 = ||z_I - z_P||^2 with both reductions ("mean": over the batch and the
  latent dimensions, the released code; "sum": summed over the latent
  dimensions, averaged over the batch, the paper's per-example formula);
- ``check_freeze``           freezing a module properly: requires_grad False
  *and* its BatchNorm kept in inference mode, even after ``model.train()``.

Each check calls the student's function on small fixed inputs, compares with
the library (``lmnet_lib.models``, ``lmnet_lib.losses``) and raises
``ExerciseError`` saying what was expected, on which input and what came back.
"""

from __future__ import annotations

import numpy as np
import torch
from torch import nn

from lmnet_lib.config import course_config, paper_config, tiny_config
from lmnet_lib.exercise_checks.common import ExerciseError, call_student, check_array_close, check_true, passed
from lmnet_lib.losses import latent_l1, latent_l2
from lmnet_lib.models import ImageEncoder, count_parameters


# ---------------------------------------------------------------- exercise 1


def _conv_parameters(config) -> tuple:
    """(conv weights only, conv biases only) of E_I's trunk: for the hints."""
    weights, biases, channels = 0, 0, 3
    for out_channels, _, kernel in config.image_encoder_layers:
        weights += kernel * kernel * channels * out_channels
        biases += out_channels
        channels = out_channels
    return weights, biases


def check_parameter_count(image_encoder_parameters) -> None:
    """Exercise 1: ``image_encoder_parameters(config) -> int``, E_I's parameters.

    Compared with ``count_parameters(ImageEncoder(config))`` for the tiny,
    course and paper configurations (the paper's 20.96M is E_I's share of
    the 22.7M).
    """
    exercise = "Exercise 1 (parameter count)"
    for name, config in (("tiny_config()", tiny_config()), ("course_config()", course_config()),
                         ("paper_config()", paper_config())):
        on_input = name
        got = call_student(lambda: image_encoder_parameters(config), exercise, on_input)
        check_true(isinstance(got, (int, np.integer)) and not isinstance(got, bool), exercise,
                   f"on {on_input}, expected an int, got {type(got).__name__} {got!r}")
        expected = count_parameters(ImageEncoder(config))
        if int(got) == expected:
            continue
        weights, biases = _conv_parameters(config)
        fc_in = config.image_encoder_layers[-1][0] * config.feature_map_size ** 2
        fc_weights, fc_biases = fc_in * config.latent_dim, config.latent_dim
        hints = []
        if int(got) == expected - biases - fc_biases:
            hints.append("you counted the weights but not the biases (one per output channel / unit)")
        elif int(got) == expected - biases:
            hints.append("you forgot the conv biases (one per output channel)")
        elif int(got) == expected - fc_biases:
            hints.append("you forgot the FC's bias (latent_dim values)")
        if int(got) == weights + biases:
            hints.append("that is the convolutions only: add the FC from the last feature map "
                         f"({config.feature_map_size}x{config.feature_map_size}x{config.image_encoder_layers[-1][0]}"
                         f" = {fc_in} inputs) to latent_dim = {config.latent_dim}")
        if int(got) == fc_weights + fc_biases:
            hints.append("that is the FC only: add the convolutions")
        hint = ("; " + "; ".join(hints)) if hints else (
            "; a conv with kernel k from c_in to c_out channels holds k*k*c_in*c_out weights + c_out biases, "
            "the input has 3 channels (RGB), and each conv's input channels are the previous conv's output channels")
        raise ExerciseError(f"{exercise}: on {on_input}, expected {expected:,d} parameters, got {int(got):,d}{hint}")
    passed(exercise)


# ---------------------------------------------------------------- exercise 2


def _latent_inputs():
    """Fixed (B, k) = (5, 7) latents, float64, with differences of both signs."""
    generator = torch.Generator().manual_seed(3)
    z_points = torch.rand(5, 7, generator=generator, dtype=torch.float64)  # E_P ends in a ReLU: z_P >= 0
    z_image = z_points + torch.randn(5, 7, generator=generator, dtype=torch.float64) * 0.3
    return z_image, z_points


def _latent_hints(got: float, name: str, reduction: str, z_image, z_points) -> str:
    diff = z_image - z_points
    candidates = {
        "the L1 error |z_I - z_P|": {"mean": diff.abs().mean(), "sum": diff.abs().sum(dim=1).mean()},
        "the L2 error (z_I - z_P)^2": {"mean": (diff ** 2).mean(), "sum": (diff ** 2).sum(dim=1).mean()},
    }
    hints = []
    for label, values in candidates.items():
        for red, value in values.items():
            if np.isclose(got, float(value), rtol=1e-6) and not (label.startswith(f"the {name.upper()}") and red == reduction):
                hints.append(f"your value is {label} with reduction={red!r}")
    if np.isclose(got, float(diff.norm(dim=1).mean()), rtol=1e-6):
        hints.append("your value is the Euclidean norm ||z_I - z_P|| (not squared): the L2 loss squares it")
    if np.isclose(got, float(diff.abs().sum() if name == "l1" else (diff ** 2).sum()), rtol=1e-6):
        hints.append("you summed over the batch too: average over the batch")
    if np.isclose(got, float(diff.mean().abs()), rtol=1e-6) or np.isclose(got, float(diff.sum(dim=1).abs().mean()), rtol=1e-6):
        hints.append("take the absolute value of each difference before averaging (positive and negative errors must not cancel)")
    return ("; " + "; ".join(hints)) if hints else ""


def check_latent_losses(l1_loss, l2_loss) -> None:
    """Exercise 2: ``l1_loss(z_image, z_points, reduction)`` and ``l2_loss(...)`` -> 0-d tensors.

    Compared with ``lmnet_lib.losses.latent_l1`` / ``latent_l2`` for
    reduction "mean" and "sum" on fixed (5, 7) latents; both must be
    differentiable in z_image (they are training losses).
    """
    exercise = "Exercise 2 (latent losses)"
    z_image, z_points = _latent_inputs()
    for name, function, reference in (("l1", l1_loss, latent_l1), ("l2", l2_loss, latent_l2)):
        for reduction in ("mean", "sum"):
            on_input = f"{name}_loss on z_image, z_points of shape (5, 7) with reduction={reduction!r}"
            got = call_student(lambda: function(z_image.clone(), z_points.clone(), reduction=reduction), exercise, on_input)
            check_true(isinstance(got, torch.Tensor) and got.ndim == 0, exercise,
                       f"on {on_input}, expected a 0-d torch tensor, got {type(got).__name__} "
                       f"of shape {tuple(getattr(got, 'shape', ()))}")
            expected = reference(z_image, z_points, reduction=reduction)
            if not np.isclose(float(got), float(expected), rtol=1e-6, atol=1e-12):
                raise ExerciseError(f"{exercise}: on {on_input}, expected {float(expected):.6f}, got {float(got):.6f}"
                                    + _latent_hints(float(got), name, reduction, z_image, z_points))
        z = z_image.clone().requires_grad_(True)
        value = function(z, z_points, reduction="mean")
        check_true(isinstance(value, torch.Tensor) and value.requires_grad, exercise,
                   f"{name}_loss has no gradient with respect to z_image: use torch operations only "
                   "(no .numpy(), .item() or .detach())")
        value.backward()
        z_expected = z_image.clone().requires_grad_(True)
        reference(z_expected, z_points, reduction="mean").backward()
        check_array_close(z.grad, z_expected.grad, exercise, f"the gradient of {name}_loss with respect to z_image")
    passed(exercise)


# ---------------------------------------------------------------- exercise 3


class _TwoPart(nn.Module):
    """A stand-in for a StageModel: a part that trains and a part to freeze, both with BatchNorm."""

    def __init__(self):
        super().__init__()
        self.trained = nn.Sequential(nn.Linear(4, 6), nn.BatchNorm1d(6), nn.ReLU())
        self.frozen = nn.Sequential(nn.Linear(6, 5), nn.BatchNorm1d(5), nn.ReLU(), nn.Linear(5, 3))

    def forward(self, x):
        return self.frozen(self.trained(x))


def _snapshot(module: nn.Module) -> dict:
    """Every parameter and buffer (BatchNorm running statistics included), copied."""
    return {name: value.detach().clone() for name, value in module.state_dict().items()}


def check_freeze(freeze) -> None:
    """Exercise 3: ``freeze(module)`` freezes ``module`` inside a larger model.

    On a small two-part model (Linear + BatchNorm each) the check freezes one
    part, calls ``model.train()``, runs two Adam steps on random data and
    verifies: the frozen part's parameters have requires_grad False and get
    no gradient; its weights *and* BatchNorm running statistics are unchanged;
    it is in eval mode after ``model.train()`` and after the forward pass;
    the other part still trains (its weights and running statistics move).
    """
    exercise = "Exercise 3 (freeze)"
    torch.manual_seed(0)
    model = _TwoPart()
    before = _snapshot(model.frozen)
    before_trained = _snapshot(model.trained)
    on_input = "model.frozen, a Sequential(Linear, BatchNorm1d, ReLU, Linear)"
    try:
        freeze(model.frozen)
    except NotImplementedError:
        raise
    except Exception as error:
        raise ExerciseError(f"{exercise}: on {on_input}, your function raised {type(error).__name__}: {error}") from error

    still_trainable = [name for name, p in model.frozen.named_parameters() if p.requires_grad]
    check_true(not still_trainable, exercise,
               f"after freeze({on_input.split(',')[0]}), these parameters still have requires_grad=True: "
               f"{still_trainable}; set requires_grad_(False) on every parameter of the module")
    check_true(all(p.requires_grad for p in model.trained.parameters()), exercise,
               "freeze(model.frozen) also froze parameters of model.trained: freeze only the module you are given")

    model.train()
    check_true(model.trained.training, exercise,
               "after model.train(), model.trained is not in training mode: only the frozen module must stay in eval mode")
    optimizer = torch.optim.Adam([p for p in model.parameters() if p.requires_grad], lr=0.1)
    generator = torch.Generator().manual_seed(1)
    for _ in range(2):
        x = torch.randn(8, 4, generator=generator) * 2 + 1
        loss = model(x).square().mean()
        optimizer.zero_grad()
        loss.backward()
        with_grad = [name for name, p in model.frozen.named_parameters() if p.grad is not None]
        check_true(not with_grad, exercise, f"the frozen module's parameters {with_grad} received gradients")
        optimizer.step()
        bn = model.frozen[1]
        check_true(not bn.training, exercise,
                   "model.train() followed by a forward pass left the frozen module's BatchNorm in training mode "
                   "(bn.training is True): in training mode BatchNorm normalises with the batch statistics and "
                   "updates its running_mean / running_var. Make the frozen module stay in eval mode whenever "
                   "model.train() is called, e.g. by replacing its train method or with a forward pre-hook")

    after = _snapshot(model.frozen)
    changed = [name for name in before if not torch.equal(before[name], after[name])]
    check_true(not changed, exercise,
               f"after model.train() and two optimiser steps, these entries of the frozen module changed: {changed} "
               "(running_mean / running_var / num_batches_tracked change when its BatchNorm runs in training mode)")
    after_trained = _snapshot(model.trained)
    moved = [name for name in ("0.weight", "1.running_mean") if not torch.equal(before_trained[name], after_trained[name])]
    check_true(len(moved) == 2, exercise,
               "model.trained did not train (its weight or BatchNorm running_mean did not change): "
               "freeze must leave the rest of the model alone")
    model.eval()
    check_true(not model.frozen.training and not model.trained.training, exercise,
               "model.eval() no longer puts the model into eval mode")
    passed(exercise)
