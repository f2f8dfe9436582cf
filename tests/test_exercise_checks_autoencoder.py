"""The checks of notebook 02's exercises.

For each exercise: the notebook's own solution passes; a submission that
calls the library's version fails (the library is unavailable inside the
check); typical wrong answers fail with a message that says what went wrong.
"""

from pathlib import Path

import pytest
import torch
from scipy.optimize import linear_sum_assignment
from scipy.spatial.distance import cdist
from torch import nn

from lmnet_lib import losses, metrics, models
from lmnet_lib.course.checks import ExerciseError, autoencoder
from lmnet_lib.course.exercises import solution_namespace

NOTEBOOK = Path(__file__).resolve().parents[1] / "notebooks" / "02_autoencoder.ipynb"
SOLUTIONS = [f"02_autoencoder_ex{k}_solution" for k in range(1, 4)]


@pytest.fixture(scope="module")
def solutions():
    return solution_namespace(NOTEBOOK, *SOLUTIONS)


def test_the_notebooks_solutions_pass(solutions, capsys):
    autoencoder.check_point_autoencoder(solutions["PointNetEncoder"], solutions["PointNetDecoder"])
    autoencoder.check_chamfer(solutions["chamfer"])
    autoencoder.check_emd(solutions["emd_assignment"])
    assert [line.split(":")[0] for line in capsys.readouterr().out.splitlines()] == [
        "Exercise 1 (point autoencoder)",
        "Exercise 2 (chamfer)",
        "Exercise 3 (emd)",
    ]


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


def test_not_implemented_propagates():
    def stub(*args, **kwargs):
        raise NotImplementedError("Exercise: replace this line with your code")

    for check, arguments in (
        (autoencoder.check_chamfer, (stub,)),
        (autoencoder.check_emd, (stub,)),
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
