"""Training stages: frozen parts, exact resume, DDP, every stage end to end, errors."""

import math
import os
import subprocess
import sys

import pytest
import torch

from lmnet_lib.config import STAGES, TrainConfig, course_train_config, tiny_config
from lmnet_lib.train import (
    STAGE_TABLE,
    StageModel,
    fit,
    learning_rate,
    load_checkpoint,
    load_model,
    predict,
    stage_loss,
)
from lmnet_lib.trainer import in_memory, main, stage_dataset, train_stage

MODEL = tiny_config()


def quick_config(stage, **changes):
    """A few steps of a stage on the tiny dataset."""
    config = course_train_config(stage).replace(
        epochs=1, steps_per_epoch=2, batch_size=4, val_max_items=4, train_views=None, val_views=(0,), seed=3
    )
    return config.replace(**changes)


@pytest.fixture(scope="module")
def ae_runs(tiny_dataset, tmp_path_factory):
    """A runs folder holding a trained tiny autoencoder (runs/ae/best.pt)."""
    runs = tmp_path_factory.mktemp("runs")
    train_stage("ae", tiny_dataset, runs, MODEL, quick_config("ae", epochs=2), device="cpu", progress=False)
    return runs


def random_batch(batch=4):
    generator = torch.Generator().manual_seed(0)
    return {
        "image": torch.rand(batch, 3, MODEL.image_size, MODEL.image_size, generator=generator),
        "points": torch.randn(batch, MODEL.n_points, 3, generator=generator),
        "azimuth": torch.rand(batch, generator=generator) * 6.28,
    }


@pytest.mark.parametrize("stage", ["lm-chamfer", "lm-l1", "plm"])
def test_frozen_parts_do_not_change_in_a_training_step(stage):
    torch.manual_seed(0)
    autoencoder = StageModel("ae", MODEL).train()
    for _ in range(3):  # non-trivial BatchNorm running statistics
        autoencoder(random_batch())
    model = StageModel(stage, MODEL)
    model.load_autoencoder(autoencoder.state_dict())
    model.train()
    frozen = {
        name: tensor.clone()
        for name, tensor in model.state_dict().items()
        if name.startswith(("point_encoder.", "decoder."))
    }
    trained = {name: tensor.clone() for name, tensor in model.state_dict().items() if name.startswith("image_encoder.")}
    assert any("running_mean" in name for name in frozen) and any("num_batches_tracked" in name for name in frozen)
    assert not model.point_encoder.training and not model.decoder.training and model.image_encoder.training
    optimizer = torch.optim.Adam(model.trainable_parameters(), lr=1e-3)
    batch = random_batch()
    loss = stage_loss(
        stage, model(batch, generator=torch.Generator().manual_seed(1)), batch, course_train_config(stage)
    )
    loss.backward()
    optimizer.step()
    state = model.state_dict()
    for name, before in frozen.items():
        assert torch.equal(state[name], before), name
        assert not state[name].requires_grad
    assert any(not torch.equal(state[name], before) for name, before in trained.items())


@pytest.mark.parametrize("stage", STAGES)
def test_the_stage_table_says_what_each_stage_trains_and_freezes(stage):
    spec = STAGE_TABLE[stage]
    model = StageModel(stage, MODEL).train()
    networks = {name for name, _ in model.named_children()}
    assert networks == set(spec.trains) | set(spec.frozen)
    for name in networks:
        requires = {p.requires_grad for p in getattr(model, name).parameters()}
        assert requires == ({False} if name in spec.frozen else {True}), name
        assert getattr(model, name).training == (name not in spec.frozen), name
    batch = random_batch()
    out = model(batch, generator=torch.Generator().manual_seed(0))
    assert out.points.shape == (4, MODEL.n_points, 3)
    # z_image is always E_I's output, z_points always E_P's (ae's own latent, or the frozen target).
    assert (out.z_image is None) == (spec.input == "points")
    assert (out.z_points is not None) == (spec.input == "points" or spec.needs_autoencoder)
    for z in (out.z_image, out.z_points):
        assert z is None or z.shape == (4, MODEL.latent_dim)
    has_sigma = spec.image_encoder in ("probabilistic", "multi-hypothesis")
    assert (out.sigma is not None) == (out.mu is not None) == has_sigma
    assert (out.hypotheses is not None) == (spec.image_encoder == "multi-hypothesis")
    assert model(batch, decode=False).points is None
    assert torch.isfinite(stage_loss(stage, out, batch, course_train_config(stage)))


