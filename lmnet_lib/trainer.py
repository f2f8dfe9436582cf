"""The training run around ``lmnet_lib.train``: checkpoints, exact resume, several GPUs, the command line.

``train.fit`` is the loop a student reads; ``train_stage`` runs that same
``fit`` for a long run, with ``RunHooks`` for the files, the bar and the print:

Command line (one entry point)::

    python -m lmnet_lib.trainer ae --data DIR --config course --out RUNS
    python -m lmnet_lib.trainer lm-l1 --data DIR --config course --out RUNS

Each stage writes ``RUNS/<stage>/`` (``plm`` with lambda 0: ``plm-lambda0``):
``last.pt`` (for ``--resume``), ``best.pt`` (best validation Chamfer) and
``history.json``. The lm-* and plm stages read the autoencoder from
``RUNS/ae/best.pt``.

Checkpoints hold only tensors, numbers, strings, lists and dicts, so they load
with ``torch.load(..., weights_only=True)``. They are written atomically.

Exact resume: the batches of epoch e are a permutation drawn from
(seed, e) (``DistributedSampler``'s rule), so a run resumed mid-epoch skips
the batches already used; the optimiser state, the step counters and the
torch / numpy / python RNG states are restored.

Several GPUs: ``torchrun --nproc_per_node N -m lmnet_lib.trainer ...`` runs the
same code under DistributedDataParallel (detected from RANK / WORLD_SIZE;
gloo on CPU, nccl on CUDA). Each process gets 1/N of every epoch's batches;
only rank 0 validates, writes checkpoints and prints. BatchNorm stays plain
per-process BatchNorm (not SyncBatchNorm): each process normalises with its
own batch statistics, and DDP copies rank 0's running statistics to the
others at every forward pass. With batch 32 per process the statistics are
good enough, and SyncBatchNorm would add a collective per BN layer.
"""

from __future__ import annotations

import argparse
import json
import os
import random
import re
import sys
import time
from pathlib import Path

import numpy as np
import torch
from tqdm.auto import tqdm

from lmnet_lib.config import (
    CHECKPOINT_SELECTIONS,
    LR_SCHEDULES,
    STAGES,
    ModelConfig,
    TrainConfig,
    check_stage,
    course_train_config,
    model_config,
    paper_train_config,
)
from lmnet_lib.data import InMemoryShapeNet, ShapeNetDataset, category_names, load_split, resolve_categories, split_path
from lmnet_lib.train import (
    STAGE_TABLE,
    Hooks,
    Loop,
    StageModel,
    build_stage_model,
    collated_batches,
    fit,
    load_checkpoint,
    run_name,
    select_device,
    to_device,
    train_step,
    training_dtype,
)
from lmnet_lib.utils.cli import (
    EXIT_DATA,
    EXIT_OK,
    ArgumentParser,
    DataError,
    UsageError,
    check_input_folder,
    check_output_folder,
    one_line,
    report,
)
from lmnet_lib.utils.fileio import atomic_open, write_text_atomic

# ---------------------------------------------------------------- data


def stage_dataset(data_root, split: str, model_cfg: ModelConfig, train_config: TrainConfig, views):
    """The ShapeNet-renderings dataset of ``split`` at the model's sizes.

    Args:
        data_root: the dataset folder.
        split: a split name of ``data_root`` ("train", "val", ...).
        model_cfg: its ``image_size`` and ``n_points``.
        train_config: its ``categories`` (None: all) and ``background``.
        views: the view indices to keep (None: all).

    Returns:
        A ``ShapeNetDataset``.
    """
    return ShapeNetDataset(
        data_root,
        split=split,
        categories=None if train_config.categories is None else list(train_config.categories),
        image_size=model_cfg.image_size,
        n_points=model_cfg.n_points,
        background=tuple(train_config.background),
        views=None if views is None else list(views),
    )


