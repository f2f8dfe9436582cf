"""Checks for the exercises of ``notebooks/04_diversity_loss.ipynb``.

- ``check_target_sigma``   the target standard deviation
  eta * exp(-dphi^2 / delta^2) with the *wrapped* azimuth difference dphi,
  compared with ``lmnet_lib.losses.target_sigma``;
- ``check_diversity_loss`` L_div = mean over the batch of
  (mean_k(sigma) - target)^2, compared with ``lmnet_lib.losses.diversity_loss``
  (value and gradient);
- ``check_mixture_target`` (optional exercise) a mixture of Gaussian bumps
  for several occluded azimuths, compared with values computed by hand.

Each check calls the student's function on small fixed inputs and raises
``ExerciseError`` with what was expected, on which input and what came back;
when the answer equals a typical mistake (the plain difference instead of the
wrapped one, a factor 2 in the exponent, sigma not averaged over the latent
dimensions first...) the message says so.
"""

from __future__ import annotations

import math

import numpy as np
import torch

from lmnet_lib.exercise_checks.common import ExerciseError, check_array_close, check_true, passed
from lmnet_lib.losses import diversity_loss, target_sigma

# Azimuths (degrees) that cover the circle and both sides of the 0 / 360 seam.
AZIMUTHS_DEG = (0.0, 5.0, 10.0, 30.0, 90.0, 170.0, 180.0, 190.0, 300.0, 340.0, 350.0, 359.5)
# (eta, delta in degrees, phi_o in degrees): the paper's setting and two where the wrap matters.
TARGET_CASES = ((0.2, 20.0, 180.0), (0.2, 20.0, 10.0), (0.5, 40.0, 350.0))


def _call(function, exercise: str, on_input: str, *args):
    """Call the student's function; turn its errors into a message that names the input."""
    try:
        return function(*args)
    except NotImplementedError:
        raise
    except Exception as error:
        raise ExerciseError(f"{exercise}: on {on_input}, your function raised {type(error).__name__}: {error}") from error


def _check_tensor(got, shape: tuple, exercise: str, on_input: str) -> None:
    if got is None:
        raise ExerciseError(f"{exercise}: on {on_input}, your function returned None (did you forget `return`?)")
    check_true(isinstance(got, torch.Tensor), exercise,
               f"on {on_input}, expected a torch tensor, got {type(got).__name__}")
    check_true(tuple(got.shape) == shape, exercise,
               f"on {on_input}, expected shape {shape}, got {tuple(got.shape)}")


def _plain_target(phi, eta, delta, phi_o):
    return eta * torch.exp(-((phi - phi_o) ** 2) / delta ** 2)


def _target_hint(got, phi, eta, delta, phi_o) -> str:
    """Name the typical mistake the answer matches, if any."""
    got = got.detach().double()
    wrapped = target_sigma(phi, eta, delta, phi_o, wrap=True)
    variants = {
        "your values are those of the plain difference phi - phi_o; wrap it into [-pi, pi] first "
        "(350 deg is 20 deg away from 10 deg, not 340 deg)": _plain_target(phi, eta, delta, phi_o),
        "your exponent has an extra factor 2 (exp(-dphi^2 / (2 delta^2))); the paper's Eq. 2 has none":
            wrapped ** 0.5 * eta ** 0.5,
        "you left out eta (the height of the bump)": wrapped / eta,
    }
    for hint, values in variants.items():
        if torch.allclose(got, values.double(), rtol=1e-5, atol=1e-9):
            return "; " + hint
    return ""


