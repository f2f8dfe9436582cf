"""python -m lmnet_lib.evaluate: every table for a folder of runs, scored chunk by chunk and resumable.

The whole command at paper size, with Table 4, the estimate and an interrupted rerun, is in
tests/test_paper_path.py (a CI step of its own).
"""

import json
import shutil

import numpy as np
import pytest
import torch

from lmnet_lib.config import reproduction_settings
from lmnet_lib.evaluate import (
    check_runs,
    evaluate_table1_resumable,
    file_digest,
    main,
    read_splits,
    runs_model_config,
    score_stage,
)
from lmnet_lib.evaluation.scoring import pair_scores
from lmnet_lib.metrics import TABLE_METRICS


@pytest.fixture(scope="module")
def evaluated(quick_reproduction, tiny_dataset, tmp_path_factory):
    """The quick reproduction's runs: Tables 1 and 2 scored again, chunk by chunk (``evaluate_table1_resumable``,
    what ``evaluate_runs`` runs first), with the reproduction's settings."""
    out = tmp_path_factory.mktemp("evaluated")
    val = read_splits(tiny_dataset, runs_model_config(quick_reproduction / "runs"), ("val",))["val"]
    settings = reproduction_settings(quick=True)
    results = evaluate_table1_resumable(quick_reproduction / "runs", val, settings, out / "evaluation", 0, 1)
    return out, results


@pytest.mark.slow
def test_the_evaluation_of_the_runs_is_the_reproductions_evaluation(quick_reproduction, evaluated):
    """The same runs and settings give the reproduction's Table 1 to the last digit, with an interval over models."""
    reproduced = json.loads((quick_reproduction / "results.json").read_text())
    out, results = evaluated
    for name, row in results["table1"].items():
        for metric in TABLE_METRICS:
            assert row[metric] == reproduced["table1"][name][metric]
            low, high = row[f"{metric}_items_interval"]
            assert low <= row[f"{metric}_items"] <= high
    for name, row in results["table2"].items():  # float64 per-item means against the float32 mean: last digits
        assert row == pytest.approx(reproduced["table2"][name], rel=1e-6)
    assert len(list((out / "evaluation" / "lm-l1").glob("chunk-*.npz"))) == 1


@pytest.mark.slow
def test_a_chunk_of_another_checkpoint_or_seed_is_refused(quick_reproduction, evaluated):
    out, results = evaluated
    folder = out / "evaluation" / "lm-l1"
    digest = file_digest(quick_reproduction / "runs" / "lm-l1" / "best.pt")
    with np.load(next(folder.glob("chunk-*.npz"))) as chunk:
        indices = chunk["items"].tolist()
    with pytest.raises(ValueError, match=r"chunk-0000000\.npz: scored with another checkpoint, seed or items"):
        score_stage(None, None, indices, folder, "0" * 64, 0, 1, 512)  # another checkpoint
    with pytest.raises(ValueError, match=r"scored with another checkpoint, seed or items \(seed 0\)"):
        score_stage(None, None, indices, folder, digest, 1, 1, 512)  # another seed
    with pytest.raises(ValueError, match="scored with another checkpoint, seed or items"):
        score_stage(None, None, indices[:1], folder, digest, 0, 1, 512)  # other items: another chunk size, say


def test_pairs_scored_in_chunks_score_as_in_one_call():
    """Pair i draws its subsample from (seed, first_index + i): the chunks of a long evaluation change nothing."""
    generator = torch.Generator().manual_seed(0)
    gt = torch.rand(5, 1024, 3, generator=generator)
    pred = gt.repeat(1, 2, 1) + 0.02 * torch.randn(5, 2048, 3, generator=generator)  # 2048 points, cut to 1024
    whole = pair_scores(pred, gt, seed=3, workers=1)
    parts = [pair_scores(pred[a:b], gt[a:b], seed=3, workers=1, first_index=a) for a, b in ((0, 2), (2, 5))]
    for key, values in whole.items():
        np.testing.assert_array_equal(np.concatenate([np.asarray(p[key]) for p in parts]), np.asarray(values))


@pytest.mark.slow
def test_the_command_names_the_missing_runs(quick_reproduction, tiny_dataset, tmp_path, capsys):
    runs = tmp_path / "runs"
    shutil.copytree(quick_reproduction / "runs", runs, ignore=shutil.ignore_patterns("last.pt"))
    shutil.rmtree(runs / "plm-lambda0")
    with pytest.raises(FileNotFoundError, match="no best.pt for plm-lambda0; expected all seven runs"):
        check_runs(runs)
    assert main([str(runs), "--data", str(tiny_dataset), "--out", str(tmp_path / "out")]) == 1  # a data problem
    assert "error: RUNS:" in capsys.readouterr().err and not (tmp_path / "out" / "results.json").exists()
