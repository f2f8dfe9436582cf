"""The course's published models: build from a run, hash-checked loading, clear errors."""

import copy
import json
import shutil

import numpy as np
import pytest
import torch

from lmnet_lib import pretrained
from lmnet_lib.config import RUNS, ModelConfig, course_config
from lmnet_lib.evaluation import TABLE1_STAGES
from lmnet_lib.pretrained import PretrainedError
from lmnet_lib.pretrained.__main__ import largest_change, main, measure_on
from lmnet_lib.train import load_model


@pytest.fixture(scope="module")
def built(quick_reproduction, tiny_dataset, synthetic_pix3d, tmp_path_factory):
    out = tmp_path_factory.mktemp("pretrained")
    # --heldout: the tiny set stands in for the held-out set here (the machinery, not the numbers).
    assert (
        main(
            [
                "build",
                "--results",
                str(quick_reproduction),
                "--data",
                str(tiny_dataset),
                "--out",
                str(out),
                "--heldout",
                str(tiny_dataset),
                "--pix3d",
                str(synthetic_pix3d),
            ]
        )
        == 0
    )
    return out


@pytest.mark.slow
def test_build_writes_every_stage_with_hashes_and_the_runs_numbers(built, quick_reproduction, tiny_dataset):
    manifest = json.loads((built / "manifest.json").read_text())
    assert set(manifest["files"]) == set(RUNS)
    for stage, entry in manifest["files"].items():
        path = built / entry["file"]
        assert entry["size"] == path.stat().st_size and len(entry["sha256"]) == 64
        state = torch.load(path, weights_only=True)
        expected = torch.float32 if stage == "ae" else torch.float16
        assert all(v.dtype == expected for v in state["model"].values() if v.is_floating_point()), stage
        # The latent stages share the autoencoder's file instead of storing a copy of E_P and D_P.
        shares = stage not in ("ae", "baseline")
        assert (state.get("autoencoder") == "ae") == shares
        assert any(k.startswith("point_encoder.") for k in state["model"]) == (stage == "ae")
    results = json.loads((quick_reproduction / "results.json").read_text())
    assert manifest["results"]["table1"] == results["table1"]
    assert manifest["dataset"]["manifest_sha256"] is not None
    assert set(manifest["train_configs"]) == set(RUNS)
    # float16 storage moves no reported number by more than the stated tolerance.
    assert (
        largest_change({"table1": results["table1"], "table2": results["table2"]}, manifest["shipped_results"])
        <= pretrained.TOLERANCE
    )


@pytest.mark.slow
def test_loaded_models_match_the_float32_checkpoints(built, quick_reproduction):
    for stage in ("ae", "lm-l1", "plm"):
        shipped = pretrained.load(stage, folder=built)
        original = load_model(quick_reproduction / "runs" / stage / "best.pt")
        assert shipped.stage == original.stage and not shipped.training
        for (name, a), (_, b) in zip(shipped.state_dict().items(), original.state_dict().items()):
            if a.is_floating_point():
                torch.testing.assert_close(a, b, atol=2e-3, rtol=2e-3, msg=name)


@pytest.mark.slow
def test_shipped_numbers_are_reproduced_from_regenerated_data(built, tiny_dataset, synthetic_pix3d):
    """The manifest's float16 numbers again, from the files, on the same data."""
    manifest = json.loads((built / "manifest.json").read_text())
    again = measure_on(tiny_dataset, quick=True, heldout_root=tiny_dataset, pix3d_root=synthetic_pix3d)(built)
    assert largest_change(manifest["shipped_results"], again) <= 1e-6
    heldout = manifest["shipped_results"]["heldout"]
    assert set(heldout) == {"table1", "table2", "per_category", "part_recall", "diversity", "pix3d", "per_item"}
    table4 = heldout["pix3d"]  # evaluate_pix3d's table without the paper's rows, every record's score kept
    assert set(table4) == {"categories", "models", "per_record", "skipped", "protocol"}
    assert set(table4["models"]) == set(table4["per_record"]) == {"Baseline", "LM-L1"}
    assert table4["models"]["LM-L1"]["chair"]["n"] >= 1 and table4["skipped"]
    # our columns and the part recall of every Table 1 model (the tiny set stands in for the held-out set here)
    assert {"f_0.01", "f_0.02", "low_recall_0.02"} <= set(heldout["table1"]["AE"])
    assert set(heldout["part_recall"]) == {"AE", "Baseline", "LM-Chamfer", "LM-L2", "LM-L1"}
    chairs = heldout["part_recall"]["AE"]["chair"]
    assert {"seat", "leg"} <= set(chairs) and all(0.0 <= value <= 1.0 for value in chairs.values())


