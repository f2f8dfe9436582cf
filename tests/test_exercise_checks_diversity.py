"""The checks of notebook 05's exercises.

For each exercise: the notebook's own solution passes; a submission that
calls the library's version fails (the library is unavailable inside the
check); typical wrong answers fail with a message that says what went wrong.
"""

import math
from pathlib import Path

import numpy as np
import pytest
import torch
from torch import nn

from lmnet_lib import losses, models
from lmnet_lib.course.checks import ExerciseError, diversity
from lmnet_lib.course.exercises import solution_namespace

NOTEBOOK = Path(__file__).resolve().parents[1] / "notebooks" / "05_diversity_loss.ipynb"


@pytest.fixture(scope="module")
def solutions():
    return solution_namespace(NOTEBOOK, *[f"05_diversity_loss_ex{k}_solution" for k in (1, 2, 3, 4)])


def test_the_notebooks_solutions_pass(solutions, capsys):
    diversity.check_probabilistic_encoder(solutions["MyProbabilisticEncoder"])
    diversity.check_diversity(solutions["my_target_sigma"], solutions["my_diversity_loss"])
    diversity.check_mixture_target(solutions["my_mixture_target"])
    diversity.check_variant2_step(solutions["variant2_step"])
    assert capsys.readouterr().out.splitlines() == [
        "Exercise 1 (probabilistic encoder): all checks passed",
        "Exercise 2 (diversity loss): all checks passed",
        "Exercise 3 (mixture target): all checks passed",
        "Exercise 4 (Variant II training step): all checks passed",
    ]


@pytest.mark.parametrize(
    "check, arguments",
    [
        (diversity.check_probabilistic_encoder, (models.ProbabilisticImageEncoder,)),
        (
            diversity.check_diversity,
            (lambda phi, eta, delta, phi_o: losses.target_sigma(phi, eta, delta, phi_o), lambda *args: None),
        ),
        (
            diversity.check_diversity,
            (
                lambda phi, eta, delta, phi_o: (
                    eta * torch.exp(-(losses.azimuth_difference(phi, phi_o) ** 2) / delta**2)
                ),
                lambda *args: None,
            ),
        ),
        (
            diversity.check_mixture_target,
            (
                lambda phi, phi_os, weights, eta, delta: (
                    eta * sum(w * losses.target_sigma(phi, 1.0, delta, p) for p, w in zip(phi_os, weights))
                ),
            ),
        ),
    ],
)
def test_calling_the_library_fails(check, arguments):
    with pytest.raises(ExerciseError, match="the library's version may not be called here"):
        check(*arguments)
    assert float(losses.target_sigma(math.pi)) == pytest.approx(0.2)  # restored


def test_the_loss_must_use_its_own_target(capsys):
    with pytest.raises(ExerciseError, match="may not be called here"):
        diversity.check_diversity(
            target_reference, lambda sigma, phi, eta, delta, phi_o: losses.diversity_loss(sigma, phi, eta, delta, phi_o)
        )
    diversity.check_diversity(target_reference, loss_reference)
    assert capsys.readouterr().out == "Exercise 2 (diversity loss): all checks passed\n"


# ---------------------------------------------------------------- exercise 1: the probabilistic encoder


def make_encoder(sigma="half", eps="generator", names=("trunk", "fc_mu", "fc_logvar"), detach_sigma=False):
    trunk_name, mu_name, logvar_name = names

    class Encoder(nn.Module):
        def __init__(self, config):
            super().__init__()
            setattr(self, trunk_name, models.ImageTrunk(config))
            features = getattr(self, trunk_name).out_features
            setattr(self, mu_name, nn.Linear(features, config.latent_dim))
            setattr(self, logvar_name, nn.Linear(features, config.latent_dim))

        def forward(self, images, generator=None, sample=True):
            features = getattr(self, trunk_name)(images)
            mu, logvar = getattr(self, mu_name)(features), getattr(self, logvar_name)(features)
            s = {"half": torch.exp(0.5 * logvar), "full": torch.exp(logvar)}[sigma]
            if detach_sigma:
                s = s.detach()
            if not sample:
                return mu, mu, s
            noise = (
                torch.randn(mu.shape, generator=generator, dtype=mu.dtype)
                if eps == "generator"
                else torch.randn(mu.shape, dtype=mu.dtype)
            )
            scale = torch.exp(logvar) if sigma == "variance-in-z" else s
            return mu + noise * scale, mu, s

    return Encoder


def test_probabilistic_encoder_accepts_the_reference(capsys):
    diversity.check_probabilistic_encoder(make_encoder())
    assert capsys.readouterr().out.strip().endswith("all checks passed")


