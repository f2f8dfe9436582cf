"""Checks for the exercises of ``notebooks/06_diverse_reconstructions.ipynb``.

- ``check_spread``  the spread of an image's K sampled reconstructions: the
  mean over the K(K-1)/2 unordered pairs of distinct samples of the tables'
  Chamfer x100 (each cloud box-normalised on its own, Euclidean
  nearest-neighbour distances, mean per direction, the two directions
  summed, no ICP), one number per image, as
  ``lmnet_lib.evaluation.mean_pairwise_chamfer`` computes it;
- ``check_back_front_ratio``  the mean of a per-image number over the back
  views (the *wrapped* azimuth difference to phi_o, the most occluded view,
  within half_width, edges included) divided by its mean over the front
  views (within half_width of phi_o + pi), None when there are no back or no
  front views, as ``lmnet_lib.evaluation.back_front_masks`` selects them.

Each check calls the student's function on small fixed inputs and raises
``ExerciseError`` with what was expected, on which input and what came back;
when the answer equals a typical mistake (all K*K ordered pairs, squared
distances, no box normalisation, one direction only, no x100; the plain
difference instead of the wrapped one, the ratio upside down, a strict < at
the edge, degrees mixed with radians...) the message says so. While the
student's code runs, the library's ``mean_pairwise_chamfer``,
``table_chamfer`` and Chamfer functions, and ``back_front_masks``,
``back_front_ratio`` and ``azimuth_difference``, raise ``ExerciseError``;
expected values come from them outside that guard and from cases worked out
by hand.
"""

from __future__ import annotations

import itertools
import math

import numpy as np
import torch

from lmnet_lib import conventions, evaluation, losses, metrics
from lmnet_lib.course.checks.common import (
    ExerciseError,
    call_student,
    check_array_close,
    check_close,
    check_true,
    passed,
    single_threaded,
)
from lmnet_lib.geometry import normalize_unit_box

SPREAD_FUNCTIONS = (
    evaluation.mean_pairwise_chamfer,
    metrics.table_chamfer,
    metrics.chamfer_distance,
    metrics.chamfer_unchecked,
    metrics._chamfer_brute,
    metrics._nearest_kdtree,
    metrics._nearest_chunked,
    metrics.nearest_neighbours,
    metrics.nearest_distances,
    losses.chamfer_loss,
    conventions.chamfer_terms,
    conventions.score,
)
RATIO_FUNCTIONS = (
    evaluation.back_front_masks,
    evaluation.back_front_ratio,
    evaluation.back_front_means,
    evaluation.back_front_ratio_interval,
    losses.azimuth_difference,
)


# ---------------------------------------------------------------- exercise 1: the spread of K samples


# Worked out by hand: one image, K = 2 clouds of 3 points on the x axis. A = {0, 0.2, 1}; B = {0, 0.7, 1} drawn twice
# as large and shifted by 3 (x = 3, 4.4, 5). Box-normalised: A = {-0.5, -0.3, 0.5}, B = {-0.5, 0.2, 0.5}.
# A -> B: 0, 0.2, 0 (mean 0.2 / 3); B -> A: 0, 0.3, 0 (mean 0.1). The table's Chamfer x100: 100 (0.2 + 0.3) / 3
# = 50 / 3.
SPREAD_GOLDEN = (
    torch.tensor(
        [[[[0.0, 0, 0], [0.2, 0, 0], [1.0, 0, 0]], [[3.0, 0, 0], [4.4, 0, 0], [5.0, 0, 0]]]], dtype=torch.float32
    ),
    50.0 / 3.0,
)
SPREAD_GOLDEN_INPUT = (
    "one image (P = 1) of K = 2 clouds on the x axis, A = {0, 0.2, 1} and B = {3, 4.4, 5} "
    "(B is {0, 0.7, 1} drawn twice as large and shifted by 3)"
)
SPREAD_GOLDEN_NOTE = (
    " (by hand: box-normalised, A = {-0.5, -0.3, 0.5} and B = {-0.5, 0.2, 0.5}; A -> B has the mean 0.2 / 3, "
    "B -> A the mean 0.3 / 3; (0.2 + 0.3) / 3 x 100 = 16.667)"
)


