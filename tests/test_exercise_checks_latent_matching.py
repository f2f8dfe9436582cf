"""The checks of notebook 04's exercises.

For each exercise: the notebook's own solution passes; a submission that
calls the library's version fails (the library is unavailable inside the
check); typical wrong answers fail with a message that says what went wrong.
"""

from pathlib import Path

import pytest
import torch

from lmnet_lib import losses, train
from lmnet_lib.course.checks import ExerciseError, latent_matching
from lmnet_lib.course.exercises import solution_namespace

NOTEBOOK = Path(__file__).resolve().parents[1] / "notebooks" / "04_latent_matching.ipynb"


@pytest.fixture(scope="module")
def solutions():
    return solution_namespace(
        NOTEBOOK,
        "04_latent_matching_ex1_solution",
        "04_latent_matching_ex2_solution",
        "04_latent_matching_ex3_solution",
    )


def test_the_notebooks_solutions_pass(solutions, capsys):
    latent_matching.check_freeze(solutions["freeze"])
    latent_matching.check_latent_matching_step(solutions["latent_matching_step"])
    assert capsys.readouterr().out.splitlines() == [
        "Exercise 1 (freeze): all checks passed",
        "Exercise 2 (latent matching step): all checks passed",
    ]


# ---------------------------------------------------------------- exercise 1: freeze


def freeze_reference(module):
    for parameter in module.parameters():
        parameter.requires_grad_(False)
    module.eval()

    def train(mode=True):  # model.train() calls this on every child: stay in eval mode
        return module

    module.train = train
    return module


def freeze_with_hook(module):
    for parameter in module.parameters():
        parameter.requires_grad_(False)
    module.eval()

    def stay_in_eval(m, args):  # runs before every forward; must return None (else it replaces the input)
        m.eval()

    module.register_forward_pre_hook(stay_in_eval)
    return module


def freeze_grad_only(module):
    for parameter in module.parameters():
        parameter.requires_grad_(False)
    return module


def freeze_eval_once(module):
    freeze_grad_only(module)
    module.eval()  # undone by the next model.train()
    return module


def freeze_eval_only(module):
    module.eval()
    module.train = lambda mode=True: module
    return module


@pytest.mark.parametrize("solution", [freeze_reference, freeze_with_hook])
def test_freeze_check_accepts_correct_solutions(solution, capsys):
    assert latent_matching.check_freeze(solution) is None
    assert capsys.readouterr().out.strip().endswith("all checks passed")


@pytest.mark.parametrize(
    "wrong, message",
    [
        (freeze_grad_only, "BatchNorm in training mode"),
        (freeze_eval_once, "BatchNorm in training mode"),
        (freeze_eval_only, "still have requires_grad=True"),
        (lambda module: 1 / 0, "raised ZeroDivisionError"),
    ],
)
def test_freeze_check_rejects_wrong_answers(wrong, message):
    with pytest.raises(ExerciseError, match=message):
        latent_matching.check_freeze(wrong)


# ---------------------------------------------------------------- exercise 2: the training step


def step_reference(image_encoder, point_encoder, batch, optimizer):
    point_encoder.eval()
    with torch.no_grad():
        z_points = point_encoder(batch["points"])
    loss = (image_encoder(batch["image"]) - z_points).abs().mean()
    optimizer.zero_grad()
    loss.backward()
    optimizer.step()
    return loss.item()


def step_with(loss_of, eval_mode=True, zero_grad=True, step=True, no_grad=True, returns="item"):
    def run(image_encoder, point_encoder, batch, optimizer):
        if eval_mode:
            point_encoder.eval()
        with torch.no_grad() if no_grad else torch.enable_grad():
            z_points = point_encoder(batch["points"])
        loss = loss_of(image_encoder(batch["image"]), z_points)
        if zero_grad:
            optimizer.zero_grad()
        loss.backward()
        if step:
            optimizer.step()
        return loss.item() if returns == "item" else loss

    return run


def l1(a, b):
    return (a - b).abs().mean()


def library_step(image_encoder, point_encoder, batch, optimizer):
    point_encoder.eval()
    with torch.no_grad():
        z_points = point_encoder(batch["points"])
    loss = losses.latent_l1(image_encoder(batch["image"]), z_points)
    optimizer.zero_grad()
    loss.backward()
    optimizer.step()
    return loss.item()


def stage_model_step(image_encoder, point_encoder, batch, optimizer):
    model = train.StageModel("lm-l1", latent_matching.tiny_config())
    return library_step(image_encoder, point_encoder, batch, optimizer) + 0 * len(list(model.parameters()))


@pytest.mark.parametrize("solution", [step_reference, step_with(l1, returns="tensor")])
def test_step_check_accepts_correct_solutions(solution, capsys):
    latent_matching.check_latent_matching_step(solution)
    assert capsys.readouterr().out.strip().endswith("all checks passed")