def in_memory(dataset, max_bytes: int = 2 * 1024**3):
    """The dataset decoded into memory (``InMemoryShapeNet``) when its images fit.

    Args:
        dataset: a dataset; None or an ``InMemoryShapeNet`` comes back as it is.
        max_bytes: the most bytes its images may take as uint8.

    Returns:
        An ``InMemoryShapeNet`` when the images fit in ``max_bytes`` as uint8, else the dataset itself (read from
        disk batch by batch: the real ShapeNet renderings are ~40 GB decoded).
    """
    if dataset is None or isinstance(dataset, InMemoryShapeNet):
        return dataset
    if len(dataset) * 3 * dataset.image_size**2 > max_bytes:
        return dataset
    return InMemoryShapeNet.load(dataset)


# ---------------------------------------------------------------- checkpoints


def rng_state() -> dict:
    """torch, numpy and python RNG states as tensors / lists (weights_only safe)."""
    kind, keys, pos, has_gauss, cached = np.random.get_state()
    version, internal, gauss = random.getstate()
    return {
        "torch": torch.get_rng_state(),
        "numpy": {
            "kind": kind,
            "keys": torch.from_numpy(keys.astype(np.int64)),
            "pos": int(pos),
            "has_gauss": int(has_gauss),
            "cached": float(cached),
        },
        "python": {"version": version, "internal": list(internal), "gauss": gauss},
    }


def set_rng_state(state: dict) -> None:
    torch.set_rng_state(state["torch"])
    numpy_state = state["numpy"]
    np.random.set_state(
        (
            numpy_state["kind"],
            numpy_state["keys"].numpy().astype(np.uint32),
            numpy_state["pos"],
            numpy_state["has_gauss"],
            numpy_state["cached"],
        )
    )
    python_state = state["python"]
    random.setstate((python_state["version"], tuple(python_state["internal"]), python_state["gauss"]))


def save_checkpoint(path, state: dict) -> None:
    """Write a checkpoint atomically.

    Args:
        path: the file to write.
        state: the checkpoint's dict.

    torch.save to a temporary file, renamed over ``path`` when complete.
    """
    with atomic_open(path, "wb") as handle:
        torch.save(state, handle)


def missing_ae_message(stage: str, ae_path: Path, data_root, out_dir) -> str:
    return (
        f"stage {stage!r} needs the trained autoencoder, but {ae_path} does not exist. Train it first with:\n"
        f"    python -m lmnet_lib.trainer ae --data {data_root} --config course --out {out_dir}"
    )


# ---------------------------------------------------------------- devices and processes


def distributed_env(environ=None) -> tuple:
    """This process's place in a torchrun run.

    Args:
        environ: the environment variables (None: ``os.environ``).

    Returns:
        (rank, world_size, local_rank) from torchrun's variables (RANK, WORLD_SIZE, LOCAL_RANK); (0, 1, 0)
        without (WORLD_SIZE unset or 1).
    """
    environ = os.environ if environ is None else environ
    world_size = int(environ.get("WORLD_SIZE", "1"))
    if world_size <= 1:
        return 0, 1, 0
    return int(environ["RANK"]), world_size, int(environ.get("LOCAL_RANK", "0"))


# ---------------------------------------------------------------- training


def _comparable(train_config: dict) -> dict:
    """The settings a resumed run must share with the interrupted one."""
    free = ("epochs", "stop_after_steps", "checkpoint_every", "num_workers")
    if train_config.get("lr_schedule") in ("cosine", "cosine-tail"):  # the epochs set the whole schedule
        free = free[1:]
    return {key: value for key, value in train_config.items() if key not in free}