def _spread_cases() -> list:
    """(name, samples (P, K, N, 3) float32): K = 2, 3 and 5 noisy copies of a shape, each at its own scale, offset."""
    generator = torch.Generator().manual_seed(0)
    cases = []
    for k in (2, 3, 5):
        p, n = 3, 32
        base = torch.randn(p, 1, n, 3, generator=generator) * torch.tensor([1.0, 0.6, 0.3])
        noise = 0.15 * torch.randn(p, k, n, 3, generator=generator)
        scale = 0.5 + 1.5 * torch.rand(p, k, 1, 1, generator=generator)
        shift = torch.randn(p, k, 1, 3, generator=generator)
        samples = ((base + noise) * scale + shift).float()
        cases.append(
            (f"{p} images of K = {k} samples of {n} points each (float32, each at its own scale and offset)", samples)
        )
    return cases


def _directions(a: torch.Tensor, b: torch.Tensor, squared: bool = False) -> tuple:
    """Nearest-neighbour distances a -> b (P, N) and b -> a (P, M) of P pairs of clouds, float64."""
    d = torch.cdist(a.double(), b.double(), compute_mode="donot_use_mm_for_euclid_dist")
    if squared:
        d = d * d
    return d.min(dim=2).values, d.min(dim=1).values


SPREAD_MISTAKES = {
    "all pairs": "you averaged over all K*K ordered pairs, each sample with itself included (its Chamfer is 0), "
    "which gives (K-1)/K of the answer; average over the K(K-1)/2 pairs of distinct samples "
    "(itertools.combinations(range(K), 2))",
    "summed pairs": "you summed over the pairs; take their mean",
    "squared": "you used squared distances; the tables' Chamfer takes Euclidean ones (torch.cdist, not squared)",
    "no box": "you did not box-normalise the clouds; normalise each with normalize_unit_box first",
    "joint box": "you box-normalised the K samples of an image together; normalise each cloud on its own",
    "a -> b": "you took one direction only (sample a -> sample b); add the other direction (b -> a)",
    "b -> a": "you took one direction only (sample b -> sample a); add the other direction (a -> b)",
    "larger direction": "you took the larger of the two directions; the tables' Chamfer sums them",
    "mean of directions": "you averaged the two directions; the tables' Chamfer sums them",
    "max per direction": "you took the largest nearest-neighbour distance of each direction; take the mean over each "
    "direction's points",
    "no x100": "you forgot the x100 of the tables",
}


def _spread_variants(samples: torch.Tensor) -> dict:
    """The right spread ("right") and the usual wrong ones (keys of ``SPREAD_MISTAKES``): (P,) float64 arrays."""
    p, k = samples.shape[:2]
    samples = samples.double()
    own = normalize_unit_box(samples.reshape(p * k, -1, 3)).reshape(samples.shape)
    joint = normalize_unit_box(samples.reshape(p, -1, 3)).reshape(samples.shape)
    pairs = list(itertools.combinations(range(k), 2))
    per_pair = {}
    for i, j in pairs:
        ab, ba = _directions(own[:, i], own[:, j])
        squared_ab, squared_ba = _directions(own[:, i], own[:, j], squared=True)
        raw_ab, raw_ba = _directions(samples[:, i], samples[:, j])
        joint_ab, joint_ba = _directions(joint[:, i], joint[:, j])
        terms = {
            "right": ab.mean(1) + ba.mean(1),
            "squared": squared_ab.mean(1) + squared_ba.mean(1),
            "no box": raw_ab.mean(1) + raw_ba.mean(1),
            "joint box": joint_ab.mean(1) + joint_ba.mean(1),
            "a -> b": ab.mean(1),
            "b -> a": ba.mean(1),
            "larger direction": torch.maximum(ab.mean(1), ba.mean(1)),
            "mean of directions": (ab.mean(1) + ba.mean(1)) / 2,
            "max per direction": ab.amax(1) + ba.amax(1),
        }
        for name, value in terms.items():
            per_pair[name] = per_pair.get(name, 0) + value
    variants = {name: (100 * total / len(pairs)).numpy() for name, total in per_pair.items()}
    right = variants["right"]
    variants["all pairs"] = right * (k - 1) / k
    variants["summed pairs"] = right * len(pairs)
    variants["no x100"] = right / 100
    return variants


def _joined(hints: list) -> str:
    """ "; <hint>" for one hint, "; it matches several usual mistakes: (1) ... (2) ..." for more, "" for none."""
    if len(hints) == 1:
        return "; " + hints[0]
    if hints:
        return "; it matches several usual mistakes: " + " ".join(f"({i}) {h}." for i, h in enumerate(hints, 1))
    return ""


