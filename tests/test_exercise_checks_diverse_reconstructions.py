"""The checks of notebook 06's exercises.

For each exercise: a reference solution passes (the notebook's own solutions
are these, written as a student's cell); a submission that calls the
library's version fails (the library is unavailable inside the check);
typical wrong answers fail with a message that says what went wrong.
"""

import itertools
import math

import numpy as np
import pytest
import torch

from lmnet_lib import evaluation, losses, metrics
from lmnet_lib.course.checks import ExerciseError, diverse_reconstructions
from lmnet_lib.geometry import normalize_unit_box

# ---------------------------------------------------------------- the reference solutions (the notebook's cells)


def my_spread(samples):
    """(P,) float64: for each image, the mean table Chamfer x100 over the K(K-1)/2 pairs of its K samples."""
    samples = samples.detach().double()
    p, k = samples.shape[:2]
    pairs = [(a, b) for a in range(k) for b in range(a + 1, k)]  # the K(K-1)/2 pairs of distinct samples
    total = torch.zeros(p, dtype=torch.float64)
    for a, b in pairs:
        x = normalize_unit_box(samples[:, a])  # (P, N, 3): each cloud in its own unit box
        y = normalize_unit_box(samples[:, b])
        d = torch.cdist(x, y)  # (P, N, N) Euclidean distances
        total += d.min(dim=2).values.mean(dim=1) + d.min(dim=1).values.mean(dim=1)  # mean per direction, summed
    return (100 * total / len(pairs)).numpy()


def my_back_front_ratio(values, azimuth, phi_o, half_width):
    """Mean of values over the back views / mean over the front views (radians); None without either."""
    values = np.asarray(values, dtype=np.float64)
    azimuth = np.asarray(azimuth, dtype=np.float64)

    def wrapped(difference):
        return (difference + math.pi) % (2 * math.pi) - math.pi  # into [-pi, pi)

    back = np.abs(wrapped(azimuth - phi_o)) <= half_width
    front = np.abs(wrapped(azimuth - (phi_o + math.pi))) <= half_width
    if not back.any() or not front.any():
        return None
    return float(values[back].mean() / values[front].mean())


def test_the_notebooks_solutions_pass(capsys):
    assert diverse_reconstructions.check_spread(my_spread) is None
    assert diverse_reconstructions.check_back_front_ratio(my_back_front_ratio) is None
    assert capsys.readouterr().out.splitlines() == [
        "Exercise 1 (spread): all checks passed",
        "Exercise 2 (back / front ratio): all checks passed",
    ]


@pytest.mark.parametrize(
    "check, answer",
    [
        (diverse_reconstructions.check_spread, lambda samples: evaluation.mean_pairwise_chamfer(samples)),
        (
            diverse_reconstructions.check_spread,
            lambda samples: np.mean(
                [
                    metrics.table_chamfer(samples[:, a], samples[:, b]).double().numpy()
                    for a, b in itertools.combinations(range(samples.shape[1]), 2)
                ],
                axis=0,
            ),
        ),
        (
            diverse_reconstructions.check_spread,
            lambda samples: np.mean(
                [
                    100
                    * metrics.chamfer_distance(
                        normalize_unit_box(samples[:, a].double()),
                        normalize_unit_box(samples[:, b].double()),
                        squared=False,
                        reduction="mean",
                    ).numpy()
                    for a, b in itertools.combinations(range(samples.shape[1]), 2)
                ],
                axis=0,
            ),
        ),
        (
            diverse_reconstructions.check_back_front_ratio,
            lambda values, azimuth, phi_o, half_width: evaluation.back_front_ratio(values, azimuth, phi_o),
        ),
        (
            diverse_reconstructions.check_back_front_ratio,
            lambda values, azimuth, phi_o, half_width: (lambda back, front: values[back].mean() / values[front].mean())(
                *evaluation.back_front_masks(azimuth, phi_o, half_width)
            ),
        ),
        (
            diverse_reconstructions.check_back_front_ratio,
            lambda values, azimuth, phi_o, half_width: (lambda back, front: values[back].mean() / values[front].mean())(
                np.abs([losses.azimuth_difference(a, phi_o) for a in azimuth]) <= half_width,
                np.abs([losses.azimuth_difference(a, phi_o + math.pi) for a in azimuth]) <= half_width,
            ),
        ),
    ],
)
def test_calling_the_library_fails(check, answer):
    with pytest.raises(ExerciseError, match="the library's version may not be called here"):
        check(answer)
    # restored afterwards
    samples = torch.rand(2, 3, 16, 3, generator=torch.Generator().manual_seed(0))
    assert evaluation.mean_pairwise_chamfer(samples).shape == (2,)
    assert evaluation.back_front_ratio([2.0, 1.0], [math.pi, 0.0], math.pi) == pytest.approx(2.0)
    assert losses.azimuth_difference(math.radians(350.0), math.radians(10.0)) == pytest.approx(math.radians(-20.0))


