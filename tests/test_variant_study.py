"""Issue 35, parts 3 and 4: the annealed schedule, the multi-hypothesis matcher (its loss, heads, samples and shipped
file) and the variant study's rules (labels, the seed rule, the slot check)."""

import json
import math

import numpy as np
import pytest
import torch

from lmnet_lib import losses, pretrained
from lmnet_lib.config import COSINE_TAIL, HYPOTHESES, RUNS, STAGES, TrainConfig, course_train_config, tiny_config
from lmnet_lib.evaluation import latent_samples, predict_split
from lmnet_lib.evaluation.ambiguity import slot_summary
from lmnet_lib.models import MultiHypothesisImageEncoder
from lmnet_lib.train import StageModel, learning_rate, predict_hypotheses, stage_loss
from lmnet_lib.variant_study import (
    ETAS,
    finished_runs,
    planned_runs,
    run_label,
    seed_rule,
    study_train_config,
    variant_runs_dir,
)

MODEL = tiny_config()


def test_cosine_tail_is_constant_then_anneals_over_the_last_fifth():
    config = TrainConfig(lr=1.0, lr_schedule="cosine-tail")
    total = 100
    start = total - round(COSINE_TAIL * total)
    assert [learning_rate(config, step, total) for step in (0, 50, start)] == [1.0, 1.0, 1.0]
    assert learning_rate(config, start + 10, total) == pytest.approx(0.5 * (1 + math.cos(math.pi * 10 / 20)))
    assert learning_rate(config, total, total) == pytest.approx(0.0, abs=1e-12)
    rates = [learning_rate(config, step, total) for step in range(start, total + 1)]
    assert all(a >= b for a, b in zip(rates, rates[1:]))  # falls monotonically over the tail
    with pytest.raises(ValueError, match="lr_schedule: expected one of"):
        TrainConfig(lr_schedule="cosine_tail")


def test_the_multi_hypothesis_stage_is_beyond_the_paper_and_not_a_reproduction_run():
    assert "mhlm" in STAGES and "mhlm" not in RUNS
    config = course_train_config("mhlm")
    assert config.lambda_div == 0 and config.categories == ("chair",)
    study = study_train_config("mhlm", 0)
    assert study.epochs == study_train_config("plm", 0).epochs == 45 and study.lr_schedule == "cosine-tail"


def test_min_over_heads_learns_only_from_the_nearest_head():
    z_points = torch.zeros(2, 4)
    hypotheses = torch.tensor(
        [[[1.0, 0, 0, 0], [3.0, 0, 0, 0]], [[0, 0, 0, 4.0], [0, 2.0, 0, 0]]], requires_grad=True
    )  # image 0's nearest head is 0 (error 1/4), image 1's is head 1 (error 4/4)
    loss = losses.min_over_heads_l2(hypotheses, z_points)
    assert loss.item() == pytest.approx((0.25 + 1.0) / 2)
    loss.backward()
    assert hypotheses.grad[0, 1].abs().sum() == 0 and hypotheses.grad[1, 0].abs().sum() == 0
    assert hypotheses.grad[0, 0].abs().sum() > 0 and hypotheses.grad[1, 1].abs().sum() > 0
    one = torch.randn(3, 1, 4)
    target = torch.randn(3, 4)
    assert losses.min_over_heads_l2(one, target).item() == pytest.approx(losses.latent_l2(one[:, 0], target).item())
    with pytest.raises(ValueError, match="hypotheses, z_points: expected shapes"):
        losses.min_over_heads_l2(torch.zeros(2, 4), z_points)


def test_the_matcher_has_k_heads_and_its_samples_are_its_heads():
    encoder = MultiHypothesisImageEncoder(MODEL, HYPOTHESES)
    images = torch.rand(3, 3, MODEL.image_size, MODEL.image_size)
    assert encoder(images).shape == (3, HYPOTHESES, MODEL.latent_dim)
    with pytest.raises(ValueError, match="heads: expected a positive int"):
        MultiHypothesisImageEncoder(MODEL, 0)
    torch.manual_seed(0)
    model = StageModel("mhlm", MODEL).eval()
    out = model({"image": images}, sample=False)
    assert torch.allclose(out.mu, out.hypotheses.mean(dim=1)) and torch.allclose(out.z_image, out.mu)
    drawn = model({"image": images}, generator=torch.Generator().manual_seed(1), decode=False).z_image
    assert all(any(torch.equal(drawn[i], head) for head in out.hypotheses[i]) for i in range(3))
    clouds = predict_hypotheses(model, images)
    assert clouds.shape == (3, HYPOTHESES, MODEL.n_points, 3)
    assert torch.allclose(clouds[1, 2], model.decoder(out.hypotheses[1, 2:3])[0], atol=1e-6)
    batch = {"image": images, "z_points": torch.zeros(3, MODEL.latent_dim)}
    train_out = model(batch, generator=torch.Generator().manual_seed(0))
    assert stage_loss("mhlm", train_out, batch, course_train_config("mhlm")).item() == pytest.approx(
        losses.min_over_heads_l2(train_out.hypotheses, batch["z_points"]).item()
    )
    with pytest.raises(ValueError, match="expected the multi-hypothesis stage 'mhlm', got 'plm'"):
        predict_hypotheses(StageModel("plm", MODEL), images)