@pytest.mark.slow
def test_check_heldout_rescores_a_few_images_against_the_published_per_item_scores(built, tiny_dataset):
    manifest = json.loads((built / "manifest.json").read_text())
    heldout_numbers = manifest["shipped_results"]["heldout"]
    per_item = heldout_numbers["per_item"]
    # the per-item scores are the ones Table 1 averages per category (the tiny set stands in for the held-out set)
    for name, stage in TABLE1_STAGES.items():
        for category, row in heldout_numbers["per_category"][name].items():
            for metric in ("chamfer", "emd"):
                values = [v for v, c in zip(per_item["scores"][stage][metric], per_item["categories"]) if c == category]
                assert np.mean(values) == pytest.approx(row[metric], abs=1e-9), (name, category, metric)
    heldout = pretrained.heldout_split(tiny_dataset, ModelConfig.from_dict(manifest["model_config"]))

    def load_stage(stage):
        return pretrained.load(stage, folder=built)

    checked = pretrained.check_heldout(heldout, per_item, load_stage)
    assert checked and set(checked) <= set(per_item["indices"])
    tampered = copy.deepcopy(per_item)
    tampered["scores"]["lm-l1"]["emd"][per_item["indices"].index(checked[-1])] += 0.5
    with pytest.raises(AssertionError, match="manifest/per_item/lm-l1/emd"):
        pretrained.check_heldout(heldout, tampered, load_stage)
    # one model only (notebook 03 re-scores the autoencoder): the tampered LM-L1 score is not looked at
    assert pretrained.check_heldout(heldout, tampered, load_stage, stages=("ae",)) == checked
    with pytest.raises(ValueError, match=r"stages: \['psgn'\] have no published per-item scores"):
        pretrained.check_heldout(heldout, per_item, load_stage, stages=("psgn",))


@pytest.mark.slow
def test_published_diversity_rescores_every_nth_chair_image_against_the_published_per_image_scores(built, tiny_dataset):
    """The manifest keeps both variants' table scores of every chair image; a notebook re-scores every n-th one
    (``variant_stride``) and shows the published means over all of them."""
    manifest = json.loads((built / "manifest.json").read_text())
    recorded = manifest["shipped_results"]["heldout"]["diversity"]
    assert recorded["variant_positions"] == list(range(recorded["images"]))  # every view of every chair
    for name in ("Variant I", "Variant II"):
        per_image = recorded["variant_scores"][name]["sampled"]["chamfer"]
        assert recorded["variants"][name]["chamfer"] == pytest.approx(np.mean(per_image))
    heldout = pretrained.heldout_split(tiny_dataset, ModelConfig.from_dict(manifest["model_config"]))

    def load_stage(stage):
        return pretrained.load(stage, folder=built)

    measured, _ = pretrained.heldout_diversity(heldout, tiny_dataset, load_stage, quick=True, variant_stride=3)
    assert measured["variant_positions"] == list(range(0, recorded["images"], 3))
    shown = pretrained.published_diversity(measured, recorded)
    assert shown["variants"] == recorded["variants"] and shown["sigma_by_azimuth"] == recorded["sigma_by_azimuth"]
    tampered = copy.deepcopy(recorded)
    tampered["variant_scores"]["Variant II"]["mu"]["emd"][3] += 0.5
    with pytest.raises(AssertionError, match="manifest/diversity/variant_scores/Variant II/mu/emd"):
        pretrained.published_diversity(measured, tampered)


