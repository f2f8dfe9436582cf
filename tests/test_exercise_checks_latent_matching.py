"""The checks of notebook 03's exercises: a right answer passes, typical wrong ones fail with a useful message."""

import pytest

from lmnet_lib.exercise_checks import ExerciseError
from lmnet_lib.exercise_checks import latent_matching


# ---------------------------------------------------------------- exercise 1: parameter count


def parameters_reference(config):
    total, channels = 0, 3
    for out_channels, _, kernel in config.image_encoder_layers:
        total += kernel * kernel * channels * out_channels + out_channels
        channels = out_channels
    fc_in = channels * config.feature_map_size ** 2
    return total + fc_in * config.latent_dim + config.latent_dim


def parameters_no_biases(config):
    total, channels = 0, 3
    for out_channels, _, kernel in config.image_encoder_layers:
        total += kernel * kernel * channels * out_channels
        channels = out_channels
    return total + channels * config.feature_map_size ** 2 * config.latent_dim


def parameters_convs_only(config):
    total, channels = 0, 3
    for out_channels, _, kernel in config.image_encoder_layers:
        total += kernel * kernel * channels * out_channels + out_channels
        channels = out_channels
    return total


def test_parameter_check_accepts_the_reference(capsys):
    assert latent_matching.check_parameter_count(parameters_reference) is None
    assert capsys.readouterr().out.strip().endswith("all checks passed")


@pytest.mark.parametrize("wrong, message", [
    (parameters_no_biases, "not the biases"),
    (parameters_convs_only, "convolutions only"),
    (lambda config: float(parameters_reference(config)), "expected an int"),
    (lambda config: parameters_reference(config) + 1, "k\\*k\\*c_in\\*c_out"),
    (lambda config: None, "returned None"),
])
def test_parameter_check_rejects_wrong_answers(wrong, message):
    with pytest.raises(ExerciseError, match=message):
        latent_matching.check_parameter_count(wrong)


# ---------------------------------------------------------------- exercise 2: latent losses


def l1_reference(z_image, z_points, reduction="mean"):
    error = (z_image - z_points).abs()
    return error.mean() if reduction == "mean" else error.sum(dim=1).mean()


def l2_reference(z_image, z_points, reduction="mean"):
    error = (z_image - z_points) ** 2
    return error.mean() if reduction == "mean" else error.sum(dim=1).mean()


def l2_norm_not_squared(z_image, z_points, reduction="mean"):
    return (z_image - z_points).norm(dim=1).mean()


def l1_without_abs(z_image, z_points, reduction="mean"):
    error = z_image - z_points
    return error.mean().abs() if reduction == "mean" else error.sum(dim=1).abs().mean()


def l1_sums_batch(z_image, z_points, reduction="mean"):
    error = (z_image - z_points).abs()
    return error.mean() if reduction == "mean" else error.sum()


def l1_detached(z_image, z_points, reduction="mean"):
    return l1_reference(z_image, z_points, reduction).detach()


def test_latent_check_accepts_the_reference(capsys):
    assert latent_matching.check_latent_losses(l1_reference, l2_reference) is None
    assert capsys.readouterr().out.strip().endswith("all checks passed")


@pytest.mark.parametrize("l1, l2, message", [
    (l1_reference, l2_norm_not_squared, "not squared"),
    (l1_without_abs, l2_reference, "absolute value"),
    (l1_sums_batch, l2_reference, "summed over the batch"),
    (l2_reference, l2_reference, "L2 error"),
    (lambda z_image, z_points, reduction="mean": l1_reference(z_image, z_points, "mean"), l2_reference, "reduction='mean'"),
    (l1_detached, l2_reference, "no gradient"),
    (lambda z_image, z_points, reduction="mean": l1_reference(z_image, z_points, reduction).reshape(1), l2_reference, "0-d"),
    (lambda z_image, z_points, reduction="mean": None, l2_reference, "returned None"),
])
def test_latent_check_rejects_wrong_answers(l1, l2, message):
    with pytest.raises(ExerciseError, match=message):
        latent_matching.check_latent_losses(l1, l2)


# ---------------------------------------------------------------- exercise 3: freeze


def freeze_reference(module):
    for parameter in module.parameters():
        parameter.requires_grad_(False)
    module.eval()

    def train(mode=True):  # model.train() calls this on every child: stay in eval mode
        return module

    module.train = train
    return module


def freeze_with_hook(module):
    for parameter in module.parameters():
        parameter.requires_grad_(False)
    module.eval()

    def stay_in_eval(m, args):  # runs before every forward; must return None (else it replaces the input)
        m.eval()

    module.register_forward_pre_hook(stay_in_eval)
    return module


def freeze_grad_only(module):
    for parameter in module.parameters():
        parameter.requires_grad_(False)
    return module


def freeze_eval_once(module):
    freeze_grad_only(module)
    module.eval()  # undone by the next model.train()
    return module


def freeze_eval_only(module):
    module.eval()
    module.train = lambda mode=True: module
    return module


@pytest.mark.parametrize("solution", [freeze_reference, freeze_with_hook])
def test_freeze_check_accepts_correct_solutions(solution, capsys):
    assert latent_matching.check_freeze(solution) is None
    assert capsys.readouterr().out.strip().endswith("all checks passed")


@pytest.mark.parametrize("wrong, message", [
    (freeze_grad_only, "BatchNorm in training mode"),
    (freeze_eval_once, "BatchNorm in training mode"),
    (freeze_eval_only, "still have requires_grad=True"),
    (lambda module: 1 / 0, "raised ZeroDivisionError"),
])
def test_freeze_check_rejects_wrong_answers(wrong, message):
    with pytest.raises(ExerciseError, match=message):
        latent_matching.check_freeze(wrong)


def test_not_implemented_passes_through():
    def stub(*args, **kwargs):
        raise NotImplementedError

    for check, arguments in ((latent_matching.check_parameter_count, (stub,)),
                             (latent_matching.check_latent_losses, (stub, stub)),
                             (latent_matching.check_freeze, (stub,))):
        with pytest.raises(NotImplementedError):
            check(*arguments)
