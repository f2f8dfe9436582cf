"""Checks for the exercises of ``notebooks/05_diversity_loss.ipynb``.

- ``check_probabilistic_encoder``  Variant II's image encoder: a mean and a
  log-variance head on the image trunk, sigma = exp(logvar / 2) and the
  reparameterisation z = mu + eps * sigma (eps from the given generator; the
  gradient reaches both heads);
- ``check_diversity``  the target standard deviation
  eta * exp(-dphi^2 / delta^2) with the *wrapped* azimuth difference dphi
  (``check_target_sigma``), and L_div = mean over the batch of
  (mean_k(sigma) - target)^2 built on it (``check_diversity_loss``, value and
  gradient);
- ``check_mixture_target`` (optional exercise) a mixture of Gaussian bumps
  for several occluded azimuths, compared with values computed by hand;
- ``check_variant2_step``  one training step of Variant II (Eq. 3: the L2
  loss on the sampled z plus lambda L_div), an overfit-one-batch check in
  which the back view's sigma must rise above the front view's.

Each check calls the student's function on small fixed inputs and raises
``ExerciseError`` with what was expected, on which input and what came back;
when the answer equals a typical mistake (the plain difference instead of the
wrapped one, a factor 2 in the exponent, sigma not averaged over the latent
dimensions first...) the message says so. While the student's code runs,
the library's ``ProbabilisticImageEncoder``, ``losses.target_sigma``,
``azimuth_difference`` and ``diversity_loss`` raise ``ExerciseError``.
"""

from __future__ import annotations

import math

import numpy as np
import torch
from torch import nn

from lmnet_lib import losses, models, train
from lmnet_lib.config import tiny_config
from lmnet_lib.course.checks.common import (
    ExerciseError,
    call_student,
    check_array_close,
    check_close,
    check_true,
    frozen_trained_point_encoder,
    library_unavailable,
    matching_mistake,
    passed,
    single_threaded,
)
from lmnet_lib.losses import diversity_loss, target_sigma

DIVERSITY_FUNCTIONS = (losses.target_sigma, losses.azimuth_difference, losses.diversity_loss, train.stage_loss)
ENCODER_CLASSES = (models.ProbabilisticImageEncoder, train.StageModel)

# Azimuths (degrees) that cover the circle and both sides of the 0 / 360 seam.
AZIMUTHS_DEG = (0.0, 5.0, 10.0, 30.0, 90.0, 170.0, 180.0, 190.0, 300.0, 340.0, 350.0, 359.5)
# (eta, delta in degrees, phi_o in degrees): the paper's setting and two where the wrap matters.
TARGET_CASES = ((0.2, 20.0, 180.0), (0.2, 20.0, 10.0), (0.5, 40.0, 350.0))


def _call(function, exercise: str, on_input: str, *args):
    """Call the student's function with the library's versions unavailable; errors name the input."""
    return call_student(lambda: function(*args), exercise, on_input, blocked=DIVERSITY_FUNCTIONS)


def _check_tensor(got, shape: tuple, exercise: str, on_input: str) -> None:
    check_true(
        isinstance(got, torch.Tensor), exercise, f"on {on_input}, expected a torch tensor, got {type(got).__name__}"
    )
    check_true(tuple(got.shape) == shape, exercise, f"on {on_input}, expected shape {shape}, got {tuple(got.shape)}")


def _plain_target(phi, eta, delta, phi_o):
    return eta * torch.exp(-((phi - phi_o) ** 2) / delta**2)


def _target_hint(got, phi, eta, delta, phi_o) -> str:
    """Name the typical mistake the answer matches, if any."""
    got = got.detach().double()
    wrapped = target_sigma(phi, eta, delta, phi_o, wrap=True)
    variants = {
        "your values are those of the plain difference phi - phi_o; wrap it into [-pi, pi] first "
        "(350 deg is 20 deg away from 10 deg, not 340 deg)": _plain_target(phi, eta, delta, phi_o),
        "your exponent has an extra factor 2 (exp(-dphi^2 / (2 delta^2))); the paper's Eq. 2 has none": wrapped**0.5
        * eta**0.5,
        "you left out eta (the height of the bump)": wrapped / eta,
    }
    for hint, values in variants.items():
        if torch.allclose(got, values.double(), rtol=1e-5, atol=1e-9):
            return "; " + hint
    return ""