@pytest.mark.slow
def test_published_pix3d_checks_the_records_measured_again(built, synthetic_pix3d, tmp_path):
    """A notebook scores the first records of each category (a smaller synthetic Pix3D is the start of the
    manifest's larger one) and shows the published table after checking each record's score."""
    from lmnet_lib.synthetic.pix3d import make_synthetic_pix3d

    recorded = json.loads((built / "manifest.json").read_text())["shipped_results"]["heldout"]["pix3d"]
    smaller = make_synthetic_pix3d(tmp_path / "pix3d", per_category=2, seed=0)  # 2 of the 4 per category
    larger = {r["img"]: r for r in json.loads((synthetic_pix3d / "pix3d.json").read_text())}
    for record in json.loads((smaller / "pix3d.json").read_text()):
        assert larger[record["img"]] == record  # record k of a category is the same in every size

    def load_stage(stage):
        return pretrained.load(stage, folder=built)

    measured = pretrained.pix3d_table(smaller, tmp_path / "gt", load_stage)
    assert 0 < len(measured["per_record"]["LM-L1"]) < len(recorded["per_record"]["LM-L1"])
    shown = pretrained.published_pix3d(measured, recorded)
    assert shown["models"] == recorded["models"] and shown["paper"] == measured["paper"]
    tampered = copy.deepcopy(recorded)
    img = measured["per_record"]["Baseline"][0]["img"]
    next(r for r in tampered["per_record"]["Baseline"] if r["img"] == img)["emd"] += 0.5
    with pytest.raises(AssertionError, match=f"manifest/pix3d/Baseline/{img}"):
        pretrained.published_pix3d(measured, tampered)
    nudged = copy.deepcopy(recorded)  # as far as another CPU's ICP may move a record: accepted
    next(r for r in nudged["per_record"]["Baseline"] if r["img"] == img)["emd"] += 0.5 * pretrained.PIX3D_TOLERANCE
    pretrained.published_pix3d(measured, nudged)
    unknown = copy.deepcopy(measured)
    unknown["per_record"]["LM-L1"][0]["img"] = "img/chair/9999.png"
    with pytest.raises(AssertionError, match="record img/chair/9999.png was not published"):
        pretrained.published_pix3d(unknown, recorded)


@pytest.mark.slow
def test_missing_corrupt_and_foreign_files_are_named(built, tmp_path):
    folder = tmp_path / "copy"
    shutil.copytree(built, folder)
    (folder / "lm-l1.pt").unlink()
    with pytest.raises(PretrainedError, match=r"lm-l1\.pt: the shipped 'lm-l1' model is missing"):
        pretrained.load("lm-l1", folder=folder)
    data = bytearray((folder / "ae.pt").read_bytes())
    data[-100] ^= 0xFF
    (folder / "ae.pt").write_bytes(bytes(data))
    with pytest.raises(PretrainedError, match=r"ae\.pt: corrupt"):
        pretrained.load("ae", folder=folder)
    with pytest.raises(PretrainedError, match="made for model config 'tiny', not 'course'"):
        pretrained.load("plm", folder=folder, expected_config=course_config())
    with pytest.raises(PretrainedError, match="stage: expected one of"):
        pretrained.load("nope", folder=folder)
    with pytest.raises(PretrainedError, match="no manifest"):
        pretrained.load("ae", folder=tmp_path)


def test_build_refuses_an_unfinished_run(tmp_path, tiny_dataset, capsys):
    (tmp_path / "results").mkdir()
    assert (
        main(["build", "--results", str(tmp_path / "results"), "--data", str(tiny_dataset), "--out", str(tmp_path)])
        == 1
    )
    assert "results.json not found" in capsys.readouterr().err


