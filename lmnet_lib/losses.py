"""Training losses of 3D-LMNet.

- ``chamfer_loss``: reconstruction loss (ae, baseline, lm-chamfer); how it stands to Eq. 1 and to the
  released code's Chamfer is told there.
- ``latent_l1`` / ``latent_l2``: latent matching between z_I and z_P (Sec. 3.2); their reductions (the
  released code's mean by default, the paper's per-example sum) are told in ``latent_l1``.
- ``diversity_loss``: the view-specific constraint on sigma (Eq. 2, Variant II); its target is
  ``target_sigma``, the wrapped azimuth difference ``azimuth_difference``.
"""

from __future__ import annotations

import math

import torch

from lmnet_lib.metrics import chamfer_unchecked
from lmnet_lib.paper import RELEASED


def chamfer_loss(pred: torch.Tensor, gt: torch.Tensor) -> torch.Tensor:
    """Mean over the batch of the squared, point-averaged Chamfer distance.

    Args:
        pred: (B, N, 3) float tensor, the predicted clouds.
        gt: (B, M, 3) float tensor, the ground-truth clouds.

    Returns:
        0-d tensor.

    Raises:
        ValueError: pred and gt are not (B, N, 3) and (B, M, 3) tensors of the same batch size.

    Eq. 1 of the paper: d_CD(X, Y) = sum_x min_y ||x - y||^2
    + sum_y min_x ||x - y||^2 (squared nearest-neighbour distances); we
    average over the points of each direction instead of summing (Eq. 1 up to
    the 1/N), which only rescales the gradient and makes the scale independent
    of N; the two directions are summed, then averaged over the batch. This is
    the loss of our ae, baseline and lm-chamfer stages.

    The released code differs: at HEAD its AE and LM-Chamfer stages train on
    PSGN's form with square-rooted (Euclidean) mean distances,
    ``(forward + backward / 2) * 10000`` against the 2048-point ground truth;
    its first commit used squared distances, as here. We keep the symmetric,
    squared form because it is the paper's equation and its gradient vanishes
    smoothly at a match (the Euclidean form's gradient has length 1 however
    close the points are).

    Taught in notebooks/02_autoencoder.ipynb, section 3.
    """
    if not (
        isinstance(pred, torch.Tensor)
        and isinstance(gt, torch.Tensor)
        and pred.ndim == gt.ndim == 3
        and pred.shape[0] == gt.shape[0]
        and pred.shape[2] == gt.shape[2] == 3
    ):
        shapes = [tuple(t.shape) if isinstance(t, torch.Tensor) else type(t).__name__ for t in (pred, gt)]
        raise ValueError(f"pred and gt: expected (B, N, 3) and (B, M, 3) tensors, got {shapes[0]} and {shapes[1]}")
    return chamfer_unchecked(pred, gt, squared=True, reduction="mean").mean()


def _check_latents(z_image: torch.Tensor, z_points: torch.Tensor, reduction: str) -> None:
    if z_image.ndim != 2 or z_image.shape != z_points.shape:
        raise ValueError(
            f"z_image and z_points: expected the same shape (B, k), "
            f"got {tuple(z_image.shape)} and {tuple(z_points.shape)}"
        )
    if reduction not in ("mean", "sum"):
        raise ValueError(f"reduction: expected 'mean' or 'sum', got {reduction!r}")


def latent_l1(z_image: torch.Tensor, z_points: torch.Tensor, reduction: str = "mean") -> torch.Tensor:
    """Least absolute error |z_I - z_P| between image and point-cloud latents.

    Args:
        z_image: (B, k) the image latents (the paper's z_I).
        z_points: (B, k) the point-cloud latents (the paper's z_P).
        reduction: "mean" (the default, as the released code) or "sum" (the paper's per-example formula); see
            below.

    Returns:
        0-d tensor.

    Sec. 3.2 of the paper: L_1(z_I - z_P) = |z_I - z_P| (3D-LMNet-L1), written
    per example, as L_2 = ||z_I - z_P||^2 (``latent_l2``).

    Reductions, of ``latent_l2`` too. The released code averages over *both*
    the batch and the latent dimensions (``tf.reduce_mean``);
    ``reduction="mean"`` does the same, which keeps the loss scale independent
    of k. ``reduction="sum"`` sums over the latent dimensions and averages over
    the batch (the paper's per-example formula); it is k times larger.

    Taught in notebooks/04_latent_matching.ipynb, section 2.
    """
    _check_latents(z_image, z_points, reduction)
    error = (z_image - z_points).abs()
    return error.mean() if reduction == "mean" else error.sum(dim=1).mean()


def latent_l2(z_image: torch.Tensor, z_points: torch.Tensor, reduction: str = "mean") -> torch.Tensor:
    """Squared Euclidean error ||z_I - z_P||^2 between image and point-cloud latents.

    Args:
        z_image: (B, k) the image latents (the paper's z_I).
        z_points: (B, k) the point-cloud latents (the paper's z_P).
        reduction: as in ``latent_l1``.

    Returns:
        0-d tensor.

    Sec. 3.2 of the paper: L_2(z_I - z_P) = ||z_I - z_P||^2 (3D-LMNet-L2).

    Taught in notebooks/04_latent_matching.ipynb, section 2.
    """
    _check_latents(z_image, z_points, reduction)
    error = (z_image - z_points) ** 2
    return error.mean() if reduction == "mean" else error.sum(dim=1).mean()