# Worked out by hand: eta = 0.2, delta = 20 deg. 20 deg from phi_o the target is 0.2 / e; at phi_o it is 0.2.
# phi = 350 deg with phi_o = 10 deg is 20 deg away across the seam (the plain difference says 340 deg).
TARGET_GOLDEN = (
    ((200.0, 180.0), 0.2 / math.e),
    ((180.0, 180.0), 0.2),
    ((350.0, 10.0), 0.2 / math.e),
    ((10.0, 350.0), 0.2 / math.e),
    ((0.0, 180.0), 0.2 * math.exp(-81.0)),
)


def check_target_sigma(
    student_target_sigma, exercise: str = "Exercise 2 (diversity loss: target sigma)", announce: bool = True
) -> None:
    """Part 1 of exercise 2: ``target_sigma(phi, eta, delta, phi_o) -> tensor`` like phi.

    phi: (P,) azimuths in radians; eta, delta, phi_o: floats (radians).
    Checked on values worked out by hand (``TARGET_GOLDEN``), then compared
    with ``lmnet_lib.losses.target_sigma(..., wrap=True)`` on twelve azimuths
    around the circle for the paper's setting (phi_o = 180 deg) and two where
    the 0 / 360 seam matters (phi_o = 10 deg and 350 deg).
    """
    for (phi_deg, phi_o_deg), expected in TARGET_GOLDEN:
        on_input = f"phi = [{phi_deg}] deg, eta = 0.2, delta = 20 deg, phi_o = {phi_o_deg} deg"
        one = torch.tensor([math.radians(phi_deg)], dtype=torch.float64)
        got = _call(
            student_target_sigma, exercise, on_input, one.clone(), 0.2, math.radians(20.0), math.radians(phi_o_deg)
        )
        _check_tensor(got, (1,), exercise, on_input)
        hint = _target_hint(got, one, 0.2, math.radians(20.0), math.radians(phi_o_deg))
        if not hint and abs(phi_deg - phi_o_deg) > 180:
            hint = "; the difference must be wrapped: 350 deg and 10 deg are 20 deg apart"
        check_close(got.detach().double()[0], expected, exercise, on_input, rel=1e-6, abs_=1e-12, hint=hint)
    phi = torch.tensor(np.radians(AZIMUTHS_DEG), dtype=torch.float64)
    for eta, delta_deg, phi_o_deg in TARGET_CASES:
        delta, phi_o = math.radians(delta_deg), math.radians(phi_o_deg)
        on_input = (
            f"phi = {list(AZIMUTHS_DEG)} deg (in radians), eta = {eta}, delta = {delta_deg} deg, "
            f"phi_o = {phi_o_deg} deg"
        )
        got = _call(student_target_sigma, exercise, on_input, phi.clone(), eta, delta, phi_o)
        _check_tensor(got, tuple(phi.shape), exercise, on_input)
        expected = target_sigma(phi, eta, delta, phi_o, wrap=True)
        try:
            check_array_close(got.detach().double(), expected, exercise, on_input, rtol=1e-5, atol=1e-9)
        except ExerciseError as error:
            raise ExerciseError(str(error) + _target_hint(got, phi, eta, delta, phi_o)) from None
    if announce:
        passed(exercise)


def _loss_inputs():
    """sigma (5, 4) with unequal entries per row, azimuths around the circle (radians)."""
    generator = torch.Generator().manual_seed(0)
    sigma = 0.3 * torch.rand(5, 4, generator=generator, dtype=torch.float64)
    azimuth = torch.tensor(np.radians([0.0, 175.0, 185.0, 15.0, 355.0]), dtype=torch.float64)
    return sigma, azimuth


def _loss_hint(got: float, sigma, azimuth, eta, delta, phi_o) -> str:
    target = target_sigma(azimuth, eta, delta, phi_o, wrap=True)
    plain = _plain_target(azimuth, eta, delta, phi_o)
    variants = {
        "you compared every latent dimension with the target ((sigma - target)^2 averaged over all entries); "
        "average sigma over the latent dimensions first, as the released code does": (
            (sigma - target[:, None]) ** 2
        ).mean(),
        "you summed over the batch; take the mean": ((sigma.mean(dim=1) - target) ** 2).sum(),
        "you forgot the square": (sigma.mean(dim=1) - target).abs().mean(),
        "your target uses the plain difference phi - phi_o; use the wrapped one": (
            (sigma.mean(dim=1) - plain) ** 2
        ).mean(),
    }
    for hint, value in variants.items():
        if math.isclose(got, float(value), rel_tol=1e-6, abs_tol=1e-12):
            return "; " + hint
    return ""