SHIPPED_TOLERANCE = 0.01  # x100: the same code on another machine may round differently


@pytest.mark.slow
def test_the_shipped_models_reproduce_their_manifest(tmp_path):
    """Regenerate the check items' val models from the dataset settings in the
    manifest, load every shipped model, and score them again."""
    from lmnet_lib.data import InMemoryShapeNet, ShapeNetDataset
    from lmnet_lib.pretrained import score_items
    from lmnet_lib.synthetic import shapenet as synthetic
    from lmnet_lib.synthetic.render import Renderer
    from lmnet_lib.utils.fileio import write_text_atomic

    if not (pretrained.HERE / "manifest.json").is_file():
        pytest.skip("no shipped models yet: python -m lmnet_lib.pretrained build --results RESULTS --data DATA")
    manifest = pretrained.read_manifest()
    for stage in RUNS:
        pretrained.load(stage)  # every file: present, hash, config
    check = manifest["shipped_results"]["check"]
    jobs = {job["model_id"]: job for job in synthetic.plan_models(manifest["dataset"]["settings"])}
    data = tmp_path / "data"
    split = {}
    with Renderer(synthetic.RENDERING_SIZE) as renderer:
        for item in check["items"]:
            if item["model_id"] not in split.get(item["synset"], []):
                synthetic.write_model(data, jobs[item["model_id"]], renderer)
                split.setdefault(item["synset"], []).append(item["model_id"])
    write_text_atomic(
        data / "splits" / "val_models.json", json.dumps({s: [f"{s}/{m}" for m in ids] for s, ids in split.items()})
    )
    config = manifest["model_config"]
    val = InMemoryShapeNet.load(
        ShapeNetDataset(data, "val", image_size=config["image_size"], n_points=config["n_points"])
    )
    where = {(val.models[m]["model_id"], v): i for i, (m, v) in enumerate(val.items)}
    indices = [where[(item["model_id"], item["view"])] for item in check["items"]]
    again = score_items(pretrained.load, val, indices)
    for stage, scores in check["scores"].items():
        for metric in ("chamfer", "emd"):
            assert np.allclose(again[stage][metric], scores[metric], atol=SHIPPED_TOLERANCE), (stage, metric)


def test_the_shipped_models_were_trained_on_this_version_of_the_synthetic_data():
    """A change to what the generator writes bumps shapenet.FORMAT_VERSION (the part colours did, in version 2);
    the shipped models, and the numbers the notebooks check them against, must then be built again."""
    from lmnet_lib.synthetic import shapenet as synthetic

    if not (pretrained.HERE / "manifest.json").is_file():
        pytest.skip("no shipped models yet: python -m lmnet_lib.pretrained build --results RESULTS --data DATA")
    settings = pretrained.read_manifest()["dataset"]["settings"]
    assert settings == synthetic.resolve_settings("small", seed=0), "rebuild: python -m lmnet_lib.pretrained train"


def _training_shapes(settings: dict) -> tuple:
    """(model ids, shape seeds) of the train split of a synthetic dataset with these settings."""
    from lmnet_lib.synthetic import shapenet as synthetic

    jobs = {job["model_id"]: job for job in synthetic.plan_models(settings)}
    train = [
        entry.split("/")[1] for members in synthetic.dataset_splits(settings)["train"].values() for entry in members
    ]
    return set(train), {jobs[m]["seed"] for m in train}


