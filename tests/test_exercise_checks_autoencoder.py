"""The checks of notebook 02's exercises.

For each exercise: the notebook's own solution passes; a submission that
calls the library's version fails (the library is unavailable inside the
check); typical wrong answers fail with a message that says what went wrong.
"""

from pathlib import Path

import numpy as np
import pytest
import torch
from scipy.optimize import linear_sum_assignment
from scipy.spatial import cKDTree
from scipy.spatial.distance import cdist
from torch import nn

from lmnet_lib import conventions, losses, metrics, models
from lmnet_lib.course.checks import ExerciseError, autoencoder
from lmnet_lib.course.exercises import solution_namespace

NOTEBOOK = Path(__file__).resolve().parents[1] / "notebooks" / "02_autoencoder.ipynb"
SOLUTIONS = [f"02_autoencoder_ex{k}_solution" for k in range(1, 7)]


@pytest.fixture(scope="module")
def solutions():
    return solution_namespace(NOTEBOOK, *SOLUTIONS)


def test_the_notebooks_solutions_pass(solutions, capsys):
    autoencoder.check_point_autoencoder(solutions["PointNetEncoder"], solutions["PointNetDecoder"])
    autoencoder.check_chamfer(solutions["chamfer"])
    autoencoder.check_emd(solutions["emd_assignment"])
    autoencoder.check_kabsch(solutions["kabsch"])
    autoencoder.check_icp(solutions["my_icp"], solutions["kabsch"])
    autoencoder.check_convert(solutions["convert"])
    assert [line.split(":")[0] for line in capsys.readouterr().out.splitlines()] == [
        "Exercise 1 (point autoencoder)",
        "Exercise 2 (chamfer)",
        "Exercise 3 (emd)",
        "Exercise 4 (kabsch)",
        "Exercise 5 (icp)",
        "Exercise 6 (convert)",
    ]


def library_icp(source, target, kabsch_step):
    aligned, transform = metrics.icp(source, target)
    return aligned, transform[:3, :3], transform[:3, 3]


@pytest.mark.parametrize(
    "check, arguments",
    [
        (autoencoder.check_point_autoencoder, (models.PointEncoder, models.PointDecoder)),
        (
            autoencoder.check_chamfer,
            (
                lambda x, y, squared=True, reduction="sum": metrics.chamfer_distance(
                    x, y, squared=squared, reduction=reduction
                ),
            ),
        ),
        (
            autoencoder.check_chamfer,
            (
                lambda x, y, squared=True, reduction="sum": (
                    losses.chamfer_loss(x[None], y[None]) * (len(x) if reduction == "sum" else 1)
                ),
            ),
        ),
        (autoencoder.check_emd, (lambda x, y: float(metrics.emd(x, y)),)),
        (autoencoder.check_kabsch, (metrics.kabsch,)),
        (autoencoder.check_icp, (library_icp, metrics.kabsch)),
        (autoencoder.check_convert, (conventions.convert,)),
    ],
)
def test_calling_the_library_fails(check, arguments):
    with pytest.raises(ExerciseError, match="the library's version may not be called here"):
        check(*arguments)
    # restored afterwards
    assert float(metrics.chamfer_distance(torch.zeros(1, 3), torch.ones(1, 3))) == 6.0
    assert (
        models.PointEncoder.__init__ is not None
        and models.count_parameters(models.PointDecoder(autoencoder.tiny_config())) > 0
    )


def test_a_subclass_of_the_library_model_fails():
    class Sneaky(models.PointEncoder):
        pass

    class SneakyDecoder(models.PointDecoder):
        def __init__(self, config):
            nn.Module.__init__(self)
            self.inner = models.PointDecoder.__new__(models.PointDecoder)

    with pytest.raises(ExerciseError, match="may not be called here"):
        autoencoder.check_point_autoencoder(Sneaky, SneakyDecoder)


# ---------------------------------------------------------------- exercise 1: E_P and D_P


def make_encoder(pool="max", bn=True, relu_last=True, order="conv-bn-relu"):
    class Encoder(nn.Module):
        def __init__(self, config):
            super().__init__()
            layers, channels = [], 3
            widths = config.point_encoder_widths
            for index, width in enumerate(widths):
                block = [nn.Conv1d(channels, width, 1)]
                if bn:
                    block.append(nn.BatchNorm1d(width))
                if relu_last or index < len(widths) - 1:
                    block.insert(1 if order == "conv-relu-bn" else len(block), nn.ReLU())
                layers += block
                channels = width
            self.layers = nn.Sequential(*layers)

        def forward(self, points):
            features = self.layers(points.transpose(1, 2))
            return {"max": features.amax(dim=2), "mean": features.mean(dim=2), "sum": features.sum(dim=2)}[pool]

    return Encoder


def make_decoder(reshape="points", bn_out=False):
    class Decoder(nn.Module):
        def __init__(self, config):
            super().__init__()
            layers, size = [], config.latent_dim
            for width in config.decoder_widths:
                layers += [nn.Linear(size, width), nn.BatchNorm1d(width), nn.ReLU()]
                size = width
            layers.append(nn.Linear(size, config.n_points * 3))
            if bn_out:
                layers.append(nn.BatchNorm1d(config.n_points * 3))
            self.layers = nn.Sequential(*layers)
            self.n = config.n_points

        def forward(self, z):
            out = self.layers(z)
            if reshape == "points":
                return out.view(len(z), self.n, 3)
            return out.view(len(z), 3, self.n).transpose(1, 2)

    return Decoder