def check_diversity_loss(
    student_diversity_loss, exercise: str = "Exercise 2 (diversity loss)", announce: bool = True
) -> None:
    """Part 2 of exercise 2: ``diversity_loss(sigma, phi, eta, delta, phi_o) -> 0-d tensor``.

    sigma: (B, k) predicted standard deviations; phi: (B,) radians.
    Checked on a case worked out by hand (rows of sigma with means 0.1 and 0
    at 180 and 0 deg: targets 0.2 and almost 0, so L_div = 0.1^2 / 2), then
    compared with ``lmnet_lib.losses.diversity_loss(..., wrap=True)`` on a
    fixed (5, 4) sigma, for phi_o = 180 deg and phi_o = 10 deg; the gradient
    with respect to sigma must match too (the loss trains the encoder).
    """
    golden_sigma = torch.tensor([[0.05, 0.15, 0.1], [0.0, 0.0, 0.0]], dtype=torch.float64)
    golden_phi = torch.tensor([math.pi, 0.0], dtype=torch.float64)
    on_input = "sigma = [[0.05, 0.15, 0.1], [0, 0, 0]], phi = [180, 0] deg, eta = 0.2, delta = 20 deg, phi_o = 180 deg"
    got = _call(
        student_diversity_loss,
        exercise,
        on_input,
        golden_sigma.clone(),
        golden_phi.clone(),
        0.2,
        math.radians(20.0),
        math.pi,
    )
    _check_tensor(got, (), exercise, on_input)
    expected = ((0.1 - 0.2) ** 2 + (0.0 - 0.2 * math.exp(-81.0)) ** 2) / 2
    hint = _loss_hint(float(got.detach()), golden_sigma, golden_phi, 0.2, math.radians(20.0), math.pi)
    check_close(
        got.detach().double(),
        expected,
        exercise,
        on_input,
        rel=1e-6,
        abs_=1e-12,
        hint=hint or " (row means of sigma 0.1 and 0, targets 0.2 and ~0: ((0.1 - 0.2)^2 + 0^2) / 2)",
    )
    base_sigma, azimuth = _loss_inputs()
    for eta, delta_deg, phi_o_deg in ((0.2, 20.0, 180.0), (0.2, 20.0, 10.0)):
        delta, phi_o = math.radians(delta_deg), math.radians(phi_o_deg)
        on_input = (
            f"sigma of shape (5, 4), phi = [0, 175, 185, 15, 355] deg, eta = {eta}, "
            f"delta = {delta_deg} deg, phi_o = {phi_o_deg} deg"
        )
        sigma = base_sigma.clone().requires_grad_(True)
        got = _call(student_diversity_loss, exercise, on_input, sigma, azimuth.clone(), eta, delta, phi_o)
        _check_tensor(got, (), exercise, on_input)
        reference_sigma = base_sigma.clone().requires_grad_(True)
        expected = diversity_loss(reference_sigma, azimuth, eta, delta, phi_o, wrap=True)
        try:
            check_array_close(got.detach().double(), expected.detach(), exercise, on_input, rtol=1e-6, atol=1e-12)
        except ExerciseError as error:
            raise ExerciseError(
                str(error) + _loss_hint(float(got.detach()), base_sigma, azimuth, eta, delta, phi_o)
            ) from None
        check_true(
            got.requires_grad,
            exercise,
            f"on {on_input}, your loss has no gradient with respect to sigma (did you use numpy or .item()?)",
        )
        with library_unavailable(exercise, *DIVERSITY_FUNCTIONS):
            got.backward()
        expected.backward()
        check_true(sigma.grad is not None, exercise, f"on {on_input}, no gradient reached sigma")
        check_array_close(
            sigma.grad,
            reference_sigma.grad,
            exercise,
            f"{on_input} (the gradient d L_div / d sigma)",
            rtol=1e-6,
            atol=1e-12,
        )
    if announce:
        passed(exercise)


def _bump(difference_deg: float, delta_deg: float) -> float:
    return math.exp(-((difference_deg / delta_deg) ** 2))


def mixture_cases() -> list:
    """Inputs and hand-computed answers of the optional exercise.

    Returns [(phi_deg, expected)] for eta = 0.2, delta = 20 deg, occluded
    azimuths (0, 180) deg with weights (1.0, 0.5). Each expected value is
    written out from the formula eta * sum_j w_j exp(-d_j^2 / delta^2), with
    d_j the wrapped difference in degrees, worked out by hand.
    """
    eta, delta = 0.2, 20.0
    return [
        (0.0, eta * (1.0 * 1.0 + 0.5 * _bump(180.0, delta))),
        (10.0, eta * (1.0 * _bump(10.0, delta) + 0.5 * _bump(170.0, delta))),
        (20.0, eta * (1.0 * _bump(20.0, delta) + 0.5 * _bump(160.0, delta))),  # 0.2 / e at the first bump
        (340.0, eta * (1.0 * _bump(20.0, delta) + 0.5 * _bump(160.0, delta))),  # across the seam: 20 deg from 0
        (90.0, eta * (1.0 * _bump(90.0, delta) + 0.5 * _bump(90.0, delta))),  # half way: almost 0
        (180.0, eta * (1.0 * _bump(180.0, delta) + 0.5 * 1.0)),  # the smaller bump: 0.1
        (200.0, eta * (1.0 * _bump(160.0, delta) + 0.5 * _bump(20.0, delta))),
    ]


