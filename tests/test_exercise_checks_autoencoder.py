"""The checks of notebook 02's exercises: a right answer passes, typical wrong ones fail with a useful message."""

import numpy as np
import pytest
import torch

from lmnet_lib.exercise_checks import ExerciseError
from lmnet_lib.exercise_checks import autoencoder


def assert_passes(check, answer, capsys):
    """A right answer: the check returns None and prints that everything passed."""
    assert check(answer) is None
    assert capsys.readouterr().out.strip().endswith("all checks passed")


def chamfer_reference(x, y, squared=True, reduction="sum"):
    d = torch.cdist(x, y)
    if squared:
        d = d * d
    reduce = torch.sum if reduction == "sum" else torch.mean
    return reduce(d.min(dim=1).values) + reduce(d.min(dim=0).values)


def chamfer_one_direction(x, y, squared=True, reduction="sum"):
    d = torch.cdist(x, y)
    d = d * d if squared else d
    reduce = torch.sum if reduction == "sum" else torch.mean
    return reduce(d.min(dim=1).values)


def chamfer_ignores_squared(x, y, squared=True, reduction="sum"):
    return chamfer_reference(x, y, True, reduction)


def chamfer_pooled_mean(x, y, squared=True, reduction="sum"):
    d = torch.cdist(x, y)
    d = d * d if squared else d
    both = torch.cat([d.min(dim=1).values, d.min(dim=0).values])
    return both.sum() if reduction == "sum" else both.mean()


def chamfer_numpy(x, y, squared=True, reduction="sum"):
    return torch.tensor(float(chamfer_reference(x, y, squared, reduction).detach()))


def test_chamfer_check_accepts_the_reference(capsys):
    assert_passes(autoencoder.check_chamfer, chamfer_reference, capsys)


@pytest.mark.parametrize("wrong, message", [
    (chamfer_one_direction, "only the x -> y direction"),
    (chamfer_ignores_squared, "squared=True"),
    (chamfer_pooled_mean, "each direction on its own"),
    (chamfer_numpy, "no gradient"),
    (lambda x, y, squared=True, reduction="sum": chamfer_reference(x, y, squared, reduction).reshape(1), "0-d"),
    (lambda x, y, squared=True, reduction="sum": None, "returned None"),
])
def test_chamfer_check_rejects_wrong_answers(wrong, message):
    with pytest.raises(ExerciseError, match=message):
        autoencoder.check_chamfer(wrong)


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
    assert_passes(autoencoder.check_kabsch, kabsch_reference, capsys)
    with pytest.raises(ExerciseError, match="reflection"):
        autoencoder.check_kabsch(kabsch_no_reflection_fix)
    with pytest.raises(ExerciseError, match="transpose"):
        autoencoder.check_kabsch(kabsch_transposed)
    with pytest.raises(ExerciseError, match=r"\(t; t = mean"):
        autoencoder.check_kabsch(kabsch_wrong_translation)
    with pytest.raises(ExerciseError, match="expected a tuple"):
        autoencoder.check_kabsch(lambda s, t: kabsch_reference(s, t)[0])


def test_not_implemented_propagates():
    def stub(*args, **kwargs):
        raise NotImplementedError("Exercise: replace this line with your code")

    for check in (autoencoder.check_chamfer, autoencoder.check_kabsch):
        with pytest.raises(NotImplementedError):
            check(stub)