def check_target_sigma(student_target_sigma) -> None:
    """Exercise 1: ``target_sigma(phi, eta, delta, phi_o) -> tensor`` like phi.

    phi: (P,) azimuths in radians; eta, delta, phi_o: floats (radians).
    Compared with ``lmnet_lib.losses.target_sigma(..., wrap=True)`` on twelve
    azimuths around the circle for the paper's setting (phi_o = 180 deg) and
    two where the 0 / 360 seam matters (phi_o = 10 deg and 350 deg).
    """
    exercise = "Exercise 1 (target sigma)"
    phi = torch.tensor(np.radians(AZIMUTHS_DEG), dtype=torch.float64)
    for eta, delta_deg, phi_o_deg in TARGET_CASES:
        delta, phi_o = math.radians(delta_deg), math.radians(phi_o_deg)
        on_input = (f"phi = {list(AZIMUTHS_DEG)} deg (in radians), eta = {eta}, delta = {delta_deg} deg, "
                    f"phi_o = {phi_o_deg} deg")
        got = _call(student_target_sigma, exercise, on_input, phi.clone(), eta, delta, phi_o)
        _check_tensor(got, tuple(phi.shape), exercise, on_input)
        expected = target_sigma(phi, eta, delta, phi_o, wrap=True)
        try:
            check_array_close(got.detach().double(), expected, exercise, on_input, rtol=1e-5, atol=1e-9)
        except ExerciseError as error:
            raise ExerciseError(str(error) + _target_hint(got, phi, eta, delta, phi_o)) from None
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
        "average sigma over the latent dimensions first, as the released code does":
            ((sigma - target[:, None]) ** 2).mean(),
        "you summed over the batch; take the mean": ((sigma.mean(dim=1) - target) ** 2).sum(),
        "you forgot the square": (sigma.mean(dim=1) - target).abs().mean(),
        "your target uses the plain difference phi - phi_o; use the wrapped one":
            ((sigma.mean(dim=1) - plain) ** 2).mean(),
    }
    for hint, value in variants.items():
        if math.isclose(got, float(value), rel_tol=1e-6, abs_tol=1e-12):
            return "; " + hint
    return ""


def check_diversity_loss(student_diversity_loss) -> None:
    """Exercise 2: ``diversity_loss(sigma, phi, eta, delta, phi_o) -> 0-d tensor``.

    sigma: (B, k) predicted standard deviations; phi: (B,) radians.
    Compared with ``lmnet_lib.losses.diversity_loss(..., wrap=True)`` on a
    fixed (5, 4) sigma, for phi_o = 180 deg and phi_o = 10 deg; the gradient
    with respect to sigma must match too (the loss trains the encoder).
    """
    exercise = "Exercise 2 (diversity loss)"
    base_sigma, azimuth = _loss_inputs()
    for eta, delta_deg, phi_o_deg in ((0.2, 20.0, 180.0), (0.2, 20.0, 10.0)):
        delta, phi_o = math.radians(delta_deg), math.radians(phi_o_deg)
        on_input = (f"sigma of shape (5, 4), phi = [0, 175, 185, 15, 355] deg, eta = {eta}, "
                    f"delta = {delta_deg} deg, phi_o = {phi_o_deg} deg")
        sigma = base_sigma.clone().requires_grad_(True)
        got = _call(student_diversity_loss, exercise, on_input, sigma, azimuth.clone(), eta, delta, phi_o)
        _check_tensor(got, (), exercise, on_input)
        reference_sigma = base_sigma.clone().requires_grad_(True)
        expected = diversity_loss(reference_sigma, azimuth, eta, delta, phi_o, wrap=True)
        try:
            check_array_close(got.detach().double(), expected.detach(), exercise, on_input, rtol=1e-6, atol=1e-12)
        except ExerciseError as error:
            raise ExerciseError(str(error) + _loss_hint(float(got.detach()), base_sigma, azimuth, eta, delta, phi_o)) from None
        check_true(got.requires_grad, exercise,
                   f"on {on_input}, your loss has no gradient with respect to sigma (did you use numpy or .item()?)")
        got.backward()
        expected.backward()
        check_true(sigma.grad is not None, exercise, f"on {on_input}, no gradient reached sigma")
        check_array_close(sigma.grad, reference_sigma.grad, exercise, f"{on_input} (the gradient d L_div / d sigma)",
                          rtol=1e-6, atol=1e-12)
    passed(exercise)