@pytest.mark.parametrize("stage", ["ae", "lm-l1", "plm", "mhlm"])
def test_fit_gives_the_same_weights_and_history_as_train_stage(stage, tiny_dataset, ae_runs, tmp_path):
    """train.fit (the loop a student reads) and trainer.train_stage (checkpoints, resume) are one loop."""
    config = quick_config(
        stage, epochs=2, steps_per_epoch=3, categories=("chair",) if stage in ("plm", "mhlm") else None
    )
    ae = ae_runs / "ae" / "best.pt"
    history = train_stage(stage, tiny_dataset, tmp_path, MODEL, config, device="cpu", progress=False, ae_checkpoint=ae)
    sets = [
        in_memory(stage_dataset(tiny_dataset, split, MODEL, config, views))
        for split, views in (("train", config.train_views), ("val", config.val_views))
    ]
    autoencoder = load_checkpoint(ae)["model"] if STAGE_TABLE[stage].needs_autoencoder else None
    model, fitted = fit(stage, *sets, MODEL, config, autoencoder=autoencoder)
    assert_same_state(model.state_dict(), load_checkpoint(history["checkpoint"])["model"])
    assert fitted["train_loss"] == history["train_loss"] and fitted["val_chamfer"] == history["val_chamfer"]
    assert (
        (fitted["best_epoch"], fitted["steps"])
        == (history["best_epoch"], history["steps"])
        == (fitted["best_epoch"], 6)
    )
    assert not model.training


def test_fit_refuses_a_latent_stage_without_the_autoencoder(tiny_dataset):
    with pytest.raises(ValueError, match="autoencoder: stage 'lm-l1' needs the trained autoencoder"):
        fit("lm-l1", None, None, MODEL, quick_config("lm-l1"))


def assert_same_state(a, b):
    assert a.keys() == b.keys()
    for key in a:
        assert torch.equal(a[key], b[key]), key


@pytest.mark.parametrize("stage", ["ae", "plm", "lm-l1"])  # lm-l1: the cosine schedule
def test_resume_gives_the_same_weights_as_an_uninterrupted_run(stage, tiny_dataset, ae_runs, tmp_path):
    config = quick_config(stage, epochs=2, steps_per_epoch=3, categories=None)
    ae = ae_runs / "ae" / "best.pt"
    full = train_stage(
        stage, tiny_dataset, tmp_path / "full", MODEL, config, device="cpu", progress=False, ae_checkpoint=ae
    )
    # Interrupted mid-way through epoch 2 (after 4 of 6 steps), then resumed.
    train_stage(
        stage,
        tiny_dataset,
        tmp_path / "split",
        MODEL,
        config.replace(stop_after_steps=4),
        device="cpu",
        progress=False,
        ae_checkpoint=ae,
    )
    partial = load_checkpoint(tmp_path / "split" / stage / "last.pt")
    assert (partial["epoch"], partial["batch"], partial["global_step"]) == (1, 1, 4)
    resumed = train_stage(
        stage,
        tiny_dataset,
        tmp_path / "split",
        MODEL,
        config,
        device="cpu",
        progress=False,
        ae_checkpoint=ae,
        resume=True,
    )
    a, b = (
        load_checkpoint(tmp_path / "full" / stage / "last.pt"),
        load_checkpoint(tmp_path / "split" / stage / "last.pt"),
    )
    assert_same_state(a["model"], b["model"])
    assert torch.equal(a["generator"], b["generator"])
    for state_a, state_b in zip(a["optimizer"]["state"].values(), b["optimizer"]["state"].values()):
        assert_same_state(state_a, state_b)
    assert full["train_loss"] == resumed["train_loss"] and full["val_chamfer"] == resumed["val_chamfer"]
    assert resumed["steps"] == 6