def test_predict_split_and_latent_samples_give_the_heads_in_order(tiny_dataset):
    from lmnet_lib.data import ShapeNetDataset

    val = ShapeNetDataset(tiny_dataset, "val", image_size=MODEL.image_size, n_points=MODEL.n_points)
    torch.manual_seed(0)
    model = StageModel("mhlm", MODEL).eval()
    indices = [0, 1, 2]
    out = predict_split(model, val, indices, n_samples=HYPOTHESES)
    images = torch.stack([val[i]["image"] for i in indices])
    assert torch.allclose(out.samples, predict_hypotheses(model, images), atol=1e-6)
    z = latent_samples(model, val, indices, HYPOTHESES)
    assert torch.allclose(model.decoder(z["z"][:, 3]), out.samples[:, 3], atol=1e-6)
    with pytest.raises(ValueError, match="its samples are its heads; got n_samples=3"):
        predict_split(model, val, indices, n_samples=3)


def test_slot_summary_finds_dead_and_specialised_heads():
    true = np.array([0, 0, 1, 1])
    nearest = np.array([[0, 1, 0], [0, 1, 0], [1, 0, 0], [1, 0, 0]])  # slot 1 always on the other answer
    best = np.array([0, 0, 0, 1])  # slot 2 never best
    summary = slot_summary(nearest, best, true)
    assert summary["wins"] == [0.75, 0.25, 0.0] and summary["on_other"] == [0.0, 1.0, 0.5]
    assert summary["slots_winning"] == 2 and summary["slots_on_other"] == 2


def test_the_seed_rule_needs_every_seed_beyond_the_noise_on_one_side():
    assert seed_rule([{"a_above_b": "holds"}] * 3) == "holds"
    assert seed_rule([{"a_above_b": "fails"}] * 2) == "fails"
    assert seed_rule([{"a_above_b": "holds"}, {"a_above_b": "within the noise"}]) == "within the noise"
    assert seed_rule([{"a_above_b": "holds"}, {"a_above_b": "fails"}]) == "within the noise"


def test_the_study_folders_and_labels(tmp_path):
    plan = planned_runs((0, 1), ETAS, mhlm=True)
    assert plan[:4] == [("variants", s, None, r) for s in (0, 1) for r in ("plm", "plm-lambda0")]
    assert [row[2] for row in plan if row[0] == "eta"] == list(ETAS) and plan[-1][0] == "mhlm"
    assert all(eta > 0.2 for eta in ETAS)  # the sweep is of larger etas than the paper's
    for kind, seed, eta, run in plan:
        folder = variant_runs_dir(tmp_path, kind, seed, eta) / run
        folder.mkdir(parents=True)
        if run != "plm-lambda0" or seed == 0:  # seed 1's Variant I is unfinished: no history.json
            (folder / "history.json").write_text("{}")
    found = finished_runs(tmp_path)
    assert set(found) == {
        "seed0 Variant II",
        "seed0 Variant I",
        "seed1 Variant II",
        *(f"eta{eta:g} Variant II" for eta in ETAS),
        "multi-hypothesis",
    }
    assert run_label("eta", 0, 0.5, "plm") == "eta0.5 Variant II"
    with pytest.raises(ValueError, match="kind: expected"):
        variant_runs_dir(tmp_path, "other")


