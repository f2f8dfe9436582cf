"""python -m lmnet_lib.evaluate: every table for a folder of runs, scored chunk by chunk and resumable."""

import json
import shutil

import numpy as np
import pytest
import torch

from lmnet_lib.config import reproduction_settings
from lmnet_lib.evaluate import check_runs, evaluate_runs, main, score_stage
from lmnet_lib.evaluation.scoring import pair_scores
from lmnet_lib.metrics import TABLE_METRICS

pytestmark = pytest.mark.slow


def test_the_evaluation_of_the_runs_is_the_reproductions_evaluation(quick_reproduction, tiny_dataset, tmp_path):
    """The same runs and settings give the reproduction's Table 1 to the last digit."""
    reproduced = json.loads((quick_reproduction / "results.json").read_text())
    settings = reproduction_settings(quick=True)
    results = evaluate_runs(quick_reproduction / "runs", tiny_dataset, tmp_path, settings, workers=1)
    for name, row in results["table1"].items():
        for metric in TABLE_METRICS:
            assert row[metric] == reproduced["table1"][name][metric]
            low, high = row[f"{metric}_items_interval"]
            assert low <= row[f"{metric}_items"] <= high
    for name, row in results["table2"].items():  # float64 per-item means against the float32 mean: last digits
        assert row == pytest.approx(reproduced["table2"][name], rel=1e-6)
    assert results["diversity"]["variants"] == reproduced["diversity"]["variants"]
    assert len(list((tmp_path / "evaluation" / "lm-l1").glob("chunk-*.npz"))) == 1


def test_pairs_scored_in_chunks_score_as_in_one_call():
    """Pair i draws its subsample from (seed, first_index + i): the chunks of a long evaluation change nothing."""
    generator = torch.Generator().manual_seed(0)
    gt = torch.rand(5, 1024, 3, generator=generator)
    pred = gt.repeat(1, 2, 1) + 0.02 * torch.randn(5, 2048, 3, generator=generator)  # 2048 points, cut to 1024
    whole = pair_scores(pred, gt, seed=3, workers=1)
    parts = [pair_scores(pred[a:b], gt[a:b], seed=3, workers=1, first_index=a) for a, b in ((0, 2), (2, 5))]
    for key, values in whole.items():
        np.testing.assert_array_equal(np.concatenate([np.asarray(p[key]) for p in parts]), np.asarray(values))


def test_a_chunk_of_another_checkpoint_or_seed_is_refused(quick_reproduction, tiny_dataset, tmp_path):
    settings = reproduction_settings(quick=True)
    evaluate_runs(quick_reproduction / "runs", tiny_dataset, tmp_path, settings, workers=1, chunk=2)
    with pytest.raises(ValueError, match=r"chunk-0000000\.npz: scored with another checkpoint, seed or items"):
        evaluate_runs(quick_reproduction / "runs", tiny_dataset, tmp_path, settings, seed=1, workers=1, chunk=2)
    with pytest.raises(ValueError, match="scored with another checkpoint"):
        score_stage(None, None, [0, 1], tmp_path / "evaluation" / "ae", "0" * 64, 0, 1, 2)


def test_the_command_writes_the_tables_and_names_what_is_missing(quick_reproduction, tiny_dataset, tmp_path, capsys):
    out = tmp_path / "out"
    argv = [str(quick_reproduction / "runs"), "--data", str(tiny_dataset), "--out", str(out)]
    assert main(argv + ["--views", "rotate", "--max-models", "1", "--workers", "1", "--no-progress"]) == 0
    results = json.loads((out / "results.json").read_text())
    categories = json.loads((tiny_dataset / "manifest.json").read_text())["settings"]["categories"]
    assert results["meta"]["eval_items"] == len(categories) and results["meta"]["eval_views"] == "rotate"
    assert "evaluation (an estimate)" in capsys.readouterr().err
    markdown = (out / "results.md").read_text()
    assert "with its 95 % interval over models" in markdown and "## Table 1" in markdown

    runs = tmp_path / "runs"
    shutil.copytree(quick_reproduction / "runs", runs)
    shutil.rmtree(runs / "plm-lambda0")
    with pytest.raises(FileNotFoundError, match="no best.pt for plm-lambda0; expected all seven runs"):
        check_runs(runs)
    assert main([str(runs), "--data", str(tiny_dataset), "--out", str(tmp_path / "o2")]) == 1
    assert "RUNS:" in capsys.readouterr().err
    assert np.isfinite(results["table1"]["LM-L1"]["chamfer"])
