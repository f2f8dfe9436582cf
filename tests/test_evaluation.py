"""Scoring the paper's way: Table 1 rows, latent errors, back / front views, predictions, findings."""

import json
import math

import numpy as np
import pytest
import torch

from lmnet_lib.config import tiny_config
from lmnet_lib.data import InMemoryShapeNet, ShapeNetDataset
from lmnet_lib.evaluation import (
    back_front_masks,
    back_front_ratio,
    compute_findings,
    coverage_scores,
    hidden_attribute_coverage,
    latent_errors,
    predict_split,
    table1_row,
)
from lmnet_lib.metrics import evaluate
from lmnet_lib.paper import PAPER_TABLE1, PAPER_TABLE2
from lmnet_lib.synthetic.shapenet import alternative_clouds, alternatives_of, hidden_attribute, read_attributes
from lmnet_lib.train import StageModel


def fake_results(table1, table2, sigma_peak_deg, back_front, variant2=(6.45, 8.04)):
    centres = [float(c) for c in range(0, 360, 30)]
    sigma = [0.2 if c == sigma_peak_deg else 0.01 for c in centres]
    return {
        "table1": {name: {"chamfer": c, "emd": e} for name, (c, e) in table1.items()},
        "table2": {name: {"l1": l1, "l2": l2} for name, (l1, l2) in table2.items()},
        "diversity": {
            "phi_o_deg": 180.0,
            "back_front_spread_ratio": back_front,
            "sigma_by_azimuth": {"centre_deg": centres, "mean": sigma},
            "variants": {
                "Variant I": {"chamfer": 6.48, "emd": 8.10},
                "Variant II": {"chamfer": variant2[0], "emd": variant2[1]},
            },
        },
    }


def test_findings_on_the_papers_own_numbers_all_hold():
    table1 = {name: (v["chamfer"], v["emd"]) for name, v in PAPER_TABLE1.items()}
    table2 = {name: (v["l1"], v["l2"]) for name, v in PAPER_TABLE2.items()}
    findings = compute_findings(fake_results(table1, table2, 180.0, 4.0))
    assert [f["held"] for f in findings] == [True] * len(findings)


def test_findings_that_fail_are_reported_as_not_held():
    table1 = {
        "AE": (6.0, 8.0),
        "Baseline": (5.0, 9.0),
        "LM-Chamfer": (5.5, 7.0),
        "LM-L2": (5.6, 7.2),
        "LM-L1": (5.4, 7.5),
    }
    table2 = {"LM-Chamfer": (2.0, 3.0), "LM-L2": (1.5, 2.0), "LM-L1": (1.4, 2.1)}
    findings = {f["finding"]: f["held"] for f in compute_findings(fake_results(table1, table2, 30.0, 1.2, (6.5, 8.0)))}
    assert not any(findings.values())
    assert len(findings) == 10
    # sigma peaking at 150 deg is within 30 deg of phi_o = 180.
    near = compute_findings(fake_results(table1, table2, 150.0, None))
    by_text = {f["finding"].split(" (")[0]: f for f in near}
    assert by_text["The predicted sigma peaks near phi_o"]["held"] is True
    assert (
        by_text["Sampled reconstructions spread at least 3x more for back views than for front views"]["held"] is None
    )
    assert math.isfinite(float(near[0]["detail"].split()[2]))


def test_table1_row_is_the_mean_of_evaluate_and_splits_by_category():
    generator = torch.Generator().manual_seed(0)
    gt = torch.rand(4, 1024, 3, generator=generator)
    pred = gt + 0.02 * torch.randn(4, 1024, 3, generator=generator)
    row = table1_row(pred, gt, categories=["chair", "sofa", "chair", "sofa"], workers=1)
    scores = evaluate(pred, gt, n_points=1024, align=True, seed=0, emd_method="exact", workers=1)
    assert row["items"] == 4
    assert row["chamfer"] == pytest.approx(float(scores["chamfer"].mean()))
    assert row["emd"] == pytest.approx(float(scores["emd"].mean()))
    assert row["per_category"]["chair"]["chamfer"] == pytest.approx(float(scores["chamfer"][[0, 2]].mean()))
    assert row["per_category"]["sofa"]["emd"] == pytest.approx(float(scores["emd"][[1, 3]].mean()))
    with pytest.raises(ValueError, match="categories: expected 4 names"):
        table1_row(pred, gt, categories=["chair"], workers=1)