@pytest.mark.parametrize(
    "wrong, message",
    [
        (make_encoder(sigma="full"), "your sigma is exp\\(logvar\\)"),
        (make_encoder(eps="global"), "expected z\\[0, :3\\]"),
        (make_encoder(names=("trunk", "mu", "logvar")), "checkpoints do not load"),
        (make_encoder(detach_sigma=True), "did not reach fc_logvar"),
    ],
)
def test_probabilistic_encoder_rejects_wrong_answers(wrong, message):
    with pytest.raises(ExerciseError, match=message):
        diversity.check_probabilistic_encoder(wrong)


# ---------------------------------------------------------------- exercise 2, part 1: the target


def target_reference(phi, eta, delta, phi_o):
    difference = torch.remainder(phi - phi_o + math.pi, 2 * math.pi) - math.pi
    return eta * torch.exp(-(difference**2) / delta**2)


def target_atan2(phi, eta, delta, phi_o):
    """Another right answer: the wrapped difference via atan2."""
    difference = torch.atan2(torch.sin(phi - phi_o), torch.cos(phi - phi_o))
    return eta * torch.exp(-(difference**2) / delta**2)


def target_plain(phi, eta, delta, phi_o):
    return eta * torch.exp(-((phi - phi_o) ** 2) / delta**2)


def target_factor_two(phi, eta, delta, phi_o):
    difference = torch.remainder(phi - phi_o + math.pi, 2 * math.pi) - math.pi
    return eta * torch.exp(-(difference**2) / (2 * delta**2))


def target_no_eta(phi, eta, delta, phi_o):
    return target_reference(phi, eta, delta, phi_o) / eta


def target_numpy(phi, eta, delta, phi_o):
    return target_reference(phi, eta, delta, phi_o).numpy()


def target_unfinished(phi, eta, delta, phi_o):
    raise NotImplementedError("Exercise: replace this line with your code")


@pytest.mark.parametrize("right", [target_reference, target_atan2])
def test_target_check_accepts_right_answers(right, capsys):
    diversity.check_target_sigma(right)
    assert capsys.readouterr().out == "Exercise 2 (diversity loss: target sigma): all checks passed\n"


@pytest.mark.parametrize(
    "wrong, message",
    [
        (target_plain, "plain difference"),
        (target_factor_two, "factor 2"),
        (target_no_eta, "left out eta"),
        (target_numpy, "expected a torch tensor"),
    ],
)
def test_target_check_explains_typical_mistakes(wrong, message):
    with pytest.raises(ExerciseError, match=message) as error:
        diversity.check_target_sigma(wrong)
    assert "Exercise 2" in str(error.value) and "phi_o" in str(error.value)


def test_target_check_lets_the_unfinished_stub_raise():
    with pytest.raises(NotImplementedError):
        diversity.check_target_sigma(target_unfinished)


def test_target_check_reports_a_crash_with_its_input():
    def crashes(phi, eta, delta, phi_o):
        return phi.reshape(5, 5)

    with pytest.raises(ExerciseError, match="raised RuntimeError"):
        diversity.check_target_sigma(crashes)


# ---------------------------------------------------------------- exercise 2, part 2: the loss


def loss_reference(sigma, phi, eta, delta, phi_o):
    return ((sigma.mean(dim=1) - target_reference(phi, eta, delta, phi_o)) ** 2).mean()


def loss_per_dimension(sigma, phi, eta, delta, phi_o):
    return ((sigma - target_reference(phi, eta, delta, phi_o)[:, None]) ** 2).mean()


def loss_batch_sum(sigma, phi, eta, delta, phi_o):
    return ((sigma.mean(dim=1) - target_reference(phi, eta, delta, phi_o)) ** 2).sum()


def loss_plain(sigma, phi, eta, delta, phi_o):
    return ((sigma.mean(dim=1) - target_plain(phi, eta, delta, phi_o)) ** 2).mean()


def loss_detached(sigma, phi, eta, delta, phi_o):
    return loss_reference(sigma.detach(), phi, eta, delta, phi_o)


def test_loss_check_accepts_the_reference(capsys):
    diversity.check_diversity_loss(loss_reference)
    assert capsys.readouterr().out == "Exercise 2 (diversity loss): all checks passed\n"


@pytest.mark.parametrize(
    "wrong, message",
    [
        (loss_per_dimension, "average sigma over the latent dimensions first"),
        (loss_batch_sum, "summed over the batch"),
        (loss_plain, "plain difference"),
        (loss_detached, "no gradient"),
    ],
)
def test_loss_check_explains_typical_mistakes(wrong, message):
    with pytest.raises(ExerciseError, match=message):
        diversity.check_diversity_loss(wrong)


# ---------------------------------------------------------------- exercise 3


def mixture_reference(phi, phi_os, weights, eta, delta):
    total = torch.zeros_like(phi)
    for phi_o, weight in zip(phi_os, weights):
        total = total + weight * target_reference(phi, 1.0, delta, phi_o)
    return eta * total