@single_threaded
def check_mixture_target(student_mixture_target) -> None:
    """Optional exercise 3: ``mixture_target(phi, phi_os, weights, eta, delta) -> tensor`` like phi.

    phi: (P,) radians; phi_os: a sequence of occluded azimuths (radians);
    weights: one weight per occluded azimuth. Checked on hand-computed values
    for two bumps (0 deg weight 1, 180 deg weight 0.5), for two overlapping
    ones (150 and 210 deg: they add up), and against
    ``lmnet_lib.losses.target_sigma`` for a single bump of weight 1.
    """
    exercise = "Exercise 3 (mixture target)"  # optional
    # Two overlapping bumps (150 and 210 deg): at 180 deg both are 30 deg away and add up.
    phi_mid = torch.tensor(np.radians([180.0, 150.0]), dtype=torch.float64)
    expected_mid = torch.tensor(
        [0.2 * (_bump(30.0, 20.0) + _bump(30.0, 20.0)), 0.2 * (_bump(0.0, 20.0) + _bump(60.0, 20.0))],
        dtype=torch.float64,
    )
    on_input = "phi = [180, 150] deg, phi_os = (150, 210) deg, weights = (1.0, 1.0), eta = 0.2, delta = 20 deg"
    got = _call(
        student_mixture_target,
        exercise,
        on_input,
        phi_mid.clone(),
        (math.radians(150.0), math.radians(210.0)),
        (1.0, 1.0),
        0.2,
        math.radians(20.0),
    )
    _check_tensor(got, tuple(phi_mid.shape), exercise, on_input)
    try:
        check_array_close(got.detach().double(), expected_mid, exercise, on_input, rtol=1e-6, atol=1e-12)
    except ExerciseError as error:
        raise ExerciseError(str(error) + "; where two bumps overlap, a mixture adds them up") from None
    cases = mixture_cases()
    phi = torch.tensor(np.radians([c[0] for c in cases]), dtype=torch.float64)
    expected = torch.tensor([c[1] for c in cases], dtype=torch.float64)
    on_input = (
        f"phi = {[c[0] for c in cases]} deg, phi_os = (0, 180) deg, weights = (1.0, 0.5), eta = 0.2, delta = 20 deg"
    )
    got = _call(
        student_mixture_target, exercise, on_input, phi.clone(), (0.0, math.pi), (1.0, 0.5), 0.2, math.radians(20.0)
    )
    _check_tensor(got, tuple(phi.shape), exercise, on_input)
    try:
        check_array_close(got.detach().double(), expected, exercise, on_input, rtol=1e-6, atol=1e-12)
    except ExerciseError as error:
        hint = ""
        if math.isclose(float(got.detach()[3]), 0.0, abs_tol=1e-6):
            hint = "; at 340 deg you got about 0: wrap the difference to each occluded azimuth"
        raise ExerciseError(str(error) + hint) from None
    phi_all = torch.tensor(np.radians(AZIMUTHS_DEG), dtype=torch.float64)
    on_input = (
        f"phi = {list(AZIMUTHS_DEG)} deg, one bump phi_os = (180,) deg, weights = (1.0,), eta = 0.2, delta = 20 deg"
    )
    got = _call(
        student_mixture_target, exercise, on_input, phi_all.clone(), (math.pi,), (1.0,), 0.2, math.radians(20.0)
    )
    _check_tensor(got, tuple(phi_all.shape), exercise, on_input)
    check_array_close(
        got.detach().double(),
        target_sigma(phi_all, 0.2, math.radians(20.0), math.pi),
        exercise,
        on_input + " (one bump must equal Eq. 2's target)",
        rtol=1e-6,
        atol=1e-12,
    )
    passed(exercise)


@single_threaded
def check_diversity(student_target_sigma, student_diversity_loss) -> None:
    """Exercise 2: the wrapped target sigma, then the diversity loss built on it.

    Runs ``check_target_sigma`` and ``check_diversity_loss`` (see each);
    the library's target, azimuth difference and loss are unavailable while
    yours run, so your loss must use your own target.
    """
    check_target_sigma(student_target_sigma, "Exercise 2 (diversity loss: target sigma)", announce=False)
    check_diversity_loss(student_diversity_loss, "Exercise 2 (diversity loss)", announce=False)
    passed("Exercise 2 (diversity loss)")


