"""The converged models' studies (lmnet_lib.studies): the decoder's ceiling, the lookups, the statistics."""

from __future__ import annotations

import json

import numpy as np
import pytest
import torch

from lmnet_lib import pretrained, studies
from lmnet_lib.evaluation import decoder_ceiling
from lmnet_lib.losses import chamfer_loss
from lmnet_lib.synthetic.shapenet import resolve_settings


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
    z_star = decoder_ceiling(ae.decoder, clouds, z_points, steps=30)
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


def test_every_ordering_the_course_teaches_is_compared_and_the_autoencoder_pairs_per_image():
    """The autoencoder scores each shape once; against an image stage it counts once per view of that shape."""
    from lmnet_lib.evaluation import TABLE1_ORDERINGS

    assert {(better, worse) for _, better, worse in TABLE1_ORDERINGS} == set(studies.COMPARISONS)
    study = synthetic_study()
    per_image = studies.image_scores(study, "shipped AE")
    assert per_image["items"] == list(range(24)) and per_image["chamfer"] == [4.0] * 24
    summary = studies.summarize_study(study)
    expected = np.mean(study["image_rows"]["shipped LM-L1"]["chamfer"]) - 4.0
    assert summary["comparisons"]["AE vs LM-L1"]["chamfer"]["margin"] == pytest.approx(expected)
    assert summary["comparisons"]["LM-L2 vs Baseline"]["chamfer"]["margin"] == pytest.approx(0.9)


def test_shipping_the_comparisons_keeps_the_ones_the_file_has_or_refuses(tmp_path):
    study = synthetic_study()
    out, target = tmp_path / "study", tmp_path / "package"
    out.mkdir(), target.mkdir()
    (out / studies.STUDY).write_text(json.dumps(study))
    summary = studies.summarize_study(study)
    shipped = {
        "comparisons": {key: summary["comparisons"][key] for key in ("LM-L1 vs LM-Chamfer", "LM-L1 vs Baseline")}
    }
    (target / pretrained.CONVERGED_STUDY).write_text(json.dumps(shipped))
    written = studies.ship_comparisons(out, target)
    assert set(written["comparisons"]) == {f"{b} vs {w}" for b, w in studies.COMPARISONS}
    assert written["comparisons_source"]["largest_change_of_a_shipped_margin"] == pytest.approx(0.0)
    assert json.loads((target / pretrained.CONVERGED_STUDY).read_text()) == json.loads(json.dumps(written))
    shipped["comparisons"]["LM-L1 vs LM-Chamfer"]["chamfer"]["margin"] += 0.05  # another held-out set, say
    (target / pretrained.CONVERGED_STUDY).write_text(json.dumps(shipped))
    with pytest.raises(ValueError, match=r"LM-L1 vs LM-Chamfer \(chamfer\) re-scored to 0\.3000"):
        studies.ship_comparisons(out, target)
    with pytest.raises(ValueError, match="run python -m lmnet_lib.studies every-view first"):
        studies.ship_comparisons(tmp_path / "nowhere", target)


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


# ---------------------------------------------------------------- the other regimes: k = 512, varied shapes


def test_the_varied_chain_takes_the_shipped_sets_steps_and_needs_a_varied_dataset(tiny_dataset):
    assert studies.train_models("small") == 560 and studies.train_models("varied") == 1120
    assert studies.steps_matched_epochs(400, "varied") == 200 and studies.steps_matched_epochs(12, "varied") == 6
    assert studies.steps_matched_epochs(1, "varied") == 1
    assert studies.seed_runs_dir("OUT", 0, varied=True).as_posix() == "OUT/varied-seed0/runs"
    with pytest.raises(ValueError, match=r"--data: .* is not a dataset of the varied shape space .*'standard'"):
        studies.check_varied_dataset(tiny_dataset)