def test_latent_errors_by_hand():
    z_image = torch.tensor([[1.0, 2.0], [0.0, 0.0]])
    z_points = torch.tensor([[0.0, 0.0], [0.0, 1.0]])
    errors = latent_errors(z_image, z_points)  # |diff| = 1, 2, 0, 1
    assert errors["l1"] == pytest.approx(100 * 4 / 4)
    assert errors["l2"] == pytest.approx(100 * 6 / 4)


def test_back_and_front_views_wrap_around_the_circle():
    azimuth = np.radians([0.0, 20.0, 350.0, 90.0, 160.0, 200.0, 215.0, 31.0])
    back, front = back_front_masks(azimuth)
    assert back.tolist() == [False, False, False, False, True, True, False, False]
    assert front.tolist() == [True, True, True, False, False, False, False, False]
    values = np.array([1.0, 1.0, 1.0, 7.0, 4.0, 2.0, 9.0, 9.0])
    assert back_front_ratio(values, azimuth) == pytest.approx(3.0)
    assert back_front_ratio(values[:4], azimuth[:4]) is None  # no back views


def test_table1_mean_is_over_categories_of_the_per_category_means():
    """The paper's mean row: 5.40 = 70.19 / 13, not the mean over images."""
    generator = torch.Generator().manual_seed(1)
    gt = torch.rand(4, 1024, 3, generator=generator)
    pred = gt + torch.tensor([0.01, 0.01, 0.01, 0.05]).view(4, 1, 1) * torch.randn(4, 1024, 3, generator=generator)
    row = table1_row(pred, gt, categories=["chair", "chair", "chair", "sofa"], workers=1)
    chair, sofa = row["per_category"]["chair"], row["per_category"]["sofa"]
    assert (chair["items"], sofa["items"]) == (3, 1)
    assert row["chamfer"] == pytest.approx((chair["chamfer"] + sofa["chamfer"]) / 2)
    assert row["emd"] == pytest.approx((chair["emd"] + sofa["emd"]) / 2)
    assert row["chamfer_items"] == pytest.approx((3 * chair["chamfer"] + sofa["chamfer"]) / 4)
    assert row["chamfer"] > row["chamfer_items"] + 0.1  # the one noisy sofa weighs half, not a quarter


def test_variant_ii_is_scored_on_one_sampled_z_as_released():
    """predict_split decodes plm from z = mu (pred) and from one z = mu + eps
    sigma (pred_sampled, what the released metrics.py scores); same seed, same draw."""

    torch.manual_seed(0)
    model = StageModel("plm", tiny_config()).eval()
    images = torch.randint(0, 256, (3, 3, 32, 32), dtype=torch.uint8)
    models = [{"category": "chair", "synset": "03001627", "model_id": "m", "views": [0, 1, 2]}]
    dataset = InMemoryShapeNet(
        images,
        torch.rand(1, 1024, 3),
        torch.zeros(3, dtype=torch.long),
        torch.tensor([0.0, 1.0, 3.0]),
        models,
        [(0, 0), (0, 1), (0, 2)],
        "test",
    )
    a = predict_split(model, dataset, [0, 1, 2], n_samples=2, seed=5)
    b = predict_split(model, dataset, [0, 1, 2], n_samples=2, seed=5)
    assert a.pred_sampled.shape == a.pred.shape == (3, 1024, 3) and a.samples.shape == (3, 2, 1024, 3)
    assert torch.equal(a.pred_sampled, b.pred_sampled) and torch.equal(a.samples, b.samples)
    assert not torch.allclose(a.pred_sampled, a.pred)  # sigma > 0: a sample is not the mean
    c = predict_split(model, dataset, [0, 1, 2], n_samples=2, seed=6)
    assert not torch.equal(a.pred_sampled, c.pred_sampled)


def test_hidden_attribute_coverage_by_hand():

    assert hidden_attribute({"back": "to_floor", "arms": "panel"}) == ("base", ["four_legs", "swivel", "sled"])
    assert hidden_attribute({"back": "solid", "arms": "open"}) == ("arms", ["none", "open"])
    assert hidden_attribute({"back": "solid", "arms": "panel"}) is None
    assert hidden_attribute({"back": "slatted", "arms": "none"}) is None
    generator = torch.Generator().manual_seed(0)
    alternatives = torch.rand(3, 256, 3, generator=generator)
    alternatives[1] *= torch.tensor([1.0, 0.3, 1.0])  # three clearly different shapes
    alternatives[2] = alternatives[2] ** 3

    def near(i):
        return alternatives[i] + 0.001 * torch.randn(256, 3, generator=generator)

    spread = coverage_scores(torch.stack([near(0), near(1), near(2), near(1)]), alternatives, true_index=0)
    assert spread["nearest"] == [0, 1, 2, 1] and spread["coverage"] == 1.0
    assert spread["best_of_k"] < 1.0  # one sample is close to the true shape
    single = coverage_scores(torch.stack([near(2), near(2)]), alternatives, true_index=0)
    assert single["coverage"] == pytest.approx(1 / 3) and single["best_of_k"] > 5.0