def test_the_heldout_set_shares_no_shape_with_any_training_split():
    """The notebooks score the shipped models on the held-out set only: none
    of its shapes is in the shipped models' training split, nor in the
    training split of either course mode (what a student's own runs train on)."""
    from lmnet_lib import course
    from lmnet_lib.synthetic import pix3d as pix3d_synthetic
    from lmnet_lib.synthetic import shapenet as synthetic

    heldout = synthetic.resolve_settings(**course.HELDOUT_GENERATION)
    jobs = synthetic.plan_models(heldout)
    held_ids, held_seeds = {job["model_id"] for job in jobs}, {job["seed"] for job in jobs}
    splits = synthetic.dataset_splits(heldout)
    assert sum(len(m) for m in splits["val"].values()) == len(jobs) == 70 and not splits["train"]
    trained = [
        synthetic.resolve_settings(course.course_settings(mode).preset, seed=course.course_settings(mode).seed)
        for mode in course.MODES
    ]
    if (pretrained.HERE / "manifest.json").is_file():
        trained.append(pretrained.read_manifest()["dataset"]["settings"])
    else:
        trained.append(synthetic.resolve_settings("small", seed=0))  # what the shipped models are built from
    for settings in trained:
        ids, seeds = _training_shapes(settings)
        assert ids and not ids & held_ids and not seeds & held_seeds, settings
        # The synthetic Pix3D of notebook 07 draws its shapes from seeds of its own, too.
        for per_category in (8, 24):
            pix3d_seeds = {
                pix3d_synthetic.shape_seed(0, category, index)
                for category in pix3d_synthetic.PAPER_CATEGORIES
                for index in range(per_category)
            }
            assert not pix3d_seeds & seeds


@pytest.mark.slow
def test_trained_on_names_the_shipped_models_dataset(built):
    """pretrained.trained_on: the preset and the size of the train split the models saw."""
    from lmnet_lib.synthetic.shapenet import dataset_splits

    info = pretrained.trained_on(built)
    assert info["preset"] is None  # the tests' tiny set is no preset: a subset of the categories
    assert info["training_shapes"] == sum(len(ids) for ids in dataset_splits(info["settings"])["train"].values()) > 0
    if (pretrained.HERE / "manifest.json").is_file():
        shipped = pretrained.trained_on()
        assert shipped["preset"] == "small" and shipped["training_shapes"] == 560


# ---------------------------------------------------------------- published numbers, convergence, the train command


def test_published_returns_the_recorded_numbers_after_checking_the_measured_ones():
    recorded = {"table1": {"LM-L1": {"chamfer": 9.205175, "emd": 15.65, "items": 70}}, "ratio": [2.7, None]}
    measured = {
        "table1": {"LM-L1": {"chamfer": 9.20495, "emd": 15.6552, "items": 70}},
        "ratio": [2.7049, None],
        "indices": [1, 2],
    }
    shown = pretrained.published(measured, recorded)
    assert shown["table1"]["LM-L1"] == recorded["table1"]["LM-L1"]  # what is printed: the same on every CPU
    assert f"{shown['table1']['LM-L1']['chamfer']:.2f}" == "9.21"  # measured here: 9.20
    assert shown["ratio"] == [2.7, None] and shown["indices"] == [1, 2]  # what the manifest lacks stays measured
    with pytest.raises(AssertionError, match=r"manifest/table1/LM-L1/emd: measured 15.7000, published 15.6500"):
        pretrained.published(
            {"table1": {"LM-L1": {"chamfer": 9.205, "emd": 15.70, "items": 70}}, "ratio": [2.7, None]}, recorded
        )
    with pytest.raises(AssertionError, match="manifest/ratio/1"):
        pretrained.published({"table1": measured["table1"], "ratio": [2.7, 1.0]}, recorded)
    with pytest.raises(AssertionError, match="not measured: ratio"):
        pretrained.published({"table1": measured["table1"]}, recorded)
    with pytest.raises(AssertionError, match="items: measured 69"):
        pretrained.published(
            {"table1": {"LM-L1": {"chamfer": 9.2, "emd": 15.65, "items": 69}}, "ratio": [2.7, None]}, recorded
        )
    assert pretrained.published(np.float32(1.004), 1.0) == 1.0  # numpy and torch scalars are numbers too


