"""The ambiguity set (issue 35): made apart from every training split, half base and half arms, its shipped study
tied to the current generator, and the scoring functions on inputs small enough to check by hand."""

import json
import math

import numpy as np
import pytest
import torch

from lmnet_lib import pretrained
from lmnet_lib.config import tiny_config
from lmnet_lib.data import InMemoryShapeNet
from lmnet_lib.evaluation import (
    AMBIGUITY_GENERATION,
    PER_ATTRIBUTE,
    ambiguity_study,
    image_coverage,
    latent_samples,
    latent_spread,
    mechanism_summary,
    paired_over_chairs,
    predict_split,
    select_ambiguous,
    study_verdicts,
    summarize_over_chairs,
)
from lmnet_lib.pretrained.__main__ import main
from lmnet_lib.synthetic import shapenet as synthetic
from lmnet_lib.synthetic.shapes import sample_attributes
from lmnet_lib.train import StageModel

# ---------------------------------------------------------------- the set


def _training_shapes(settings: dict) -> tuple:
    """(model ids, shape seeds) of the train split of a synthetic dataset with these settings."""
    jobs = {job["model_id"]: job for job in synthetic.plan_models(settings)}
    train = [
        entry.split("/")[1] for members in synthetic.dataset_splits(settings)["train"].values() for entry in members
    ]
    return set(train), {jobs[m]["seed"] for m in train}


def test_the_ambiguity_set_shares_no_shape_with_any_training_split():
    """Only for evaluation: none of its shapes (model id or shape seed) is in the shipped models' training split,
    nor in that of either course mode, nor in the held-out set; every model is in its val split."""
    from lmnet_lib import course

    settings = synthetic.resolve_settings(**AMBIGUITY_GENERATION)
    assert settings["seed"] not in (0, course.HELDOUT_SEED) and list(settings["categories"]) == ["chair"]
    jobs = synthetic.plan_models(settings)
    ids, seeds = {job["model_id"] for job in jobs}, {job["seed"] for job in jobs}
    splits = synthetic.dataset_splits(settings)
    assert not splits["train"] and sum(len(m) for m in splits["val"].values()) == len(jobs) == len(ids) == len(seeds)
    trained = [
        synthetic.resolve_settings(course.course_settings(mode).preset, seed=course.course_settings(mode).seed)
        for mode in course.MODES
    ]
    trained.append(pretrained.read_manifest()["dataset"]["settings"])
    for settings_of in trained:
        train_ids, train_seeds = _training_shapes(settings_of)
        assert train_ids and not train_ids & ids and not train_seeds & seeds, settings_of
    heldout = synthetic.plan_models(synthetic.resolve_settings(**course.HELDOUT_GENERATION))
    assert not {job["model_id"] for job in heldout} & ids and not {job["seed"] for job in heldout} & seeds


def test_the_set_holds_30_chairs_of_each_hidden_attribute_from_the_fewest_chairs_generated():
    chosen = pretrained.ambiguity_chairs()
    assert {name: len(jobs) for name, jobs in chosen.items()} == {"base": PER_ATTRIBUTE, "arms": PER_ATTRIBUTE}
    assert sum(len(jobs) for jobs in chosen.values()) >= 60
    for attribute, jobs in chosen.items():
        assert [job["index"] for job in jobs] == sorted(job["index"] for job in jobs)
        for job in jobs:
            assert synthetic.hidden_attribute(sample_attributes("chair", job["seed"]))[0] == attribute
    # The rule, not a choice: the chairs generated are the fewest that hold 30 of each, and a chair before the
    # last kept one is left out only when its back hides nothing or its kind already has 30.
    last = max(job["index"] for jobs in chosen.values() for job in jobs)
    assert last == AMBIGUITY_GENERATION["models_per_category"] - 1
    kept = {job["index"] for jobs in chosen.values() for job in jobs}
    for job in synthetic.plan_models(synthetic.resolve_settings(**AMBIGUITY_GENERATION)):
        hidden = synthetic.hidden_attribute(sample_attributes("chair", job["seed"]))
        if hidden is not None and job["index"] not in kept:
            assert job["index"] > max(j["index"] for j in chosen[hidden[0]])


