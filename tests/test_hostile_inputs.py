"""Hostile inputs to training, the splits, pix3d.json and geometry (issue 14).

Every user error of a CLI is one ``error: ...`` line with exit status 1 (a
data problem) or 2 (a usage error). The datasets here are hand-made in the
real layout (a few flat images, random clouds), so no renderer is needed.
"""

from __future__ import annotations

import importlib.util
import json
import os
import re
from pathlib import Path

import numpy as np
import pytest
import torch
from PIL import Image

from lmnet_lib import pix3d, pix3d_records, reproduce, trainer
from lmnet_lib.data import ShapeNetDataset, check_layout, load_split
from lmnet_lib.geometry import farthest_point_sample, farthest_point_sample_numpy, sample_surface
from lmnet_lib.utils.cli import DataError

REPO = Path(__file__).resolve().parents[1]
CHAIR, SOFA = "03001627", "04256520"


def write_model(root: Path, synset: str, model: str, split: str, n_views: int = 3, seed: int = 0) -> None:
    """One model in the real layout: n_views flat 137x137 renderings, random clouds, a split entry."""
    folder = root / "ShapeNetRendering" / synset / model / "rendering"
    folder.mkdir(parents=True, exist_ok=True)
    rgba = np.zeros((137, 137, 4), np.uint8)
    rgba[40:100, 40:100] = (200, 120, 60, 255)
    for v in range(n_views):
        Image.fromarray(rgba, mode="RGBA").save(folder / f"{v:02d}.png")
    (folder / "renderings.txt").write_text("".join(f"{v:02d}.png\n" for v in range(n_views)))
    (folder / "rendering_metadata.txt").write_text("".join(f"{30.0 * v} 25 0 0.8 25\n" for v in range(n_views)))
    clouds = root / "ShapeNet_pointclouds" / synset / model
    clouds.mkdir(parents=True, exist_ok=True)
    rng = np.random.default_rng(seed)
    for n in (2048, 1024):
        np.save(clouds / f"pointcloud_{n}.npy", rng.uniform(-0.5, 0.5, (n, 3)).astype(np.float32))
    path = root / "splits" / f"{split}_models.json"
    path.parent.mkdir(exist_ok=True)
    content = json.loads(path.read_text()) if path.exists() else {}
    content.setdefault(synset, []).append(f"{synset}/{model}")
    path.write_text(json.dumps(content))


def small_dataset(root: Path) -> Path:
    """Chairs: 2 train models, 1 val model, 3 views each."""
    for i, split in enumerate(("train", "train", "val")):
        write_model(root, CHAIR, f"m{i}", split, seed=i)
    return root


def one_error_line(err: str) -> str:
    lines = [line for line in err.splitlines() if line.strip()]
    assert len(lines) == 1 and lines[0].startswith("error: ") and "Traceback" not in err, err
    return lines[0]


def run_train(argv: list, capsys) -> tuple:
    """(exit status, the one error line or '') of ``python -m lmnet_lib.trainer`` with argv."""
    try:
        code = trainer.main(argv)
    except SystemExit as exit_:  # argparse
        code = exit_.code
    err = capsys.readouterr().err
    return code, (one_error_line(err) if code else "")


def train_argv(data: Path, out: Path, *extra) -> list:
    return [
        "ae",
        "--data",
        str(data),
        "--config",
        "tiny",
        "--out",
        str(out),
        "--device",
        "cpu",
        "--no-progress",
        *extra,
    ]


# --------------------------------------------------------------------------- #
# Training options: usage errors (2), refused before anything runs
# --------------------------------------------------------------------------- #