def min_over_heads_l2(hypotheses: torch.Tensor, z_points: torch.Tensor) -> torch.Tensor:
    """The multiple-choice loss: each image's smallest squared error over its K latents, averaged.

    Args:
        hypotheses: (B, K, k) the K image latents of each image (``models.MultiHypothesisImageEncoder``).
        z_points: (B, k) the point-cloud latents z_P.

    Returns:
        0-d tensor: mean over the batch of min_j mean_k (z_j - z_P)^2 (``latent_l2`` of the nearest head; with
        K = 1 it is ``latent_l2``).

    Beyond the paper (the min-of-N loss of PSGN, Fan et al., CVPR 2017, on latents). Taught in
    notebooks/06_diverse_reconstructions.ipynb.
    """
    if hypotheses.ndim != 3 or z_points.ndim != 2 or hypotheses.shape[::2] != z_points.shape:
        raise ValueError(
            f"hypotheses, z_points: expected shapes (B, K, k) and (B, k), got {tuple(hypotheses.shape)} and "
            f"{tuple(z_points.shape)}"
        )
    errors = ((hypotheses - z_points[:, None, :]) ** 2).mean(dim=2)  # (B, K)
    return errors.min(dim=1).values.mean()


def azimuth_difference(azimuth, phi_o: float = RELEASED["phi_o"], wrap: bool = True):
    """``azimuth - phi_o`` in radians, wrapped into (-pi, pi] when ``wrap``.

    Args:
        azimuth: tensor or float, radians: the azimuth of the input view (the
            paper's phi_i).
        phi_o: radians, the azimuth of maximum occlusion.
        wrap: wrap the difference into (-pi, pi].

    Returns:
        The difference, the same type as ``azimuth``.

    The difference in the exponent of Eq. 2 of the paper. Azimuth is circular:
    350 deg is 20 deg from 10 deg, not 340 deg. The released code used the plain
    difference (``wrap=False``), which is correct only when phi_o is far from
    0 / 360 (as with phi_o = 180 deg and azimuths in [0, 360)).

    Taught in notebooks/05_diversity_loss.ipynb, section 3.
    """
    diff = azimuth - phi_o
    if not wrap:
        return diff
    if isinstance(diff, torch.Tensor):
        wrapped = torch.remainder(diff + math.pi, 2 * math.pi) - math.pi  # [-pi, pi)
        return torch.where(wrapped == -math.pi, torch.full_like(wrapped, math.pi), wrapped)
    wrapped = (diff + math.pi) % (2 * math.pi) - math.pi
    return math.pi if wrapped == -math.pi else wrapped


def target_sigma(
    azimuth,
    eta: float = RELEASED["eta"],
    delta: float = RELEASED["delta"],
    phi_o: float = RELEASED["phi_o"],
    wrap: bool = True,
):
    """The sigma the diversity loss pulls towards: eta * exp(-d^2 / delta^2).

    Args:
        azimuth: tensor (or float) of radians, the input views' azimuths (the
            paper's phi_i).
        eta: the target at the most occluded view.
        delta: radians, the rate of decay (must be positive).
        phi_o: radians, the azimuth of maximum occlusion.
        wrap: as in ``azimuth_difference``.

    Returns:
        The target, the same type and shape as ``azimuth``.

    The target of Eq. 2 of the paper (``diversity_loss``), with d =
    azimuth_difference(azimuth, phi_o, wrap): large (eta) at the most occluded
    view phi_o, near 0 for informative views. The defaults phi_o = 180 deg and
    delta = 20 deg are the paper's (Sec. 4.3). For plots.

    Taught in notebooks/05_diversity_loss.ipynb, section 3.
    """
    if delta <= 0:
        raise ValueError(f"delta: expected a positive angle in radians, got {delta}")
    diff = azimuth_difference(azimuth, phi_o, wrap)
    if isinstance(diff, torch.Tensor):
        return eta * torch.exp(-(diff**2) / delta**2)
    return eta * math.exp(-(diff**2) / delta**2)


def diversity_loss(
    sigma: torch.Tensor,
    azimuth: torch.Tensor,
    eta: float = RELEASED["eta"],
    delta: float = RELEASED["delta"],
    phi_o: float = RELEASED["phi_o"],
    wrap: bool = True,
) -> torch.Tensor:
    """L_div = mean over batch of (mean_k(sigma) - eta * exp(-d^2 / delta^2))^2.

    Args:
        sigma: (B, k) predicted standard deviations.
        azimuth: (B,) radians of each input view (the paper's phi_i).
        eta, delta, phi_o, wrap: as in ``target_sigma``.

    Returns:
        0-d tensor.

    Eq. 2 of the paper: L_div = (sigma - eta * exp(-(azimuth - phi_o)^2 / delta^2))^2
    (Sec. 3.3, Variant II), added to the latent matching loss with a weight
    lambda in Eq. 3, L = L_lm + lambda * L_div. Here d = azimuth - phi_o,
    wrapped into (-pi, pi] unless ``wrap=False`` (the released code's plain
    difference; see ``azimuth_difference``). Like the released code, sigma is
    averaged over the latent dims first, so the loss constrains the overall
    spread, not each dimension.

    Taught in notebooks/05_diversity_loss.ipynb, section 3.
    """
    if sigma.ndim != 2:
        raise ValueError(f"sigma: expected shape (B, k), got {tuple(sigma.shape)}")
    azimuth = torch.as_tensor(azimuth, dtype=sigma.dtype, device=sigma.device)
    if azimuth.shape != sigma.shape[:1]:
        raise ValueError(f"azimuth: expected shape ({sigma.shape[0]},) to match sigma, got {tuple(azimuth.shape)}")
    target = target_sigma(azimuth, eta, delta, phi_o, wrap)
    return ((sigma.mean(dim=1) - target) ** 2).mean()