def test_the_shipped_study_was_measured_on_the_set_the_code_makes_now():
    """ambiguity_study.json records the set's settings, its data record and its chairs: after a change to the
    generator, the shapes or the rule it must be measured again (python -m lmnet_lib.pretrained ambiguity-study)."""
    study = pretrained.read_ambiguity_study()
    assert study["set"]["generation"] == AMBIGUITY_GENERATION
    assert study["dataset"]["settings"] == synthetic.resolve_settings(**AMBIGUITY_GENERATION), (
        "ambiguity_study.json was measured on another synthetic set; run python -m lmnet_lib.pretrained "
        "ambiguity-study --data DIR again"
    )
    chosen = pretrained.ambiguity_chairs()
    assert study["set"]["model_ids"] == {name: [job["model_id"] for job in jobs] for name, jobs in chosen.items()}
    manifest = pretrained.read_manifest()
    assert study["shipped_models"] == {stage: manifest["files"][stage]["sha256"] for stage in study["shipped_models"]}
    assert [chair["model_id"] for chair in study["per_chair"]] == [*study["set"]["model_ids"]["base"]] + [
        *study["set"]["model_ids"]["arms"]
    ]
    assert study["all"]["chairs"] == 60 and study["images"] == 60 * 24
    assert (study["base"]["single_answer"], study["arms"]["single_answer"]) == (pytest.approx(1 / 3), 0.5)
    for group in ("base", "arms"):
        for name in ("Variant II", "Variant I"):
            coverage = study[group][name]["coverage"]
            assert study[group]["single_answer"] - 1e-9 <= coverage["back"] <= 1
            low, high = coverage["interval"]["back"]
            assert low - 1e-9 <= coverage["back"] <= high + 1e-9
    assert study["verdicts"] == study_verdicts(study)
    assert "ambiguity_study.json" in (pretrained.HERE.parent.parent / "pyproject.toml").read_text()


def test_the_command_and_the_reader_refuse_what_is_not_the_set(tmp_path, capsys):
    with pytest.raises(pretrained.PretrainedError, match="no ambiguity study"):
        pretrained.read_ambiguity_study(tmp_path)
    with pytest.raises(pretrained.PretrainedError, match="--data: .* does not hold the ambiguity set"):
        pretrained.measure_ambiguity(tmp_path)
    other = synthetic.resolve_settings("tiny", seed=0)
    (tmp_path / "manifest.json").write_text(json.dumps({"generator": synthetic.GENERATOR, "settings": other}))
    assert main(["ambiguity-study", "--data", str(tmp_path), "--out", str(tmp_path / "study.json")]) != 0
    assert "models_per_category" in capsys.readouterr().err and not (tmp_path / "study.json").exists()


# ---------------------------------------------------------------- the rule and the scores by hand


def test_select_ambiguous_keeps_the_first_of_each_kind_in_order():
    hidden = ["base", None, "arms", "base", "base", None, "arms", "arms", "base"]
    assert select_ambiguous(hidden, per_attribute=2) == {"base": [0, 3], "arms": [2, 6]}
    assert select_ambiguous(hidden, per_attribute=3) == {"base": [0, 3, 4], "arms": [2, 6, 7]}
    with pytest.raises(ValueError, match=r"hidden: expected at least 4 chairs with a hidden arms, got 3"):
        select_ambiguous(hidden, per_attribute=4)
    with pytest.raises(ValueError, match=r"hidden: expected .* got \['legs'\]"):
        select_ambiguous(["legs", "base"], per_attribute=1)
    with pytest.raises(ValueError, match="per_attribute"):
        select_ambiguous(hidden, per_attribute=0)


def _three_shapes(n=256):
    generator = torch.Generator().manual_seed(0)
    alternatives = torch.rand(3, n, 3, generator=generator)
    alternatives[1] *= torch.tensor([1.0, 0.3, 1.0])
    alternatives[2] = alternatives[2] ** 3
    return alternatives


def test_samples_on_two_of_three_alternatives_cover_two_thirds():
    alternatives = _three_shapes()
    on_two = torch.stack([alternatives[0], alternatives[2], alternatives[2], alternatives[0], alternatives[2]])
    on_one = torch.stack([alternatives[1]] * 5)
    scores = image_coverage(torch.stack([on_two, on_one]), alternatives, true_index=0)
    assert scores["coverage"].tolist() == pytest.approx([2 / 3, 1 / 3])
    assert scores["nearest"].tolist() == [[0, 2, 2, 0, 2], [1] * 5]
    assert scores["best_of_k"][0] == pytest.approx(0.0, abs=1e-6) and scores["best_of_k"][1] > 1.0
    with pytest.raises(ValueError, match="true_index: expected 0 <= true_index < 3, got 3"):
        image_coverage(on_two[None], alternatives, true_index=3)
    with pytest.raises(ValueError, match=r"samples: expected a non-empty \(P, K, N, 3\)"):
        image_coverage(on_two, alternatives, true_index=0)
    with pytest.raises(ValueError, match="alternatives: expected"):
        image_coverage(on_two[None], alternatives[:1], true_index=0)