def test_not_implemented_propagates():
    def stub(*args, **kwargs):
        raise NotImplementedError("Exercise: replace this line with your code")

    for check in (diverse_reconstructions.check_spread, diverse_reconstructions.check_back_front_ratio):
        with pytest.raises(NotImplementedError):
            check(stub)


# ---------------------------------------------------------------- exercise 1: the spread of K samples


def make_spread(pairs="distinct", squared=False, box="own", directions="sum", per_direction="mean", scale=100.0):
    """A spread with one of the usual mistakes."""

    def spread(samples):
        p, k, n, _ = samples.shape
        samples = samples.double()
        if box == "own":
            samples = normalize_unit_box(samples.reshape(p * k, n, 3)).reshape(p, k, n, 3)
        elif box == "joint":
            samples = normalize_unit_box(samples.reshape(p, k * n, 3)).reshape(p, k, n, 3)
        chosen = itertools.combinations(range(k), 2) if pairs != "all" else itertools.product(range(k), repeat=2)
        values = []
        for a, b in chosen:
            d = torch.cdist(samples[:, a], samples[:, b])
            d = d * d if squared else d
            reduce = (lambda t: t.amax(dim=1)) if per_direction == "max" else (lambda t: t.mean(dim=1))
            ab, ba = reduce(d.min(dim=2).values), reduce(d.min(dim=1).values)
            values.append({"sum": ab + ba, "one": ab, "max": torch.maximum(ab, ba), "mean": (ab + ba) / 2}[directions])
        stacked = torch.stack(values)
        return (scale * (stacked.sum(0) if pairs == "sum" else stacked.mean(0))).numpy()

    return spread


def test_spread_accepts_another_right_answer(capsys):
    def spread_per_image(samples):
        out = []
        for clouds in samples:
            clouds = [normalize_unit_box(c.double().numpy()) for c in clouds]
            pair_values = []
            for x, y in itertools.combinations(clouds, 2):
                d = np.linalg.norm(x[:, None] - y[None], axis=-1)
                pair_values.append(100 * (d.min(1).mean() + d.min(0).mean()))
            out.append(np.mean(pair_values))
        return np.array(out)

    diverse_reconstructions.check_spread(make_spread())
    diverse_reconstructions.check_spread(spread_per_image)
    assert capsys.readouterr().out == "Exercise 1 (spread): all checks passed\n" * 2


@pytest.mark.parametrize(
    "wrong, message",
    [
        (make_spread(pairs="all"), r"all K\*K ordered pairs.*\(K-1\)/K"),
        (make_spread(pairs="sum"), "summed over the pairs"),
        (make_spread(squared=True), "squared distances"),
        (make_spread(box="none"), "did not box-normalise"),
        (make_spread(box="joint"), "normalise each cloud on its own"),
        (make_spread(directions="one"), "one direction only"),
        (make_spread(directions="max"), "the larger of the two directions"),
        (make_spread(directions="mean"), "averaged the two directions"),
        (make_spread(per_direction="max"), "largest nearest-neighbour distance of each direction"),
        (make_spread(scale=1.0), "forgot the x100"),
    ],
)
def test_spread_explains_typical_mistakes(wrong, message):
    with pytest.raises(ExerciseError, match=message) as error:
        diverse_reconstructions.check_spread(wrong)
    assert str(error.value).startswith("Exercise 1 (spread): on ")