def _spread_hint(got: np.ndarray, samples: torch.Tensor) -> str:
    """Name the typical mistakes the answer matches, if any."""
    variants = _spread_variants(samples)
    right = variants.pop("right")
    hints = [
        SPREAD_MISTAKES[name]
        for name, value in variants.items()
        if not np.allclose(value, right, rtol=1e-4, atol=1e-4) and np.allclose(got, value, rtol=1e-4, atol=1e-4)
    ]
    return _joined(hints)


def _spread_answer(got, p: int, exercise: str, on_input: str) -> np.ndarray:
    """The student's answer must be a (P,) numpy float64 array."""
    check_true(
        not isinstance(got, torch.Tensor),
        exercise,
        f"on {on_input}, expected a numpy array, got a torch tensor: return it as .detach().double().numpy()",
    )
    check_true(
        isinstance(got, np.ndarray),
        exercise,
        f"on {on_input}, expected a numpy float64 array of shape ({p},), got {type(got).__name__}",
    )
    check_true(
        got.shape == (p,),
        exercise,
        f"on {on_input}, expected one number per image, an array of shape ({p},), got shape {got.shape}",
    )
    check_true(
        got.dtype == np.float64,
        exercise,
        f"on {on_input}, expected dtype float64, got {got.dtype}: convert with .astype(np.float64) "
        "(or .double() before .numpy())",
    )
    return got


@single_threaded
def check_spread(spread_fn) -> None:
    """Exercise 1: ``spread_fn(samples) -> (P,) numpy float64 array``, samples a (P, K, N, 3) tensor.

    For each image, the mean over the K(K-1)/2 unordered pairs of distinct
    samples of the tables' Chamfer x100 (each cloud box-normalised on its
    own, Euclidean nearest-neighbour distances, mean per direction, the two
    directions summed, no ICP). Checked on a pair of clouds worked out by
    hand (``SPREAD_GOLDEN``), then compared with
    ``lmnet_lib.evaluation.mean_pairwise_chamfer`` on 3 images of K = 2, 3
    and 5 samples. The library's ``mean_pairwise_chamfer``, ``table_chamfer``
    and Chamfer functions are unavailable while yours runs.
    """
    exercise = "Exercise 1 (spread)"
    samples, expected = SPREAD_GOLDEN
    got = call_student(lambda: spread_fn(samples.clone()), exercise, SPREAD_GOLDEN_INPUT, blocked=SPREAD_FUNCTIONS)
    got = _spread_answer(got, 1, exercise, SPREAD_GOLDEN_INPUT)
    check_close(
        got[0],
        expected,
        exercise,
        SPREAD_GOLDEN_INPUT,
        rel=1e-4,
        abs_=1e-4,
        hint=SPREAD_GOLDEN_NOTE + _spread_hint(got, samples),
    )
    for on_input, samples in _spread_cases():
        got = call_student(lambda: spread_fn(samples.clone()), exercise, on_input, blocked=SPREAD_FUNCTIONS)
        got = _spread_answer(got, samples.shape[0], exercise, on_input)
        expected = evaluation.mean_pairwise_chamfer(samples)
        try:
            check_array_close(got, expected, exercise, on_input, rtol=1e-4, atol=1e-4)
        except ExerciseError as error:
            raise ExerciseError(str(error) + _spread_hint(got, samples)) from None
    passed(exercise)  # prints "Exercise 1 (spread): all checks passed"


# ---------------------------------------------------------------- exercise 2: back and front views


def _radians(degrees) -> np.ndarray:
    return np.radians(np.asarray(degrees, dtype=np.float64))


