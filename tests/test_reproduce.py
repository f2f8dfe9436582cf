"""The reproduction script: a quick run on the tiny dataset, and the findings logic."""

import json

import pytest
from test_evaluation import fake_results

from lmnet_lib.evaluation import compute_findings
from lmnet_lib.evaluation.report import spread_note
from lmnet_lib.paper import PAPER_TABLE1, PAPER_TABLE2
from lmnet_lib.reproduce import aggregate_seeds


@pytest.mark.slow
def test_quick_reproduction_writes_every_table(quick_reproduction):
    out = quick_reproduction
    results = json.loads((out / "results.json").read_text())
    assert set(results["table1"]) == {"AE", "Baseline", "LM-Chamfer", "LM-L2", "LM-L1"}
    for name, values in results["table1"].items():
        assert values["chamfer"] > 0 and values["emd"] > 0
        assert results["paper_table1"][name] == PAPER_TABLE1[name]
    assert set(results["table2"]) == {"LM-Chamfer", "LM-L2", "LM-L1"}
    assert set(results["per_category"]["LM-L1"]) <= {"chair", "sofa", "table"}
    diversity = results["diversity"]
    assert set(diversity["variants"]) == {"Variant I", "Variant II"}
    assert len(diversity["sigma_by_azimuth"]["mean"]) == 12
    assert results["findings"] and all(
        set(f) == {"finding", "held", "detail", "margin_exceeds_spread"} for f in results["findings"]
    )
    assert all(f["margin_exceeds_spread"] is None for f in results["findings"])  # one seed: no spread
    assert set(diversity["variants_mu"]) == {"Variant I", "Variant II"}
    # Both variants on every chair image of the experiment, with each image's scores kept.
    assert diversity["variant_positions"] == list(range(diversity["images"]))
    for name in ("Variant I", "Variant II"):
        assert diversity["variants"][name]["items"] == diversity["images"]
        for kind in ("sampled", "mu"):
            per_image = diversity["variant_scores"][name][kind]
            assert len(per_image["chamfer"]) == len(per_image["emd"]) == diversity["images"]
        assert diversity["variants"][name]["chamfer"] == pytest.approx(
            sum(diversity["variant_scores"][name]["sampled"]["chamfer"]) / diversity["images"]
        )
    # Variant II - Variant I, paired per image, with its interval over chairs.
    for kind in ("sampled", "mu"):
        for metric in ("chamfer", "emd"):
            entry = diversity["variant_difference"][kind][metric]
            per_image = [
                b - a
                for a, b in zip(
                    diversity["variant_scores"]["Variant I"][kind][metric],
                    diversity["variant_scores"]["Variant II"][kind][metric],
                )
            ]
            assert entry["mean"] == pytest.approx(sum(per_image) / len(per_image))
            assert entry["interval"][0] <= entry["mean"] + 1e-12 and entry["mean"] - 1e-12 <= entry["interval"][1]
    assert diversity["variant_stride"] == 1
    assert results["meta"]["seeds"] == [0] and results["meta"]["seconds"]["total"] > 0
    assert "native bfloat16" in results["meta"]["machine"] and results["meta"]["date"]
    markdown = (out / "results.md").read_text()
    assert "## Findings" in markdown and "paper 5.40" in markdown
    assert "Variant II - Variant I, paired per image" in markdown and "(every view of every chair" in markdown
    for figure in results["figures"]:
        assert (out / figure).stat().st_size > 0
    assert (out / "runs" / "plm-lambda0" / "best.pt").is_file()


def test_the_full_reproduction_scores_the_variants_on_one_view_in_three():
    # Every azimuth bin and every chair, a third of the pairs; the quick run (a few images) scores all.
    from lmnet_lib.config import ReproductionSettings, course_config, reproduction_settings

    assert reproduction_settings().variant_stride == 3
    assert reproduction_settings(quick=True).variant_stride == 1
    with pytest.raises(ValueError, match="^variant_stride"):
        ReproductionSettings(preset="small", model_config=course_config(), variant_stride=0)


def test_aggregate_seeds_reports_means_and_standard_deviations():
    def one(seed, shift):
        results = fake_results(
            {name: (v["chamfer"] + shift, v["emd"] + shift) for name, v in PAPER_TABLE1.items()},
            {name: (v["l1"], v["l2"] + shift) for name, v in PAPER_TABLE2.items()},
            180.0,
            4.0 + shift,
        )
        results.update(
            per_category={},
            icp_direction=None,
            training={"ae": {"seconds": 1.0}},
            meta={"seeds": [seed], "seconds": {"train ae": 2.0}},
        )
        results["diversity"].update(back_front_spread_ratio_variant1=1.0)
        return results

    aggregated = aggregate_seeds([one(0, 0.0), one(1, 0.2), one(2, 0.4)])
    assert aggregated["table1"]["LM-L1"]["chamfer"] == pytest.approx(5.60)
    assert aggregated["table1"]["LM-L1"]["chamfer_sd"] == pytest.approx(0.2)
    assert aggregated["table2"]["LM-L2"]["l2_sd"] == pytest.approx(0.2)
    assert aggregated["diversity"]["back_front_spread_ratio"] == pytest.approx(4.2)
    assert aggregated["diversity"]["variants"]["Variant II"]["chamfer_sd"] == pytest.approx(0.0)
    assert aggregated["meta"]["seeds"] == [0, 1, 2]
    findings = compute_findings(aggregated)
    by_text = {f["finding"].split(" (")[0]: f for f in findings}
    # LM-L1 vs LM-Chamfer: margins 0.59 (CD) and 0.82 (EMD) against a seed sd of 0.2.
    assert by_text["LM-L1 is better than LM-Chamfer in both Chamfer and EMD"]["margin_exceeds_spread"] is True
    # Variant II vs I: margins 0.03 / 0.06 against sd 0 -> larger; the AE margin 0.94 vs 0.2 too.
    assert "seed sd" in by_text["LM-L1 is better than LM-Chamfer in both Chamfer and EMD"]["detail"]