def test_every_stage_end_to_end(tiny_dataset, ae_runs, capfd):
    capfd.readouterr()
    images = torch.stack([torch.rand(3, MODEL.image_size, MODEL.image_size) for _ in range(2)])
    for stage in STAGES[1:]:
        history = train_stage(stage, tiny_dataset, ae_runs, MODEL, quick_config(stage), device="cpu", progress=False)
        assert history["epochs"] == [1] and history["steps"] == 2 and history["best_epoch"] == 1
        assert history["val_chamfer"][0] > 0
        model = load_model(history["checkpoint"])
        assert model.stage == stage and model.config == MODEL
        assert predict(model, images).shape == (2, MODEL.n_points, 3)
        if stage == "plm":
            samples = predict(model, images, n_samples=3, seed=0)
            assert samples.shape == (2, 3, MODEL.n_points, 3)
            assert torch.equal(samples, predict(model, images, n_samples=3, seed=0))
            assert not torch.equal(samples[:, 0], samples[:, 1])
    variant1 = train_stage(
        "plm", tiny_dataset, ae_runs, MODEL, quick_config("plm", lambda_div=0.0), device="cpu", progress=False
    )
    assert variant1["run"] == "plm-lambda0"
    ae = load_model(ae_runs / "ae" / "best.pt")
    assert predict(ae, torch.randn(MODEL.n_points, 3)).shape == (MODEL.n_points, 3)
    captured = capfd.readouterr()
    assert captured.out == "" and captured.err == ""  # progress=False prints nothing


def test_existing_run_is_not_overwritten(tiny_dataset, ae_runs):
    with pytest.raises(ValueError, match="resume"):
        train_stage("ae", tiny_dataset, ae_runs, MODEL, quick_config("ae", epochs=2), device="cpu", progress=False)


def test_missing_autoencoder_names_the_command(tiny_dataset, tmp_path, capsys):
    with pytest.raises(FileNotFoundError, match="python -m lmnet_lib.trainer ae --data"):
        train_stage("lm-l1", tiny_dataset, tmp_path, MODEL, quick_config("lm-l1"), device="cpu", progress=False)
    code = main(
        [
            "lm-l2",
            "--data",
            str(tiny_dataset),
            "--config",
            "tiny",
            "--out",
            str(tmp_path),
            "--device",
            "cpu",
            "--no-progress",
        ]
    )
    assert code == 2
    assert "python -m lmnet_lib.trainer ae --data" in capsys.readouterr().err


def test_bad_settings_are_refused():
    with pytest.raises(ValueError, match="stage"):
        StageModel("lm-l3", MODEL)
    with pytest.raises(ValueError, match="lr"):
        TrainConfig(lr=0)
    with pytest.raises(ValueError, match="categories"):
        TrainConfig(categories="chair")
    with pytest.raises(ValueError, match="lr_schedule"):
        TrainConfig(lr_schedule="step")


def test_cosine_schedule_by_hand():
    assert course_train_config("lm-l1").lr_schedule == "cosine"
    constant, cosine = TrainConfig(lr=1e-3), TrainConfig(lr=1e-3, lr_schedule="cosine")
    assert [learning_rate(constant, step, 10) for step in (0, 5, 9)] == [1e-3, 1e-3, 1e-3]
    assert learning_rate(cosine, 0, 10) == pytest.approx(1e-3)
    assert learning_rate(cosine, 5, 10) == pytest.approx(0.5e-3)
    assert learning_rate(cosine, 9, 10) == pytest.approx(1e-3 * 0.5 * (1 + math.cos(math.pi * 0.9)))


def test_cosine_run_cannot_resume_with_other_epochs(tiny_dataset, ae_runs, tmp_path):
    config = quick_config("lm-l1", epochs=2, steps_per_epoch=2)
    ae = ae_runs / "ae" / "best.pt"
    train_stage(
        "lm-l1",
        tiny_dataset,
        tmp_path,
        MODEL,
        config.replace(stop_after_steps=1),
        device="cpu",
        progress=False,
        ae_checkpoint=ae,
    )
    with pytest.raises(ValueError, match="epochs"):
        train_stage(
            "lm-l1",
            tiny_dataset,
            tmp_path,
            MODEL,
            config.replace(epochs=3),
            device="cpu",
            progress=False,
            ae_checkpoint=ae,
            resume=True,
        )