@pytest.mark.parametrize(
    "option,value,expected",
    [
        ("--batch-size", "0", "--batch-size: expected an integer >= 1, got 0"),
        ("--epochs", "0", "--epochs: expected an integer >= 1, got 0"),
        ("--lr", "nan", "--lr: expected a positive finite number, got nan"),
        ("--lr", "inf", "--lr: expected a positive finite number, got inf"),
        ("--lr", "-1e-3", "--lr: expected a positive finite number, got -0.001"),
        ("--seed", "-1", "--seed: expected an integer >= 0, got -1"),
        ("--lambda", "nan", "--lambda: expected a finite number >= 0, got nan"),
        (
            "--train-views",
            "abc",
            "--train-views: expected 'all' or comma-separated view indices such as 0,6,12, got 'abc'",
        ),
        ("--train-views", "0,0", "--train-views: expected None (all) or distinct view indices >= 0, got (0, 0)"),
        ("--num-workers", "-2", "--num-workers: expected an integer >= 0, got -2"),
        ("--epochs", "abc", "argument --epochs: invalid int value: 'abc'"),
    ],
)
def test_bad_training_options_are_one_line_usage_errors(tmp_path, capsys, option, value, expected):
    code, line = run_train(train_argv(tmp_path / "nowhere", tmp_path / "runs", f"{option}={value}"), capsys)
    assert code == 2 and expected in line
    assert not (tmp_path / "runs").exists()  # refused before anything was written


def test_train_config_refuses_non_finite_numbers():
    from lmnet_lib.config import TrainConfig

    for changes in ({"lr": float("inf")}, {"lr": float("nan")}, {"lambda_div": float("inf")}, {"eta": float("nan")}):
        key = next(iter(changes))
        with pytest.raises(ValueError, match=f"{key}: expected"):
            TrainConfig(**changes)
    with pytest.raises(ValueError, match="seed: expected an integer >= 0, got -1"):
        TrainConfig(seed=-1)


def test_training_folders_that_are_files_or_not_writable(tmp_path, capsys):
    data = small_dataset(tmp_path / "data")
    a_file = tmp_path / "file.txt"
    a_file.write_text("x")
    code, line = run_train(train_argv(data, a_file), capsys)
    assert code == 2 and f"--out: {a_file} is a file, expected a folder" in line
    code, line = run_train(train_argv(a_file, tmp_path / "runs"), capsys)
    assert code == 2 and f"--data: {a_file} is a file, expected a folder" in line
    code, line = run_train(train_argv(tmp_path / "missing", tmp_path / "runs"), capsys)
    assert code == 2 and "--data:" in line and "does not exist" in line
    folder = tmp_path / "read-only"
    folder.mkdir()
    folder.chmod(0o500)
    target = folder if not os.access(folder, os.W_OK) else Path("/sys")  # root ignores the permission bits
    if not target.is_dir():
        pytest.skip("no folder that refuses writes to this user")
    code, line = run_train(train_argv(data, target / "runs"), capsys)
    assert code == 2 and "--out: cannot write in" in line and "expected a writable folder" in line


# --------------------------------------------------------------------------- #
# Data problems (1): empty splits, truncated checkpoints, a diverging run
# --------------------------------------------------------------------------- #


def test_an_empty_val_split_is_refused_naming_the_file(tmp_path, capsys):
    data = small_dataset(tmp_path / "data")
    val = data / "splits" / "val_models.json"
    val.write_text("{}")
    with pytest.raises(ValueError, match=f"{val}: holds no models"):
        ShapeNetDataset(data, "val")
    code, line = run_train(train_argv(data, tmp_path / "runs"), capsys)
    assert code == 1 and f"{val}: holds no models" in line
    assert not (tmp_path / "runs" / "ae").exists()  # no run, no "0.000" validation score
    assert any(f"{val}: holds no models" in problem for problem in check_layout(data, n_views=3)["problems"])


def test_a_category_without_val_models_is_refused(tmp_path, capsys):
    data = small_dataset(tmp_path / "data")
    val = data / "splits" / "val_models.json"
    val.write_text(json.dumps({CHAIR: [f"{CHAIR}/m2"], SOFA: []}))  # an empty list
    with pytest.raises(DataError, match=f"{val}: synset '{SOFA}': lists no models"):
        load_split(data, "val")
    code, line = run_train(train_argv(data, tmp_path / "runs"), capsys)
    assert code == 1 and f"synset '{SOFA}': lists no models" in line and str(val) in line
    # A category the train split has and the val split lacks altogether.
    write_model(data, SOFA, "s0", "train", seed=5)
    write_model(data, SOFA, "s1", "train", seed=6)
    val.write_text(json.dumps({CHAIR: [f"{CHAIR}/m2"]}))
    code, line = run_train(train_argv(data, tmp_path / "runs"), capsys)
    assert code == 1 and f"{val}: no val models for synset(s) {SOFA}, which the run trains on" in line
    problems = check_layout(data, n_views=3)["problems"]
    assert any(f"{val}: no val models for synset(s) {SOFA}" in problem for problem in problems)


