"""Checks for the exercises of ``notebooks/04_latent_matching.ipynb``.

- ``check_freeze``  freezing a module properly: requires_grad False *and*
  its BatchNorm kept in inference mode, even after ``model.train()``;
- ``check_latent_matching_step``  one training step of Stage II: the frozen
  E_P gives the target z_P, E_I is trained on the L1 distance to it (the
  released code's mean over the batch and the latent dimensions). An
  overfit-one-batch check: the losses of the first steps must equal those of
  the reference step, the loss must fall below a stated value within a
  stated number of steps, and E_P's weights and BatchNorm statistics must
  not move.

Each check calls the student's function on small fixed inputs and raises
``ExerciseError`` saying what was expected, on which input and what came
back. While the student's code runs, the library's latent losses
(``losses.latent_l1`` / ``latent_l2``), ``train.stage_loss`` and
``train.StageModel`` raise ``ExerciseError``.
"""

from __future__ import annotations

import copy

import torch
from torch import nn

from lmnet_lib import losses, train
from lmnet_lib.config import tiny_config
from lmnet_lib.course.checks.common import (
    ExerciseError,
    call_student,
    check_true,
    frozen_trained_point_encoder,
    matching_mistake,
    passed,
    single_threaded,
)
from lmnet_lib.models import ImageEncoder, PointEncoder

STAGE_FUNCTIONS = (losses.latent_l1, losses.latent_l2, train.stage_loss, train.StageModel)

# The overfit-one-batch check: from its start (about 0.26) the L1 loss must fall below this within this many steps
# (the reference step gets to about 0.02).
OVERFIT_STEPS = 25
OVERFIT_BELOW = 0.08
OVERFIT_LR = 1e-3


# ---------------------------------------------------------------- exercise 1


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


@single_threaded
def check_freeze(freeze) -> None:
    """Exercise 1: ``freeze(module)`` freezes ``module`` inside a larger model.

    On a small two-part model (Linear + BatchNorm each) the check freezes one
    part, calls ``model.train()``, runs two Adam steps on random data and
    verifies: the frozen part's parameters have requires_grad False and get
    no gradient; its weights *and* BatchNorm running statistics are unchanged;
    it is in eval mode after ``model.train()`` and after the forward pass;
    the other part still trains (its weights and running statistics move).
    """
    exercise = "Exercise 1 (freeze)"
    torch.manual_seed(0)
    model = _TwoPart()
    before = _snapshot(model.frozen)
    before_trained = _snapshot(model.trained)
    on_input = "model.frozen, a Sequential(Linear, BatchNorm1d, ReLU, Linear)"
    call_student(lambda: freeze(model.frozen), exercise, on_input, blocked=STAGE_FUNCTIONS, returns=False)

    still_trainable = [name for name, p in model.frozen.named_parameters() if p.requires_grad]
    check_true(
        not still_trainable,
        exercise,
        f"after freeze({on_input.split(',')[0]}), these parameters still have requires_grad=True: "
        f"{still_trainable}; set requires_grad_(False) on every parameter of the module",
    )
    check_true(
        all(p.requires_grad for p in model.trained.parameters()),
        exercise,
        "freeze(model.frozen) also froze parameters of model.trained: freeze only the module you are given",
    )

    model.train()
    check_true(
        model.trained.training,
        exercise,
        "after model.train(), model.trained is not in training mode: only the frozen module must stay in eval mode",
    )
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
        check_true(
            not bn.training,
            exercise,
            "model.train() followed by a forward pass left the frozen module's BatchNorm in training mode "
            "(bn.training is True): in training mode BatchNorm normalises with the batch statistics and "
            "updates its running_mean / running_var. Make the frozen module stay in eval mode whenever "
            "model.train() is called, e.g. by replacing its train method or with a forward pre-hook",
        )

    after = _snapshot(model.frozen)
    changed = [name for name in before if not torch.equal(before[name], after[name])]
    check_true(
        not changed,
        exercise,
        f"after model.train() and two optimiser steps, these entries of the frozen module changed: {changed} "
        "(running_mean / running_var / num_batches_tracked change when its BatchNorm runs in training mode)",
    )
    after_trained = _snapshot(model.trained)
    moved = [
        name for name in ("0.weight", "1.running_mean") if not torch.equal(before_trained[name], after_trained[name])
    ]
    check_true(
        len(moved) == 2,
        exercise,
        "model.trained did not train (its weight or BatchNorm running_mean did not change): "
        "freeze must leave the rest of the model alone",
    )
    model.eval()
    check_true(
        not model.frozen.training and not model.trained.training,
        exercise,
        "model.eval() no longer puts the model into eval mode",
    )
    passed(exercise)


