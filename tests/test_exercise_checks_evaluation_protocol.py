"""The checks of notebook 03's exercises.

For each exercise: the notebook's own solution passes; a submission that
calls the library's version fails (the library is unavailable inside the
check); typical wrong answers fail with a message that says what went wrong.
"""

from pathlib import Path

import numpy as np
import pytest
from scipy.spatial import cKDTree
from test_exercise_checks_autoencoder import assert_passes

from lmnet_lib import conventions, metrics
from lmnet_lib.course.checks import ExerciseError, evaluation_protocol
from lmnet_lib.course.exercises import solution_namespace

NOTEBOOK = Path(__file__).resolve().parents[1] / "notebooks" / "03_evaluation_protocol.ipynb"


@pytest.fixture(scope="module")
def solutions():
    return solution_namespace(NOTEBOOK, *[f"03_evaluation_protocol_ex{k}_solution" for k in range(1, 4)])


def test_the_notebooks_solutions_pass(solutions, capsys):
    evaluation_protocol.check_kabsch(solutions["kabsch"])
    evaluation_protocol.check_icp(solutions["my_icp"], solutions["kabsch"])
    evaluation_protocol.check_convert(solutions["convert"])
    assert [line.split(":")[0] for line in capsys.readouterr().out.splitlines()] == [
        "Exercise 1 (kabsch)",
        "Exercise 2 (icp)",
        "Exercise 3 (convert)",
    ]


def library_icp(source, target, kabsch_step):
    aligned, transform = metrics.icp(source, target)
    return aligned, transform[:3, :3], transform[:3, 3]


@pytest.mark.parametrize(
    "check, arguments",
    [
        (evaluation_protocol.check_kabsch, (metrics.kabsch,)),
        (evaluation_protocol.check_icp, (library_icp, metrics.kabsch)),
        (evaluation_protocol.check_convert, (conventions.convert,)),
    ],
)
def test_calling_the_library_fails(check, arguments):
    with pytest.raises(ExerciseError, match="the library's version may not be called here"):
        check(*arguments)
    # restored afterwards
    rotation, translation = metrics.kabsch(np.eye(3), np.eye(3) + 1.0)
    assert np.allclose(rotation, np.eye(3)) and np.allclose(translation, 1.0)
    paper, released = conventions.CONVENTIONS["paper"], conventions.CONVENTIONS["released"]
    assert np.isclose(conventions.convert(5.40, paper, released), 0.054)


def test_not_implemented_propagates():
    def stub(*args, **kwargs):
        raise NotImplementedError("Exercise: replace this line with your code")

    for check, arguments in (
        (evaluation_protocol.check_kabsch, (stub,)),
        (evaluation_protocol.check_icp, (stub, stub)),
        (evaluation_protocol.check_convert, (stub,)),
    ):
        with pytest.raises(NotImplementedError):
            check(*arguments)


# ---------------------------------------------------------------- exercise 1: Kabsch


def kabsch_reference(source, target):
    s_mean, t_mean = source.mean(0), target.mean(0)
    u, _, vt = np.linalg.svd((source - s_mean).T @ (target - t_mean))
    d = np.sign(np.linalg.det(vt.T @ u.T))
    r = vt.T @ np.diag([1.0, 1.0, d]) @ u.T
    return r, t_mean - r @ s_mean


def kabsch_no_reflection_fix(source, target):
    s_mean, t_mean = source.mean(0), target.mean(0)
    u, _, vt = np.linalg.svd((source - s_mean).T @ (target - t_mean))
    r = vt.T @ u.T
    return r, t_mean - r @ s_mean


def kabsch_transposed(source, target):
    r, _ = kabsch_reference(source, target)
    return r.T, target.mean(0) - r.T @ source.mean(0)


def kabsch_wrong_translation(source, target):
    r, _ = kabsch_reference(source, target)
    return r, target.mean(0) - source.mean(0)


def test_kabsch_check(capsys):
    assert_passes(evaluation_protocol.check_kabsch, kabsch_reference, capsys)
    with pytest.raises(ExerciseError, match="reflection"):
        evaluation_protocol.check_kabsch(kabsch_no_reflection_fix)
    with pytest.raises(ExerciseError, match="transpose"):
        evaluation_protocol.check_kabsch(kabsch_transposed)
    with pytest.raises(ExerciseError, match=r"\(t = \(1, 2, 3\)\)"):
        evaluation_protocol.check_kabsch(kabsch_wrong_translation)
    with pytest.raises(ExerciseError, match="expected a tuple"):
        evaluation_protocol.check_kabsch(lambda s, t: kabsch_reference(s, t)[0])