def mixture_plain(phi, phi_os, weights, eta, delta):
    return eta * sum(w * torch.exp(-((phi - p) ** 2) / delta**2) for p, w in zip(phi_os, weights))


def mixture_max(phi, phi_os, weights, eta, delta):
    """A plausible but different rule: the largest bump instead of the sum."""
    bumps = torch.stack([w * target_reference(phi, 1.0, delta, p) for p, w in zip(phi_os, weights)])
    return eta * bumps.max(dim=0).values


def mixture_ignores_weights(phi, phi_os, weights, eta, delta):
    return mixture_reference(phi, phi_os, [1.0] * len(phi_os), eta, delta)


def test_mixture_check_accepts_the_reference(capsys):
    diversity.check_mixture_target(mixture_reference)
    assert capsys.readouterr().out == "Exercise 3 (mixture target): all checks passed\n"


def test_mixture_hand_values_are_the_formula():
    """The hand-written values agree with an independent computation (and show the wrap)."""
    cases = dict(diversity.mixture_cases())
    assert cases[0.0] == pytest.approx(0.2)
    assert cases[180.0] == pytest.approx(0.1)
    assert cases[20.0] == pytest.approx(0.2 / math.e) and cases[340.0] == pytest.approx(0.2 / math.e)
    assert cases[90.0] < 1e-8
    phi = torch.tensor(np.radians(list(cases)), dtype=torch.float64)
    got = mixture_reference(phi, (0.0, math.pi), (1.0, 0.5), 0.2, math.radians(20.0))
    np.testing.assert_allclose(got.numpy(), list(cases.values()), rtol=1e-9, atol=1e-15)


@pytest.mark.parametrize(
    "wrong, message",
    [
        (mixture_plain, "wrap the difference"),
        (mixture_ignores_weights, "expected 0.1 at index"),
    ],
)
def test_mixture_check_rejects_wrong_answers(wrong, message):
    with pytest.raises(ExerciseError, match=message):
        diversity.check_mixture_target(wrong)


def test_mixture_check_rejects_the_max_rule():
    """Taking the largest bump instead of the sum differs only where bumps overlap."""
    with pytest.raises(ExerciseError, match="adds them up"):
        diversity.check_mixture_target(mixture_max)


def _variant2_step(latent="z", weight=True, l1=False, per_dimension=False, eval_mode=True, step=True, zero=True):
    """A Variant II step with one of the usual mistakes switched on."""

    def variant2_step(image_encoder, point_encoder, batch, optimizer, generator, lam, eta, delta, phi_o):
        if eval_mode:
            point_encoder.eval()
        with torch.no_grad():
            z_points = point_encoder(batch["points"])
        z, mu, sigma = image_encoder(batch["image"], generator=generator)
        error = (z if latent == "z" else mu) - z_points
        latent_loss = error.abs().mean() if l1 else (error**2).mean()
        difference = torch.remainder(batch["azimuth"] - phi_o + math.pi, 2 * math.pi) - math.pi
        target = eta * torch.exp(-(difference**2) / delta**2)
        spread = sigma if per_dimension else sigma.mean(dim=1)
        divergence = ((spread - (target[:, None] if per_dimension else target)) ** 2).mean()
        loss = latent_loss + (lam if weight else 1.0) * divergence
        if zero:
            optimizer.zero_grad()
        loss.backward()
        if step:
            optimizer.step()
        return loss.item()

    return variant2_step


def test_the_variant2_step_check_accepts_the_reference_and_sigma_rises_at_the_back(capsys):
    diversity.check_variant2_step(_variant2_step())
    assert capsys.readouterr().out.strip() == "Exercise 4 (Variant II training step): all checks passed"


@pytest.mark.parametrize(
    "wrong, message",
    [
        (_variant2_step(latent="mu"), "your loss is the latent loss on mu"),
        (_variant2_step(weight=False), "L_lm \\+ L_div without the weight lambda"),
        (_variant2_step(l1=True), "your loss is the L1 latent loss"),
        (_variant2_step(per_dimension=True), "L_div on every latent dimension of sigma"),
        (_variant2_step(step=False), "no weight of E_I changed, so E_I did not learn"),
        (_variant2_step(zero=False), "zero the gradients before backward"),
        (_variant2_step(eval_mode=False), "entries of the frozen E_P changed"),
    ],
)
def test_the_variant2_step_check_names_the_usual_mistakes(wrong, message):
    with pytest.raises(ExerciseError, match=message):
        diversity.check_variant2_step(wrong)


def test_the_variant2_step_may_not_call_the_checks_reference():
    with pytest.raises(ExerciseError, match="the library's version may not be called here"):
        diversity.check_variant2_step(diversity.reference_variant2_step)