def test_converged_is_the_two_percent_rule_over_the_last_fifth_of_the_steps():
    epochs = list(range(1, 11))
    flat = {
        "steps": [10 * e for e in epochs],
        "val_chamfer": [10.0 - e * 0.5 if e < 8 else 6.5 - 0.01 * e for e in epochs],
    }
    # at step 80 (the last 20 % start after it): 6.42; best after: 6.40 -> 0.3 % better
    assert pretrained.improvement_at_end(flat) == pytest.approx((6.42 - 6.40) / 6.42)
    assert pretrained.converged(flat)
    falling = {"steps": flat["steps"], "val_chamfer": [10.0 - 0.5 * e for e in epochs]}
    assert pretrained.improvement_at_end(falling) == pytest.approx((6.0 - 5.0) / 6.0)
    assert not pretrained.converged(falling)
    # plm validates every 5th epoch: None elsewhere; worse at the end counts as no improvement
    sparse = {"steps": flat["steps"], "val_chamfer": [None, None, None, None, 7.0, None, None, None, None, 7.1]}
    assert pretrained.improvement_at_end(sparse) == 0.0
    with pytest.raises(ValueError, match="at least two"):
        pretrained.improvement_at_end({"steps": [1, 2], "val_chamfer": [None, 3.0]})


def test_the_manifest_says_which_shipped_runs_meet_the_two_percent_rule_on_their_own_curves():
    # Recomputed from the curves the manifest records, whichever way each falls: the README and notebook 02 print
    # manifest["results"]["convergence"], so it must be what the rule gives on those curves.
    manifest = pretrained.read_manifest()
    results = manifest["results"]
    assert results["meta"]["schedule"] == "converged"
    assert set(results["curves"]) == set(results["convergence"]) == set(RUNS)
    for stage, curve in results["curves"].items():
        assert len(curve["steps"]) == manifest["train_configs"][stage]["epochs"], f"{stage}: not one point per epoch"
        expected = pretrained.convergence(curve)
        assert expected["converged"] is not None, f"{stage}: its curve is too short to judge"
        assert results["convergence"][stage]["converged"] == expected["converged"], stage
        assert results["convergence"][stage]["improvement_at_end"] == pytest.approx(expected["improvement_at_end"]), (
            stage
        )


def test_convergence_is_none_for_a_run_too_short_to_judge():
    assert pretrained.convergence({"steps": [6], "val_chamfer": [8.0]}) == {
        "improvement_at_end": None,
        "converged": None,
    }
    judged = pretrained.convergence({"steps": [10, 20, 30, 40, 50], "val_chamfer": [9.0, 8.0, 7.0, 6.0, 5.9]})
    assert judged == {"improvement_at_end": pytest.approx(0.1 / 6.0), "converged": True}


def test_training_curve_gives_the_steps_of_every_epoch():
    history = {
        "epochs": [1, 2, 3],
        "steps": 51,
        "train_loss": [0.3, 0.2, 0.1],
        "val_chamfer": [9.0, 8.0, 7.5],
        "val_fscore": [0.1, 0.2, 0.25],
    }
    assert pretrained.training_curve(history) == {
        "steps": [17, 34, 51],
        "train_loss": [0.3, 0.2, 0.1],
        "val_chamfer": [9.0, 8.0, 7.5],
        "val_fscore": [0.1, 0.2, 0.25],
    }


def test_train_refuses_a_results_folder_with_a_run_unless_resumed(tmp_path, tiny_dataset, capsys):
    (tmp_path / "results" / "runs" / "ae").mkdir(parents=True)
    (tmp_path / "results" / "runs" / "ae" / "last.pt").write_bytes(b"not really")
    assert (
        main(["train", "--data", str(tiny_dataset), "--results", str(tmp_path / "results"), "--out", str(tmp_path)])
        == 2
    )
    err = capsys.readouterr().err
    assert "already holds a run" in err and "--resume" in err and len(err.strip().splitlines()) == 1