def test_latent_spread_along_a_known_direction():
    """z_true = 0, z_other = (2, 0, 0, 0): u is the first axis. The samples move mu by +-a along it and by +-b on
    each other axis, so their spread is a along u and b per dimension orthogonal to it."""
    a, b = 0.3, 0.1
    mu = torch.tensor([[0.5, 1.0, -1.0, 0.0]])
    signs = torch.tensor([[1.0, 1.0, -1.0, 1.0], [-1.0, -1.0, 1.0, -1.0]])
    z = mu[:, None, :] + signs[None] * torch.tensor([a, b, b, b])
    sigma = torch.tensor([[0.2, 0.05, 0.05, 0.05]])
    spread = latent_spread(z, mu, sigma, torch.zeros(4), torch.tensor([2.0, 0.0, 0.0, 0.0]))
    assert spread["distance"].tolist() == [2.0]
    assert spread["along"] == pytest.approx([a]) and spread["orthogonal"] == pytest.approx([b])
    assert spread["length"] == pytest.approx([math.sqrt(a**2 + 3 * b**2)])
    assert spread["sigma_along"] == pytest.approx([0.2])
    assert spread["needed"] == pytest.approx([1.5]) and spread["position"] == pytest.approx([0.25])
    # a direction off the axes: the per-dimension spread of isotropic noise is the same along and across it
    rotated = latent_spread(z, mu, torch.full((1, 4), 0.05), torch.zeros(4), torch.tensor([1.0, 1.0, 0.0, 0.0]))
    assert rotated["sigma_along"] == pytest.approx([0.05])
    summary = mechanism_summary(spread, ["chair"])
    assert summary["along_over_orthogonal"]["mean"] == pytest.approx(a / b)
    assert summary["needed_over_sigma_along"]["mean"] == pytest.approx(1.5 / 0.2)
    with pytest.raises(ValueError, match="z_other: expected another alternative's z_P"):
        latent_spread(z, mu, sigma, torch.zeros(4), torch.zeros(4))
    with pytest.raises(ValueError, match=r"mu: expected shape \(1, 4\)"):
        latent_spread(z, mu[0], sigma, torch.zeros(4), torch.ones(4))
    with pytest.raises(ValueError, match=r"z_true: expected shape \(4,\)"):
        latent_spread(z, mu, sigma, torch.zeros(3), torch.ones(4))
    with pytest.raises(ValueError, match="rows: expected the keys"):
        mechanism_summary({"along": [1.0]}, ["chair"])


def test_summaries_over_chairs_and_the_paired_difference():
    azimuth = np.radians([0.0, 10.0, 180.0, 170.0] * 2)  # two chairs, two front and two back views each
    chairs = ["a"] * 4 + ["b"] * 4
    values = np.array([0.5, 0.5, 1.0, 1.0, 0.5, 0.5, 0.5, 0.5])
    summary = summarize_over_chairs(values, azimuth, chairs)
    assert (summary["back"], summary["front"]) == (0.75, 0.5)
    assert summary["back_minus_front"]["mean"] == pytest.approx(0.25)  # chair a: 0.5, chair b: 0
    assert summary["interval"]["front"] == [0.5, 0.5] and summary["by_azimuth"]["count"][0] == 4
    assert summary["by_azimuth"]["interval"][1] is None and summary["by_azimuth"]["interval"][6] is not None
    paired = paired_over_chairs(values, values - 0.1, chairs)
    assert paired["mean"] == pytest.approx(0.1) and paired["interval"] == pytest.approx([0.1, 0.1])
    assert paired["a_above_b"] == "holds"
    with pytest.raises(ValueError, match="values, azimuth, chairs: expected one entry per image"):
        summarize_over_chairs(values, azimuth[:4], chairs)
    with pytest.raises(ValueError, match="azimuth: expected back and front views"):
        summarize_over_chairs(values[:2], azimuth[:2], chairs[:2])
    with pytest.raises(ValueError, match="a, b: expected two non-empty"):
        paired_over_chairs(values, values[:3], chairs)


# ---------------------------------------------------------------- the experiment on a tiny untrained model