def test_a_truncated_checkpoint_on_resume_names_the_path(tmp_path, capsys):
    data = small_dataset(tmp_path / "data")
    last = tmp_path / "runs" / "ae" / "last.pt"
    last.parent.mkdir(parents=True)
    torch.save({"stage": "ae", "model": {"w": torch.zeros(5000)}}, last)
    last.write_bytes(last.read_bytes()[:3000])
    code, line = run_train(train_argv(data, tmp_path / "runs", "--resume"), capsys)
    assert code == 1 and f"{last}: cannot load the checkpoint, it is truncated or damaged" in line
    with pytest.raises(ValueError, match="truncated or damaged"):
        trainer.load_checkpoint(last)
    torch.save([1, 2, 3], last)  # loads, but is not one of ours
    with pytest.raises(DataError, match="not a checkpoint of lmnet_lib.trainer"):
        trainer.load_checkpoint(last)


def test_a_diverging_run_says_the_loss_became_non_finite(tmp_path, capsys):
    data = small_dataset(tmp_path / "data")
    runs = tmp_path / "runs"
    sane = ("--epochs", "1", "--batch-size", "2", "--train-views", "all", "--steps-per-epoch", "1")
    assert run_train(train_argv(data, runs, *sane), capsys)[0] == 0  # the autoencoder the latent stages need
    # A latent stage: the training loop finds the loss non-finite and names the step.
    argv = train_argv(data, runs, "--lr", "1e30", "--epochs", "2", "--batch-size", "2", "--train-views", "all")
    argv[0] = "lm-l1"
    code, line = run_train(argv, capsys)
    assert code == 1 and "lm-l1: loss became non-finite at step 1 (" in line and "smaller --lr" in line
    # A Chamfer stage: the loop finds the prediction non-finite before the loss refuses it, and names the step.
    code, line = run_train(
        train_argv(
            data, tmp_path / "runs2", "--lr", "1e30", "--epochs", "2", "--batch-size", "2", "--train-views", "all"
        ),
        capsys,
    )
    assert code == 1 and "ae: loss became non-finite at step " in line and "smaller --lr" in line


def test_the_hand_made_dataset_trains(tmp_path, capsys):
    """The control: the same dataset and options with a sane lr run through (exit 0)."""
    data = small_dataset(tmp_path / "data")
    code, _ = run_train(
        train_argv(
            data,
            tmp_path / "runs",
            "--epochs",
            "1",
            "--batch-size",
            "2",
            "--train-views",
            "all",
            "--steps-per-epoch",
            "1",
        ),
        capsys,
    )
    assert code == 0 and (tmp_path / "runs" / "ae" / "best.pt").is_file()


# --------------------------------------------------------------------------- #
# The other CLIs
# --------------------------------------------------------------------------- #


def test_reproduce_usage_errors_are_one_line(tmp_path, capsys):
    a_file = tmp_path / "file.txt"
    a_file.write_text("x")
    for argv, expected in (
        (["--data", str(tmp_path / "d"), "--out", str(a_file)], f"--out: {a_file} is a file"),
        (["--data", str(a_file), "--out", str(tmp_path / "o")], f"--data: {a_file} is a file"),
        (["--data", "d", "--out", "o", "--workers", "0"], "--workers: expected an integer >= 1"),
    ):
        try:
            code = reproduce.main(argv)
        except SystemExit as exit_:
            code = exit_.code
        assert code == 2 and expected in one_error_line(capsys.readouterr().err)