def synthetic_regimes(margin_512=0.5, margin_varied=0.2) -> dict:
    """A regime study of 4 shapes x 6 views: LM-Chamfer - LM-L1 is -0.1 (shipped), margin_512, margin_varied."""
    study = synthetic_study()
    items = study["image_rows"]["shipped LM-L1"]["items"]
    base = np.array(study["image_rows"]["shipped LM-L1"]["chamfer"])

    def row(values):
        return {"chamfer": [float(v) for v in values], "emd": [float(2 * v) for v in values], "items": items}

    image_rows = {"shipped LM-L1": row(base), "shipped LM-Chamfer": row(base - 0.1)}
    shape_rows = {"shipped AE": {"chamfer": [4.0] * 4, "emd": [8.0] * 4}}
    for folder, margin in (("latent512-seed0", margin_512), ("varied-seed0", margin_varied)):
        image_rows[f"{folder} LM-L1"] = row(base + 1)
        image_rows[f"{folder} LM-Chamfer"] = row(base + 1 + margin)
        shape_rows[f"{folder} AE"] = {"chamfer": [5.0] * 4, "emd": [9.0] * 4}
    for name, value in (("small", 3.0), ("varied", 6.0)):
        shape_rows[f"nearest training shape ({name} set)"] = {"chamfer": [value] * 4, "emd": [2 * value] * 4}
    return dict(
        study,
        image_rows=image_rows,
        shape_rows=shape_rows,
        nearest_training_chamfer={"small": [3.0] * 4, "varied": [6.0] * 4},
    )


def test_the_regime_summary_pairs_each_chain_and_its_change_against_the_shipped_one():
    summary = studies.summarize_regimes(synthetic_regimes())
    assert list(summary["regimes"]) == [label for label, _, _ in studies.REGIME_CHAINS]
    shipped, k512, varied = summary["regimes"].values()
    assert shipped["LM-L1 vs LM-Chamfer"]["chamfer"]["margin"] == pytest.approx(-0.1)
    assert shipped["LM-L1 vs LM-Chamfer"]["chamfer"]["verdict"] == "fails" and "change" not in shipped
    assert k512["LM-L1 vs LM-Chamfer"]["chamfer"]["verdict"] == "holds"
    assert k512["change"]["chamfer"]["margin"] == pytest.approx(0.6) and k512["change"]["chamfer"]["verdict"] == "holds"
    assert varied["change"]["emd"]["margin"] == pytest.approx(0.6), "EMD margins are twice the Chamfer ones here"
    base = np.mean(synthetic_regimes()["image_rows"]["shipped LM-L1"]["chamfer"])
    assert k512["over_ae"]["LM-L1"] == pytest.approx((base + 1) / 5.0)
    assert summary["nearest"] == {"small": {"chamfer": 3.0, "emd": 6.0}, "varied": {"chamfer": 6.0, "emd": 12.0}}
    # A chain not trained yet is left out, not guessed.
    partial = synthetic_regimes()
    del partial["image_rows"]["varied-seed0 LM-L1"]
    assert list(studies.summarize_regimes(partial)["regimes"]) == [label for label, _, _ in studies.REGIME_CHAINS[:2]]
    assert "seeds" not in varied, "one seed of a chain: no verdict over seeds"