class RunHooks(Hooks):
    """What ``train_stage`` adds to ``train.fit``: files, exact resume, the bar, the print, the barrier.

    Args:
        stage: a key of ``STAGE_TABLE``.
        run_dir: the run's folder, where ``last.pt`` and ``best.pt`` go.
        model_cfg, train_cfg: the run's configs, written into the checkpoints (a resumed run must match them,
            see ``restore``).
        resume: continue from ``last.pt`` when it exists.
        progress: show the progress bar and print one line per epoch.
        rank, world_size: this process and the number of processes.

    start: a new history naming the run's files, or, resuming, the weights, optimiser, generator, RNG states,
    counters and history of ``last.pt`` (and the selected weights of ``best.pt``). after_step: the progress bar;
    ``last.pt`` every ``checkpoint_every`` steps and at ``stop_after_steps``, which ends the run there.
    after_epoch: ``last.pt``, ``best.pt`` when the epoch's weights are selected, one line on stderr, the DDP
    barrier. Only rank 0 writes and prints.
    """

    def __init__(
        self,
        stage: str,
        run_dir: Path,
        model_cfg: ModelConfig,
        train_cfg: TrainConfig,
        resume: bool,
        progress: bool,
        rank: int,
        world_size: int,
    ):
        self.stage, self.model_cfg, self.train_cfg = stage, model_cfg, train_cfg
        self.last_path, self.best_path = run_dir / "last.pt", run_dir / "best.pt"
        self.resume, self.progress, self.rank, self.world_size = resume, progress, rank, world_size
        self.bar = None
        self.seconds_before, self.started = 0.0, time.perf_counter()

    def seconds(self) -> float:
        """Training seconds of the whole run, the interrupted parts included."""
        return self.seconds_before + time.perf_counter() - self.started

    def start(self, loop: Loop) -> None:
        loop.history = {
            "stage": self.stage,
            "run": self.last_path.parent.name,
            **loop.history,
            "checkpoint": str(self.best_path),
            "last_checkpoint": str(self.last_path),
            "seconds": 0.0,
        }
        if self.resume and self.last_path.exists():
            self.restore(loop, load_checkpoint(self.last_path))
        self.seconds_before, self.started = loop.history["seconds"], time.perf_counter()

    def restore(self, loop: Loop, state: dict) -> None:
        """Put an interrupted run's ``last.pt`` back into ``loop``.

        Args:
            loop: the run to restore.
            state: the ``last.pt`` checkpoint (``load_checkpoint``).

        Raises:
            ValueError: a checkpoint of another stage or model config, or trained with other settings (those a
                resumed run must share, ``_comparable``).
        """
        if state["stage"] != self.stage or ModelConfig.from_dict(state["model_config"]) != self.model_cfg:
            raise ValueError(f"resume: {self.last_path} is a {state['stage']!r} run with another model config")
        saved, current = _comparable(state["train_config"]), _comparable(self.train_cfg.to_dict())
        if saved != current:
            changed = sorted(key for key in current if saved.get(key) != current[key])
            raise ValueError(
                f"resume: {self.last_path} was trained with other settings ({', '.join(changed)}); "
                "use another --out folder"
            )
        loop.model.load_state_dict(state["model"])
        loop.optimizer.load_state_dict(state["optimizer"])
        loop.generator.set_state(state["generator"].to(loop.generator.get_state().device))
        set_rng_state(state["rng"])
        loop.epoch, loop.batch, loop.step = state["epoch"], state["batch"], state["global_step"]
        loop.loss_sum, loop.loss_count = state["epoch_loss_sum"], state["epoch_loss_count"]
        loop.history = state["history"]
        if self.best_path.exists():
            loop.selected = load_checkpoint(self.best_path)["model"]

    def checkpoint(self, loop: Loop) -> dict:
        """Write ``last.pt``: everything ``restore`` needs to continue exactly.

        Args:
            loop: the run (its ``history["seconds"]`` is brought up to date first).

        Returns:
            The state dict it wrote.
        """
        loop.history["seconds"] = self.seconds()
        state = {
            "stage": self.stage,
            "model_config": self.model_cfg.to_dict(),
            "train_config": self.train_cfg.to_dict(),
            "model": loop.model.state_dict(),
            "optimizer": loop.optimizer.state_dict(),
            "generator": loop.generator.get_state(),
            "rng": rng_state(),
            "epoch": loop.epoch,
            "batch": loop.batch,
            "global_step": loop.step,
            "epoch_loss_sum": loop.loss_sum,
            "epoch_loss_count": loop.loss_count,
            "history": loop.history,
        }
        save_checkpoint(self.last_path, state)
        return state

    def before_epoch(self, loop: Loop, n_batches: int) -> None:
        if self.progress:
            self.bar = tqdm(
                total=n_batches,
                initial=loop.batch,
                desc=f"{self.stage} epoch {loop.epoch + 1}/{self.train_cfg.epochs}",
                leave=False,
                dynamic_ncols=True,
            )

    def after_step(self, loop: Loop) -> bool:
        if self.bar is not None:
            self.bar.update(1)
            self.bar.set_postfix(loss=f"{loop.loss_sum / loop.loss_count:.4g}")
        stop = self.train_cfg.stop_after_steps is not None and loop.step >= self.train_cfg.stop_after_steps
        every = self.train_cfg.checkpoint_every and loop.step % self.train_cfg.checkpoint_every == 0
        if self.rank == 0 and (stop or every):
            self.checkpoint(loop)
        if stop:
            self.close_bar()
        return stop

    def after_epoch(self, loop: Loop, selected: bool) -> None:
        self.close_bar()
        if self.rank == 0:
            state = self.checkpoint(loop)
            if selected:  # the weights and settings; the optimiser state is only needed in last.pt
                save_checkpoint(self.best_path, {key: value for key, value in state.items() if key != "optimizer"})
            if self.progress:
                history = loop.history
                score = history["val_chamfer"][-1]
                score = "not validated" if score is None else f"val chamfer x100 {score:.3f}"
                print(
                    f"{self.stage} epoch {loop.epoch}: train loss {history['train_loss'][-1]:.5g}, "
                    f"{score}{' (best)' if selected else ''}",
                    file=sys.stderr,
                )
        if self.world_size > 1:
            torch.distributed.barrier()

    def close_bar(self) -> None:
        if self.bar is not None:
            self.bar.close()
            self.bar = None