# ---------------------------------------------------------------- exercise 2


def _stage_two_setup():
    """E_I, a 'trained' E_P (random weights, non-trivial BatchNorm statistics, frozen), one batch; tiny sizes."""
    config = tiny_config()
    torch.manual_seed(0)
    image_encoder, point_encoder = ImageEncoder(config), PointEncoder(config)
    generator = torch.Generator().manual_seed(1)
    frozen_trained_point_encoder(point_encoder, generator)
    batch = {
        "image": torch.rand(4, 3, config.image_size, config.image_size, generator=generator),
        "points": torch.rand(4, config.n_points, 3, generator=generator) * 2 - 1,
    }
    return image_encoder, point_encoder, batch


def reference_step(image_encoder, point_encoder, batch, optimizer) -> float:
    """The checks' Stage II step: z_P from E_P in eval mode without gradients, L1 (mean), one Adam step."""
    point_encoder.eval()
    with torch.no_grad():
        z_points = point_encoder(batch["points"])
    loss = (image_encoder(batch["image"]) - z_points).abs().mean()
    optimizer.zero_grad()
    loss.backward()
    optimizer.step()
    return loss.item()


def _loss_value(value, exercise: str, on_input: str) -> float:
    if isinstance(value, torch.Tensor):
        check_true(
            value.numel() == 1,
            exercise,
            f"on {on_input}, expected the loss (a float), got a tensor of shape {tuple(value.shape)}",
        )
        value = value.detach()
    try:
        return float(value)
    except (TypeError, ValueError):
        raise ExerciseError(
            f"{exercise}: on {on_input}, expected the loss as a float, got {type(value).__name__}"
        ) from None


def _first_loss_hint(got: float, image_encoder, point_encoder, batch) -> str:
    """Name the typical mistake the first loss matches."""
    with torch.no_grad():
        z_image = image_encoder(batch["image"])
        point_encoder.eval()
        z_eval = point_encoder(batch["points"])
        train_mode = copy.deepcopy(point_encoder).train()
        z_train = train_mode(batch["points"])
    diff = z_image - z_eval
    variants = {
        "the squared (L2) error; Stage II of 3D-LMNet-L1 uses |z_I - z_P|": (diff**2).mean(),
        "the L1 error summed over the latent dimensions; the released code takes the mean over the batch AND the "
        "latent dimensions": diff.abs().sum(dim=1).mean(),
        "the L1 error summed over everything; take the mean": diff.abs().sum(),
        "the L1 error against a z_P computed with E_P's BatchNorm in training mode (batch statistics): run the "
        "frozen E_P in eval mode": (z_image - z_train).abs().mean(),
        "the mean of the signed difference: take the absolute value of each difference first": diff.mean().abs(),
    }
    return matching_mistake(got, variants)