def test_pix3d_evaluation_usage_errors_are_one_line(tmp_path, capsys):
    code = pix3d.main(
        [
            "--root",
            str(tmp_path / "none"),
            "--model",
            "A=x.pt",
            "--cache",
            str(tmp_path / "c"),
            "--out",
            str(tmp_path / "o"),
        ]
    )
    assert code == 2 and f"--root: {tmp_path / 'none'} does not exist" in one_error_line(capsys.readouterr().err)
    (tmp_path / "root").mkdir()
    code = pix3d.main(
        [
            "--root",
            str(tmp_path / "root"),
            "--model",
            "A=x.pt",
            "--cache",
            str(tmp_path / "c"),
            "--out",
            str(tmp_path / "o"),
        ]
    )
    assert code == 2 and "checkpoint: no file x.pt" in one_error_line(capsys.readouterr().err)


# --------------------------------------------------------------------------- #
# pix3d.json: not UTF-8, empty, nested too deeply
# --------------------------------------------------------------------------- #


def run_prepare_pix3d(argv, capsys) -> tuple:
    spec = importlib.util.spec_from_file_location("prepare_pix3d", REPO / "data_scripts" / "prepare_pix3d.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    code = module.main(argv)
    captured = capsys.readouterr()
    return code, captured.out, captured.err


@pytest.mark.parametrize(
    "content,expected",
    [
        ('[{"img": "img/chair/caf\xe9.png"}]'.encode("latin-1"), "not UTF-8 text (byte 0xe9 at offset 23)"),
        (b"[]", "holds no records (an empty list)"),
        (b"[" * 100_000 + b"]" * 100_000, "nested too deeply to parse"),
    ],
)
def test_bad_pix3d_json_is_a_layout_problem_naming_the_file(tmp_path, capsys, content, expected):
    root = tmp_path / "pix3d"
    root.mkdir()
    (root / "pix3d.json").write_bytes(content)
    with pytest.raises(ValueError, match=re.escape(expected)):
        pix3d_records.load_records(root)
    code, out, err = run_prepare_pix3d(["--out", str(root)], capsys)
    assert code == 1 and f"{root / 'pix3d.json'}: {expected}" in out and "layout OK" not in out
    assert err == ""


# --------------------------------------------------------------------------- #
# Geometry: tiny clouds, duplicates, tensors with requires_grad, seeds
# --------------------------------------------------------------------------- #


@pytest.mark.parametrize("n", [1, 2, 5, 7])
def test_fps_on_fewer_than_8_points_falls_back_to_the_exact_loop(n):
    points = np.random.default_rng(n).random((n, 3))
    indices = farthest_point_sample(points, n, seed=0)  # the default method, "bucket"
    assert sorted(indices.tolist()) == list(range(n))
    assert indices.tolist() == farthest_point_sample_numpy(points, n, int(indices[0])).tolist()


def test_fps_on_duplicate_points_says_so():
    points = np.zeros((100, 3))
    points[:5] = np.random.default_rng(0).random((5, 3))  # 6 distinct points
    for method in ("bucket", "exact", "numpy"):
        with pytest.raises(ValueError, match=r"k: expected at most the number of distinct points \(6 of 100"):
            farthest_point_sample(points, 10, seed=0, method=method)
    assert len(set(farthest_point_sample(points, 6, seed=0).tolist())) == 6


def test_tensors_with_requires_grad_are_accepted():
    vertices = torch.tensor([[0.0, 0, 0], [1, 0, 0], [0, 1, 0]], requires_grad=True)
    faces = torch.tensor([[0, 1, 2]])
    points = sample_surface((vertices, faces), 50, seed=0)
    assert points.shape == (50, 3)
    assert np.array_equal(points, sample_surface((vertices.detach().numpy(), faces.numpy()), 50, seed=0))
    cloud = torch.rand(40, 3, requires_grad=True)
    assert (
        farthest_point_sample(cloud, 5, seed=0).tolist()
        == farthest_point_sample(cloud.detach().numpy(), 5, seed=0).tolist()
    )


def test_a_negative_seed_names_seed():
    mesh = (np.eye(3), np.array([[0, 1, 2]]))
    with pytest.raises(ValueError, match="seed: expected an integer >= 0, got -1"):
        sample_surface(mesh, 10, seed=-1)
    with pytest.raises(ValueError, match="seed: expected an integer >= 0, got -1"):
        farthest_point_sample(np.random.rand(20, 3), 5, seed=-1)