def test_point_autoencoder_accepts_the_reference(capsys):
    autoencoder.check_point_autoencoder(make_encoder(), make_decoder())
    assert capsys.readouterr().out.strip().endswith("all checks passed")


@pytest.mark.parametrize(
    "encoder, decoder, message",
    [
        (make_encoder(pool="mean"), make_decoder(), "MEAN of the per-point features"),
        (make_encoder(pool="sum"), make_decoder(), "expected z = the coordinate-wise max"),
        (make_encoder(bn=False), make_decoder(), "Conv1d/Linear layers alone: add a BatchNorm1d"),
        (make_encoder(relu_last=False), make_decoder(), "negative entries"),
        (
            make_encoder(order="conv-relu-bn"),
            make_decoder(),
            "negative entries|Conv1d\\(kernel 1\\) -> BatchNorm1d -> ReLU",
        ),
        (make_encoder(), make_decoder(reshape="channels"), "reshaped the N\\*3 outputs as \\(B, 3, N\\)"),
        (make_encoder(), make_decoder(bn_out=True), "output layer must be linear"),
    ],
)
def test_point_autoencoder_rejects_wrong_answers(encoder, decoder, message):
    with pytest.raises(ExerciseError, match=message):
        autoencoder.check_point_autoencoder(encoder, decoder)


# ---------------------------------------------------------------- exercise 2: Chamfer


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


@pytest.mark.parametrize(
    "wrong, message",
    [
        (chamfer_one_direction, "only the x -> y direction"),
        (chamfer_ignores_squared, "squared=True"),
        (chamfer_pooled_mean, "each direction on its own"),
        (chamfer_numpy, "no gradient"),
        (lambda x, y, squared=True, reduction="sum": chamfer_reference(x, y, squared, reduction).reshape(1), "0-d"),
        (lambda x, y, squared=True, reduction="sum": None, "returned None"),
    ],
)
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
    with pytest.raises(ExerciseError, match=r"\(t = \(1, 2, 3\)\)"):
        autoencoder.check_kabsch(kabsch_wrong_translation)
    with pytest.raises(ExerciseError, match="expected a tuple"):
        autoencoder.check_kabsch(lambda s, t: kabsch_reference(s, t)[0])


def test_not_implemented_propagates():
    def stub(*args, **kwargs):
        raise NotImplementedError("Exercise: replace this line with your code")

    for check, arguments in (
        (autoencoder.check_chamfer, (stub,)),
        (autoencoder.check_kabsch, (stub,)),
        (autoencoder.check_emd, (stub,)),
        (autoencoder.check_icp, (stub, stub)),
        (autoencoder.check_convert, (stub,)),
        (autoencoder.check_point_autoencoder, (stub, stub)),
    ):
        with pytest.raises(NotImplementedError):
            check(*arguments)


# ---------------------------------------------------------------- exercise 3: EMD


def emd_reference(x, y):
    if x.shape != y.shape:
        raise ValueError("sizes")
    cost = cdist(x, y)
    rows, cols = linear_sum_assignment(cost)
    return float(cost[rows, cols].mean())


def test_emd_check_accepts_the_reference(capsys):
    assert_passes(autoencoder.check_emd, emd_reference, capsys)


@pytest.mark.parametrize(
    "wrong, message",
    [
        (lambda x, y: float(cdist(x, y).min(axis=1).mean()), "0.9 cannot be matched twice"),
        (lambda x, y: emd_reference(x, y) * len(x), "1.9 is the total"),
        (
            lambda x, y: (
                float((lambda c: c[linear_sum_assignment(c**2)].mean())(cdist(x, y)))
                if len(x) > 2
                else emd_reference(x, y)
            ),
            "minimises the squared distances",
        ),
        (lambda x, y: float(cdist(x, y)[linear_sum_assignment(cdist(x, y))].mean()), "expected ValueError"),
    ],
)
def test_emd_check_rejects_wrong_answers(wrong, message):
    with pytest.raises(ExerciseError, match=message):
        autoencoder.check_emd(wrong)


# ---------------------------------------------------------------- exercise 5: ICP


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
    autoencoder.check_icp(icp_reference, kabsch_reference)
    assert capsys.readouterr().out.strip().endswith("all checks passed")


@pytest.mark.parametrize(
    "wrong, kabsch_fn, message",
    [
        (icp_one_step, kabsch_reference, "stopped after one Kabsch step"),
        (icp_wrong_direction, kabsch_reference, "kabsch_step got arrays of shapes"),
        (icp_no_composition, kabsch_reference, "not source @ R.T \\+ t"),
        (lambda s, t, k: (t[: len(s)], np.eye(3), np.zeros(3)), kabsch_reference, "never called kabsch_step"),
        (icp_reference, kabsch_transposed, "with your kabsch|check Exercise 4"),
    ],
)
def test_icp_check_rejects_wrong_answers(wrong, kabsch_fn, message):
    with pytest.raises(ExerciseError, match=message):
        autoencoder.check_icp(wrong, kabsch_fn)


# ---------------------------------------------------------------- exercise 6: conventions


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

    assert_passes(autoencoder.check_convert, convert, capsys)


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
        autoencoder.check_convert(wrong)