# ---------------------------------------------------------------- exercise 2: ICP


def icp_reference(source, target, kabsch_step, max_iterations=100, tolerance=1e-10):
    tree = cKDTree(target)
    rotation, translation = np.eye(3), np.zeros(3)
    current, previous = source, np.inf
    for _ in range(max_iterations):
        distances, nearest = tree.query(current)
        if abs(previous - distances.mean()) < tolerance:
            break
        previous = distances.mean()
        r, t = kabsch_step(current, target[nearest])
        rotation, translation = r @ rotation, r @ translation + t
        current = source @ rotation.T + translation
    return current, rotation, translation


def icp_one_step(source, target, kabsch_step):
    return icp_reference(source, target, kabsch_step, max_iterations=1)


def icp_wrong_direction(source, target, kabsch_step):
    """Matches every target point with its nearest source point instead."""
    rotation, translation = np.eye(3), np.zeros(3)
    current = source
    for _ in range(50):
        nearest = cKDTree(current).query(target)[1]
        r, t = kabsch_step(current[nearest], target)
        rotation, translation = r @ rotation, r @ translation + t
        current = source @ rotation.T + translation
    return current, rotation, translation


def icp_no_composition(source, target, kabsch_step):
    aligned, _, _ = icp_reference(source, target, kabsch_step)
    r, t = kabsch_step(source, target[cKDTree(target).query(source)[1]])  # only the first step's motion
    return aligned, r, t


def test_icp_check_accepts_the_reference(capsys):
    evaluation_protocol.check_icp(icp_reference, kabsch_reference)
    assert capsys.readouterr().out.strip().endswith("all checks passed")


@pytest.mark.parametrize(
    "wrong, kabsch_fn, message",
    [
        (icp_one_step, kabsch_reference, "stopped after one Kabsch step"),
        (icp_wrong_direction, kabsch_reference, "kabsch_step got arrays of shapes"),
        (icp_no_composition, kabsch_reference, "not source @ R.T \\+ t"),
        (lambda s, t, k: (t[: len(s)], np.eye(3), np.zeros(3)), kabsch_reference, "never called kabsch_step"),
        (icp_reference, kabsch_transposed, "with your kabsch|check Exercise 1"),
    ],
)
def test_icp_check_rejects_wrong_answers(wrong, kabsch_fn, message):
    with pytest.raises(ExerciseError, match=message):
        evaluation_protocol.check_icp(wrong, kabsch_fn)


# ---------------------------------------------------------------- exercise 3: conventions


def convert_scale_only(value, source, target, n_points=None):
    return value * target.scale / source.scale


def convert_ignores_reduction(value, source, target, n_points=None):
    for field in ("normalize", "n_points", "align", "squared"):
        if getattr(source, field) != getattr(target, field):
            raise ValueError(field)
    return value * target.scale / source.scale


def test_convert_check_accepts_the_library_algorithm_written_out(capsys):
    def convert(value, source, target, n_points=None):
        for field in ("normalize", "n_points", "align", "squared"):
            if getattr(source, field) != getattr(target, field):
                raise ValueError(field)
        ratios = [t / s for s, t in zip(source.weights, target.weights)]
        if not np.isclose(*ratios):
            raise ValueError("weights")
        factor = target.scale / source.scale * ratios[0]
        if source.reduction != target.reduction:
            if n_points is None:
                raise ValueError("n_points")
            factor *= n_points if target.reduction == "sum" else 1 / n_points
        return value * factor

    assert_passes(evaluation_protocol.check_convert, convert, capsys)


@pytest.mark.parametrize(
    "wrong, message",
    [
        (convert_scale_only, "expected 0.00146484|expected ValueError"),
        (convert_ignores_reduction, "a sum over 1024 points is 1024 x the mean"),
        (lambda value, source, target, n_points=None: value, "expected 0.054"),
    ],
)
def test_convert_check_rejects_wrong_answers(wrong, message):
    with pytest.raises(ExerciseError, match=message):
        evaluation_protocol.check_convert(wrong)