def _ratio_cases() -> list:
    """(on_input, values, azimuth (radians), phi_o, half_width, note): the inputs of exercise 2.

    The expected answers come from ``back_front_masks`` (outside the guard);
    ``note`` is what the message adds on a mismatch (the answer worked out by
    hand, where there is one). No azimuth lies exactly half_width from a
    centre except in the edge case, where phi_o = pi and half_width = pi / 4
    make the edge exact in floating point (pi + pi / 4 - pi == pi / 4).
    """
    pi = math.pi
    grid = 7.5 + 15.0 * np.arange(24)  # never exactly 30 deg from 0, 180 or 350 deg
    grid_values = np.round(np.random.default_rng(0).uniform(0.5, 3.0, 24), 2)
    edge = np.array([pi, pi + pi / 4, pi - pi / 4, 0.3, 2 * pi - 0.25, pi / 2])
    return [
        (
            "values = [4, 2, 3, 1, 2, 100], azimuth = [180, 170, 200, 350, 10, 90] deg (in radians), "
            "phi_o = 180 deg, half_width = 30 deg",
            np.array([4.0, 2, 3, 1, 2, 100]),
            _radians([180, 170, 200, 350, 10, 90]),
            pi,
            pi / 6,
            " (by hand: the back views 180, 170 and 200 deg have the mean 3; the front views, within 30 deg of "
            "phi_o + 180 = 360 deg, are 350 AND 10 deg, with the mean 1.5; 3 / 1.5 = 2)",
        ),
        (
            "values = [8, 4, 4, 4, 2, 1, 3, 50], azimuth = [350, 355, 5, 30, 190, 200, 170, 100] deg, "
            "phi_o = 10 deg, half_width = 30 deg",
            np.array([8.0, 4, 4, 4, 2, 1, 3, 50]),
            _radians([350, 355, 5, 30, 190, 200, 170, 100]),
            math.radians(10.0),
            pi / 6,
            " (by hand: the back views 350, 355, 5 and 30 deg, across the 0 / 360 seam from 10 deg, have the mean "
            "5; the front views 190, 200 and 170 deg the mean 2; 5 / 2 = 2.5)",
        ),
        (
            "values = [1, 4, 4, 1, 2, 9], azimuth = [pi, pi + pi/4, pi - pi/4, 0.3, 2 pi - 0.25, pi/2], "
            "phi_o = pi, half_width = pi/4 (two back views exactly half_width from phi_o)",
            np.array([1.0, 4, 4, 1, 2, 9]),
            edge,
            pi,
            pi / 4,
            " (by hand: the back views pi, pi + pi/4 and pi - pi/4 (the edges count) have the mean 3; the front "
            "views 0.3 and 2 pi - 0.25 the mean 1.5; 3 / 1.5 = 2)",
        ),
        (
            "values = [1, 2, 3, 4, 5], azimuth = [180, 160, 200, 90, 270] deg, phi_o = 180 deg, half_width = 30 deg",
            np.array([1.0, 2, 3, 4, 5]),
            _radians([180, 160, 200, 90, 270]),
            pi,
            pi / 6,
            " (no azimuth is within 30 deg of phi_o + 180 = 360 deg: there are no front views)",
        ),
        (
            "values = [1, 2, 3, 4], azimuth = [190, 180, 90, 300] deg, phi_o = 10 deg, half_width = 30 deg",
            np.array([1.0, 2, 3, 4]),
            _radians([190, 180, 90, 300]),
            math.radians(10.0),
            pi / 6,
            " (no azimuth is within 30 deg of phi_o = 10 deg: there are no back views)",
        ),
        (
            "24 views at azimuth = 7.5, 22.5, ..., 352.5 deg (in radians), values = 24 numbers in [0.5, 3], "
            "phi_o = pi, half_width = pi/6 (everything in radians)",
            grid_values,
            _radians(grid),
            pi,
            pi / 6,
            "",
        ),
        (
            "the same 24 views, phi_o = 350 deg (in radians), half_width = pi/6",
            grid_values,
            _radians(grid),
            math.radians(350.0),
            pi / 6,
            "",
        ),
    ]


def _ratio_expected(values, azimuth, phi_o: float, half_width: float):
    """The library's answer: back and front views from ``back_front_masks``, then the ratio (None without either)."""
    back, front = evaluation.back_front_masks(azimuth, phi_o, half_width)
    if not back.any() or not front.any():
        return None
    return float(values[back].mean() / values[front].mean())


def _wrap(difference):
    return (difference + math.pi) % (2 * math.pi) - math.pi


def _masked_ratio(values, back, front):
    if not back.any() or not front.any():
        return None
    return float(values[back].mean() / values[front].mean())


RATIO_MISTAKES = {
    "plain": "your answer is what the plain difference azimuth - phi_o gives (no wrap, or a wrap by 360 on "
    "radians): wrap it into [-pi, pi) first, (d + pi) % (2 pi) - pi; 350 deg is 20 deg from 10 deg, not 340 deg",
    "upside down": "your ratio is upside down (front / back); the mean over the back views goes on top",
    "strict": "you left out the views exactly half_width away (a strict <); the edges count: "
    "|difference| <= half_width",
    "degrees vs radians": "you compared a difference in degrees with half_width in radians; keep both in radians",
    "radians vs degrees": "you compared a difference in radians with half_width in degrees; keep both in radians",
    "degrees to trig": "you passed degrees to np.sin / np.cos (or np.arctan2 of them); they take radians",
    "radians again": "you converted the azimuths with np.radians, but they are radians already",
}


