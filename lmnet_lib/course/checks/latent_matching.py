"""Checks for the exercises of ``notebooks/04_latent_matching.ipynb``.

- ``check_freeze``  freezing a module properly: requires_grad False *and*
  its BatchNorm kept in inference mode, even after ``model.train()``;
- ``check_latent_matching_step``  one training step of Stage II: the frozen
  E_P gives the target z_P, E_I is trained on the L1 distance to it (the
  released code's mean over the batch and the latent dimensions). An
  overfit-one-batch check: the losses of the first steps must equal those of
  the reference step, the loss must fall below a stated value within a
  stated number of steps, and E_P's weights and BatchNorm statistics must
  not move;
- ``check_optimise_latent``  the decoder's ceiling for one cloud: Adam on z
  alone, from z_start, on the training Chamfer through the frozen D_P, to the
  same z as the reference within a stated tolerance, with D_P, its
  statistics and z_start untouched.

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
from lmnet_lib.evaluation import decoder_ceiling
from lmnet_lib.metrics import table_chamfer
from lmnet_lib.models import ImageEncoder, PointDecoder, PointEncoder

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


# ---------------------------------------------------------------- exercise 3

CEILING_CHECK_STEPS = 60
CEILING_CHECK_LR = 1e-2
CEILING_TOLERANCE = 1e-4  # |z - z_reference| on every coordinate after CEILING_CHECK_STEPS (one thread, one CPU)


def _ceiling_setup():
    """A tiny 'trained' D_P (eval-mode statistics from a seeded generator) handed over in training mode, a cloud it
    can nearly reach (its decoding of a hidden z, plus noise) and a start away from it: (decoder, cloud, z_start)."""
    generator = torch.Generator().manual_seed(4)
    torch.manual_seed(4)
    decoder = PointDecoder(tiny_config())
    with torch.no_grad():
        for bn in (m for m in decoder.modules() if isinstance(m, nn.BatchNorm1d)):
            bn.running_mean.normal_(0.0, 0.2, generator=generator)
            bn.running_var.uniform_(0.5, 1.5, generator=generator)
        decoder.eval()
        hidden = torch.randn(1, decoder.latent_dim, generator=generator)
        cloud = decoder(hidden) + 0.01 * torch.randn(1, decoder.n_points, 3, generator=generator)
    decoder.train()  # as model.train() leaves it: the student's function must put it in inference mode
    z_start = torch.randn(1, decoder.latent_dim, generator=generator)
    return decoder, cloud, z_start


def _adam_on_z(decoder, cloud, z_start, steps, lr, loss_fn, zero_grad=True):
    """The reference loop with one knob per usual mistake (the loss, a forgotten zero_grad)."""
    decoder = copy.deepcopy(decoder).eval()
    for parameter in decoder.parameters():
        parameter.requires_grad_(False)
    z = z_start.detach().clone().requires_grad_(True)
    optimizer = torch.optim.Adam([z], lr=lr)
    for step in range(steps):
        if zero_grad or step == 0:
            optimizer.zero_grad(set_to_none=True)
        loss_fn(decoder(z), cloud).backward()
        optimizer.step()
    return z.detach()


@single_threaded
def check_optimise_latent(optimise_latent) -> None:
    """Exercise 3: ``optimise_latent(decoder, cloud, z_start, steps, lr) -> z`` (1, k).

    The decoder's ceiling for one cloud: z* = argmin_z CD(D_P(z), X) by Adam (lr) from z_start, ``steps`` steps, on
    the training Chamfer (``losses.chamfer_loss``), with D_P frozen and in inference mode. On a tiny D_P
    (tiny_config(), 32-d latent, 1024 points) handed over in training mode, a cloud it decodes nearly exactly from a
    hidden code, and a random start, the check verifies: the answer is a (1, 32) tensor without a graph; it equals
    the reference's z after 60 steps within 1e-4; D_P's weights and BatchNorm statistics and z_start are unchanged;
    and the Chamfer of the answer's decoding is below the start's.
    """
    exercise = "Exercise 3 (the decoder's ceiling)"
    decoder, cloud, z_start = _ceiling_setup()
    start_copy = z_start.clone()
    before = {name: value.clone() for name, value in decoder.state_dict().items()}
    on_input = (
        f"a tiny D_P (32-d latent, 1024 points) handed over in training mode, one cloud, a random z_start, "
        f"steps={CEILING_CHECK_STEPS}, lr={CEILING_CHECK_LR}"
    )
    try:
        got = call_student(
            lambda: optimise_latent(decoder, cloud, z_start, CEILING_CHECK_STEPS, CEILING_CHECK_LR),
            exercise,
            on_input,
            blocked=(decoder_ceiling,),
        )
    except ExerciseError as error:
        if "more than 1 value per channel" in str(error):
            raise ExerciseError(
                f"{error}: D_P's BatchNorm is in training mode, which needs a batch of several codes; put the frozen "
                "decoder in inference mode (decoder.eval()) before the loop"
            ) from None
        raise
    check_true(
        isinstance(got, torch.Tensor) and tuple(got.shape) == (1, decoder.latent_dim),
        exercise,
        f"on {on_input}, expected a (1, {decoder.latent_dim}) tensor, got "
        + (f"shape {tuple(got.shape)}" if isinstance(got, torch.Tensor) else type(got).__name__),
    )
    check_true(
        not got.requires_grad,
        exercise,
        f"on {on_input}, your z still carries its graph (requires_grad=True): return z.detach()",
    )
    check_true(
        torch.equal(z_start, start_copy),
        exercise,
        f"on {on_input}, z_start changed: optimise a copy (z_start.detach().clone().requires_grad_(True)), "
        "not the caller's tensor",
    )
    state = decoder.state_dict()
    moved = [name for name in before if not torch.equal(before[name], state[name])]
    statistics = [name for name in moved if "running" in name or "num_batches" in name]
    check_true(
        not statistics,
        exercise,
        f"on {on_input}, D_P's BatchNorm statistics {statistics[:3]} changed: the decoder ran in training mode; "
        "call decoder.eval() first (it is frozen: its statistics are the autoencoder's)",
    )
    check_true(
        not moved,
        exercise,
        f"on {on_input}, D_P's weights {moved[:3]} changed: give Adam only z ([z]), not the decoder's parameters; "
        "the ceiling is the best code of the decoder as it is",
    )
    expected = _adam_on_z(decoder, cloud, z_start, CEILING_CHECK_STEPS, CEILING_CHECK_LR, losses.chamfer_loss)
    gap = float((got - expected).abs().max())
    if gap > CEILING_TOLERANCE:
        mistakes = {
            "the loop without optimizer.zero_grad() (the gradients of all earlier steps add up)": _adam_on_z(
                decoder, cloud, z_start, CEILING_CHECK_STEPS, CEILING_CHECK_LR, losses.chamfer_loss, zero_grad=False
            ),
            "the loop on the tables' Chamfer (metrics.table_chamfer: square roots, x100) instead of the training "
            "loss losses.chamfer_loss": _adam_on_z(
                decoder, cloud, z_start, CEILING_CHECK_STEPS, CEILING_CHECK_LR, lambda a, b: table_chamfer(a, b).mean()
            ),
            "z_start: z never moved (was optimizer.step() called, with z among its parameters?)": z_start,
        }
        hint = next(
            (f": your z matches {text}" for text, z in mistakes.items() if (got - z).abs().max() <= 1e-4),
            "",
        )
        raise ExerciseError(
            f"{exercise}: on {on_input}, expected the reference's z after {CEILING_CHECK_STEPS} Adam steps within "
            f"{CEILING_TOLERANCE} on every coordinate, got one {gap:.2e} away{hint}"
        )
    with torch.no_grad():
        decoder.eval()
        start_loss, end_loss = (float(losses.chamfer_loss(decoder(z), cloud)) for z in (z_start, got))
    check_true(
        end_loss < start_loss,
        exercise,
        f"on {on_input}, the Chamfer of D_P(z) went from {start_loss:.5f} to {end_loss:.5f}: it should fall",
    )
    passed(exercise)