def test_results_md_says_how_a_failed_finding_missed():
    assert spread_note(True, None) == spread_note(False, None) == ""
    assert "margin is larger than the seed spread" in spread_note(True, True)
    assert "NOT larger" in spread_note(True, False)
    assert spread_note(False, True) == " It failed by more than the seed spread."
    assert "within the noise" in spread_note(False, False)


def test_the_seven_runs_and_their_settings_come_from_one_list():
    """config.RUNS names every run once; a run's stage and settings follow from its name."""
    import dataclasses

    from lmnet_lib.config import (
        PAPER_STAGES,
        RUNS,
        ReproductionSettings,
        reproduction_settings,
        run_stage,
        run_train_config,
        schedule_train_config,
        tiny_config,
    )

    assert RUNS == PAPER_STAGES + ("plm-lambda0",)  # the stage beyond the paper (mhlm) is no reproduction run
    assert [run_stage(run) for run in RUNS] == list(PAPER_STAGES) + ["plm"]
    with pytest.raises(ValueError, match="run: expected one of"):
        run_stage("plm-lambda1")
    variant1, variant2 = run_train_config("plm-lambda0", "converged"), run_train_config("plm", "converged")
    assert variant1.lambda_div == 0 < variant2.lambda_div
    assert variant1 == variant2.replace(lambda_div=0.0) and variant2 == schedule_train_config("plm", "converged")

    quick = reproduction_settings(quick=True)
    with pytest.raises(dataclasses.FrozenInstanceError):
        quick.samples = 7
    with pytest.raises(ValueError, match="schedule: expected one of"):
        ReproductionSettings(preset="tiny", model_config=tiny_config(), schedule="fast")
    configs = {run: quick.run_train_config(run, seed=2) for run in RUNS}
    assert {run: config.epochs for run, config in configs.items()} == {
        "ae": 2,
        "baseline": 1,
        "lm-chamfer": 1,
        "lm-l2": 1,
        "lm-l1": 1,
        "plm": 1,
        "plm-lambda0": 1,
    }
    assert {config.seed for config in configs.values()} == {run_train_config("ae").seed + 2}
    assert configs["plm-lambda0"].lambda_div == 0 and configs["plm"].categories == ("chair",)
    full = reproduction_settings()
    assert full.run_train_config("lm-l1").epochs == run_train_config("lm-l1").epochs


def test_the_stage_table_answers_every_question_about_a_stage():
    from lmnet_lib.config import STAGES
    from lmnet_lib.train import STAGE_TABLE

    assert tuple(STAGE_TABLE) == STAGES
    answers = {
        question: sorted(name for name, stage in STAGE_TABLE.items() if getattr(stage, question))
        for question in ("needs_autoencoder", "matches_latents", "trains_batchnorm", "decodes")
    }
    assert answers == {
        "needs_autoencoder": ["lm-chamfer", "lm-l1", "lm-l2", "mhlm", "plm"],
        "matches_latents": ["lm-chamfer", "lm-l1", "lm-l2"],
        "trains_batchnorm": ["ae", "baseline"],
        "decodes": ["ae", "baseline", "lm-chamfer"],
    }
    assert [name for name, stage in STAGE_TABLE.items() if stage.input == "points"] == ["ae"]


@pytest.mark.slow
def test_the_latent_study_splits_table2_by_the_decoders_null_space(quick_reproduction, tiny_dataset, tmp_path):
    """``--latent-study``: each k trains (or resumes) ae, lm-chamfer and lm-l1, and splits their latent errors by
    D_P's null space: none at k = 32 (tiny decoder: 64 hidden units), k - 64 dimensions above it."""
    import shutil

    from lmnet_lib.reproduce import format_latent_study, main

    runs = tmp_path / "latent32" / "runs"
    runs.mkdir(parents=True)
    for run in ("ae", "lm-chamfer", "lm-l1"):  # the quick reproduction's k = 32 runs: resumed as finished
        shutil.copytree(quick_reproduction / "runs" / run, runs / run)
    argv = ["--data", str(tiny_dataset), "--out", str(tmp_path), "--quick", "--device", "cpu", "--no-progress"]
    assert main(argv + ["--workers", "1", "--latent-study", "32", "96"]) == 0
    study = json.loads((tmp_path / "latent_study.json").read_text())
    assert study["latent_dims"] == [32, 96]
    small, large = study["rows"]["32"], study["rows"]["96"]
    for name in ("LM-Chamfer", "LM-L1"):
        assert small[name]["null_dim"] == 0 and small[name]["null_l2"] == 0.0
        assert large[name]["null_dim"] == 96 - 64
        assert large[name]["row_l2"] + large[name]["null_l2"] == pytest.approx(large[name]["l2"], rel=1e-4)
    results = json.loads((quick_reproduction / "results.json").read_text())
    assert small["LM-L1"]["l1"] == pytest.approx(results["table2"]["LM-L1"]["l1"], rel=1e-6)  # the same runs, items
    assert (tmp_path / "latent96" / "runs" / "lm-l1" / "best.pt").is_file()
    assert "| 96 | 32 |" in format_latent_study(study)