def test_hidden_attribute_coverage_asks_the_alternatives_it_is_given_once_per_model():
    """The generator's knowledge comes in as a function: asked once per model, a model without alternatives skipped."""
    from types import SimpleNamespace

    generator = torch.Generator().manual_seed(0)
    clouds = torch.rand(2, 64, 3, generator=generator)
    clouds[1] = clouds[1] ** 3
    dataset = SimpleNamespace(items=[(0, 0), (0, 1), (1, 0)], models=[{"id": "a"}, {"id": "b"}])
    asked = []

    def alternatives(model, n_points):
        asked.append((model["id"], n_points))
        return (
            {"attribute": "base", "values": ["x", "y"], "true": 0, "clouds": clouds.numpy()}
            if model["id"] == "a"
            else None
        )

    both = clouds + 0.001 * torch.randn(2, 64, 3, generator=generator)  # K = 2 samples, one near each
    one = torch.stack([clouds[0], clouds[0]]) + 0.001 * torch.randn(2, 64, 3, generator=generator)
    samples = torch.stack([both, one, one])  # (P = 3, K = 2, 64, 3)
    result = hidden_attribute_coverage(
        alternatives, dataset, [0, 1, 2], {"V": samples}, [math.pi, 0.0, math.pi], phi_o=math.pi
    )
    assert asked == [("a", 64), ("b", 64)]
    assert (result["images"], result["models"], result["attributes"]) == (2, 1, ["base"])
    assert result["V"]["coverage"] == {"back": 1.0, "front": 0.5}  # item 2 (model b) does not count
    assert result["single_answer"] == 0.5
    assert (
        hidden_attribute_coverage(lambda model, n: None, dataset, [0, 1, 2], {"V": samples}, [0.0] * 3, math.pi) is None
    )


def test_alternatives_of_a_synthetic_chair_and_of_real_data(tiny_dataset, tmp_path):
    val = ShapeNetDataset(tiny_dataset, "val", categories=["chair"], image_size=32, n_points=1024)
    found = [alternatives_of(tiny_dataset, model, 1024) for model in val.models]
    for model, alternative in zip(val.models, found):
        record = read_attributes(tiny_dataset, model["synset"], model["model_id"])
        assert (alternative is None) == (hidden_attribute(record["attributes"]) is None)
        if alternative is not None:
            assert alternative["clouds"].shape == (len(alternative["values"]), 1024, 3)
            assert alternative["values"][alternative["true"]] == record["attributes"][alternative["attribute"]]
    assert alternatives_of(tmp_path, val.models[0], 1024) is None  # no attributes.json: real data


def test_alternative_parts_name_the_hidden_part_of_each_alternative(tmp_path):
    """The alternatives differ in the hidden attribute's part: its points are that part's, and they are not all
    within 0.02 of another alternative's cloud. One chair of each hidden attribute, written as the generator does."""
    from lmnet_lib.synthetic.shapenet import HIDDEN_PARTS, alternative_parts
    from lmnet_lib.synthetic.shapes import CATEGORIES, sample_attributes

    wanted, seed = {}, 0
    while len(wanted) < 2:
        attributes = sample_attributes("chair", seed)
        found = hidden_attribute(attributes)
        if found is not None and found[0] not in wanted:
            wanted[found[0]] = seed
        seed += 1
    for attribute, seed in wanted.items():
        model = {"synset": CATEGORIES["chair"], "model_id": f"chair{seed}"}
        folder = tmp_path / "ShapeNetCore" / model["synset"] / model["model_id"]
        folder.mkdir(parents=True)
        attributes = {k: list(v) if isinstance(v, tuple) else v for k, v in sample_attributes("chair", seed).items()}
        (folder / "attributes.json").write_text(
            json.dumps({"category": "chair", "seed": seed, "attributes": attributes})
        )
        alternative = alternatives_of(tmp_path, model, 1024)
        parts = alternative_parts(tmp_path, model, 1024)
        hidden = HIDDEN_PARTS[attribute]
        assert alternative["attribute"] == attribute and parts.shape == (len(alternative["values"]), 1024)
        for a, value in enumerate(alternative["values"]):
            assert set(parts[a]) <= {"seat", "back", "leg", "arm"}
            assert (hidden in parts[a]) == (value != "none")  # no arms: no arm points
            mask = torch.as_tensor(parts[a] == hidden)
            if mask.any():
                cloud = torch.as_tensor(alternative["clouds"][a])
                for b in range(len(alternative["values"])):
                    if b != a:
                        other = torch.as_tensor(alternative["clouds"][b])
                        assert torch.cdist(cloud[mask], other).min(dim=1).values.max() > 0.02
    assert alternative_parts(tmp_path / "real", model, 1024) is None  # no attributes.json: real data