@pytest.mark.slow
def test_two_process_ddp_on_cpu(tiny_dataset, tmp_path):
    env = dict(os.environ, OMP_NUM_THREADS="1")
    command = [
        sys.executable,
        "-m",
        "torch.distributed.run",
        "--standalone",
        "--nproc_per_node",
        "2",
        "-m",
        "lmnet_lib.trainer",
        "ae",
        "--data",
        str(tiny_dataset),
        "--config",
        "tiny",
        "--out",
        str(tmp_path),
        "--epochs",
        "1",
        "--steps-per-epoch",
        "2",
        "--batch-size",
        "4",
        "--train-views",
        "all",
        "--val-max-items",
        "4",
        "--device",
        "cpu",
        "--no-progress",
    ]
    result = subprocess.run(command, env=env, capture_output=True, text=True, timeout=120)
    assert result.returncode == 0, result.stderr[-3000:]
    state = load_checkpoint(tmp_path / "ae" / "best.pt")
    assert state["global_step"] == 2 and state["history"]["epochs"] == [1]
    assert sorted(p.name for p in (tmp_path / "ae").iterdir()) == ["best.pt", "history.json", "last.pt"]


def test_validation_subset_covers_every_category_and_model(tiny_dataset):
    """best.pt is chosen on a subset spread over the split, not on its first
    items (which, sorted by synset, would all be of one category)."""
    from lmnet_lib.config import tiny_config
    from lmnet_lib.data import ShapeNetDataset, stratified_items
    from lmnet_lib.geometry import normalize_unit_box
    from lmnet_lib.metrics import chamfer_distance
    from lmnet_lib.train import StageModel, validate

    val = ShapeNetDataset(tiny_dataset, "val", image_size=32, n_points=1024)
    categories = {record["category"] for record in val.models}
    assert len(categories) == 3
    first = {val.models[val.items[i][0]]["category"] for i in range(6)}
    assert len(first) == 1  # what the old "first max_items" took
    for max_items in (3, 6, 20):
        chosen = stratified_items(val, max_items)
        assert len(chosen) == max_items == len(set(chosen))
        assert {val.models[val.items[i][0]]["category"] for i in chosen} == categories
    assert stratified_items(val, None) == list(range(len(val)))
    assert stratified_items(val, 10_000) == list(range(len(val)))
    # validate scores exactly those items.
    torch.manual_seed(0)
    model = StageModel("baseline", tiny_config()).eval()
    chosen = stratified_items(val, 3)
    with torch.no_grad():
        batch = {
            "image": torch.stack([val[i]["image"] for i in chosen]),
            "points": torch.stack([val[i]["points"] for i in chosen]),
        }
        expected = (
            chamfer_distance(
                normalize_unit_box(model(batch).points),
                normalize_unit_box(batch["points"]),
                squared=False,
                reduction="mean",
            ).mean()
            * 100
        )
    assert validate(model, val, "cpu", batch_size=2, max_items=3) == pytest.approx(float(expected), rel=1e-5)


def test_reference_settings_are_the_released_codes():
    """train_ae.py's default is 500 epochs (its shell script does not override it)."""
    from lmnet_lib.config import reference_train_config

    assert reference_train_config("ae").epochs == 500 and reference_train_config("ae").lr == 5e-4
    assert reference_train_config("lm-l1").epochs == 50 and reference_train_config("lm-l1").lr == 5e-5
    assert reference_train_config("lm-l1").val_max_items is None  # the released validation uses the whole split