# ---------------------------------------------------------------- exercise 1: the probabilistic encoder


def _encoder_outputs(result, exercise: str, on_input: str, shape: tuple):
    check_true(
        isinstance(result, tuple) and len(result) == 3,
        exercise,
        f"on {on_input}, expected a tuple (z, mu, sigma), got {type(result).__name__}",
    )
    for name, value in zip(("z", "mu", "sigma"), result):
        check_true(
            isinstance(value, torch.Tensor) and tuple(value.shape) == shape,
            exercise,
            f"on {on_input}, expected {name} to be a tensor of shape {shape}, got "
            f"{type(value).__name__} {tuple(getattr(value, 'shape', ()))}",
        )
    return result


@single_threaded
def check_probabilistic_encoder(encoder_class) -> None:
    """Exercise 1: ``encoder_class(config)``, Variant II's image encoder.

    ``forward(images, generator=None, sample=True) -> (z, mu, sigma)``, each
    (B, k). It must hold the image trunk as ``trunk`` (an
    ``lmnet_lib.models.ImageTrunk``) and the two linear heads as ``fc_mu`` and
    ``fc_logvar``, so that the course's checkpoints load into it (the check
    loads the library's weights). Checked on tiny_config() and a batch of 3
    images: mu and sigma = exp(logvar / 2) equal the library's with the same
    weights; z = mu + eps * sigma with eps = torch.randn(mu.shape,
    generator=generator); the same seed gives the same z and another seed
    another z; ``sample=False`` gives z = mu; the gradient of z reaches both
    heads. The library's ProbabilisticImageEncoder is unavailable while yours
    is built and run.
    """
    exercise = "Exercise 1 (probabilistic encoder)"
    config = tiny_config()
    torch.manual_seed(0)
    student = call_student(
        lambda: encoder_class(config), exercise, f"{encoder_class.__name__}(tiny_config())", blocked=ENCODER_CLASSES
    )
    check_true(
        isinstance(student, nn.Module),
        exercise,
        f"{encoder_class.__name__}(config) should build an nn.Module, got {type(student).__name__}",
    )
    library = [type(m).__name__ for m in student.modules() if isinstance(m, models.ProbabilisticImageEncoder)]
    check_true(
        not library,
        exercise,
        "your encoder contains the library's ProbabilisticImageEncoder: build the two heads on an ImageTrunk yourself",
    )
    reference = models.ProbabilisticImageEncoder(config)
    with torch.no_grad():
        reference.fc_logvar.bias.normal_(-1.0, 0.5, generator=torch.Generator().manual_seed(5))
    state = reference.state_dict()
    mine = set(student.state_dict())
    missing, unexpected = sorted(set(state) - mine), sorted(mine - set(state))
    check_true(
        not missing and not unexpected,
        exercise,
        f"the course's checkpoints do not load into your encoder: missing {missing[:4]}, unexpected "
        f"{unexpected[:4]}. Name the parts trunk = ImageTrunk(config), fc_mu and fc_logvar = "
        "nn.Linear(trunk.out_features, config.latent_dim)",
    )
    try:
        student.load_state_dict(state)
    except RuntimeError as error:
        raise ExerciseError(f"{exercise}: the library's weights do not fit your encoder: {str(error)[:300]}") from None
    images = torch.rand(3, 3, config.image_size, config.image_size, generator=torch.Generator().manual_seed(6))
    k = config.latent_dim
    on_input = f"3 images of tiny_config() ({config.image_size}x{config.image_size}, k = {k}), generator seed 0"
    z, mu, sigma = _encoder_outputs(
        call_student(
            lambda: student(images.clone(), generator=torch.Generator().manual_seed(0)),
            exercise,
            on_input,
            blocked=ENCODER_CLASSES,
        ),
        exercise,
        on_input,
        (3, k),
    )
    with torch.no_grad():
        want_z, want_mu, want_sigma = reference(images.clone(), generator=torch.Generator().manual_seed(0))
        logvar = reference.fc_logvar(reference.trunk(images.clone()))
    check_array_close(mu, want_mu, exercise, on_input + " (mu = fc_mu(trunk(images)))", rtol=1e-5, atol=1e-6)
    if not torch.allclose(sigma.detach(), want_sigma, rtol=1e-5, atol=1e-7):
        hint = ""
        if torch.allclose(sigma.detach(), torch.exp(logvar), rtol=1e-5, atol=1e-7):
            hint = ": your sigma is exp(logvar); the head predicts log(sigma^2), so sigma = exp(logvar / 2)"
        elif torch.allclose(sigma.detach(), logvar, rtol=1e-5, atol=1e-7):
            hint = ": your sigma is the head's output itself; it is log(sigma^2), so sigma = exp(logvar / 2)"
        raise ExerciseError(
            f"{exercise}: on {on_input}, expected sigma[0, :3] = {want_sigma[0, :3].tolist()}, got "
            f"{sigma.detach()[0, :3].tolist()}{hint}"
        )
    eps = torch.randn(mu.shape, generator=torch.Generator().manual_seed(0), dtype=mu.dtype)
    if not torch.allclose(z.detach(), want_z, rtol=1e-5, atol=1e-6):
        hint = ": z = mu + eps * sigma with eps = torch.randn(mu.shape, generator=generator)"
        if torch.allclose(z.detach(), want_mu + eps * torch.exp(logvar), rtol=1e-5, atol=1e-6):
            hint = ": you multiplied eps by exp(logvar), the variance; multiply by sigma = exp(logvar / 2)"
        raise ExerciseError(
            f"{exercise}: on {on_input}, expected z[0, :3] = {want_z[0, :3].tolist()}, got "
            f"{z.detach()[0, :3].tolist()}{hint}"
        )
    again = _encoder_outputs(
        call_student(
            lambda: student(images.clone(), generator=torch.Generator().manual_seed(0)),
            exercise,
            on_input,
            blocked=ENCODER_CLASSES,
        ),
        exercise,
        on_input,
        (3, k),
    )[0]
    check_true(
        torch.equal(again.detach(), z.detach()),
        exercise,
        f"on {on_input}, two calls with generators seeded 0 gave different z: draw eps from the generator argument",
    )
    other = _encoder_outputs(
        call_student(
            lambda: student(images.clone(), generator=torch.Generator().manual_seed(1)),
            exercise,
            "the same images, generator seed 1",
            blocked=ENCODER_CLASSES,
        ),
        exercise,
        "the same images, generator seed 1",
        (3, k),
    )[0]
    check_true(
        not torch.equal(other.detach(), z.detach()),
        exercise,
        "generator seeds 0 and 1 gave the same z: z must be random (eps drawn from the generator)",
    )
    plain = _encoder_outputs(
        call_student(
            lambda: student(images.clone(), sample=False),
            exercise,
            on_input + " with sample=False",
            blocked=ENCODER_CLASSES,
        ),
        exercise,
        on_input + " with sample=False",
        (3, k),
    )
    check_array_close(
        plain[0], want_mu, exercise, on_input + " with sample=False (z = mu, no noise)", rtol=1e-5, atol=1e-6
    )
    student.zero_grad()
    z, mu, sigma = _encoder_outputs(
        call_student(
            lambda: student(images.clone(), generator=torch.Generator().manual_seed(0)),
            exercise,
            on_input,
            blocked=ENCODER_CLASSES,
        ),
        exercise,
        on_input,
        (3, k),
    )
    check_true(z.requires_grad, exercise, f"on {on_input}, z has no gradient: compute it with torch operations")
    with library_unavailable(exercise, *ENCODER_CLASSES):
        z.pow(2).sum().backward()
    for head in ("fc_mu", "fc_logvar"):
        grad = getattr(student, head).weight.grad
        check_true(
            grad is not None and float(grad.abs().sum()) > 0,
            exercise,
            f"the gradient of z did not reach {head}: z = mu + eps * sigma must be computed from both heads "
            "with torch operations (no .detach(), no torch.no_grad()), so that training moves both",
        )
    passed(exercise)