def _stage_datasets(stage_datasets, data_root, model_cfg, train_cfg, rank):
    """(train, val) of a stage: the given ones narrowed to its categories and
    views, or read from ``data_root`` and held in memory when they fit."""
    if stage_datasets is None:
        train_set = in_memory(stage_dataset(data_root, "train", model_cfg, train_cfg, train_cfg.train_views))
        val_set = (
            in_memory(stage_dataset(data_root, "val", model_cfg, train_cfg, train_cfg.val_views)) if rank == 0 else None
        )
        return train_set, val_set
    categories = None if train_cfg.categories is None else list(train_cfg.categories)
    train_set = stage_datasets["train"].select(categories, train_cfg.train_views)
    val_set = stage_datasets["val"].select(categories, train_cfg.val_views) if rank == 0 else None
    return train_set, val_set


def _autoencoder_weights(ae_path: Path, model_cfg: ModelConfig) -> dict:
    """The state dict of a trained autoencoder checkpoint, refused when its sizes are not ``model_cfg``'s."""
    ae_state = load_checkpoint(ae_path)
    ae_model_cfg = ModelConfig.from_dict(ae_state["model_config"])
    if ae_model_cfg != model_cfg:
        raise ValueError(
            f"ae_checkpoint: {ae_path} was trained with config {ae_model_cfg.name!r} "
            f"({ae_model_cfg}), not {model_cfg.name!r}"
        )
    return ae_state["model"]