def _fake_chairs(n_chairs=2, views=24, n_points=1024):
    """An in-memory set of ``n_chairs`` chairs with 24 views over the circle, and their alternatives."""
    generator = torch.Generator().manual_seed(1)
    images = torch.randint(0, 256, (n_chairs * views, 3, 32, 32), dtype=torch.uint8, generator=generator)
    clouds = {m: torch.rand(3, n_points, 3, generator=generator) ** (m + 1) for m in range(n_chairs)}
    models = [
        {"category": "chair", "synset": "03001627", "model_id": f"m{m}", "views": list(range(views))}
        for m in range(n_chairs)
    ]
    items = [(m, v) for m in range(n_chairs) for v in range(views)]
    azimuth = torch.tensor([math.radians(15.0 * v + 5.0) for _, v in items])
    points = torch.stack([clouds[m][m % 2] for m in range(n_chairs)])  # the true alternative is the ground truth
    dataset = InMemoryShapeNet(
        images, points, torch.tensor([m for m, _ in items]), azimuth, models, items, "fake chairs"
    )

    def alternatives(record, n):
        m = int(record["model_id"][1:])
        if m % 2 == 0:
            return {"attribute": "base", "values": ["four_legs", "swivel", "sled"], "true": 0, "clouds": clouds[m]}
        return {"attribute": "arms", "values": ["none", "open"], "true": 1, "clouds": clouds[m][:2]}

    return dataset, alternatives


def test_latent_samples_are_the_latents_predict_split_decodes():
    torch.manual_seed(0)
    model = StageModel("plm", tiny_config()).eval()
    dataset, _ = _fake_chairs(n_chairs=2)
    indices = list(range(0, 48, 3))
    out = predict_split(model, dataset, indices, n_samples=3, seed=4, batch_size=5)
    latents = latent_samples(model, dataset, indices, n_samples=3, seed=4, batch_size=5)
    assert latents["z"].shape == (16, 3, 32) and latents["mu"].shape == latents["sigma"].shape == (16, 32)
    with torch.no_grad():
        decoded = model.decoder(latents["z"].reshape(-1, 32)).reshape(out.samples.shape)
    assert torch.allclose(decoded, out.samples, atol=1e-6)
    assert torch.allclose(latents["sigma"].mean(dim=1), out.sigma_mean)


def test_the_study_runs_end_to_end_on_a_tiny_model():
    torch.manual_seed(0)
    stages = {"plm": StageModel("plm", tiny_config()).eval(), "plm-lambda0": StageModel("plm", tiny_config()).eval()}
    stages["plm-lambda0"].point_encoder.load_state_dict(stages["plm"].point_encoder.state_dict())
    dataset, alternatives = _fake_chairs(n_chairs=2)
    study = ambiguity_study(stages.__getitem__, dataset, {"base": [0], "arms": [1]}, alternatives, n_samples=3)
    assert study["images"] == 48 and study["back_views"] == study["front_views"] == 8
    assert (study["base"]["chairs"], study["arms"]["chairs"], study["all"]["chairs"]) == (1, 1, 2)
    assert study["all"]["single_answer"] == pytest.approx((1 / 3 + 1 / 2) / 2)
    for group in ("base", "arms", "all"):
        for name in ("Variant II", "Variant I"):
            coverage = study[group][name]["coverage"]
            assert sum(coverage["by_azimuth"]["count"]) == 24 * study[group]["chairs"]
            assert study[group]["single_answer"] <= coverage["back"] + 1e-9
        assert set(study[group]["difference"]["coverage"]) == {"back", "front", "all"}
    assert study["mechanism"]["base"]["Variant II"]["distance"]["mean"] > 0
    chair = study["per_chair"][0]
    assert chair["model_id"] == "m0" and len(chair["Variant II"]["coverage"]) == 24
    assert sum(chair["Variant II"]["nearest_back"]) == 4 * 3  # 4 back views, K = 3 samples each
    verdicts = study_verdicts(study)
    assert set(verdicts["base"]["Variant II"]) == {
        "back_above_front",
        "back_above_single_answer",
        "best_of_k_back_below_front",
    }
    with pytest.raises(ValueError, match="chairs: expected model indices of the dataset"):
        ambiguity_study(stages.__getitem__, dataset, {"legs": [0]}, alternatives)
    with pytest.raises(ValueError, match="chairs: expected model indices of the dataset"):
        ambiguity_study(stages.__getitem__, dataset, {"base": [7]}, alternatives)
    with pytest.raises(ValueError, match="chairs: model m0 is listed with a hidden arms"):
        ambiguity_study(stages.__getitem__, dataset, {"arms": [0]}, alternatives, n_samples=2)