def fake_seed(seed: int) -> dict:
    """A one-seed results.json with the keys the reproduction summary reads."""
    from test_evaluation import fake_results

    shift = 0.1 * seed
    table1 = {
        "AE": (4.5 + shift, 8.0),
        "Baseline": (5.5, 11.0 - shift),
        "LM-Chamfer": (5.0, 8.4),
        "LM-L2": (5.2 - shift, 8.5),
        "LM-L1": (5.1, 8.45 + shift),
    }
    table2 = {"LM-Chamfer": (35.0, 22.0), "LM-L2": (16.0, 5.4), "LM-L1": (14.0 + seed, 4.8)}
    results = fake_results(table1, table2, 180.0, 4.0 + seed)
    results["diversity"]["back_front_spread_ratio_variant1"] = 1.0
    results["diversity"]["coverage"] = None
    results.update(
        per_category={},
        icp_direction=None,
        training={},
        meta={"seeds": [seed], "seconds": {}, "schedule": "course", "preset": "small"},
    )
    return results


def test_the_reproduction_summary_keeps_the_seed_means_spreads_and_each_seeds_verdicts(tmp_path, capsys):
    import statistics

    from lmnet_lib.reproduce import aggregate_seeds

    per_seed = [fake_seed(seed) for seed in (0, 1, 2)]
    results = tmp_path / "seeds"
    for seed, seed_results in zip((0, 1, 2), per_seed):
        (results / f"seed{seed}").mkdir(parents=True)
        (results / f"seed{seed}" / "results.json").write_text(json.dumps(seed_results))
    aggregated = aggregate_seeds(copy.deepcopy(per_seed))
    aggregated["meta"]["data_name"] = "data"
    (results / "results.json").write_text(json.dumps(aggregated))
    data = tmp_path / "data"
    data.mkdir()
    # Without the run's data folder's manifest the summary would not say which version of the set it measured.
    assert main(["reproduction", "--results", str(results), "--data", str(data), "--out", str(tmp_path)]) == 1
    assert "--data" in capsys.readouterr().err
    (data / "manifest.json").write_text(json.dumps({"settings": {"seed": 0, "format_version": 2}}))
    elsewhere = tmp_path / "other"
    elsewhere.mkdir()
    (elsewhere / "manifest.json").write_text((data / "manifest.json").read_text())
    with pytest.raises(PretrainedError, match="names 'data'"):
        pretrained.write_reproduction(results, elsewhere, tmp_path)
    assert main(["reproduction", "--results", str(results), "--data", str(data), "--out", str(tmp_path)]) == 0
    assert "seeds [0, 1, 2]" in capsys.readouterr().out
    summary = pretrained.read_reproduction(tmp_path)
    assert summary["dataset"]["name"] == "data" and summary["dataset"]["settings"]["format_version"] == 2
    values = [5.2 - 0.1 * seed for seed in (0, 1, 2)]
    row = summary["table1"]["LM-L2"]
    assert row["chamfer"] == pytest.approx(statistics.mean(values))
    assert row["chamfer_sd"] == pytest.approx(statistics.stdev(values))
    assert summary["diversity"]["back_front_spread_ratio_sd"] == pytest.approx(1.0)
    assert [seed["seed"] for seed in summary["per_seed"]] == [0, 1, 2]
    assert summary["per_seed"][2]["table2"]["LM-L1"]["l1"] == 16.0
    assert all(len(seed["held"]) == len(summary["findings"]) for seed in summary["per_seed"])
    with pytest.raises(PretrainedError, match="seed1/results.json not found"):
        (results / "seed1" / "results.json").unlink()
        pretrained.write_reproduction(results, data, tmp_path)
    with pytest.raises(PretrainedError, match="no reproduction summary"):
        pretrained.read_reproduction(tmp_path / "nowhere")


