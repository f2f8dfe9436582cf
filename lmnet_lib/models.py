"""The networks of 3D-LMNet (Mandikal et al., BMVC 2018, Fig. 2).

- ``PointEncoder``  E_P: PointNet-style 1x1 convs + max-pool, cloud -> z_P.
- ``PointDecoder``  D_P: fully connected layers, z -> cloud. Stage I's
  autoencoder D_P(E_P(X)) is ``lmnet_lib.train.StageModel("ae", config)``.
- ``ImageEncoder``  E_I: PSGN's conv stack + FC, image -> z_I (Fig. 2b).
- ``ProbabilisticImageEncoder``  the same trunk with a mean and a
  log-variance head, z = mu + eps * sigma (Variant II).

Sizes come from a ``lmnet_lib.config.ModelConfig``; ``parameter_counts``
gives the parameters per module (paper size: E_I + D_P = 22.73M, the paper's
22.7M; see ``lmnet_lib.config`` for the breakdown).
"""

from __future__ import annotations

import math

import torch
from torch import nn

from lmnet_lib.config import ModelConfig


class PointEncoder(nn.Module):
    """E_P, the point cloud encoder: (B, N, 3) points -> (B, k) latent z_P.

    Args:
        config: a ``ModelConfig``; ``point_encoder_widths`` gives the channels
            of the 1x1 convs, the last one k = ``latent_dim``.

    forward(points):
        points: (B, N, 3) float tensor.
        Returns: (B, k) latent z_P, all entries >= 0.

    Sec. 3.1 of the paper (a PointNet: 1D convs acting on every point, then
    max-pool), with the layers of the supplementary's Point Cloud Encoder
    Architecture. Every layer is a kernel-1 Conv1d (the same small MLP applied
    to each point on its own) + BatchNorm + ReLU, the last one too, as in the
    released code, so z_P >= 0. The max over the points makes z_P independent
    of their order.

    Taught in notebooks/02_autoencoder.ipynb, section 1.
    """

    def __init__(self, config: ModelConfig):
        super().__init__()
        layers, channels = [], 3
        for width in config.point_encoder_widths:
            layers += [nn.Conv1d(channels, width, kernel_size=1), nn.BatchNorm1d(width), nn.ReLU()]
            channels = width
        self.layers = nn.Sequential(*layers)
        self.latent_dim = config.latent_dim

    def forward(self, points: torch.Tensor) -> torch.Tensor:
        # Shapes only: the values are checked where clouds enter (data loading, predict, evaluate).
        if points.ndim != 3 or points.shape[-1] != 3 or points.shape[1] == 0:
            raise ValueError(f"points: expected shape (B, N, 3) with N >= 1, got {tuple(points.shape)}")
        features = self.layers(points.transpose(1, 2))  # (B, k, N)
        return features.amax(dim=2)  # max-pool over points -> (B, k)


class PointDecoder(nn.Module):
    """D_P, the point cloud decoder: (B, k) latent -> (B, N, 3) points.

    Args:
        config: a ``ModelConfig``; ``decoder_widths`` are the hidden FC sizes,
            ``n_points`` is N and ``latent_dim`` is k.

    forward(z):
        z: (B, k) float tensor (ValueError for another shape).
        Returns: (B, N, 3) points.

    Sec. 3.1 and 3.4 of the paper (fully connected layers [256, 256, N x 3]).
    BatchNorm + ReLU on the hidden layers only; the output layer is linear
    (coordinates may be negative) and reshaped to N x 3.

    Taught in notebooks/02_autoencoder.ipynb, section 1.
    """

    def __init__(self, config: ModelConfig):
        super().__init__()
        layers, size = [], config.latent_dim
        for width in config.decoder_widths:
            layers += [nn.Linear(size, width), nn.BatchNorm1d(width), nn.ReLU()]
            size = width
        layers.append(nn.Linear(size, config.n_points * 3))
        self.layers = nn.Sequential(*layers)
        self.n_points = config.n_points
        self.latent_dim = config.latent_dim

    def forward(self, z: torch.Tensor) -> torch.Tensor:
        if z.ndim != 2 or z.shape[1] != self.latent_dim:
            raise ValueError(f"z: expected shape (B, {self.latent_dim}), got {tuple(z.shape)}")
        return self.layers(z).view(z.shape[0], self.n_points, 3)