def test_precision_and_checkpoint_selection_settings():
    """bfloat16 only where the hardware does it natively ("auto"), float32 on request;
    the plm variants keep their last epoch, the others their best validation Chamfer."""
    from lmnet_lib.train import training_dtype

    cpu = torch.device("cpu")
    assert training_dtype(TrainConfig(precision="float32"), cpu) is None
    assert training_dtype(TrainConfig(precision="bfloat16"), cpu) is torch.bfloat16
    native = torch.cpu._is_amx_tile_supported() or torch.cpu._is_avx512_bf16_supported()
    assert training_dtype(TrainConfig(precision="auto"), cpu) is (torch.bfloat16 if native else None)
    with pytest.raises(ValueError, match="precision: expected one of"):
        TrainConfig(precision="half")
    with pytest.raises(ValueError, match="select_checkpoint: expected one of"):
        TrainConfig(select_checkpoint="best")
    assert course_train_config("plm").select_checkpoint == "last"
    assert course_train_config("lm-l1").select_checkpoint == "best_val_chamfer"
    # Under autocast the image encoder's outputs still come back as float32.
    model = StageModel("plm", tiny_config()).train()
    batch = {"image": torch.rand(2, 3, 32, 32), "points": torch.rand(2, 1024, 3)}
    out = model(batch, generator=torch.Generator().manual_seed(0), image_dtype=torch.bfloat16)
    assert out.z_image.dtype == out.mu.dtype == out.sigma.dtype == out.points.dtype == torch.float32


def test_last_epoch_selection_keeps_the_last_epoch(tiny_dataset, tmp_path):
    config = TrainConfig(
        lr=1e-3, epochs=2, batch_size=4, steps_per_epoch=2, categories=("chair",), select_checkpoint="last"
    )
    history = train_stage("baseline", tiny_dataset, tmp_path, tiny_config(), config, device="cpu", progress=False)
    assert history["best_epoch"] == 2
    assert load_checkpoint(tmp_path / "baseline" / "best.pt")["epoch"] == 2


def test_val_every_scores_every_kth_and_the_last_epoch(tiny_dataset, tmp_path):
    config = TrainConfig(
        lr=1e-3, epochs=5, batch_size=4, steps_per_epoch=1, categories=("chair",), select_checkpoint="last", val_every=2
    )
    history = train_stage("baseline", tiny_dataset, tmp_path, tiny_config(), config, device="cpu", progress=False)
    scored = [v is not None for v in history["val_chamfer"]]
    assert history["epochs"] == [1, 2, 3, 4, 5] and scored == [False, True, False, True, True]
    assert history["best_epoch"] == 5 and history["best_val_chamfer"] == history["val_chamfer"][-1]
    # Choosing the best epoch needs a score every epoch.
    with pytest.raises(ValueError, match="val_every: expected 1 with select_checkpoint='best_val_chamfer'"):
        TrainConfig(val_every=2)
    with pytest.raises(ValueError, match="val_every: expected an integer >= 1"):
        TrainConfig(val_every=0, select_checkpoint="last")
    with pytest.raises(ValueError, match="sigma_init: expected None or a positive"):
        TrainConfig(sigma_init=0.0)


def test_the_step_count_and_the_step_cap_follow_the_training_loop():
    """``config.steps_per_epoch_of`` counts the batches the loop runs (whole batches only), and ``cap_steps`` keeps
    a run within --max-steps: whole epochs where one fits, else one shortened epoch."""
    from lmnet_lib.config import TrainConfig, cap_steps, steps_per_epoch_of
    from lmnet_lib.train import epoch_index_batches

    for items, batch in ((56, 32), (10, 32), (840, 32), (841, 32), (64, 2)):
        config = TrainConfig(batch_size=batch)
        assert steps_per_epoch_of(config, items) == len(epoch_index_batches(items, config, 0))
    long = TrainConfig(batch_size=2, epochs=50)
    short = cap_steps(long, 20, 56)  # 28 steps an epoch: one epoch of 20
    assert (short.epochs, short.steps_per_epoch) == (1, 20)
    assert len(epoch_index_batches(56, short, 0)) == 20
    many = cap_steps(TrainConfig(batch_size=32, epochs=500), 20, 56)  # one step an epoch: 20 epochs
    assert (many.epochs, many.steps_per_epoch) == (20, None)
    assert cap_steps(TrainConfig(batch_size=32, epochs=2), 20, 56) == TrainConfig(batch_size=32, epochs=2)