def test_alternative_clouds_rebuild_the_datasets_own_ground_truth(tiny_dataset):
    """The alternative with the model's own value is its ground-truth cloud, point for point."""

    val = ShapeNetDataset(tiny_dataset, "val", categories=["chair"], image_size=32, n_points=1024)
    model = val.models[0]
    record = read_attributes(tiny_dataset, model["synset"], model["model_id"])
    base = record["attributes"]["base"]
    clouds = alternative_clouds(record, "base", [base, "sled" if base != "sled" else "swivel"], 1024)
    assert clouds.shape == (2, 1024, 3)
    torch.testing.assert_close(torch.from_numpy(clouds[0]), val[0]["points"])
    assert not np.allclose(clouds[1], clouds[0])


def test_table1_rows_carry_our_thin_part_columns():
    """F-score at 0.01 / 0.02 and the low-zone recall, per category and as the mean over categories."""
    from lmnet_lib.evaluation import OURS, low_zone_recall
    from lmnet_lib.metrics import f_score

    torch.manual_seed(0)
    gt = torch.rand(4, 1024, 3)
    pred = gt + 0.01 * torch.randn(4, 1024, 3)
    row = table1_row(pred, gt, categories=["chair", "sofa", "chair", "sofa"], workers=1)
    for key in OURS:
        assert 0.0 <= row[key] <= 1.0
        assert row[key] == pytest.approx(np.mean([row["per_category"][c][key] for c in ("chair", "sofa")]))
    f2 = f_score(pred, gt, tau=0.02)["f"]
    assert row["per_category"]["chair"]["f_0.02"] == pytest.approx(f2[[0, 2]].mean())
    # the low zone: only the lowest quarter of each ground truth counts; a prediction without it scores 0 there
    y = gt[..., 1]
    top_only = gt.clone()
    low = y <= y.amin(dim=1, keepdim=True) + 0.25 * (y.amax(dim=1, keepdim=True) - y.amin(dim=1, keepdim=True))
    top_only[low] = gt[~low][: int(low.sum())]  # the low points replaced by copies of upper ones
    assert np.all(low_zone_recall(gt, gt) == 1.0)
    assert np.all(low_zone_recall(top_only, gt) < 0.2)


def test_part_recall_table_per_category_and_the_legs():
    from lmnet_lib.evaluation import part_recall_table

    torch.manual_seed(1)
    gt = torch.rand(3, 200, 3)
    gt[:, :2] = torch.tensor([[0.0, 0, 0], [1.0, 1, 1]])  # both clouds keep the same box
    parts = np.array([["leg"] * 50 + ["seat"] * 150, ["leg"] * 100 + ["top"] * 100, ["body"] * 200])
    pred = gt.clone()
    pred[0, 2:50] = gt[0, 50:98]  # the chair's legs missed (drawn as more seat), its seat hit; the box is the same
    table = part_recall_table(pred, gt, ["chair", "table", "airplane"], parts)
    assert table["chair"]["seat"] == 1.0 and table["chair"]["leg"] < 0.2
    assert table["table"] == {"leg": 1.0, "top": 1.0} and table["airplane"] == {"body": 1.0}
    assert table["legs"] == pytest.approx((table["chair"]["leg"] + 1.0) / 2)  # chairs and tables, not airplanes