# ---------------------------------------------------------------- exercise 4: one training step of Variant II

VARIANT2_STEPS = 30  # steps of the overfit-one-batch check
VARIANT2_LR = 3e-3
VARIANT2_SIGMA_START = 0.05  # every image's sigma starts here (``start_sigma_at``), below the back view's target
VARIANT2_AZIMUTHS_DEG = (0.0, 90.0, 180.0, 190.0)  # a front, a side and two back views
# After the steps the back view's mean sigma (azimuth 180) must have risen by this factor from its start, and be
# this many times the front view's (the reference: 2.3x and 1.8x).
VARIANT2_RISE = 1.5
VARIANT2_BACK_OVER_FRONT = 1.4


def _variant2_setup():
    """E_I (Variant II, tiny sizes, sigma starting at 0.05), a frozen 'trained' E_P, one batch with azimuths."""
    config = tiny_config()
    torch.manual_seed(0)
    image_encoder, point_encoder = models.ProbabilisticImageEncoder(config), models.PointEncoder(config)
    image_encoder.start_sigma_at(VARIANT2_SIGMA_START)
    generator = torch.Generator().manual_seed(1)
    with torch.no_grad():
        # sigma differs from one latent dimension to another (L_div is on its mean over them)
        image_encoder.fc_logvar.bias.add_(0.6 * torch.randn(config.latent_dim, generator=generator))
    frozen_trained_point_encoder(point_encoder, generator)
    batch = {
        "image": torch.rand(4, 3, config.image_size, config.image_size, generator=generator),
        "points": torch.rand(4, config.n_points, 3, generator=generator) * 2 - 1,
        "azimuth": torch.tensor([math.radians(a) for a in VARIANT2_AZIMUTHS_DEG]),
    }
    return image_encoder, point_encoder, batch


