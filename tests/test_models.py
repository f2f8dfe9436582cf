"""Shapes and parameter counts of the 3D-LMNet modules, paper and course sizes."""

import pytest
import torch

from lmnet_lib.config import ModelConfig, course_config, paper_config, tiny_config
from lmnet_lib.models import (
    ImageEncoder,
    PointDecoder,
    PointEncoder,
    ProbabilisticImageEncoder,
    count_parameters,
    parameter_counts,
)


def conv_count(c_in, c_out, kernel):
    return c_in * c_out * kernel + c_out


def expected_counts(config: ModelConfig) -> dict:
    """Parameter counts from the layer formulas (weights + biases + BatchNorm scale/shift)."""
    encoder, channels = 0, 3
    for width in config.point_encoder_widths:
        encoder += conv_count(channels, width, 1) + 2 * width
        channels = width
    decoder, size = 0, config.latent_dim
    for width in config.decoder_widths:
        decoder += size * width + width + 2 * width
        size = width
    output_fc = size * config.n_points * 3 + config.n_points * 3
    decoder += output_fc
    trunk, channels = 0, 3
    for out_channels, _, kernel in config.image_encoder_layers:
        trunk += conv_count(channels, out_channels, kernel * kernel)
        channels = out_channels
    features = channels * config.feature_map_size**2
    fc = features * config.latent_dim + config.latent_dim
    return {
        "PointEncoder": encoder,
        "PointDecoder": decoder,
        "PointDecoder.output_fc": output_fc,
        "ImageEncoder": trunk + fc,
        "ImageEncoder.fc": fc,
        "ProbabilisticImageEncoder": trunk + 2 * fc,
    }


@pytest.mark.parametrize("make_config", [paper_config, course_config, tiny_config])
def test_parameter_counts_match_the_layer_formulas(make_config):
    config = make_config()
    counts = parameter_counts(config)
    for name, value in expected_counts(config).items():
        assert counts[name] == value, name
    assert counts["E_I + D_P"] == counts["ImageEncoder"] + counts["PointDecoder"]


def test_paper_size_matches_the_papers_tables():
    counts = parameter_counts(paper_config())
    # The paper's total 22.7M is E_I + D_P (see lmnet_lib.config).
    assert abs(counts["E_I + D_P"] / 1e6 - 22.7) < 0.05
    assert counts["E_I + D_P"] < 42.9e6 / 1.8  # "half the number" of PSGN's parameters
    # Supplementary table of E_P: 0.4K, 8.6K, 16.8K, 33.5K, 132.6K (conv + BatchNorm).
    encoder = PointEncoder(paper_config())
    convs = [m for m in encoder.layers if isinstance(m, torch.nn.Conv1d)]
    norms = [m for m in encoder.layers if isinstance(m, torch.nn.BatchNorm1d)]
    per_layer = [round((count_parameters(c) + count_parameters(n)) / 100) / 10 for c, n in zip(convs, norms)]
    assert per_layer == [0.4, 8.6, 16.8, 33.5, 132.6]
    # The course model is much smaller.
    assert parameter_counts(course_config())["E_I + D_P"] < counts["E_I + D_P"] / 10


@pytest.mark.parametrize("make_config", [paper_config, course_config])
def test_shapes(make_config):
    config = make_config()
    torch.manual_seed(0)
    batch = 2
    points = torch.randn(batch, config.n_points, 3)
    images = torch.rand(batch, 3, config.image_size, config.image_size)
    encoder, decoder = PointEncoder(config).eval(), PointDecoder(config).eval()
    z_points = encoder(points)
    reconstruction = decoder(z_points)
    assert reconstruction.shape == (batch, config.n_points, 3)
    assert z_points.shape == (batch, config.latent_dim)
    assert (z_points >= 0).all()  # BatchNorm + ReLU on the last layer too
    assert ImageEncoder(config)(images).shape == (batch, config.latent_dim)
    z, mu, sigma = ProbabilisticImageEncoder(config)(images)
    assert z.shape == mu.shape == sigma.shape == (batch, config.latent_dim)
    assert (sigma > 0).all()


def test_point_encoder_is_invariant_to_point_order():
    config = tiny_config()
    torch.manual_seed(1)
    encoder = PointEncoder(config).eval()
    points = torch.randn(3, config.n_points, 3)
    shuffled = points[:, torch.randperm(config.n_points)]
    assert torch.allclose(encoder(points), encoder(shuffled), atol=1e-6)


def test_probabilistic_encoder_sampling_is_seeded():
    config = tiny_config()
    torch.manual_seed(2)
    encoder = ProbabilisticImageEncoder(config).eval()
    images = torch.rand(2, 3, config.image_size, config.image_size)
    z1, mu, sigma = encoder(images, generator=torch.Generator().manual_seed(5))
    z2, _, _ = encoder(images, generator=torch.Generator().manual_seed(5))
    z3, _, _ = encoder(images, generator=torch.Generator().manual_seed(6))
    assert torch.equal(z1, z2) and not torch.equal(z1, z3)
    eps = torch.randn(mu.shape, generator=torch.Generator().manual_seed(5))
    assert torch.allclose(z1, mu + eps * sigma)
    z_mean, _, _ = encoder(images, sample=False)
    assert torch.equal(z_mean, mu)


def test_bad_inputs_name_the_argument():
    config = tiny_config()
    with pytest.raises(ValueError, match="points"):
        PointEncoder(config)(torch.randn(2, 10, 4))
    with pytest.raises(ValueError, match="images"):
        ImageEncoder(config)(torch.rand(2, 3, config.image_size + 1, config.image_size))
    with pytest.raises(ValueError, match="z"):
        PointDecoder(config)(torch.randn(2, config.latent_dim + 1))
    with pytest.raises(ValueError, match="point_encoder_widths"):
        ModelConfig(latent_dim=128)
    with pytest.raises(ValueError, match="image_size"):
        ModelConfig(image_size=100)


def test_config_round_trips_through_a_plain_dict():
    for config in (paper_config(), course_config(), tiny_config()):
        data = config.to_dict()
        assert all(isinstance(v, (int, str, list)) for v in data.values())
        assert ModelConfig.from_dict(data) == config


def test_sigma_can_start_near_eta():
    config = tiny_config()
    torch.manual_seed(3)
    encoder = ProbabilisticImageEncoder(config)
    images = torch.rand(4, 3, config.image_size, config.image_size)
    encoder.start_sigma_at(0.2)
    _, _, sigma = encoder(images)
    assert 0.15 < sigma.mean().item() < 0.27
    with pytest.raises(ValueError, match="sigma"):
        encoder.start_sigma_at(0.0)


def _relative_spread(trunk, images):
    with torch.no_grad():
        features = trunk(images)
    return float(features.std(dim=0).mean() / features.mean())


def test_image_trunk_init_keeps_images_apart():
    # A plain ReLU stack without BatchNorm: with PyTorch's default init the
    # image signal fades layer by layer under the biases and every image gives
    # nearly the same features; He init with zero biases keeps them apart.
    generator = torch.Generator().manual_seed(0)
    images = torch.rand(16, 3, 64, 64, generator=generator)
    torch.manual_seed(0)
    ours = ImageEncoder(course_config()).trunk
    default = ImageEncoder(course_config()).trunk
    for layer in default.layers:
        if isinstance(layer, torch.nn.Conv2d):
            layer.reset_parameters()
    convs = [layer for layer in ours.layers if isinstance(layer, torch.nn.Conv2d)]
    assert all(torch.count_nonzero(conv.bias) == 0 for conv in convs)
    assert _relative_spread(ours, images) > 3 * _relative_spread(default, images)