@pytest.mark.slow
def test_at_the_papers_size_the_tables_score_against_the_1024_point_fps_file(tiny_dataset):
    """A 2048-point network is scored against pointcloud_1024.npy (the released metrics.py), not a random half
    of the 2048-point cloud it was trained on."""
    import dataclasses

    from lmnet_lib.config import reproduction_settings, tiny_config
    from lmnet_lib.data import ShapeNetDataset, load_points, point_cloud_path
    from lmnet_lib.evaluation import TABLE1_STAGES, evaluate_table1, predict_split, table_ground_truth
    from lmnet_lib.train import StageModel

    config = dataclasses.replace(tiny_config(), n_points=2048)
    val = ShapeNetDataset(tiny_dataset, "val", image_size=config.image_size, n_points=2048)
    torch.manual_seed(0)
    models = {stage: StageModel(stage, config).eval() for stage in TABLE1_STAGES.values()}
    settings = reproduction_settings(quick=True)
    table = evaluate_table1(models.__getitem__, val, settings, seed=0, workers=1)

    indices = table["indices"]
    out = predict_split(models["ae"], val, indices)
    assert out.gt.shape[1] == 2048
    fps = table_ground_truth(val, indices, out.gt)
    for row, index in enumerate(indices):
        record = val.models[val.items[index][0]]
        expected = load_points(point_cloud_path(tiny_dataset, record["synset"], record["model_id"], 1024), 1024)
        assert torch.equal(fps[row], torch.from_numpy(expected))
    by_hand = table1_row(out.pred, fps, categories=out.category, seed=0, workers=1)
    assert table["table1"]["AE"]["chamfer"] == pytest.approx(by_hand["chamfer"], rel=1e-6)
    assert table["table1"]["AE"]["emd"] == pytest.approx(by_hand["emd"], rel=1e-6)
    half = table1_row(out.pred, out.gt, categories=out.category, seed=0, workers=1)  # what it scored before
    assert half["chamfer"] != pytest.approx(by_hand["chamfer"], rel=1e-6)
    # at the course size (1024 points) the training cloud is that file already: nothing is read
    assert table_ground_truth(val, indices, fps) is fps


def test_bootstrap_interval_resamples_within_each_category():
    from lmnet_lib.evaluation import bootstrap_interval

    assert bootstrap_interval([2.0] * 5) == (2.0, 2.0)
    values = np.array([1.0, 2.0, 3.0, 10.0, 11.0, 30.0])
    categories = ["a", "a", "a", "b", "b", "b"]
    low, high = bootstrap_interval(values, categories, n_resamples=500, seed=4)
    # By hand: each resample draws 3 of a's and 3 of b's values and averages the two category means.
    rng = np.random.default_rng(4)
    draws_a = rng.integers(0, 3, size=(500, 3))
    draws_b = rng.integers(0, 3, size=(500, 3))
    means = (values[:3][draws_a].mean(axis=1) + values[3:][draws_b].mean(axis=1)) / 2
    assert (low, high) == tuple(np.percentile(means, [2.5, 97.5]))
    assert low < (2.0 + 17.0) / 2 < high
    with pytest.raises(ValueError, match="categories: expected 6 names"):
        bootstrap_interval(values, categories[:5])


def test_an_ordering_holds_fails_or_is_within_the_noise_by_its_interval_or_spread():
    from lmnet_lib.evaluation import format_ordering_table, ordering_table, verdict

    assert verdict(0.3, interval=(0.1, 0.5)) == "holds" and verdict(-0.3, interval=(-0.5, -0.1)) == "fails"
    assert verdict(0.1, interval=(-0.2, 0.4)) == "within the noise"
    assert verdict(0.1, spread=0.2) == "within the noise" and verdict(0.3, spread=0.2) == "holds"
    assert verdict(-0.3, spread=0.2) == "fails" and verdict(0.01) == "holds"
    rng = np.random.default_rng(0)
    categories = ["chair"] * 20 + ["table"] * 20
    worse = rng.normal(6.0, 0.5, 40)
    items = {
        "categories": categories,
        "scores": {
            "lm-l1": {"chamfer": list(worse - 1.0), "emd": list(worse + rng.normal(0, 0.5, 40))},
            "baseline": {"chamfer": list(worse), "emd": list(worse)},
        },
    }
    three_seeds = {
        "LM-L1": {"chamfer": 5.0, "chamfer_sd": 0.1, "emd": 9.0, "emd_sd": 0.1},
        "Baseline": {"chamfer": 5.5, "chamfer_sd": 0.2, "emd": 8.0, "emd_sd": 0.3},
    }
    rows = ordering_table(
        "LM-L1",
        "Baseline",
        quick={"LM-L1": {"chamfer": 7.0, "emd": 12.0}, "Baseline": {"chamfer": 7.5, "emd": 13.0}},
        shipped_items=items,
        reproduction=three_seeds,
        paper=PAPER_TABLE1,
    )
    by_source = {row["source"].split(" (")[0]: row for row in rows}
    assert list(by_source) == ["yours", "shipped, held-out", "reproduction, 3 seeds", "paper"]
    assert "converged; one view per shape" in rows[1]["source"] and "course schedule" in rows[2]["source"]
    assert by_source["yours"]["verdict"] == "holds"
    shipped = by_source["shipped, held-out"]
    assert shipped["chamfer"]["margin"] == pytest.approx(1.0) and shipped["chamfer"]["verdict"] == "holds"
    assert shipped["emd"]["verdict"] == "within the noise" and shipped["verdict"] == "within the noise"
    low, high = shipped["emd"]["interval"]
    assert low < 0 < high
    assert by_source["reproduction, 3 seeds"]["chamfer"]["sd"] == 0.2
    assert by_source["reproduction, 3 seeds"]["verdict"] == "fails"  # EMD: -1.0, beyond the spread
    assert by_source["paper"]["verdict"] == "holds"
    text = format_ordering_table("LM-L1 beats the end-to-end baseline", rows)
    assert text.splitlines()[0].startswith("**Latent matching (LM-L1) beats the end-to-end baseline in both metrics")
    assert "| shipped, held-out (converged; one view per shape, 70 images) | +1.00 [" in text
    assert "| paper (ShapeNet, 13 categories) |" in text
    with pytest.raises(ValueError, match="finding: expected the key of a Table 1 ordering"):
        format_ordering_table("LM-L1 beats the baseline", rows)