def test_spread_states_the_hand_worked_case():
    with pytest.raises(ExerciseError, match=r"expected 16\.6666.*by hand"):
        diverse_reconstructions.check_spread(lambda samples: make_spread()(samples) + 1.0)


@pytest.mark.parametrize(
    "wrong, message",
    [
        (lambda samples: torch.from_numpy(my_spread(samples)), "got a torch tensor"),
        (lambda samples: my_spread(samples).astype(np.float32), "expected dtype float64, got float32"),
        (lambda samples: my_spread(samples)[:, None], r"expected one number per image, an array of shape \(1,\)"),
        (lambda samples: list(my_spread(samples)), "expected a numpy float64 array of shape"),
        (lambda samples: None, "returned None"),
    ],
)
def test_spread_checks_the_output(wrong, message):
    with pytest.raises(ExerciseError, match=message):
        diverse_reconstructions.check_spread(wrong)


def test_spread_reports_a_crash_with_its_input():
    with pytest.raises(ExerciseError, match="on one image .* raised RuntimeError"):
        diverse_reconstructions.check_spread(lambda samples: samples.reshape(5, 7).numpy())


def test_spread_hand_case_and_hints_agree_with_the_library():
    samples, expected = diverse_reconstructions.SPREAD_GOLDEN
    assert evaluation.mean_pairwise_chamfer(samples) == pytest.approx([expected], rel=1e-5)
    for _, samples in diverse_reconstructions._spread_cases():
        variants = diverse_reconstructions._spread_variants(samples)
        assert np.allclose(variants["right"], evaluation.mean_pairwise_chamfer(samples), rtol=1e-5)
        # every mistake but the sum over the pairs (with K = 2 there is one pair) is told apart from the right answer
        alike = {k for k, v in variants.items() if np.allclose(v, variants["right"], rtol=1e-3)}
        assert alike == ({"right", "summed pairs"} if samples.shape[1] == 2 else {"right"})


# ---------------------------------------------------------------- exercise 2: back and front views


def make_ratio(difference="wrapped", upside_down=False, strict=False, units="radians", empty="none"):
    """A back / front ratio with one of the usual mistakes."""

    def ratio(values, azimuth, phi_o, half_width):
        def distance(d):
            if difference == "plain":
                return np.abs(d)
            if difference == "wrap by 360":
                return np.abs((d + 180) % 360 - 180)
            if units == "degrees to trig":
                return np.abs(np.arctan2(np.sin(np.degrees(d)), np.cos(np.degrees(d))))
            wrapped = (d + math.pi) % (2 * math.pi) - math.pi
            return np.abs(np.degrees(wrapped)) if units == "degrees vs radians" else np.abs(wrapped)

        limit = math.degrees(half_width) if units == "radians vs degrees" else half_width
        within = (lambda x: x < limit) if strict else (lambda x: x <= limit)
        back = within(distance(azimuth - phi_o))
        front = within(distance(azimuth - (phi_o + math.pi)))
        if not back.any() or not front.any():
            return None if empty == "none" else math.nan  # what the mean of an empty selection gives
        if upside_down:
            back, front = front, back
        return float(values[back].mean() / values[front].mean())

    return ratio


def ratio_atan2(values, azimuth, phi_o, half_width):
    """Another right answer: the wrapped difference via atan2."""
    back = np.abs(np.arctan2(np.sin(azimuth - phi_o), np.cos(azimuth - phi_o))) <= half_width
    front = np.abs(np.arctan2(np.sin(azimuth - phi_o - math.pi), np.cos(azimuth - phi_o - math.pi))) <= half_width
    if not back.any() or not front.any():
        return None
    return values[back].mean() / values[front].mean()  # a numpy float is fine


def ratio_in_degrees(values, azimuth, phi_o, half_width):
    """Another right answer: everything in degrees, wrapped by 360."""
    azimuth, phi_o, half_width = np.degrees(azimuth), math.degrees(phi_o), math.degrees(half_width)
    back = np.abs((azimuth - phi_o + 180) % 360 - 180) <= half_width
    front = np.abs((azimuth - phi_o) % 360 - 180) <= half_width
    if not back.any() or not front.any():
        return None
    return float(values[back].mean() / values[front].mean())