def _variant2_loss(z, z_points, sigma, azimuth, lam, eta, delta, phi_o):
    """Eq. 3: the released code's L2 (mean) on the sampled z, plus lambda L_div on sigma averaged over k."""
    difference = torch.remainder(azimuth - phi_o + math.pi, 2 * math.pi) - math.pi  # wrapped into [-pi, pi)
    target = eta * torch.exp(-(difference**2) / delta**2)
    return ((z - z_points) ** 2).mean() + lam * ((sigma.mean(dim=1) - target) ** 2).mean()


def reference_variant2_step(image_encoder, point_encoder, batch, optimizer, generator, lam, eta, delta, phi_o):
    """The check's Variant II step: z_P from the frozen E_P (eval, no gradients), one sampled z, Eq. 3, Adam."""
    point_encoder.eval()
    with torch.no_grad():
        z_points = point_encoder(batch["points"])
    z, _, sigma = image_encoder(batch["image"], generator=generator)
    loss = _variant2_loss(z, z_points, sigma, batch["azimuth"], lam, eta, delta, phi_o)
    optimizer.zero_grad()
    loss.backward()
    optimizer.step()
    return loss.item()


def _variant2_hint(got: float, lam, eta, delta, phi_o) -> str:
    """Name the typical mistake a first loss matches (computed on a fresh copy of the check's networks)."""
    image_encoder, point_encoder, batch = _variant2_setup()
    generator = torch.Generator().manual_seed(2)
    with torch.no_grad():
        point_encoder.eval()
        z_points = point_encoder(batch["points"])
        z_train = point_encoder.train()(batch["points"])
        z, mu, sigma = image_encoder(batch["image"], generator=generator)
    azimuth = batch["azimuth"]
    wrapped = torch.remainder(azimuth - phi_o + math.pi, 2 * math.pi) - math.pi
    target = eta * torch.exp(-(wrapped**2) / delta**2)
    divergence = ((sigma.mean(dim=1) - target) ** 2).mean()
    variants = {
        "the latent loss on mu; Variant II matches the sampled z = mu + eps * sigma to z_P (that is what makes "
        "sigma cost something)": ((mu - z_points) ** 2).mean() + lam * divergence,
        "the latent loss without lambda * L_div": ((z - z_points) ** 2).mean(),
        "L_lm + L_div without the weight lambda": ((z - z_points) ** 2).mean() + divergence,
        "the L1 latent loss; Variant II uses the L2 loss (mean of (z - z_P)^2)": (z - z_points).abs().mean()
        + lam * divergence,
        "L_div on every latent dimension of sigma; average sigma over the k dimensions first": (
            (z - z_points) ** 2
        ).mean()
        + lam * ((sigma - target[:, None]) ** 2).mean(),
        "the L2 loss summed over the latent dimensions; the released code takes the mean over the batch and the "
        "dimensions": ((z - z_points) ** 2).sum(dim=1).mean() + lam * divergence,
        "a z_P from E_P's BatchNorm in training mode: run the frozen E_P in eval mode": ((z - z_train) ** 2).mean()
        + lam * divergence,
    }
    return matching_mistake(got, variants)


