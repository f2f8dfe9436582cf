"""The paper's experiment at paper size, end to end: every stage, the evaluation and Table 4, a few steps each.

A separate step of .ci/run (``LMNET_PAPER_PATH=1 pytest -n 0 tests/test_paper_path.py``), not part of the
README's test command: the paper-size image encoder (22.7M parameters at 128x128) is slow on a CPU even for two
steps a stage. The dataset is synthetic, written in the real layout (ShapeNetRendering/, ShapeNet_pointclouds/,
splits/) with 2048- and 1024-point clouds, one training and one val model per category, 4 views each; Pix3D is the
synthetic one, in Pix3D's layout, one record per category.
"""

import json
import os
import shutil

import pytest

from lmnet_lib.config import PAPER_VAL_MAX_ITEMS, RUNS, paper_config, run_stage
from lmnet_lib.evaluate import main as evaluate_main
from lmnet_lib.reproduce import main as reproduce_main
from lmnet_lib.synthetic.pix3d import make_synthetic_pix3d
from lmnet_lib.synthetic.shapenet import make_dataset
from lmnet_lib.train import load_checkpoint
from lmnet_lib.trainer import checkpoint_bytes

pytestmark = pytest.mark.skipif(
    os.environ.get("LMNET_PAPER_PATH") != "1",
    reason="the paper-size path runs in its own step of .ci/run: LMNET_PAPER_PATH=1 pytest -n 0 "
    "tests/test_paper_path.py",
)

MAX_STEPS = 2


def folder_bytes(folder) -> int:
    return sum(path.stat().st_size for path in folder.rglob("*") if path.is_file())


def test_reproduce_and_evaluate_at_paper_size(tmp_path, capsys):
    data, pix3d, out = tmp_path / "shapenet", tmp_path / "pix3d", tmp_path / "results"
    make_dataset(data, preset="tiny", models_per_category=2, views=4, val_fraction=0.5, workers=1, progress=False)
    make_synthetic_pix3d(pix3d, per_category=1)
    argv = ["--data", str(data), "--out", str(out), "--config", "paper", "--max-steps", str(MAX_STEPS)]
    argv += ["--batch-size", "2", "--views", "rotate", "--pix3d", str(pix3d), "--workers", "2", "--num-workers", "0"]
    assert reproduce_main(argv) == 0
    printed = capsys.readouterr().err
    # The cost before it starts: steps per stage, the step time measured here, the hours and the disk.
    assert "training (an estimate, from steps timed on cpu)" in printed and "evaluation (an estimate)" in printed
    assert "GiB" in printed and "frame" in printed.lower()

    results = json.loads((out / "results.json").read_text())
    assert results["meta"]["model_config"] == "paper" and results["meta"]["schedule"] == "paper"
    assert results["meta"]["max_steps"] == MAX_STEPS
    for run in RUNS:  # every stage, at the paper's sizes, capped
        state = load_checkpoint(out / "runs" / run / "best.pt")
        assert state["model_config"] == paper_config().to_dict()
        assert state["history"]["steps"] <= MAX_STEPS
        assert state["train_config"]["val_max_items"] == PAPER_VAL_MAX_ITEMS
    plm = load_checkpoint(out / "runs" / "plm" / "best.pt")["train_config"]
    assert plm["select_checkpoint"] == "best_val_chamfer_sampled"  # the released code's selection
    assert set(results["table1"]) == {"AE", "Baseline", "LM-Chamfer", "LM-L2", "LM-L1"}
    assert set(results["table2"]) == {"LM-Chamfer", "LM-L2", "LM-L1"}
    assert results["diversity"]["variants"]["Variant II"]["items"] > 0
    table4 = results["table4"]
    assert set(table4["models"]) == {"Baseline", "LM-L1"} and table4["categories"] == ["chair", "sofa", "table"]
    markdown = (out / "results.md").read_text()
    assert "paper model, paper schedule" in markdown and "## Table 4: Pix3D" in markdown
    # The disk: the seven runs' checkpoints (2.1 GiB at paper size, ``trainer.checkpoint_bytes``: last.pt keeps
    # Adam's two moments to resume) and little else. They alone exceed the 1 GB the issue hoped for.
    checkpoints = sum(checkpoint_bytes(run_stage(run), paper_config()) for run in RUNS)
    assert folder_bytes(out / "runs") <= 1.02 * checkpoints
    assert folder_bytes(tmp_path) - folder_bytes(out / "runs") < 100 * 2**20

    # The evaluation alone, on the same runs, in a folder holding the reproduction's kept evaluation: every chunk,
    # the diversity and Table 4 are kept, so it rescores nothing; interrupted (one stage's chunk lost), it scores
    # only that chunk, and the tables are the same.
    again = tmp_path / "evaluated"
    shutil.copytree(out / "evaluation", again / "evaluation")
    argv = [str(out / "runs"), "--data", str(data), "--out", str(again), "--views", "rotate", "--pix3d", str(pix3d)]
    assert evaluate_main(argv) == 0
    evaluated = json.loads((again / "results.json").read_text())
    assert evaluated["table1"] == results["table1"] and evaluated["table4"] == results["table4"]
    assert evaluated["meta"]["eval_views"] == "rotate" and evaluated["meta"]["eval_items"] == 7
    chunk = again / "evaluation" / "lm-l1" / "chunk-0000000.npz"
    chunk.unlink()
    assert evaluate_main(argv) == 0 and chunk.is_file()
    rerun = json.loads((again / "results.json").read_text())
    assert rerun["table1"] == results["table1"] and rerun["table2"] == results["table2"]