def test_each_finding_is_defined_once_for_compute_findings_and_the_tables():
    from lmnet_lib.evaluation import FINDINGS, TABLE1_ORDERINGS, format_latent_table, format_spread_ratio_table

    table1 = {name: (v["chamfer"], v["emd"]) for name, v in PAPER_TABLE1.items()}
    table2 = {name: (v["l1"], v["l2"]) for name, v in PAPER_TABLE2.items()}
    results = fake_results(table1, table2, 180.0, 4.0)
    results["diversity"]["coverage"] = {
        "models": 5,
        "single_answer": 0.4,
        "Variant I": {"coverage": {"back": 0.4, "front": 0.4}},
        "Variant II": {"coverage": {"back": 0.62, "front": 0.54}},
    }
    texts = [f["finding"] for f in compute_findings(results)]
    assert texts == [finding.text for finding in FINDINGS.values() if finding.reported]
    assert all(key == finding.key for key, finding in FINDINGS.items())
    assert TABLE1_ORDERINGS == (
        ("LM-L1 is better than LM-Chamfer", "LM-L1", "LM-Chamfer"),
        ("LM-L2 is better than LM-Chamfer", "LM-L2", "LM-Chamfer"),
        ("LM-L1 beats the end-to-end baseline", "LM-L1", "Baseline"),
        ("LM-L1 is better than LM-L2", "LM-L1", "LM-L2"),
        ("LM-L2 beats the end-to-end baseline", "LM-L2", "Baseline"),
        ("The autoencoder is better than LM-L1", "AE", "LM-L1"),
    )
    # The tables print the finding's text above them.
    rows = [{"source": "paper", "ratio": {"margin": 1.0, "interval": None, "sd": None}, "verdict": "holds"}]
    assert format_spread_ratio_table(rows).splitlines()[0] == (
        f"**{FINDINGS['back / front spread'].text} (margin = ratio - 3)**"
    )
    entry = {"margin": 1.0, "interval": None, "sd": None, "verdict": "holds"}
    rows = [
        {
            "source": "paper",
            "verdict": "holds",
            "ratios": {f"{n} {e}": 3.0 for n in ("LM-L1", "LM-L2") for e in ("l1", "l2")},
        }
        | {f"{n} {e}": entry for n in ("LM-L1", "LM-L2") for e in ("l1", "l2")}
    ]
    assert format_latent_table(rows).splitlines()[0].startswith(f"**{FINDINGS['latent errors'].text} (margin =")


