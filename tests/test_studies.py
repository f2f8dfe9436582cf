"""The converged models' studies (lmnet_lib.studies): the decoder's ceiling, the lookups, the statistics."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from lmnet_lib import pretrained, studies
from lmnet_lib.losses import chamfer_loss


def test_t_interval_is_the_students_t_interval_over_seeds():
    mean, (low, high) = studies.t_interval([1.0, 2.0, 3.0])
    # t(0.975, 2 df) = 4.3027; sd = 1; n = 3
    assert mean == 2.0 and low == pytest.approx(2 - 4.3027 / np.sqrt(3), abs=1e-3)
    assert high == pytest.approx(2 + 4.3027 / np.sqrt(3), abs=1e-3)
    with pytest.raises(ValueError, match="values: expected at least 2 numbers"):
        studies.t_interval([1.0])


def test_the_decoders_ceiling_is_at_or_below_the_autoencoders_reconstruction(tiny_dataset):
    """z* starts at z_P and only goes down the training Chamfer: D_P(z*) is at least as close as D_P(z_P)."""
    ae = pretrained.load("ae")
    heldout = pretrained.heldout_split(tiny_dataset)
    clouds = heldout.points[:3]
    with torch.no_grad():
        z_points = ae.point_encoder(clouds)
    z_star = studies.decoder_ceiling(ae.decoder, clouds, z_points, steps=30)
    assert z_star.shape == z_points.shape and not torch.equal(z_star, z_points)
    with torch.no_grad():
        for i in range(3):
            before = chamfer_loss(ae.decoder(z_points[i : i + 1]), clouds[i : i + 1])
            after = chamfer_loss(ae.decoder(z_star[i : i + 1]), clouds[i : i + 1])
            assert after < before, f"cloud {i}: the ceiling did not lower the Chamfer"
    assert all(not p.requires_grad for p in ae.decoder.parameters()), "D_P stays frozen"


def test_the_nearest_shape_of_a_pool_member_is_itself_and_medoids_are_members():
    generator = torch.Generator().manual_seed(0)
    pool = torch.rand(6, 64, 3, generator=generator)
    index, chamfer = studies.nearest_shapes(pool[[4, 1]], pool)
    assert index.tolist() == [4, 1] and torch.allclose(chamfer, torch.zeros(2), atol=1e-5)
    categories = ["a", "a", "a", "b", "b", "b"]
    medoids = studies.category_medoids(pool, categories)
    assert set(medoids) == {"a", "b"} and medoids["a"] in (0, 1, 2) and medoids["b"] in (3, 4, 5)


def synthetic_study(margin_seed1=0.5, margin_seed2=0.4) -> dict:
    """A study of 4 shapes x 6 views where LM-L1 is lower than LM-Chamfer by a known amount on every image."""
    rng = np.random.default_rng(0)
    models = [m for m in range(4) for _ in range(6)]
    items = list(range(24))
    base = rng.random(24) + 5

    def row(values, subset=items):
        return {
            "chamfer": [float(values[i]) for i in subset],
            "emd": [float(2 * values[i]) for i in subset],
            "items": subset,
        }

    every_other = items[::2]
    image_rows = {
        "shipped Baseline": row(base + 1.0),
        "shipped LM-Chamfer": row(base + 0.3),
        "shipped LM-L2": row(base + 0.1),
        "shipped LM-L1": row(base),
        "seed1 LM-L1": row(base, every_other),
        "seed1 LM-Chamfer": row(base + margin_seed1, every_other),
        "seed1 Baseline": row(base + 1.0, every_other),
        "seed2 LM-L1": row(base, every_other),
        "seed2 LM-Chamfer": row(base + margin_seed2, every_other),
        "seed2 Baseline": row(base + 1.0, every_other),
    }
    shapes = {
        "shipped AE": {"chamfer": [4.0] * 4, "emd": [8.0] * 4},
        "ceiling D_P(z*)": {"chamfer": [3.5] * 4, "emd": [7.5] * 4},
    }
    return {
        "items": {
            "model": models,
            "category": ["chair"] * 12 + ["lamp"] * 12,
            "azimuth_deg": [15.0 * (i % 24) for i in items],
        },
        "shapes": {"category": ["chair", "chair", "lamp", "lamp"]},
        "image_rows": image_rows,
        "shape_rows": shapes,
        "latent": {},
        "nearest_training_chamfer": [5.0] * 4,
        "meta": {"ceiling_steps": 10, "seconds": {}},
    }


def test_the_summary_pairs_the_same_images_and_judges_the_seeds():
    summary = studies.summarize_study(synthetic_study())
    lm = summary["comparisons"]["LM-L1 vs LM-Chamfer"]["chamfer"]
    assert lm["margin"] == pytest.approx(0.3) and lm["verdict"] == "holds"
    assert summary["comparisons"]["LM-L1 vs LM-Chamfer"]["emd"]["margin"] == pytest.approx(0.6)
    assert summary["comparisons"]["LM-L1 vs Baseline"]["chamfer"]["margin"] == pytest.approx(1.0)
    assert set(summary["by_category"]["LM-L1 vs LM-Chamfer"]) == {"chair", "lamp"}
    seeds = summary["seeds"]["LM-L1 vs LM-Chamfer"]["chamfer"]
    assert set(seeds["per_seed"]) == {"1", "2", "shipped"} and seeds["seeds"] == 2 and seeds["images"] == 12
    assert seeds["mean"] == pytest.approx(0.45) and seeds["verdict"] == "holds"
    assert seeds["per_seed"]["shipped"]["margin"] == pytest.approx(0.3), "the shipped seed on the runs' images"
    assert summary["ceiling"]["chamfer"]["ae"] - summary["ceiling"]["chamfer"]["ceiling"] == pytest.approx(0.5)


def test_seeds_that_disagree_are_within_the_noise():
    seeds = studies.summarize_study(synthetic_study(margin_seed1=0.5, margin_seed2=-0.5))["seeds"]
    assert seeds["LM-L1 vs LM-Chamfer"]["chamfer"]["verdict"] == "within the noise"


def test_the_shipped_converged_study_rests_on_every_view_and_its_verdicts_follow_its_intervals():
    study = pretrained.read_converged_study()
    shipped = {name: row for name, row in study["table1"].items() if name.startswith("shipped ")}
    assert shipped["shipped AE"]["images"] == 70, "the autoencoder: one cloud per held-out shape"
    assert all(row["images"] == 1680 for name, row in shipped.items() if name != "shipped AE"), "24 views x 70 shapes"
    for entry in [*study["comparisons"].values(), *study["questions"].values()]:
        for metric in ("chamfer", "emd"):
            low, high = entry[metric]["interval"]
            assert low <= entry[metric]["margin"] <= high
    for entry in study["seeds"].values():
        for row in entry.values():
            counted = [value for label, value in row["per_seed"].items() if label != "shipped"]
            assert row["seeds"] == len(counted) >= 1
            if len(counted) < 2:
                assert row["verdict"] == "one seed: no verdict over seeds" and "mean" not in row
                continue
            same = {value["verdict"] for value in counted}
            assert row["verdict"] == (same.pop() if len(same) == 1 else "within the noise")
    assert study["seeds"]["LM-L1 vs LM-Chamfer"]["chamfer"]["seeds"] >= 2, "the central comparison over seeds"
    assert study["views"] == {"shipped": 24, "runs": list(studies.RUN_VIEWS)}