def calls_the_checks_reference(image_encoder, point_encoder, batch, optimizer):
    return latent_matching.reference_step(image_encoder, point_encoder, batch, optimizer)


@pytest.mark.parametrize("wrong", [library_step, stage_model_step, calls_the_checks_reference])
def test_step_calling_the_library_fails(wrong):
    with pytest.raises(ExerciseError, match="the library's version may not be called here"):
        latent_matching.check_latent_matching_step(wrong)
    assert float(losses.latent_l1(torch.zeros(1, 2), torch.ones(1, 2))) == 1.0  # restored


@pytest.mark.parametrize(
    "wrong, message",
    [
        (step_with(lambda a, b: ((a - b) ** 2).mean()), "squared \\(L2\\) error"),
        (step_with(lambda a, b: (a - b).abs().sum(dim=1).mean()), "summed over the latent dimensions"),
        (step_with(l1, eval_mode=False), "call point_encoder.eval\\(\\) in the step"),
        (step_with(l1, zero_grad=False), "call optimizer.zero_grad\\(\\)"),
        (step_with(l1, step=False), "call optimizer.step\\(\\)"),
        (step_with(lambda a, b: (a - b).mean().abs()), "signed difference"),
        (lambda *args: None, "returned None"),
    ],
)
def test_step_check_rejects_wrong_answers(wrong, message):
    with pytest.raises(ExerciseError, match=message):
        latent_matching.check_latent_matching_step(wrong)


def test_step_that_updates_the_frozen_statistics_fails():
    def sneaky(image_encoder, point_encoder, batch, optimizer):
        loss = step_reference(image_encoder, point_encoder, batch, optimizer)
        point_encoder.train()
        with torch.no_grad():
            point_encoder(batch["points"])  # moves E_P's running statistics
        return loss

    with pytest.raises(ExerciseError, match="entries of the frozen E_P changed"):
        latent_matching.check_latent_matching_step(sneaky)


def test_not_implemented_passes_through():
    def stub(*args, **kwargs):
        raise NotImplementedError

    for check in (
        latent_matching.check_freeze,
        latent_matching.check_latent_matching_step,
        latent_matching.check_optimise_latent,
    ):
        with pytest.raises(NotImplementedError):
            check(stub)


# ---------------------------------------------------------------- exercise 3: the decoder's ceiling


def ceiling_variant(eval_mode=True, copy_start=True, zero_grad=True, params="z", loss="training", detach=True):
    """The exercise's loop with one usual mistake switched on."""
    from lmnet_lib.metrics import table_chamfer

    def optimise_latent(decoder, cloud, z_start, steps, lr):
        if eval_mode:
            decoder.eval()
        z = (z_start.detach().clone() if copy_start else z_start).requires_grad_(True)
        optimizer = torch.optim.Adam([z] if params == "z" else [z, *decoder.parameters()], lr=lr)
        for _ in range(steps):
            if zero_grad:
                optimizer.zero_grad()
            pred = decoder(z)
            value = losses.chamfer_loss(pred, cloud) if loss == "training" else table_chamfer(pred, cloud).mean()
            value.backward()
            optimizer.step()
        return z.detach() if detach else z

    return optimise_latent


def test_the_ceiling_solution_passes_and_the_usual_mistakes_are_named(solutions, capsys):
    latent_matching.check_optimise_latent(solutions["optimise_latent"])
    assert capsys.readouterr().out.strip() == "Exercise 3 (the decoder's ceiling): all checks passed"
    latent_matching.check_optimise_latent(ceiling_variant())
    mistakes = {
        "decoder.eval()": ceiling_variant(eval_mode=False),
        "z_start changed: optimise a copy": ceiling_variant(copy_start=False),
        "without optimizer.zero_grad()": ceiling_variant(zero_grad=False),
        "weights .* changed: give Adam only z": ceiling_variant(params="all"),
        "the tables' Chamfer": ceiling_variant(loss="table"),
        "carries its graph": ceiling_variant(detach=False),
        "z never moved": lambda decoder, cloud, z_start, steps, lr: z_start.clone(),
    }
    for message, wrong in mistakes.items():
        with pytest.raises(ExerciseError, match=message):
            latent_matching.check_optimise_latent(wrong)


def test_the_ceiling_check_blocks_the_librarys_version():
    from lmnet_lib.evaluation import decoder_ceiling

    def sneaky(decoder, cloud, z_start, steps, lr):
        return decoder_ceiling(decoder.eval(), cloud, z_start, steps, lr)

    with pytest.raises(ExerciseError, match="the library's version may not be called here"):
        latent_matching.check_optimise_latent(sneaky)