def ratio_torch(values, azimuth, phi_o, half_width):
    """Another right answer: torch, and the front views as those at least pi - half_width from phi_o."""
    d = torch.as_tensor(azimuth) - phi_o
    d = torch.remainder(d + math.pi, 2 * math.pi) - math.pi
    back, front = d.abs() <= half_width, d.abs() >= math.pi - half_width
    if not back.any() or not front.any():
        return None
    values = torch.as_tensor(values)
    return (values[back].mean() / values[front].mean()).item()


@pytest.mark.parametrize("right", [make_ratio(), ratio_atan2, ratio_in_degrees, ratio_torch])
def test_ratio_accepts_right_answers(right, capsys):
    diverse_reconstructions.check_back_front_ratio(right)
    assert capsys.readouterr().out == "Exercise 2 (back / front ratio): all checks passed\n"


@pytest.mark.parametrize(
    "wrong, message",
    [
        (make_ratio(difference="plain"), "plain difference"),
        (make_ratio(difference="wrap by 360"), "plain difference .*a wrap by 360 on radians"),
        (make_ratio(upside_down=True), r"upside down \(front / back\)"),
        (make_ratio(strict=True), "exactly half_width away .*strict <"),
        (make_ratio(units="degrees vs radians"), "difference in degrees with half_width in radians"),
        (make_ratio(units="radians vs degrees"), "difference in radians with half_width in degrees"),
        (make_ratio(units="degrees to trig"), "passed degrees to np.sin / np.cos"),
        (lambda values, azimuth, *args: my_back_front_ratio(values, np.radians(azimuth), *args), "radians already"),
        (make_ratio(empty="nan"), "mean of an empty selection is nan"),
    ],
)
def test_ratio_explains_typical_mistakes(wrong, message):
    with pytest.raises(ExerciseError, match=message) as error:
        diverse_reconstructions.check_back_front_ratio(wrong)
    assert str(error.value).startswith("Exercise 2 (back / front ratio): on ")


def plain_away_from_180(values, azimuth, phi_o, half_width):
    """Right for phi_o = 180 deg (the first case), the plain difference otherwise."""
    ratio = my_back_front_ratio if phi_o == math.pi else make_ratio(difference="plain")
    return ratio(values, azimuth, phi_o, half_width)


def test_ratio_names_the_cases_it_fails_on():
    with pytest.raises(ExerciseError, match="phi_o = 180 deg.*expected 2, got 3.*350 AND 10 deg"):
        diverse_reconstructions.check_back_front_ratio(make_ratio(difference="plain"))
    with pytest.raises(ExerciseError, match="phi_o = 10 deg.*expected 2.5, got 2 .*across the 0 / 360 seam"):
        diverse_reconstructions.check_back_front_ratio(plain_away_from_180)
    with pytest.raises(ExerciseError, match="expected None .*no front views.*got 7.0"):
        diverse_reconstructions.check_back_front_ratio(
            lambda values, azimuth, phi_o, half_width: my_back_front_ratio(values, azimuth, phi_o, half_width) or 7.0
        )
    with pytest.raises(
        ExerciseError, match=r"returned None \(it found no back or no front views, or a `return` is missing\)"
    ):
        diverse_reconstructions.check_back_front_ratio(lambda values, azimuth, phi_o, half_width: None)
    with pytest.raises(ExerciseError, match="expected a number \\(or None\\), got str"):
        diverse_reconstructions.check_back_front_ratio(lambda values, azimuth, phi_o, half_width: "2.0")


