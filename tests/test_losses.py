"""Latent matching and diversity losses against hand-computed values."""

import math

import pytest
import torch

from lmnet_lib.losses import azimuth_difference, chamfer_loss, diversity_loss, latent_l1, latent_l2, target_sigma


def test_latent_losses_by_hand():
    z_image = torch.tensor([[1.0, 2.0, 3.0], [0.0, 0.0, 0.0]])
    z_points = torch.tensor([[1.0, 0.0, 1.0], [1.0, -1.0, 0.0]])
    # |diff| = [[0, 2, 2], [1, 1, 0]]: total 6 over 6 entries, per-example sums 4 and 2.
    assert latent_l1(z_image, z_points).item() == pytest.approx(1.0)
    assert latent_l1(z_image, z_points, reduction="sum").item() == pytest.approx(3.0)
    # diff^2 = [[0, 4, 4], [1, 1, 0]]: total 10 over 6 entries, per-example sums 8 and 2.
    assert latent_l2(z_image, z_points).item() == pytest.approx(10 / 6)
    assert latent_l2(z_image, z_points, reduction="sum").item() == pytest.approx(5.0)
    with pytest.raises(ValueError, match="z_image and z_points"):
        latent_l1(z_image, z_points[:1])
    with pytest.raises(ValueError, match="reduction"):
        latent_l2(z_image, z_points, reduction="max")


def test_azimuth_difference_wraps():
    rad = math.radians
    assert azimuth_difference(rad(350), rad(10)) == pytest.approx(rad(-20))
    assert azimuth_difference(rad(10), rad(350)) == pytest.approx(rad(20))
    assert azimuth_difference(rad(350), rad(10), wrap=False) == pytest.approx(rad(340))
    assert azimuth_difference(0.0, math.pi) == pytest.approx(math.pi)  # (-pi, pi]: +pi, not -pi
    values = azimuth_difference(torch.tensor([rad(350), 0.0, rad(190)], dtype=torch.float64), rad(10))
    assert torch.allclose(values, torch.tensor([rad(-20), rad(-10), rad(180)], dtype=torch.float64))


def test_target_sigma_by_hand():
    assert target_sigma(math.pi) == pytest.approx(0.2)
    assert target_sigma(math.pi + math.radians(20)) == pytest.approx(0.2 * math.exp(-1))
    assert target_sigma(math.radians(350), phi_o=math.radians(10)) == pytest.approx(0.2 * math.exp(-1))
    assert target_sigma(math.radians(350), phi_o=math.radians(10), wrap=False) == pytest.approx(
        0.2 * math.exp(-((340 / 20) ** 2))
    )


def test_diversity_loss_by_hand():
    rad = math.radians
    sigma = torch.tensor([[0.1, 0.3], [0.0, 0.2], [0.5, 0.5]], dtype=torch.float64)  # means 0.2, 0.1, 0.5
    azimuth = torch.tensor([math.pi, math.pi + rad(20), 0.0], dtype=torch.float64)
    targets = [0.2, 0.2 * math.exp(-1), 0.2 * math.exp(-((180 / 20) ** 2))]
    expected = sum((m - t) ** 2 for m, t in zip([0.2, 0.1, 0.5], targets)) / 3
    assert diversity_loss(sigma, azimuth).item() == pytest.approx(expected)


def test_diversity_loss_wrap_around():
    rad = math.radians
    sigma = torch.full((1, 4), 0.2, dtype=torch.float64)
    azimuth = torch.tensor([rad(350)], dtype=torch.float64)
    # phi_o = 10 deg: wrapped difference -20 deg -> target 0.2 / e.
    wrapped = diversity_loss(sigma, azimuth, phi_o=rad(10))
    assert wrapped.item() == pytest.approx((0.2 - 0.2 * math.exp(-1)) ** 2)
    # The released code's plain difference (340 deg) gives a target of ~0.
    plain = diversity_loss(sigma, azimuth, phi_o=rad(10), wrap=False)
    assert plain.item() == pytest.approx((0.2 - 0.2 * math.exp(-((340 / 20) ** 2))) ** 2)
    # With phi_o = 180 deg and azimuths in [0, 360) both agree.
    azimuths = torch.tensor([rad(0), rad(170), rad(359)], dtype=torch.float64)
    sigmas = torch.rand(3, 4, dtype=torch.float64, generator=torch.Generator().manual_seed(0))
    assert torch.allclose(diversity_loss(sigmas, azimuths), diversity_loss(sigmas, azimuths, wrap=False))


def test_diversity_loss_is_differentiable_and_checks_shapes():
    sigma = torch.full((2, 3), 0.5, requires_grad=True)
    diversity_loss(sigma, torch.tensor([0.0, math.pi])).backward()
    assert sigma.grad is not None and torch.isfinite(sigma.grad).all()
    with pytest.raises(ValueError, match="azimuth"):
        diversity_loss(sigma, torch.zeros(3))
    with pytest.raises(ValueError, match="sigma"):
        diversity_loss(torch.zeros(3), torch.zeros(3))


def test_chamfer_loss_by_hand():
    pred = torch.tensor([[[0.0, 0.0, 0.0], [1.0, 0.0, 0.0]]])
    gt = torch.tensor([[[0.0, 0.0, 0.0], [0.0, 2.0, 0.0]]])
    # pred -> gt: 0 and 1 (squared), mean 0.5; gt -> pred: 0 and 4, mean 2. Sum 2.5.
    assert chamfer_loss(pred, gt).item() == pytest.approx(2.5)


def test_chamfer_loss_checks_the_shapes_once_and_names_them():
    with pytest.raises(ValueError, match=r"pred and gt: expected \(B, N, 3\) and \(B, M, 3\) tensors, got \(4, 3\)"):
        chamfer_loss(torch.zeros(4, 3), torch.zeros(1, 4, 3))
    with pytest.raises(ValueError, match="got \\(2, 5, 3\\) and \\(3, 5, 3\\)"):
        chamfer_loss(torch.zeros(2, 5, 3), torch.zeros(3, 5, 3))
