"""Checks for the exercises of ``notebooks/06_diverse_reconstructions.ipynb``.

- ``check_spread``  the spread of an image's K sampled reconstructions: the
  mean over the K(K-1)/2 unordered pairs of distinct samples of the tables'
  Chamfer x100 (each cloud box-normalised on its own, Euclidean
  nearest-neighbour distances, mean per direction, the two directions
  summed, no ICP), one number per image, as
  ``lmnet_lib.evaluation.mean_pairwise_chamfer`` computes it;
- ``check_coverage``  the coverage of the hidden alternatives by K samples:
  each sample's nearest alternative by the tables' Chamfer, the share of
  the alternatives some sample is nearest to, and best-of-K (the smallest
  Chamfer of a sample to the true alternative), as
  ``lmnet_lib.evaluation.coverage_scores`` computes them;
- ``check_back_front_ratio``  (no longer an exercise of the notebook; kept for
  graders of older copies) the mean of a per-image number over the back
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


# ---------------------------------------------------------------- exercise 3: the coverage of the alternatives

COVERAGE_FUNCTIONS = (
    evaluation.coverage_scores,
    evaluation.image_coverage,
    evaluation.hidden_attribute_coverage,
)


def _line(n: int, axis: int, length: float = 1.0) -> torch.Tensor:
    points = torch.zeros(n, 3, dtype=torch.float64)
    points[:, axis] = torch.linspace(0.0, length, n, dtype=torch.float64)
    return points


def _coverage_golden() -> tuple:
    """A case worked out by hand: three alternatives, four samples; (samples, alternatives, true_index).

    The alternatives are 16-point clouds: a segment along x, a segment along y, and an L (half along x, half along
    y). The samples: the x segment drawn five times as large and moved far away (nearest to alternative 0 in each
    cloud's own unit box; without the box, nearest to the y segment); the y segment, slightly bent; the y segment
    again; and the x segment again, moved. Nearest: [0, 1, 1, 0]; coverage 2 / 3 (the L is
    never nearest); the true alternative is the L (index 2), so best-of-K is the smallest Chamfer to the L.
    """
    n = 16
    x_line, y_line = _line(n, 0), _line(n, 1)
    ell = torch.cat([_line(n // 2, 0, 0.5), _line(n // 2, 1, 0.5)])
    alternatives = torch.stack([x_line, y_line, ell]).float()
    bend = torch.zeros(n, 3, dtype=torch.float64)
    bend[:, 0] = 0.03 * torch.sin(torch.linspace(0.0, math.pi, n, dtype=torch.float64))
    samples = torch.stack([5.0 * x_line + torch.tensor([3.0, 7.0, -2.0]), y_line + bend, y_line, x_line + 0.2])
    return samples.float(), alternatives, 2


COVERAGE_GOLDEN_INPUT = (
    "K = 4 samples and A = 3 alternatives of 16 points (the alternatives: a segment along x, one along y, an L; "
    "the samples: the x segment five times as large and moved, the y segment bent a little, the y segment, the x "
    "segment moved), true_index = 2"
)
COVERAGE_GOLDEN_NOTE = (
    " (by hand: in each cloud's own unit box the samples are nearest to alternatives [0, 1, 1, 0]; two of the "
    "three alternatives are some sample's nearest, so the coverage is 2 / 3)"
)
COVERAGE_MISTAKES = {
    "per sample": "you divided by the number of samples K; the coverage is a share of the A alternatives",
    "count": "you returned how many alternatives are covered; return the share (divide by A)",
    "farthest": "you took each sample's farthest alternative (argmax); take the nearest (argmin of the Chamfer)",
    "no box": "you compared the clouds without the tables' unit box; use lmnet_lib.metrics.table_chamfer, which "
    "normalises each cloud on its own",
    "per alternative": "you took, for each alternative, its nearest sample; the coverage asks, for each sample, "
    "which alternative it is nearest to",
    "best over all": "best-of-K is the smallest Chamfer to the TRUE alternative, not to any alternative",
    "best mean": "best-of-K is the smallest Chamfer of a sample to the true alternative, not their mean",
    "best of nearest": "best-of-K looks at every sample, not only those nearest to the true alternative",
}


def _coverage_variants(samples: torch.Tensor, alternatives: torch.Tensor, true_index: int) -> dict:
    """The right answer ("right") and the usual wrong ones: {name: {"nearest", "coverage", "best_of_k"}}."""
    k, a = samples.shape[0], alternatives.shape[0]
    table = metrics.table_chamfer(samples.repeat_interleave(a, dim=0), alternatives.repeat(k, 1, 1)).view(k, a)
    raw = (
        metrics.chamfer_distance(
            samples.repeat_interleave(a, dim=0), alternatives.repeat(k, 1, 1), squared=False, reduction="mean"
        )
        .view(k, a)
        .double()
    )
    table = table.double()
    nearest = table.argmin(dim=1).tolist()
    right = {"nearest": nearest, "coverage": len(set(nearest)) / a, "best_of_k": float(table[:, true_index].min())}
    by_alternative = table.argmin(dim=0).tolist()
    covered_true = [j for j in range(k) if nearest[j] == true_index]
    variants = {
        "right": right,
        "per sample": dict(right, coverage=len(set(nearest)) / k),
        "count": dict(right, coverage=float(len(set(nearest)))),
        "farthest": dict(right, nearest=table.argmax(dim=1).tolist(), coverage=len(set(table.argmax(1).tolist())) / a),
        "no box": dict(right, nearest=raw.argmin(dim=1).tolist(), coverage=len(set(raw.argmin(1).tolist())) / a),
        "per alternative": dict(right, coverage=len(set(by_alternative)) / a),
        "best over all": dict(right, best_of_k=float(table.min())),
        "best mean": dict(right, best_of_k=float(table[:, true_index].mean())),
        "best of nearest": dict(
            right, best_of_k=float(table[covered_true, true_index].min()) if covered_true else float("inf")
        ),
    }
    return variants


def _same_answer(got: dict, other: dict) -> bool:
    return (
        list(got["nearest"]) == list(other["nearest"])
        and math.isclose(got["coverage"], other["coverage"], rel_tol=1e-6, abs_tol=1e-9)
        and math.isclose(got["best_of_k"], other["best_of_k"], rel_tol=1e-4, abs_tol=1e-4)
    )


NEAREST_MISTAKES = ("farthest", "no box")  # recognised by "nearest" alone: their distances may be on another scale


def _coverage_hint(got: dict, samples, alternatives, true_index) -> str:
    variants = _coverage_variants(samples, alternatives, true_index)
    right = variants.pop("right")
    hints = []
    for name, value in variants.items():
        if name in NEAREST_MISTAKES:
            matches = value["nearest"] != right["nearest"] and list(got["nearest"]) == value["nearest"]
        else:
            matches = not _same_answer(value, right) and _same_answer(got, value)
        if matches:
            hints.append(COVERAGE_MISTAKES[name])
    return _joined(hints)


def _coverage_answer(got, k: int, a: int, exercise: str, on_input: str) -> dict:
    """The student's answer: a dict with "nearest" (K ints in range), "coverage" and "best_of_k" (numbers)."""
    check_true(
        isinstance(got, dict) and {"nearest", "coverage", "best_of_k"} <= set(got),
        exercise,
        f'on {on_input}, expected a dict with "nearest", "coverage" and "best_of_k", got '
        f"{sorted(got) if isinstance(got, dict) else type(got).__name__}",
    )
    nearest = got["nearest"]
    nearest = nearest.tolist() if hasattr(nearest, "tolist") else list(nearest)
    check_true(
        len(nearest) == k and all(isinstance(j, (int, np.integer)) and 0 <= j < a for j in nearest),
        exercise,
        f'on {on_input}, expected "nearest" to be {k} alternative indices (ints from 0 to {a - 1}), one per sample, '
        f"got {nearest}",
    )
    answer = {"nearest": [int(j) for j in nearest]}
    for key in ("coverage", "best_of_k"):
        try:
            answer[key] = float(got[key])
        except (TypeError, ValueError):
            raise ExerciseError(
                f'{exercise}: on {on_input}, expected "{key}" to be a number, got {type(got[key]).__name__}'
            ) from None
    return answer


def _coverage_cases() -> list:
    """(on_input, samples (K, N, 3), alternatives (A, N, 3), true_index): noisy copies of random alternatives."""
    generator = torch.Generator().manual_seed(0)
    cases = []
    for k, a, true_index in ((5, 3, 1), (5, 2, 0), (3, 3, 2)):
        n = 48
        alternatives = torch.randn(a, n, 3, generator=generator) * torch.tensor([1.0, 0.5, 0.25])
        picks = torch.randint(a, (k,), generator=generator)
        samples = alternatives[picks] + 0.3 * torch.randn(k, n, 3, generator=generator)
        samples = samples * (0.5 + torch.rand(k, 1, 1, generator=generator)) + torch.randn(k, 1, 3, generator=generator)
        cases.append(
            (
                f"K = {k} noisy samples (each at its own scale and offset) of A = {a} random alternatives of {n} "
                f"points, true_index = {true_index}",
                samples.float(),
                alternatives.float(),
                true_index,
            )
        )
    return cases


@single_threaded
def check_coverage(coverage_fn) -> None:
    """Exercise 2: ``coverage_fn(samples, alternatives, true_index) -> {"nearest", "coverage", "best_of_k"}``.

    samples: (K, N, 3), the K answers for one image; alternatives: (A, N, 3), the same chair with each value of its
    hidden attribute; true_index: the chair's own value. "nearest": for each sample, the alternative it is nearest
    to by the tables' Chamfer (``lmnet_lib.metrics.table_chamfer``: each cloud in its own unit box); "coverage":
    the share of the A alternatives that some sample is nearest to; "best_of_k": the smallest Chamfer x100 of a
    sample to the true alternative. Checked on a case worked out by hand (``_coverage_golden``), then compared with
    ``lmnet_lib.evaluation.coverage_scores`` on three random cases. The library's ``coverage_scores``,
    ``image_coverage`` and ``hidden_attribute_coverage`` are unavailable while yours runs; ``table_chamfer`` is
    yours to use.
    """
    exercise = "Exercise 2 (coverage)"
    samples, alternatives, true_index = _coverage_golden()
    cases = [(COVERAGE_GOLDEN_INPUT, samples, alternatives, true_index, COVERAGE_GOLDEN_NOTE)]
    cases += [(*case, "") for case in _coverage_cases()]
    for on_input, samples, alternatives, true_index, note in cases:
        got = call_student(
            lambda: coverage_fn(samples.clone(), alternatives.clone(), true_index),
            exercise,
            on_input,
            blocked=COVERAGE_FUNCTIONS,
        )
        got = _coverage_answer(got, samples.shape[0], alternatives.shape[0], exercise, on_input)
        expected = evaluation.coverage_scores(samples, alternatives, true_index)
        hint = note + _coverage_hint(got, samples, alternatives, true_index)
        if got["nearest"] != expected["nearest"]:
            raise ExerciseError(
                f'{exercise}: on {on_input}, expected "nearest" = {expected["nearest"]}, got {got["nearest"]}{hint}'
            )
        check_close(got["coverage"], expected["coverage"], exercise, f'{on_input} ("coverage")', hint=hint)
        check_close(
            got["best_of_k"],
            expected["best_of_k"],
            exercise,
            f'{on_input} ("best_of_k")',
            rel=1e-4,
            abs_=1e-4,
            hint=hint,
        )
    passed(exercise)  # prints "Exercise 2 (coverage): all checks passed"