def test_the_latent_finding_table_compares_lm_chamfer_with_twice_each_variant():
    from lmnet_lib.evaluation import format_finding_table, format_latent_table, latent_table

    rng = np.random.default_rng(1)
    items = {
        "LM-Chamfer": {"l1": list(rng.normal(30, 3, 50)), "l2": list(rng.normal(20, 2, 50))},
        "LM-L1": {"l1": list(rng.normal(14, 1, 50)), "l2": list(rng.normal(5, 1, 50))},
        "LM-L2": {"l1": list(rng.normal(15, 1, 50)), "l2": list(rng.normal(9.9, 1, 50))},
    }
    reproduction = {
        "LM-Chamfer": {"l1": 80.0, "l1_sd": 9.0, "l2": 130.0, "l2_sd": 20.0},
        "LM-L1": {"l1": 24.0, "l1_sd": 1.0, "l2": 14.0, "l2_sd": 1.0},
        "LM-L2": {"l1": 27.0, "l1_sd": 0.5, "l2": 16.0, "l2_sd": 0.2},
    }
    rows = latent_table(shipped_items=items, reproduction=reproduction, paper=PAPER_TABLE2, quick_steps=12)
    by_source = {row["source"].split(" (")[0]: row for row in rows}
    shipped = by_source["shipped, held-out"]
    assert shipped["LM-L1 l1"]["verdict"] == "holds" and shipped["LM-L2 l2"]["verdict"] == "within the noise"
    assert shipped["verdict"] == "within the noise"
    assert by_source["reproduction, 3 seeds"]["LM-L1 l1"]["margin"] == pytest.approx(32.0)
    assert by_source["reproduction, 3 seeds"]["LM-L1 l1"]["sd"] == 9.0 and by_source["paper"]["verdict"] == "holds"
    text = format_finding_table("Table 2", rows, {"LM-L1 l1": "L1, LM-L1", "LM-L2 l2": "L2, LM-L2"})
    assert text.splitlines()[2] == "| source | L1, LM-L1 | L2, LM-L2 | verdict |"
    # The measured ratio is printed beside the paper's (Table 2's 10.9x for LM-L1 in L1).
    assert by_source["paper"]["ratios"]["LM-L1 l1"] == pytest.approx(
        PAPER_TABLE2["LM-Chamfer"]["l1"] / PAPER_TABLE2["LM-L1"]["l1"]
    )
    assert by_source["reproduction, 3 seeds"]["ratios"]["LM-L1 l1"] == pytest.approx(80.0 / 24.0)
    assert "| 10.9x, 41.1x, 10.5x, 43.0x |" in format_latent_table(rows).splitlines()[-1]


def test_the_back_front_ratio_interval_and_its_finding_table():
    from lmnet_lib.evaluation import back_front_ratio, back_front_ratio_interval, spread_ratio_table

    rng = np.random.default_rng(2)
    azimuth = np.radians(np.concatenate([rng.uniform(160, 200, 30), rng.uniform(-20, 20, 30), [90.0] * 5]))
    spread = np.concatenate([rng.normal(8.0, 1.0, 30), rng.normal(2.0, 0.3, 30), [50.0] * 5])  # side views ignored
    ratio = back_front_ratio(spread, azimuth)
    low, high = back_front_ratio_interval(spread, azimuth, seed=1)
    assert low < ratio < high and 3.0 < low and high < 6.0
    assert back_front_ratio_interval(spread, azimuth, seed=1) == (low, high)
    with pytest.raises(ValueError, match="expected back and front views"):
        back_front_ratio_interval(spread[:30], azimuth[:30])
    rows = spread_ratio_table(quick=1.5, shipped=(ratio, (low, high)), reproduction=(3.7, 0.4), quick_steps=90)
    assert [row["source"].split(" (")[0] for row in rows] == ["yours", "shipped, held-out", "reproduction, 3 seeds"]
    assert rows[0]["source"] == "yours (quick, 90 steps)"
    full = spread_ratio_table(quick=1.5, quick_steps=900, mode="full")  # your run's row names its mode
    assert full[0]["source"] == "yours (full, 900 steps)"
    assert [row["verdict"] for row in rows] == ["fails", "holds", "holds"]
    assert rows[1]["ratio"]["interval"] == pytest.approx((low - 3.0, high - 3.0))


def test_null_space_errors_split_the_l2_error_by_what_the_decoder_can_see():
    """A change of z in the null space of D_P's first layer moves no output point; the split of the L2 error
    adds up, and a 512-d latent into 256 hidden units leaves a 256-d null space."""
    from lmnet_lib.config import course_config, with_latent_dim
    from lmnet_lib.evaluation import latent_errors, null_space_errors
    from lmnet_lib.models import PointDecoder

    config = with_latent_dim(course_config(), 512)
    assert config.latent_dim == 512 and config.point_encoder_widths[-1] == 512 and config.name == "course-512d"
    assert with_latent_dim(course_config(), 128) == course_config()
    torch.manual_seed(0)
    decoder = PointDecoder(config).eval()
    weight = decoder.layers[0].weight.detach()  # (256, 512)
    z_points = torch.rand(6, 512)
    _, _, vh = torch.linalg.svd(weight.double(), full_matrices=True)
    null_basis = vh[256:].float()  # (256, 512)
    in_null = torch.randn(6, 256) @ null_basis
    in_row = torch.randn(6, 256) @ vh[:256].float()
    with torch.no_grad():
        assert torch.allclose(decoder(z_points + in_null), decoder(z_points), atol=1e-5)
        assert not torch.allclose(decoder(z_points + in_row), decoder(z_points), atol=1e-3)
    only_null = null_space_errors(z_points + in_null, z_points, weight)
    assert only_null["null_dim"] == 256
    assert only_null["null_share"] == pytest.approx(1.0, abs=1e-6)
    assert only_null["l2"] == pytest.approx(latent_errors(z_points + in_null, z_points)["l2"])
    mixed = null_space_errors(z_points + in_null + in_row, z_points, weight)
    assert mixed["row_l2"] + mixed["null_l2"] == pytest.approx(mixed["l2"], rel=1e-5)
    assert mixed["row_l2"] == pytest.approx(float((in_row**2).mean() * 100), rel=1e-4)
    course = null_space_errors(z_points[:, :128] + 0.1, z_points[:, :128], torch.randn(256, 128))
    assert course["null_dim"] == 0 and course["null_l2"] == 0.0