def _ratio_variants(values, azimuth, phi_o: float, half_width: float) -> dict:
    """The usual wrong answers (keys of ``RATIO_MISTAKES``): floats, or None where they find no back or front views."""

    def ratio(difference=_wrap, within=lambda d: d <= half_width, angles=azimuth):
        back = within(np.abs(difference(angles - phi_o)))
        front = within(np.abs(difference(angles - (phi_o + math.pi))))
        return _masked_ratio(values, back, front)

    def degrees_to_trig(d):
        return np.arctan2(np.sin(np.degrees(d)), np.cos(np.degrees(d)))

    right = ratio()
    return {
        "plain": ratio(difference=lambda d: d),
        "upside down": None if right is None else 1.0 / right,
        "strict": ratio(within=lambda d: d < half_width),
        "degrees vs radians": ratio(difference=lambda d: np.degrees(_wrap(d))),
        "radians vs degrees": ratio(within=lambda d: d <= math.degrees(half_width)),
        "degrees to trig": ratio(difference=degrees_to_trig),
        "radians again": ratio(angles=np.radians(azimuth)),
    }


def _same(a, b) -> bool:
    if a is None or b is None:
        return a is None and b is None
    return math.isclose(a, b, rel_tol=1e-9, abs_tol=1e-12)


def _ratio_hint(got, expected, values, azimuth, phi_o: float, half_width: float) -> str:
    """Name the typical mistakes the answer matches, if any (those that give the right answer here are left out)."""
    hints = [
        RATIO_MISTAKES[name]
        for name, value in _ratio_variants(values, azimuth, phi_o, half_width).items()
        if not _same(value, expected) and _same(got, value)
    ]
    return _joined(hints)


def _as_number(got, exercise: str, on_input: str):
    """None, or the answer as a float."""
    if got is None:
        return None
    if isinstance(got, (str, bytes)):
        raise ExerciseError(f"{exercise}: on {on_input}, expected a number (or None), got {type(got).__name__} {got!r}")
    try:
        return float(np.asarray(got.detach().cpu() if isinstance(got, torch.Tensor) else got, dtype=np.float64))
    except (TypeError, ValueError):
        raise ExerciseError(
            f"{exercise}: on {on_input}, expected a number (or None), got {type(got).__name__} "
            f"{tuple(getattr(got, 'shape', ()))}"
        ) from None


def check_back_front_ratio(ratio_fn) -> None:
    """Exercise 2: ``ratio_fn(values, azimuth, phi_o, half_width) -> float or None``.

    values: (P,) numbers, one per image; azimuth: (P,) radians; phi_o (the
    most occluded view) and half_width: radians. The mean of ``values`` over
    the back views (the wrapped azimuth difference to phi_o within
    half_width, inclusive) divided by the mean over the front views (within
    half_width of phi_o + pi); None when there are no back or no front views.
    Checked on cases worked out by hand (phi_o = 180 deg with front views at
    350 and 10 deg; phi_o = 10 deg with back views across the 0 / 360 seam;
    views exactly half_width away; no front views; no back views), then
    compared with ``lmnet_lib.evaluation.back_front_masks`` on 24 views round
    the circle. The library's ``back_front_masks``, ``back_front_ratio`` and
    ``azimuth_difference`` are unavailable while yours runs.
    """
    exercise = "Exercise 2 (back / front ratio)"
    for on_input, values, azimuth, phi_o, half_width, note in _ratio_cases():
        got = call_student(
            lambda: ratio_fn(values.copy(), azimuth.copy(), phi_o, half_width),
            exercise,
            on_input,
            blocked=RATIO_FUNCTIONS,
            returns=False,
        )
        got = _as_number(got, exercise, on_input)
        expected = _ratio_expected(values, azimuth, phi_o, half_width)
        hint = _ratio_hint(got, expected, values, azimuth, phi_o, half_width)
        if expected is None:
            if got is not None:
                if math.isnan(got):
                    hint = (
                        hint + "; the mean of an empty selection is nan: return None when there are no back "
                        "or no front views"
                    )
                raise ExerciseError(f"{exercise}: on {on_input}, expected None{note}, got {got!r}{hint}")
            continue
        if got is None:
            raise ExerciseError(
                f"{exercise}: on {on_input}, expected {expected:.8g}, your function returned None (it found no "
                f"back or no front views, or a `return` is missing){note}{hint}"
            )
        check_close(got, expected, exercise, on_input, rel=1e-9, abs_=1e-12, hint=note + hint)
    passed(exercise)  # prints "Exercise 2 (back / front ratio): all checks passed"