@single_threaded
def check_variant2_step(step) -> None:
    """Exercise 4: ``step(image_encoder, point_encoder, batch, optimizer, generator, lam, eta, delta, phi_o)``.

    One training step of Variant II (Eq. 3): z_P from the frozen E_P (eval mode, no gradients); one call of the
    probabilistic E_I with ``generator`` gives (z, mu, sigma); the loss is the L2 latent loss on the sampled z
    (the mean over the batch and the latent dimensions) plus lambda times L_div (``batch["azimuth"]``, sigma
    averaged over the latent dimensions, the wrapped difference); then zero_grad, backward, one optimiser step;
    it returns the loss as a float. On tiny networks (a batch of a front, a side and two back views, sigma
    starting at 0.05, Adam lr 3e-3, the paper's lambda = 5.5, eta = 0.2, delta = 20 deg, phi_o = 180 deg) the
    check verifies: the first 3 losses equal the reference step's; E_P's weights and BatchNorm statistics never
    move; after 30 steps the back view's mean sigma has risen at least 1.5x from its start and is at least 1.4x
    the front view's. While it runs, the library's losses, ``train.stage_loss`` and the check's own reference
    raise ``ExerciseError``.
    """
    exercise = "Exercise 4 (Variant II training step)"
    settings = {"lam": 5.5, "eta": 0.2, "delta": math.radians(20.0), "phi_o": math.pi}
    image_encoder, point_encoder, batch = _variant2_setup()
    reference_image, reference_point, _ = _variant2_setup()
    reference_optimizer = torch.optim.Adam(reference_image.parameters(), lr=VARIANT2_LR)
    reference_generator = torch.Generator().manual_seed(2)
    expected = [
        reference_variant2_step(
            reference_image, reference_point, batch, reference_optimizer, reference_generator, **settings
        )
        for _ in range(3)
    ]
    frozen_before = {name: value.clone() for name, value in point_encoder.state_dict().items()}
    image_before = {name: value.clone() for name, value in image_encoder.state_dict().items()}
    optimizer = torch.optim.Adam(image_encoder.parameters(), lr=VARIANT2_LR)
    generator = torch.Generator().manual_seed(2)
    on_input = (
        "tiny_config() encoders, 4 images at azimuths 0, 90, 180 and 190 deg, sigma starting at 0.05, Adam lr 3e-3, "
        "lambda 5.5, eta 0.2, delta 20 deg, phi_o 180 deg"
    )
    blocked = (losses.latent_l1, losses.latent_l2, *DIVERSITY_FUNCTIONS, reference_variant2_step)
    for index in range(VARIANT2_STEPS):
        point_encoder.train()  # what model.train() does to every submodule at the start of an epoch
        where = f"step {index + 1} on {on_input}"
        value = call_student(
            lambda: step(image_encoder, point_encoder, batch, optimizer, generator, **settings),
            exercise,
            where,
            blocked=blocked,
        )
        if isinstance(value, torch.Tensor):
            check_true(value.numel() == 1, exercise, f"on {where}, expected the loss (a float), got a tensor")
        try:
            got = float(value)
        except (TypeError, ValueError):
            raise ExerciseError(f"{exercise}: on {where}, expected the loss as a float, got {type(value)}") from None
        changed = [n for n, v in point_encoder.state_dict().items() if not torch.equal(frozen_before[n], v)]
        check_true(
            not changed,
            exercise,
            f"after {where}, these entries of the frozen E_P changed: {changed[:4]} (call point_encoder.eval() in "
            "the step, before computing z_P, and compute it under torch.no_grad())",
        )
        if index == 0:
            state = image_encoder.state_dict()
            check_true(
                any(not torch.equal(image_before[name], state[name]) for name in image_before),
                exercise,
                f"after {where}, no weight of E_I changed, so E_I did not learn: call optimizer.step() after "
                "backward()",
            )
        if index < 3 and abs(got - expected[index]) > 1e-4 * max(1.0, abs(expected[index])):
            hint = _variant2_hint(got, **settings) if index == 0 else ""
            if index > 0:
                hint = (
                    ": step 1 was right, so the update or the samples are wrong: zero the gradients before "
                    "backward(), and call image_encoder(images, generator=generator) once per step (each call "
                    "draws new eps)"
                )
            raise ExerciseError(
                f"{exercise}: on {where}, expected the loss {expected[index]:.6f} (the reference's steps 1-3: "
                f"{[round(v, 6) for v in expected]}), got {got:.6f}{hint}"
            )
    with torch.no_grad():
        sigma = image_encoder(batch["image"], sample=False)[2].mean(dim=1)
    front, back = float(sigma[0]), float(sigma[2])
    check_true(
        back >= VARIANT2_RISE * VARIANT2_SIGMA_START and back >= VARIANT2_BACK_OVER_FRONT * front,
        exercise,
        f"after {VARIANT2_STEPS} steps on {on_input}: expected the back view's mean sigma to rise from "
        f"{VARIANT2_SIGMA_START} to at least {VARIANT2_RISE * VARIANT2_SIGMA_START:.3f} and to be at least "
        f"{VARIANT2_BACK_OVER_FRONT}x the front view's, got back {back:.4f}, front {front:.4f} (is L_div in the "
        "loss, with the weight lambda?)",
    )
    passed(exercise)