@pytest.mark.slow
def test_ship_multi_hypothesis_adds_a_loadable_float16_file(quick_reproduction, tiny_dataset, tmp_path):
    from lmnet_lib.trainer import train_stage

    folder = tmp_path / "shipped"
    folder.mkdir()
    pretrained.build(quick_reproduction, tiny_dataset, folder)
    config = course_train_config("mhlm").replace(epochs=1, steps_per_epoch=2, val_max_items=4)
    train_stage(
        "mhlm",
        tiny_dataset,
        tmp_path / "runs",
        MODEL,
        config,
        device="cpu",
        progress=False,
        ae_checkpoint=quick_reproduction / "runs" / "ae" / "best.pt",
    )
    run = tmp_path / "runs" / "mhlm"
    with pytest.raises(pretrained.PretrainedError, match="is a 'plm' run, expected 'mhlm'"):
        pretrained.ship_multi_hypothesis(quick_reproduction / "runs" / "plm", tiny_dataset, folder)
    manifest = pretrained.ship_multi_hypothesis(run, tiny_dataset, folder)
    assert set(manifest["files"]) == set(RUNS) | {"mhlm"}
    assert json.loads((folder / "manifest.json").read_text()) == manifest
    history = json.loads((run / "history.json").read_text())
    assert manifest["beyond_the_paper"]["mhlm"]["curve"] == pretrained.training_curve(history)
    shipped = pretrained.load("mhlm", folder=folder)
    state = torch.load(folder / "mhlm.pt", weights_only=True)
    assert state["autoencoder"] == "ae" and all(
        v.dtype == torch.float16 for v in state["model"].values() if v.is_floating_point()
    )
    from lmnet_lib.train import load_model

    original = load_model(run / "best.pt")
    images = torch.rand(2, 3, MODEL.image_size, MODEL.image_size)
    gap = (predict_hypotheses(shipped, images) - predict_hypotheses(original, images)).abs().max()
    assert gap < 0.01  # float16 storage of the image encoder only


# ---------------------------------------------------------------- the shipped results


def test_the_shipped_variant_study_follows_its_own_rules():
    """variant_study.json: measured on the shipped models' training set, each over-seed row the t-interval of its
    per-seed means and the seed rule of its per-seed verdicts, the eta curve from Variant I up."""
    from lmnet_lib.evaluation import t_interval

    study = pretrained.read_variant_study()
    assert study["dataset"]["settings"] == pretrained.read_manifest()["dataset"]["settings"]
    seeds = study["seeds"]
    assert seeds["seeds"] == [0, 1, 2]
    for key, row in seeds.items():
        if key == "seeds":
            continue
        per_seed = [row["per_seed"][str(s)] for s in seeds["seeds"]]
        mean, interval = t_interval([entry["mean"] for entry in per_seed])
        assert row["mean"] == pytest.approx(mean) and row["t_interval"] == pytest.approx(list(interval))
        assert row["verdict"] == seed_rule(per_seed)
        for entry in per_seed:
            low, high = entry["interval"]
            assert low <= entry["mean"] <= high
    etas = [row["eta"] for row in study["eta"]]
    assert etas == [0.0, 0.2, *ETAS] and study["eta"][0]["lambda_div"] == 0
    assert {f"seed{s} Variant {v}" for s in (0, 1, 2) for v in ("I", "II")} <= set(study["runs"])
    assert "multi-hypothesis" in study["runs"] and study["meta"]["lr_schedule"] == "cosine-tail"


def test_the_shipped_multi_hypothesis_model_is_scored_in_the_ambiguity_study():
    manifest = pretrained.read_manifest()
    assert "mhlm" in manifest["files"] and "mhlm" not in RUNS
    record = manifest["beyond_the_paper"]["mhlm"]
    assert record["dataset"]["settings"] == manifest["dataset"]["settings"]
    assert record["curve"]["steps"][-1] == 2700  # the plm variants' steps
    config = manifest["train_configs"]["mhlm"]
    assert config["categories"] == ["chair"] and config["lambda_div"] == 0 and config["epochs"] == 45
    study = pretrained.read_ambiguity_study()
    assert study["variants"] == ["Variant II", "Variant I", "multi-hypothesis"]
    assert study["shipped_models"]["mhlm"] == manifest["files"]["mhlm"]["sha256"]
    slots = study["slots"]["multi-hypothesis"]
    assert len(slots["wins"]) == HYPOTHESES and sum(slots["wins"]) == pytest.approx(1.0, abs=1e-5)
    size = sum(path.stat().st_size for path in pretrained.HERE.iterdir() if path.is_file())
    assert size <= 30 * 2**20  # everything shipped in lmnet_lib/pretrained/ stays within 30 MiB