class ImageTrunk(nn.Module):
    """E_I's convolutions: (B, 3, H, W) images -> (B, C * h * w) flattened features.

    Args:
        config: a ``ModelConfig``; ``image_encoder_layers`` gives the convs as
            (channels, stride, kernel), ``image_size`` is H = W.

    forward(images):
        images: (B, 3, H, W) float tensor (ValueError for another shape).
        Returns: (B, C * h * w) features, C the last conv's channels and
        h = w = ``config.feature_map_size``.

    The convs of the supplementary's Image Encoder Architecture: 3x3 (and a
    last 5x5) convs with 'same' padding (k // 2; for stride 2 this halves an
    even size exactly like TensorFlow's 'same', which pads asymmetrically) and
    ReLU, no BatchNorm, as in PSGN / the released code.

    Initialisation matters in a plain ReLU stack without BatchNorm. PyTorch's
    default (weights of variance 1/(3 fan_in), biases up to 1/sqrt(fan_in))
    shrinks the image signal by sqrt(6), about 2.4x, per layer while the
    biases stay, so after 8 layers every image gives almost the same features
    (the spread across images becomes a tiny fraction of the mean) and the
    encoder starts out, and long stays, predicting the mean latent. He
    (Kaiming) init keeps the variance through ReLUs; biases start at zero, as
    tflearn's conv_2d did in the released code.

    Taught in notebooks/05_diversity_loss.ipynb, section 2.
    """

    def __init__(self, config: ModelConfig):
        super().__init__()
        layers, channels = [], 3
        for out_channels, stride, kernel in config.image_encoder_layers:
            conv = nn.Conv2d(channels, out_channels, kernel, stride=stride, padding=kernel // 2)
            nn.init.kaiming_normal_(conv.weight, nonlinearity="relu")
            nn.init.zeros_(conv.bias)
            layers += [conv, nn.ReLU()]
            channels = out_channels
        # channels_last (NHWC) memory: the layout oneDNN's CPU convolutions
        # prefer (faster per step, see benchmarks/bench_reproduce.py); the
        # values, and the order of the flattened features, are as NCHW.
        self.layers = nn.Sequential(*layers).to(memory_format=torch.channels_last)
        self.image_size = config.image_size
        self.out_features = channels * config.feature_map_size**2

    def forward(self, images: torch.Tensor) -> torch.Tensor:
        expected = (3, self.image_size, self.image_size)
        if images.ndim != 4 or tuple(images.shape[1:]) != expected:
            raise ValueError(f"images: expected shape (B, {', '.join(map(str, expected))}), got {tuple(images.shape)}")
        return self.layers(images.contiguous(memory_format=torch.channels_last)).flatten(1)


class ImageEncoder(nn.Module):
    """E_I, the deterministic image encoder of Fig. 2b: images -> latent z_I.

    Args:
        config: a ``ModelConfig`` (the trunk's layers, ``latent_dim`` k).

    forward(images):
        images: (B, 3, H, W) float tensor in [0, 1], H = W = ``config.image_size``.
        Returns: (B, k) latent z_I (a linear FC on the trunk's features).

    Sec. 3.2 of the paper (Fig. 2b), with the layers of the supplementary's
    Image Encoder Architecture.

    Taught in notebooks/04_latent_matching.ipynb, section 1.
    """

    def __init__(self, config: ModelConfig):
        super().__init__()
        self.trunk = ImageTrunk(config)
        self.fc = nn.Linear(self.trunk.out_features, config.latent_dim)

    def forward(self, images: torch.Tensor) -> torch.Tensor:
        return self.fc(self.trunk(images))


class ProbabilisticImageEncoder(nn.Module):
    """Variant II, the probabilistic image encoder: images -> (z, mu, sigma).

    Args:
        config: a ``ModelConfig`` (the trunk's layers, ``latent_dim`` k).

    forward(images, generator=None, sample=True):
        images: (B, 3, H, W) float tensor in [0, 1].
        Returns: (z, mu, sigma), each (B, k).

    Sec. 3.3 of the paper (Fig. 2c): z = mu + eps * sigma with eps ~ N(0, 1).
    Two linear heads on the same trunk predict mu and log(sigma^2);
    sigma = exp(0.5 * logvar) and z = mu + eps * sigma (the
    reparameterisation trick: z stays differentiable in mu and sigma).
    eps comes from ``generator`` if given (reproducible samples), else from
    torch's global RNG; ``sample=False`` returns z = mu.

    Taught in notebooks/05_diversity_loss.ipynb, section 2.
    """

    def __init__(self, config: ModelConfig):
        super().__init__()
        self.trunk = ImageTrunk(config)
        self.fc_mu = nn.Linear(self.trunk.out_features, config.latent_dim)
        self.fc_logvar = nn.Linear(self.trunk.out_features, config.latent_dim)

    @torch.no_grad()
    def start_sigma_at(self, sigma: float) -> None:
        """Start training with sigma about ``sigma`` for every image.

        Args:
            sigma: the starting standard deviation, a positive number (ValueError
                otherwise).

        PyTorch's default init gives logvar ~ 0, i.e. sigma ~ 1, five times the
        diversity loss's largest target (eta = 0.2). The plm stage starts the
        log-variance head at log(eta^2) with 10x smaller weights, so a short
        course run need not spend its steps shrinking sigma from 1.

        Taught in notebooks/05_diversity_loss.ipynb, section 4.
        """
        if sigma <= 0:
            raise ValueError(f"sigma: expected a positive number, got {sigma}")
        self.fc_logvar.bias.fill_(2 * math.log(sigma))
        self.fc_logvar.weight.mul_(0.1)

    def forward(self, images: torch.Tensor, generator: torch.Generator | None = None, sample: bool = True):
        features = self.trunk(images)
        mu, logvar = self.fc_mu(features), self.fc_logvar(features)
        sigma = torch.exp(0.5 * logvar)
        if not sample:
            return mu, mu, sigma
        eps = torch.randn(mu.shape, generator=generator, dtype=mu.dtype, device=mu.device)
        return mu + eps * sigma, mu, sigma


class MultiHypothesisImageEncoder(nn.Module):
    """Beyond the paper: an image encoder with K heads, images -> (B, K, k), K latents per image.

    Args:
        config: a ``ModelConfig`` (the trunk's layers, ``latent_dim`` k).
        heads: K (``config.HYPOTHESES``).

    forward(images): images (B, 3, H, W) float tensor in [0, 1]. Returns (B, K, k).

    Multiple-choice learning (Guzman-Rivera et al., NeurIPS 2012; for shapes, the min-of-N loss of PSGN, Fan et
    al., CVPR 2017): one trunk, K linear heads, trained on the *minimum* over heads of the latent error
    (``losses.min_over_heads_l2``). Only the head nearest to an image's z_P learns from it, so heads may
    specialise: where a view cannot tell two shapes apart, the loss is lowest with one head on each, not with all
    of them on their mean. Nothing forces it; a head that never wins never learns (a collapse the course
    measures).

    Taught in notebooks/06_diverse_reconstructions.ipynb.
    """

    def __init__(self, config: ModelConfig, heads: int):
        super().__init__()
        if isinstance(heads, bool) or not isinstance(heads, int) or heads < 1:
            raise ValueError(f"heads: expected a positive int, got {heads!r}")
        self.heads = heads
        self.latent_dim = config.latent_dim
        self.trunk = ImageTrunk(config)
        self.fc = nn.Linear(self.trunk.out_features, heads * config.latent_dim)

    def forward(self, images: torch.Tensor) -> torch.Tensor:
        return self.fc(self.trunk(images)).view(images.shape[0], self.heads, self.latent_dim)


def count_parameters(module: nn.Module) -> int:
    """Number of parameters (weights, biases, BatchNorm scale and shift) of a module.

    Args:
        module: any ``nn.Module``.

    Returns:
        The number of parameters, an int.
    """
    return sum(p.numel() for p in module.parameters())


def parameter_counts(config: ModelConfig, verbose: bool = False) -> dict:
    """Parameters per module at the sizes of ``config``.

    Args:
        config: a ``ModelConfig``.
        verbose: also print them, one per line.

    Returns:
        {name: int} for "PointEncoder", "PointDecoder", "PointDecoder.output_fc",
        "ImageEncoder", "ImageEncoder.convs", "ImageEncoder.fc",
        "ProbabilisticImageEncoder", "E_I + D_P" (what the paper's 22.7M
        counts) and "E_P + D_P + E_I".

    Supplementary, Network Architectures: "3D-LMNet has a total of 22.7M
    parameters".

    Taught in notebooks/02_autoencoder.ipynb, section 1.
    """
    point_encoder, decoder = PointEncoder(config), PointDecoder(config)
    image_encoder, probabilistic = ImageEncoder(config), ProbabilisticImageEncoder(config)
    counts = {
        "PointEncoder": count_parameters(point_encoder),
        "PointDecoder": count_parameters(decoder),
        "PointDecoder.output_fc": count_parameters(decoder.layers[-1]),
        "ImageEncoder": count_parameters(image_encoder),
        "ImageEncoder.convs": count_parameters(image_encoder.trunk),
        "ImageEncoder.fc": count_parameters(image_encoder.fc),
        "ProbabilisticImageEncoder": count_parameters(probabilistic),
    }
    counts["E_I + D_P"] = counts["ImageEncoder"] + counts["PointDecoder"]
    counts["E_P + D_P + E_I"] = counts["E_I + D_P"] + counts["PointEncoder"]
    if verbose:
        for name, value in counts.items():
            print(f"{name:28s} {value:>12,d}  ({value / 1e6:.2f}M)")
    return counts