def test_the_coverage_interval_resamples_chairs_not_images():
    """Two chairs of 50 views each, one covering 0 and one 1: resampling images would give a narrow interval
    around 0.5; resampling the two chairs gives [0, 1]. One chair of constant coverage: no width at all."""
    from lmnet_lib.evaluation import bootstrap_interval, cluster_bootstrap_interval

    values = np.array([0.0] * 50 + [1.0] * 50)
    chairs = ["a"] * 50 + ["b"] * 50
    low, high = cluster_bootstrap_interval(values, chairs)
    assert low == 0.0 and high == 1.0
    naive = bootstrap_interval(values)
    assert naive[0] > 0.35 and naive[1] < 0.65
    assert cluster_bootstrap_interval(np.full(7, 0.4), ["c"] * 7) == pytest.approx((0.4, 0.4))
    with pytest.raises(ValueError, match="clusters: expected 3 labels"):
        cluster_bootstrap_interval([1.0, 2.0, 3.0], ["a", "b"])


def test_the_coverage_finding_holds_only_when_the_intervals_over_chairs_separate():
    table1 = {name: (v["chamfer"], v["emd"]) for name, v in PAPER_TABLE1.items()}
    table2 = {name: (v["l1"], v["l2"]) for name, v in PAPER_TABLE2.items()}

    def finding(back_interval, front_interval):
        results = fake_results(table1, table2, 180.0, 4.0)
        side = {"coverage": {"back": 0.62, "front": 0.54}, "coverage_interval": {}}
        results["diversity"]["coverage"] = {
            "models": 5,
            "single_answer": 0.4,
            "Variant I": {"coverage": {"back": 0.4, "front": 0.4}},
            "Variant II": dict(side, coverage_interval={"back": back_interval, "front": front_interval}),
        }
        return next(f for f in compute_findings(results) if f["finding"].startswith("From behind"))

    apart = finding([0.58, 0.66], [0.50, 0.57])
    assert apart["held"] is True and "[0.58, 0.66] vs [0.50, 0.57] over 5 chairs" in apart["detail"]
    overlapping = finding([0.50, 0.74], [0.45, 0.63])  # 0.62 > 0.54, but the intervals overlap
    assert overlapping["held"] is False


def test_intervals_verdict():
    from lmnet_lib.evaluation import intervals_verdict

    assert intervals_verdict((0.6, 0.7), (0.4, 0.55)) == "holds"
    assert intervals_verdict((0.3, 0.35), (0.4, 0.55)) == "fails"
    assert intervals_verdict((0.5, 0.7), (0.4, 0.55)) == "within the noise"
    assert intervals_verdict(None, (0.4, 0.55)) is None


def test_an_ordering_table_adds_the_every_view_row_after_the_one_view_one():
    from lmnet_lib.evaluation import ordering_table

    items = {
        "categories": ["chair", "chair", "lamp", "lamp"],
        "scores": {
            stage: {"chamfer": [v, v + 0.1, v, v + 0.1], "emd": [2 * v] * 4}
            for stage, v in (("lm-l1", 5.0), ("lm-chamfer", 5.5))
        },
    }
    every_view = {m: {"margin": -0.11, "interval": [-0.15, -0.08], "verdict": "fails"} for m in ("chamfer", "emd")}
    rows = ordering_table("LM-L1", "LM-Chamfer", shipped_items=items, every_view=every_view)
    assert [row["source"].split(" (")[0] for row in rows] == ["shipped, held-out", "every view, shipped"]
    assert "1680 images, 95 % over shapes" in rows[1]["source"]
    assert rows[1]["chamfer"] == {"margin": -0.11, "interval": [-0.15, -0.08], "verdict": "fails", "sd": None}
    assert rows[1]["verdict"] == "fails" and rows[0]["verdict"] == "holds"