def test_the_shipped_reproduction_summary_is_the_mean_and_spread_of_its_seeds():
    """reproduction.json (three seeds of the course schedule) holds together: its means and spreads are those
    of its per-seed numbers, and its findings are what compute_findings says of the means."""
    import statistics

    from lmnet_lib.evaluation import compute_findings

    summary = pretrained.read_reproduction()
    assert summary["seeds"] == [0, 1, 2] and summary["schedule"] == "course" and summary["preset"] == "small"
    for name, row in summary["table1"].items():
        for metric in ("chamfer", "emd"):
            values = [seed["table1"][name][metric] for seed in summary["per_seed"]]
            assert row[metric] == pytest.approx(statistics.mean(values))
            assert row[f"{metric}_sd"] == pytest.approx(statistics.stdev(values))
    ratios = [seed["back_front_spread_ratio"] for seed in summary["per_seed"]]
    assert summary["diversity"]["back_front_spread_ratio_sd"] == pytest.approx(statistics.stdev(ratios))
    findings = compute_findings({"table1": summary["table1"], "table2": summary["table2"]})
    stored = {item["finding"]: item["held"] for item in summary["findings"]}
    assert all(stored[item["finding"]] == item["held"] for item in findings)
    assert "reproduction.json" in (pretrained.HERE.parent.parent / "pyproject.toml").read_text()


def test_the_shipped_reproduction_stores_each_findings_one_text():
    """reproduction.json keys its findings by their texts: the registry's, in its order (a text changed in
    ``evaluation.findings.FINDINGS`` must be rewritten there too, the text keys only)."""
    from lmnet_lib.evaluation import FINDINGS

    summary = pretrained.read_reproduction()
    reported = [finding.text for finding in FINDINGS.values() if finding.reported]
    assert [item["finding"] for item in summary["findings"]] == reported
    assert all(list(seed["held"]) == reported for seed in summary["per_seed"])


def test_the_shipped_reproduction_and_latent_study_were_measured_on_the_current_synthetic_set():
    """reproduction.json and latent_study.json record the --data folder's settings, which include
    ``FORMAT_VERSION``: after a change to the synthetic data they must be measured again (the README's commands),
    or the notebooks would set old numbers beside the shipped models' new ones."""
    from lmnet_lib.synthetic import shapenet as synthetic

    for name, record in (
        ("reproduction.json", pretrained.read_reproduction()),
        ("latent_study.json", pretrained.read_latent_study()),
        ("converged_study.json", pretrained.read_converged_study()),
        ("regime_study.json", pretrained.read_regime_study()),
    ):
        settings = (record.get("dataset") or {}).get("settings")
        assert settings == synthetic.resolve_settings("small", seed=0), (
            f"{name} was measured on another synthetic set; run it again (README, 'three seeds')"
        )


def test_the_shipped_latent_study_splits_table2_by_the_null_space_of_d_ps_first_layer(tmp_path, capsys):
    """latent_study.json (``--latent-study 128 512``): no null space at the course's 128-d latent, 512 - 256 at the
    paper's size; each L2 error is its row-space part plus its null-space part. And the command that writes it
    refuses a folder without a study."""
    study = pretrained.read_latent_study()
    assert study["latent_dims"] == [128, 512] and study["meta"]["schedule"] == "course"
    for k, row in study["rows"].items():
        for name in ("LM-Chamfer", "LM-L1"):
            entry = row[name]
            assert entry["null_dim"] == max(0, int(k) - 256)
            assert entry["row_l2"] + entry["null_l2"] == pytest.approx(entry["l2"], rel=1e-4)
            assert entry["chamfer"] > 0 and entry["emd"] > 0
    assert "latent_study.json" in (pretrained.HERE.parent.parent / "pyproject.toml").read_text()
    assert main(["latent-study", "--results", str(tmp_path), "--data", str(tmp_path), "--out", str(tmp_path)]) == 1
    assert "latent_study.json not found" in capsys.readouterr().err
    with pytest.raises(pretrained.PretrainedError, match="no latent study"):
        pretrained.read_latent_study(tmp_path)