def test_ratio_cases_agree_with_the_hand_values_and_the_library():
    cases = diverse_reconstructions._ratio_cases()
    expected = [diverse_reconstructions._ratio_expected(*case[1:5]) for case in cases]
    assert expected[:5] == [2.0, 2.5, 2.0, None, None]
    for (_, values, azimuth, phi_o, half_width, _), want in zip(cases, expected):
        if half_width == pytest.approx(evaluation.FRONT_BACK_HALF_WIDTH):  # no view on an edge: the default agrees
            assert evaluation.back_front_ratio(values, azimuth, phi_o) == (
                None if want is None else pytest.approx(want)
            )
    # the edge case: two back views exactly half_width = pi/4 from phi_o = pi, in floating point too
    _, values, azimuth, phi_o, half_width, _ = cases[2]
    assert azimuth[1] - phi_o == half_width and phi_o - azimuth[2] == half_width
    back, front = evaluation.back_front_masks(azimuth, phi_o, half_width)
    assert back.tolist() == [True, True, True, False, False, False]
    assert front.tolist() == [False, False, False, True, True, False]


# ---------------------------------------------------------------- exercise 2: the coverage score (notebook 06 today)


def my_coverage(samples, alternatives, true_index):
    """The notebook's solution."""
    a = alternatives.shape[0]
    distance = torch.stack([metrics.table_chamfer(sample.expand_as(alternatives), alternatives) for sample in samples])
    nearest = distance.argmin(dim=1).tolist()
    return {"nearest": nearest, "coverage": len(set(nearest)) / a, "best_of_k": float(distance[:, true_index].min())}


def make_coverage(mistake):
    """my_coverage with one of the usual mistakes."""

    def coverage(samples, alternatives, true_index):
        k, a = samples.shape[0], alternatives.shape[0]
        if mistake == "no box":
            distance = torch.stack(
                [
                    metrics.chamfer_distance(
                        sample.expand_as(alternatives), alternatives, squared=False, reduction="mean"
                    )
                    for sample in samples
                ]
            )
        else:
            distance = torch.stack(
                [metrics.table_chamfer(sample.expand_as(alternatives), alternatives) for sample in samples]
            )
        nearest = (distance.argmax(dim=1) if mistake == "farthest" else distance.argmin(dim=1)).tolist()
        coverage = len(set(nearest)) / a
        if mistake == "per sample":
            coverage = len(set(nearest)) / k
        elif mistake == "count":
            coverage = float(len(set(nearest)))
        elif mistake == "per alternative":
            coverage = len(set(distance.argmin(dim=0).tolist())) / a
        best = float(distance[:, true_index].min())
        if mistake == "best over all":
            best = float(distance.min())
        elif mistake == "best mean":
            best = float(distance[:, true_index].mean())
        return {"nearest": nearest, "coverage": coverage, "best_of_k": best}

    return coverage


def test_the_coverage_solution_passes(capsys):
    assert diverse_reconstructions.check_coverage(my_coverage) is None
    assert capsys.readouterr().out.splitlines() == ["Exercise 2 (coverage): all checks passed"]


@pytest.mark.parametrize(
    "mistake, message",
    [
        ("per sample", "you divided by the number of samples K"),
        ("count", "return the share"),
        ("farthest", "farthest alternative"),
        ("no box", "without the tables' unit box"),
        ("per alternative", "for each alternative, its nearest sample"),
        ("best over all", "not to any alternative"),
        ("best mean", "not their mean"),
    ],
)
def test_the_usual_coverage_mistakes_are_named(mistake, message):
    with pytest.raises(ExerciseError, match=message):
        diverse_reconstructions.check_coverage(make_coverage(mistake))


def test_the_coverage_check_refuses_the_library_and_bad_shapes():
    with pytest.raises(ExerciseError, match="the library's version may not be called here"):
        diverse_reconstructions.check_coverage(evaluation.coverage_scores)
    samples = torch.rand(3, 8, 3, generator=torch.Generator().manual_seed(0))
    assert evaluation.coverage_scores(samples, samples[:2], 0)["coverage"] > 0  # restored afterwards
    with pytest.raises(ExerciseError, match='expected a dict with "nearest"'):
        diverse_reconstructions.check_coverage(lambda s, a, t: [0] * len(s))
    with pytest.raises(ExerciseError, match='expected "nearest" to be 4 alternative indices'):
        diverse_reconstructions.check_coverage(lambda s, a, t: {"nearest": [0], "coverage": 1.0, "best_of_k": 0.0})
    with pytest.raises(NotImplementedError):
        diverse_reconstructions.check_coverage(lambda *args: (_ for _ in ()).throw(NotImplementedError()))