def test_a_regime_chain_of_a_second_seed_gets_the_verdict_over_seeds():
    assert studies.regime_seed("varied-seed1") == ("varied-seed0", "1")
    assert studies.regime_seed("latent512-seed0") == ("latent512-seed0", "0")
    assert studies.regime_seed("shipped") is None and studies.regime_seed("seed1") is None
    assert studies.regime_seed("latent256-seed1") is None and studies.regime_seed("nearest") is None

    def with_seed_1(margin):
        study = synthetic_regimes()
        base = np.array(study["image_rows"]["shipped LM-L1"]["chamfer"])
        items = study["image_rows"]["shipped LM-L1"]["items"]
        for stage, values in (("LM-L1", base + 2), ("LM-Chamfer", base + 2 + margin)):
            rows = {"chamfer": values.tolist(), "emd": (2 * values).tolist(), "items": items}
            study["image_rows"][f"varied-seed1 {stage}"] = rows
        study["shape_rows"]["varied-seed1 AE"] = {"chamfer": [6.0] * 4, "emd": [10.0] * 4}
        return studies.summarize_regimes(study)["regimes"]

    agree = with_seed_1(0.3)
    seeds = agree["k = 128, varied set"]["seeds"]
    chamfer = seeds["LM-L1 vs LM-Chamfer"]["chamfer"]
    assert list(chamfer["per_seed"]) == ["0", "1"] and chamfer["seeds"] == 2
    assert chamfer["mean"] == pytest.approx(0.25) and chamfer["verdict"] == "holds"
    low, high = chamfer["t_interval"]
    assert low < 0.25 < high, "two seeds, one degree of freedom: a wide interval"
    base = np.mean(synthetic_regimes()["image_rows"]["shipped LM-L1"]["chamfer"])
    assert seeds["over_ae"]["1"]["LM-L1"] == pytest.approx((base + 2) / 6.0)
    assert seeds["change"]["0"] == agree["k = 128, varied set"]["change"]
    assert seeds["change"]["1"]["chamfer"]["margin"] == pytest.approx(0.4), "0.3 against the shipped chain's -0.1"
    assert agree["k = 128, varied set"]["LM-L1 vs LM-Chamfer"]["chamfer"]["margin"] == pytest.approx(0.2), "seed 0's"
    assert "seeds" not in agree["k = 512, small set"] and "seeds" not in agree["k = 128, small set (shipped)"]
    # Seeds on opposite sides: no verdict either way.
    assert (
        with_seed_1(-0.3)["k = 128, varied set"]["seeds"]["LM-L1 vs LM-Chamfer"]["emd"]["verdict"] == "within the noise"
    )


def test_evaluate_regimes_scores_a_trained_chain_beside_the_shipped_one(tiny_dataset, tmp_path):
    from lmnet_lib.config import ModelConfig, course_train_config
    from lmnet_lib.trainer import train_stage

    # A real chain at the shipped models' sizes, trained for two steps a stage: the layout --varied writes.
    runs = tmp_path / "varied-seed0" / "runs"
    model = ModelConfig.from_dict(pretrained.read_manifest()["model_config"])
    for stage in ("ae", "lm-chamfer", "lm-l1"):
        config = course_train_config(stage).replace(epochs=1, steps_per_epoch=2, val_max_items=4)
        ae = runs / "ae" / "best.pt" if stage != "ae" else None
        train_stage(stage, tiny_dataset, runs, model, config, device="cpu", progress=False, ae_checkpoint=ae)
    study = studies.evaluate_regimes({"small": tiny_dataset}, tiny_dataset, tmp_path, workers=1)
    heldout = pretrained.heldout_split(tiny_dataset)
    scored = [i for i, (_, view) in enumerate(heldout.items) if view in studies.RUN_VIEWS]
    for name in ("shipped LM-L1", "shipped LM-Chamfer", "varied-seed0 LM-L1", "varied-seed0 LM-Chamfer"):
        assert study["image_rows"][name]["items"] == scored and len(study["image_rows"][name]["chamfer"]) == len(scored)
    shapes = len(heldout.models)
    for name in ("shipped AE", "varied-seed0 AE", "nearest training shape (small set)"):
        assert len(study["shape_rows"][name]["emd"]) == shapes
    assert len(study["nearest_training_chamfer"]["small"]) == shapes
    assert (tmp_path / studies.REGIMES).is_file()
    # Table 2 on the same images, split by D_P's null space: none at k = 128, and the parts add up.
    for name in ("shipped LM-L1", "shipped LM-Chamfer", "varied-seed0 LM-L1", "varied-seed0 LM-Chamfer"):
        latent = study["latent_rows"][name]
        assert latent["null_dim"] == 0 and latent["null_l2"] == 0.0 and latent["l1"] > 0
        assert latent["row_l2"] + latent["null_l2"] == pytest.approx(latent["l2"], rel=1e-4)
    summary = studies.summarize_regimes(study)
    assert set(summary["regimes"]) == {"k = 128, small set (shipped)", "k = 128, varied set"}
    # Each training set's record (its generator's settings) travels into the shipped summary.
    record = pretrained.dataset_record(tiny_dataset)
    assert study["training_sets"] == summary["training_sets"] == {"small": record}
    assert record["settings"].get("variety", "standard") == "standard"
    for entry in summary["regimes"].values():
        assert set(entry["latent"]) == {"LM-Chamfer", "LM-L1"}
    # A re-run finds every row done and scores nothing again.
    again = studies.evaluate_regimes({"small": tiny_dataset}, tiny_dataset, tmp_path, workers=1)
    timings = {label: value for label, value in study["meta"]["seconds"].items() if label != "total"}
    assert again["image_rows"] == study["image_rows"] and again["latent_rows"] == study["latent_rows"]
    assert {label: value for label, value in again["meta"]["seconds"].items() if label != "total"} == timings