@single_threaded
def check_latent_matching_step(step) -> None:
    """Exercise 2: ``step(image_encoder, point_encoder, batch, optimizer) -> float`` (the loss).

    One Stage II training step: z_P = E_P(batch["points"]) from the frozen
    point encoder (in eval mode, without gradients), z_I = E_I(batch["image"]),
    the L1 loss mean |z_I - z_P| over the batch and the latent dimensions,
    then zero_grad, backward and an optimiser step. On a tiny E_I and E_P
    (tiny_config(), a batch of 4) with Adam (lr 1e-3) over E_I's parameters,
    and E_P handed over in training mode (as a plain ``model.train()`` leaves
    it), the check verifies: the losses of the first 3 steps equal the
    reference step's; the loss falls below 0.08 within 25 steps (it starts
    near 0.26); E_P's parameters and BatchNorm running statistics are
    unchanged and got no gradient; E_I's weights moved.
    """
    exercise = "Exercise 2 (latent matching step)"
    image_encoder, point_encoder, batch = _stage_two_setup()
    reference_image, reference_point = copy.deepcopy(image_encoder), copy.deepcopy(point_encoder)
    reference_optimizer = torch.optim.Adam(reference_image.parameters(), lr=OVERFIT_LR)
    expected = [reference_step(reference_image, reference_point, batch, reference_optimizer) for _ in range(3)]

    frozen_before = {name: value.clone() for name, value in point_encoder.state_dict().items()}
    image_before = {name: value.clone() for name, value in image_encoder.state_dict().items()}
    optimizer = torch.optim.Adam(image_encoder.parameters(), lr=OVERFIT_LR)
    on_input = "tiny_config() encoders, a batch of 4 images (32x32) and clouds (1024 points), Adam lr 1e-3"
    got = []
    for index in range(OVERFIT_STEPS):
        point_encoder.train()  # what model.train() does to every submodule at the start of an epoch
        # The check's own reference_step is blocked too: a student's step may not just call it.
        value = call_student(
            lambda: step(image_encoder, point_encoder, batch, optimizer),
            exercise,
            f"step {index + 1} on {on_input}",
            blocked=(*STAGE_FUNCTIONS, reference_step),
        )
        got.append(_loss_value(value, exercise, f"step {index + 1} on {on_input}"))
        state = point_encoder.state_dict()
        changed = [name for name in frozen_before if not torch.equal(frozen_before[name], state[name])]
        check_true(
            not changed,
            exercise,
            f"after step {index + 1} on {on_input}, these entries of the frozen E_P changed: {changed[:4]} "
            "(running_mean / running_var move when E_P runs in training mode: call point_encoder.eval() "
            "in the step, before computing z_P)",
        )
        if index == 0:
            stale = [name for name, p in point_encoder.named_parameters() if p.grad is not None]
            check_true(
                not stale,
                exercise,
                f"after step 1 on {on_input}, E_P's parameters {stale[:3]} have gradients: "
                "compute z_P under torch.no_grad() (E_P is frozen; only E_I learns)",
            )
            if abs(got[0] - expected[0]) > 1e-4 * max(1.0, abs(expected[0])):
                fresh_image, fresh_point, _ = _stage_two_setup()
                raise ExerciseError(
                    f"{exercise}: on step 1 of {on_input}, expected the loss {expected[0]:.6f} (mean |z_I - z_P| over "
                    f"the batch and the latent dimensions), got {got[0]:.6f}"
                    + _first_loss_hint(got[0], fresh_image, fresh_point, batch)
                )
        elif index < 3 and abs(got[index] - expected[index]) > 1e-4 * max(1.0, abs(expected[index])):
            hint = ""
            if abs(got[index] - got[0]) < 1e-12:
                hint = ": the loss did not change at all, so E_I did not learn: call optimizer.step() after backward()"
            elif index >= 1:
                hint = (
                    ": step 1 was right, so the update is wrong: call optimizer.zero_grad() before backward() "
                    "(otherwise the gradients of all earlier steps add up), then optimizer.step() once"
                )
            raise ExerciseError(
                f"{exercise}: on step {index + 1} of {on_input}, expected the loss {expected[index]:.6f} "
                f"(the reference's steps 1-3: {[round(v, 6) for v in expected]}), got {got[index]:.6f}{hint}"
            )
    moved = [name for name in image_before if not torch.equal(image_before[name], image_encoder.state_dict()[name])]
    check_true(
        len(moved) == len(image_before),
        exercise,
        f"after {OVERFIT_STEPS} steps, only {len(moved)} of E_I's {len(image_before)} weights changed: "
        "every parameter of E_I should learn",
    )
    best = min(got)
    check_true(
        best < OVERFIT_BELOW,
        exercise,
        f"overfitting one batch ({on_input}): expected the loss to fall below {OVERFIT_BELOW} within "
        f"{OVERFIT_STEPS} steps (from {got[0]:.3f}; the reference gets to about 0.02), your lowest was {best:.4f}",
    )
    passed(exercise)