def _bump(difference_deg: float, delta_deg: float) -> float:
    return math.exp(-(difference_deg / delta_deg) ** 2)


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
        (20.0, eta * (1.0 * _bump(20.0, delta) + 0.5 * _bump(160.0, delta))),   # 0.2 / e at the first bump
        (340.0, eta * (1.0 * _bump(20.0, delta) + 0.5 * _bump(160.0, delta))),  # across the seam: 20 deg from 0
        (90.0, eta * (1.0 * _bump(90.0, delta) + 0.5 * _bump(90.0, delta))),    # half way: almost 0
        (180.0, eta * (1.0 * _bump(180.0, delta) + 0.5 * 1.0)),                 # the smaller bump: 0.1
        (200.0, eta * (1.0 * _bump(160.0, delta) + 0.5 * _bump(20.0, delta))),
    ]


def check_mixture_target(student_mixture_target) -> None:
    """Optional exercise 3: ``mixture_target(phi, phi_os, weights, eta, delta) -> tensor`` like phi.

    phi: (P,) radians; phi_os: a sequence of occluded azimuths (radians);
    weights: one weight per occluded azimuth. Checked on hand-computed values
    for two bumps (0 deg weight 1, 180 deg weight 0.5), for two overlapping
    ones (150 and 210 deg: they add up), and against
    ``lmnet_lib.losses.target_sigma`` for a single bump of weight 1.
    """
    exercise = "Exercise 3 (mixture target)"
    # Two overlapping bumps (150 and 210 deg): at 180 deg both are 30 deg away and add up.
    phi_mid = torch.tensor(np.radians([180.0, 150.0]), dtype=torch.float64)
    expected_mid = torch.tensor([0.2 * (_bump(30.0, 20.0) + _bump(30.0, 20.0)),
                                 0.2 * (_bump(0.0, 20.0) + _bump(60.0, 20.0))], dtype=torch.float64)
    on_input = "phi = [180, 150] deg, phi_os = (150, 210) deg, weights = (1.0, 1.0), eta = 0.2, delta = 20 deg"
    got = _call(student_mixture_target, exercise, on_input, phi_mid.clone(), (math.radians(150.0), math.radians(210.0)),
                (1.0, 1.0), 0.2, math.radians(20.0))
    _check_tensor(got, tuple(phi_mid.shape), exercise, on_input)
    try:
        check_array_close(got.detach().double(), expected_mid, exercise, on_input, rtol=1e-6, atol=1e-12)
    except ExerciseError as error:
        raise ExerciseError(str(error) + "; where two bumps overlap, a mixture adds them up") from None
    cases = mixture_cases()
    phi = torch.tensor(np.radians([c[0] for c in cases]), dtype=torch.float64)
    expected = torch.tensor([c[1] for c in cases], dtype=torch.float64)
    on_input = (f"phi = {[c[0] for c in cases]} deg, phi_os = (0, 180) deg, weights = (1.0, 0.5), "
                "eta = 0.2, delta = 20 deg")
    got = _call(student_mixture_target, exercise, on_input, phi.clone(), (0.0, math.pi), (1.0, 0.5), 0.2,
                math.radians(20.0))
    _check_tensor(got, tuple(phi.shape), exercise, on_input)
    try:
        check_array_close(got.detach().double(), expected, exercise, on_input, rtol=1e-6, atol=1e-12)
    except ExerciseError as error:
        hint = ""
        if math.isclose(float(got.detach()[3]), 0.0, abs_tol=1e-6):
            hint = "; at 340 deg you got about 0: wrap the difference to each occluded azimuth"
        raise ExerciseError(str(error) + hint) from None
    phi_all = torch.tensor(np.radians(AZIMUTHS_DEG), dtype=torch.float64)
    on_input = f"phi = {list(AZIMUTHS_DEG)} deg, one bump phi_os = (180,) deg, weights = (1.0,), eta = 0.2, delta = 20 deg"
    got = _call(student_mixture_target, exercise, on_input, phi_all.clone(), (math.pi,), (1.0,), 0.2, math.radians(20.0))
    _check_tensor(got, tuple(phi_all.shape), exercise, on_input)
    check_array_close(got.detach().double(), target_sigma(phi_all, 0.2, math.radians(20.0), math.pi), exercise,
                      on_input + " (one bump must equal Eq. 2's target)", rtol=1e-6, atol=1e-12)
    passed(exercise)