def test_the_regimes_command_names_a_folder_that_is_not_a_dataset(tmp_path, capsys):
    assert studies.main(["regimes", "--data", str(tmp_path), "--out", str(tmp_path)]) != 0
    assert f"--data: {tmp_path} has no manifest.json" in capsys.readouterr().err


def test_the_shipped_regime_study_pairs_its_chains_with_the_shipped_one_and_follows_its_intervals():
    study = pretrained.read_regime_study()
    assert study["views"] == list(studies.RUN_VIEWS)
    labels = [label for label, _, _ in studies.REGIME_CHAINS]
    assert list(study["regimes"]) == [label for label in labels if label in study["regimes"]], "in the table's order"
    assert labels[0] in study["regimes"], "the shipped chain, scored on the same images as the others"
    for entry in study["regimes"].values():
        for section in ("LM-L1 vs LM-Chamfer", "change"):
            for metric in ("chamfer", "emd"):
                if section not in entry:
                    continue
                value = entry[section][metric]
                low, high = value["interval"]
                assert low <= value["margin"] <= high
                assert value["verdict"] == ("holds" if low > 0 else "fails" if high < 0 else "within the noise")
        assert all(ratio > 1 for ratio in entry["over_ae"].values()), "no image stage beats its own autoencoder here"
        if "seeds" in entry:  # a chain of two or more seeds: the verdict over seeds, seed 0 the entry's own
            for metric, row in entry["seeds"]["LM-L1 vs LM-Chamfer"].items():
                assert row["seeds"] == len(row["per_seed"]) >= 2 and "shipped" not in row["per_seed"]
                assert row["per_seed"]["0"] == entry["LM-L1 vs LM-Chamfer"][metric]
                verdicts = {value["verdict"] for value in row["per_seed"].values()}
                assert row["verdict"] == (verdicts.pop() if len(verdicts) == 1 else "within the noise")
                assert row["t_interval"][0] <= row["mean"] <= row["t_interval"][1]
            assert entry["seeds"]["change"]["0"] == entry["change"]
            assert set(entry["seeds"]["change"]) == set(entry["seeds"]["over_ae"]) == set(row["per_seed"])
        for latent in entry["latent"].values():  # Table 2 on the same images, split by D_P's null space
            assert latent["row_l2"] + latent["null_l2"] == pytest.approx(latent["l2"], rel=1e-4)
            assert latent["null_dim"] == (256 if entry["folder"].startswith("latent512") else 0)
    assert "small" in study["nearest"] and (study["rows"]["shipped AE"]["images"] == 70)
    # Every training set the chains learned from is the current generator's (the varied chain's included), so a
    # change to the synthetic shapes is caught here: run the regimes again (docs/shipped-models.md).
    assert set(study["training_sets"]) == set(study["nearest"])
    for set_name, record in study["training_sets"].items():
        assert record["settings"] == resolve_settings(set_name, seed=0), f"the {set_name} set changed since"
    for entry in study["regimes"].values():
        assert entry["training_set"] in study["training_sets"]
    # The near-twin measure: the shipped set's nearest training shape is what the converged study found too.
    converged = pretrained.read_converged_study()
    assert study["nearest"]["small"]["chamfer"] == pytest.approx(
        converged["table1"]["nearest training shape (oracle)"]["chamfer"], abs=0.02
    )
    assert "regime_study.json" in (pretrained.HERE.parent.parent / "pyproject.toml").read_text()