def train_stage(
    stage: str,
    data_root,
    out_dir,
    model_config: ModelConfig,
    train_config: TrainConfig,
    device: str = "auto",
    progress: bool = True,
    ae_checkpoint=None,
    resume: bool = False,
    datasets: dict | None = None,
) -> dict:
    """Train one stage with ``train.fit`` and ``RunHooks``.

    Args:
        stage: a key of ``STAGE_TABLE``.
        data_root: the dataset folder (ShapeNetRendering / ShapeNet_pointclouds / splits).
        out_dir: runs folder; this stage writes ``out_dir/<run_name>/``.
        model_config: the network sizes.
        train_config: the run's ``TrainConfig``.
        device: as in ``train.select_device``; under torchrun each process takes cuda:LOCAL_RANK.
        progress: a tqdm bar with the running loss; False prints nothing.
        ae_checkpoint: the autoencoder for lm-* / plm (default ``out_dir/ae/best.pt``).
        resume: continue from ``out_dir/<run_name>/last.pt`` (exactly); without it an existing run folder with a
            checkpoint is refused, never overwritten.
        datasets: optional {"train": ..., "val": ...} already built (for example ``InMemoryShapeNet`` shared by
            several stages, decoded once); they are narrowed to the stage's categories and views. Default: read
            from ``data_root``, held in memory when they fit (``in_memory``).

    Returns:
        The history {"stage", "run", "epochs": [...], "train_loss": [...], "val_chamfer": [...], "val_fscore":
        [...], "best_epoch", "best_val_chamfer", "checkpoint" (best.pt), "last_checkpoint", "steps", "seconds"},
        also written to ``history.json``.

    Raises:
        FileNotFoundError: the autoencoder checkpoint is missing (the message says how to train it).
        ValueError: an existing run without ``resume``, an autoencoder of other sizes, no training items, or a
            stage that trains BatchNorm with fewer than 2 items per batch and process.
    """
    check_stage(stage)
    rank, world_size, local_rank = distributed_env()
    distributed = world_size > 1
    device = select_device(device)
    if distributed and device.type == "cuda":
        device = torch.device("cuda", local_rank)
    if distributed and not torch.distributed.is_initialized():
        torch.distributed.init_process_group("nccl" if device.type == "cuda" else "gloo")
    data_root, out_dir = Path(data_root), Path(out_dir)
    run_dir = out_dir / run_name(stage, train_config)
    try:
        autoencoder = None
        if STAGE_TABLE[stage].needs_autoencoder:
            ae_path = Path(ae_checkpoint) if ae_checkpoint is not None else out_dir / "ae" / "best.pt"
            if not ae_path.is_file():
                raise FileNotFoundError(missing_ae_message(stage, ae_path, data_root, out_dir))
        if not resume and (run_dir / "last.pt").exists():
            raise ValueError(
                f"out_dir: {run_dir} already holds a run; pass resume=True (--resume) or choose another folder"
            )
        if STAGE_TABLE[stage].needs_autoencoder:
            autoencoder = _autoencoder_weights(ae_path, model_config)
        train_set, val_set = _stage_datasets(datasets, data_root, model_config, train_config, rank)
        if len(train_set) == 0:
            raise ValueError(f"data_root: {data_root} has no training items for categories {train_config.categories}")
        smallest_batch = min(train_config.batch_size, max(1, len(train_set) // world_size))
        if smallest_batch < 2 and STAGE_TABLE[stage].trains_batchnorm:
            raise ValueError(
                f"batch_size: the {stage} stage trains BatchNorm layers and needs at least 2 items per "
                f"batch and process; {len(train_set)} training items for {world_size} process(es)"
            )
        hooks = RunHooks(stage, run_dir, model_config, train_config, resume, progress and rank == 0, rank, world_size)
        _, history = fit(
            stage, train_set, val_set, model_config, train_config, autoencoder, device, hooks, rank, world_size
        )
        history["seconds"] = hooks.seconds()
        if rank == 0:
            write_text_atomic(run_dir / "history.json", json.dumps(history, indent=2) + "\n")
        return history
    finally:
        if distributed and torch.distributed.is_initialized():
            torch.distributed.destroy_process_group()


# ---------------------------------------------------------------- cost before it starts


def default_num_workers(cpus: int | None = None) -> int:
    """DataLoader workers for a run read from disk (the real renderings): one per core but one, at most 8.

    With 0 the training process decodes every PNG itself: on the real set's 700,000 training images, roughly
    45 minutes an epoch. The course's own ``TrainConfig`` default stays 0 (its sets are held in memory).
    """
    cpus = (os.cpu_count() or 1) if cpus is None else cpus
    return max(0, min(8, cpus - 1))


def seconds_per_step(stage: str, model_cfg: ModelConfig, train_cfg: TrainConfig, dataset, device, steps: int = 3):
    """The measured seconds of one training step of ``stage`` on this device (after one step to warm up).

    Args:
        stage: "ae" or an image stage that needs no autoencoder ("baseline"; the latent-matching stages train a
            subset of its networks, so their steps cost at most as much).
        model_cfg, train_cfg: the run's sizes and settings (its batch size and precision).
        dataset: training items of the stage (the first batch is reused for every timed step).
        device: where the run will train.
        steps: timed steps.

    Returns:
        Seconds a step, a float (an estimate: a real epoch adds the loading, here done once).
    """
    device = select_device(device) if isinstance(device, str) else device
    model = build_stage_model(stage, model_cfg, train_cfg).to(device).train()
    optimizer = torch.optim.Adam(model.trainable_parameters(), lr=train_cfg.lr)
    generator = torch.Generator(device=device).manual_seed(train_cfg.seed)
    size = min(train_cfg.batch_size, len(dataset))
    batch = to_device(next(collated_batches(dataset, [list(range(size))])), device)
    dtype = training_dtype(train_cfg, device)
    timings = []
    for step in range(steps + 1):
        if device.type == "cuda":
            torch.cuda.synchronize(device)
        started = time.perf_counter()
        train_step(model, batch, optimizer, train_cfg, generator, train_cfg.lr, step, dtype)
        if device.type == "cuda":
            torch.cuda.synchronize(device)
        timings.append(time.perf_counter() - started)
    return float(np.median(timings[1:]))


def checkpoint_bytes(stage: str, model_cfg: ModelConfig) -> int:
    """The disk one run takes: last.pt (float32 weights and Adam's two moments of the trained ones) and best.pt."""
    model = StageModel(stage, model_cfg)
    weights = sum(t.numel() for t in model.state_dict().values())
    trained = sum(p.numel() for p in model.trainable_parameters())
    return 4 * (2 * weights + 2 * trained)


# ---------------------------------------------------------------- command line


def build_parser() -> ArgumentParser:
    parser = ArgumentParser(
        prog="python -m lmnet_lib.trainer",
        description="Train one stage of 3D-LMNet.",
        epilog="Exit status: 0 done, 1 a data problem (dataset, splits, checkpoint) or a loss "
        "that became non-finite, 2 a usage error; each reported in one line.",
    )
    parser.add_argument("stage", choices=STAGES)
    parser.add_argument("--data", required=True, help="dataset folder")
    parser.add_argument("--config", default="course", choices=("course", "paper", "tiny"))
    parser.add_argument("--out", required=True, help="runs folder; the stage writes OUT/<stage>/")
    parser.add_argument(
        "--settings",
        default=None,
        choices=("course", "paper"),
        help="training defaults (default: the same as --config)",
    )
    parser.add_argument("--epochs", type=int)
    parser.add_argument("--batch-size", type=int)
    parser.add_argument("--lr", type=float)
    parser.add_argument(
        "--lr-schedule",
        choices=LR_SCHEDULES,
        help="constant (released code), cosine decay to 0, or cosine-tail (constant, the last 20 %% annealed)",
    )
    parser.add_argument("--seed", type=int)
    parser.add_argument("--lambda", dest="lambda_div", type=float, help="diversity loss weight (plm; 0 = Variant I)")
    parser.add_argument("--categories", help="comma-separated category names, e.g. chair,sofa")
    parser.add_argument("--steps-per-epoch", type=int)
    parser.add_argument("--train-views", help="'all' or comma-separated view indices (default: ae 0, others all)")
    parser.add_argument("--checkpoint-every", type=int)
    parser.add_argument(
        "--val-max-items",
        type=_items_or_all,
        default=_NOT_GIVEN,
        help="validate on this many images spread over the val split, or 'all' (default: the settings')",
    )
    parser.add_argument(
        "--num-workers",
        type=int,
        help="DataLoader workers (default: 0; at --config paper one per core but one, at most 8)",
    )
    parser.add_argument(
        "--select-checkpoint",
        choices=CHECKPOINT_SELECTIONS,
        help="which epoch best.pt keeps: best_val_chamfer (plm: on z = mu), best_val_chamfer_sampled (plm: on "
        "one sampled z, the released code; the default of plm at --settings paper) or last",
    )
    parser.add_argument("--ae-checkpoint", default=None)
    parser.add_argument("--resume", action="store_true")
    parser.add_argument("--device", default="auto")
    parser.add_argument("--no-progress", action="store_true")
    return parser


_NOT_GIVEN = object()  # --val-max-items left out: the settings' cap (None would mean the whole split)


def _items_or_all(text: str):
    """An argparse type: a positive number of items, or "all" (None: the whole split)."""
    if text == "all":
        return None
    try:
        value = int(text)
    except ValueError:
        value = 0
    if value < 1:
        raise argparse.ArgumentTypeError(f"expected a positive number of images or 'all', got {text!r}")
    return value


def config_from_args(args) -> tuple:
    """The configs of a run from the parsed command line options.

    Args:
        args: the namespace of ``build_parser``.

    Returns:
        (ModelConfig, TrainConfig): the ``--config`` sizes and the ``--settings`` defaults, changed by the options
        given.

    Raises:
        UsageError: a bad value, naming the option.
    """
    model_cfg = model_config(args.config)
    settings = args.settings or ("paper" if args.config == "paper" else "course")
    train_cfg = paper_train_config(args.stage) if settings == "paper" else course_train_config(args.stage)
    if args.config == "paper" and args.num_workers is None:  # the real renderings are read from disk
        train_cfg = train_cfg.replace(num_workers=default_num_workers())
    if args.val_max_items is not _NOT_GIVEN:
        train_cfg = train_cfg.replace(val_max_items=args.val_max_items)
    changes = {
        key: getattr(args, key)
        for key in (
            "epochs",
            "batch_size",
            "lr",
            "lr_schedule",
            "seed",
            "lambda_div",
            "steps_per_epoch",
            "checkpoint_every",
            "num_workers",
            "select_checkpoint",
        )
        if getattr(args, key) is not None
    }
    if args.train_views:
        try:
            changes["train_views"] = (
                None if args.train_views == "all" else tuple(int(v) for v in args.train_views.split(","))
            )
        except ValueError:
            raise UsageError(
                f"--train-views: expected 'all' or comma-separated view indices such as 0,6,12, "
                f"got {args.train_views!r}"
            ) from None
    if args.categories:
        changes["categories"] = tuple(name.strip() for name in args.categories.split(",") if name.strip())
    try:
        return model_cfg, train_cfg.replace(**changes)
    except ValueError as error:  # TrainConfig names its field ("lr: ..."); name the option instead
        field, _, expected = str(error).partition(": ")
        if field not in changes:
            raise UsageError(str(error)) from None
        option = "--lambda" if field == "lambda_div" else "--" + field.replace("_", "-")
        raise UsageError(f"{option}: {expected}") from None


def main(argv=None) -> int:
    """The command line.

    Args:
        argv: the arguments (None: ``sys.argv``).

    Returns:
        The exit status: 0 done, 1 data problem or non-finite loss, 2 usage error.
    """
    args = build_parser().parse_args(argv)
    try:
        model_cfg, train_cfg = config_from_args(args)
        data = check_input_folder(args.data, "--data")
        check_output_folder(args.out, "--out")
        # Validation must cover every category the run trains on: an empty or
        # partial val split would report a perfect (0.000) or partial score.
        train_split, val_split = load_split(data, "train"), load_split(data, "val")
        trained = resolve_categories(
            train_cfg.categories, train_split, category_names(data), str(split_path(data, "train"))
        )
        unvalidated = [synset for synset in trained if synset not in val_split]
        if unvalidated:
            raise DataError(
                f"{split_path(data, 'val')}: no val models for synset(s) {', '.join(unvalidated)}, "
                f"which the run trains on; expected val models for every trained category"
            )
        history = train_stage(
            args.stage,
            args.data,
            args.out,
            model_cfg,
            train_cfg,
            device=args.device,
            progress=not args.no_progress,
            ae_checkpoint=args.ae_checkpoint,
            resume=args.resume,
        )
    except FloatingPointError as error:
        # The training loop raises "<stage>: the loss became nan at step N"; a
        # Chamfer stage can fail one step earlier, on the NaN prediction
        # (validation.NonFiniteError), where the step is not known.
        found = re.search(r"became (\S+) at step (\d+)", str(error))
        where = f"at step {found.group(2)} ({found.group(1)})" if found else f"({one_line(error)})"
        print(
            f"error: {args.stage}: loss became non-finite {where}; try a smaller --lr "
            f"(this run: {train_cfg.lr:g}) or check the data",
            file=sys.stderr,
        )
        return EXIT_DATA
    except (ValueError, OSError) as error:  # one line; 1 for data problems, 2 for usage errors
        return report(error)
    if distributed_env()[0] == 0 and not args.no_progress:
        print(
            json.dumps({key: history[key] for key in ("run", "best_epoch", "best_val_chamfer", "checkpoint", "steps")})
        )
    return EXIT_OK


if __name__ == "__main__":
    sys.exit(main())
