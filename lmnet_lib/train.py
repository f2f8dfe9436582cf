"""Training of the six stages of 3D-LMNet, resumable, on CPU, GPU or several GPUs.

Stages (``STAGES``):

- ``ae``          Stage I: E_P + D_P on the ground-truth clouds, Chamfer loss.
- ``baseline``    E_I + a fresh D_P trained end to end on Chamfer (no prior).
- ``lm-chamfer``  E_I through the *frozen* D_P, Chamfer on the decoded cloud.
- ``lm-l2``       E_I matched to the frozen E_P's z_P, squared L2 loss.
- ``lm-l1``       the same with the L1 loss (the paper's best).
- ``plm``         ProbabilisticImageEncoder, L2 + lambda * L_div (chairs);
                  ``lambda_div=0`` is Variant I for comparison.

Command line (one entry point)::

    python -m lmnet_lib.train ae --data DIR --config course --out RUNS
    python -m lmnet_lib.train lm-l1 --data DIR --config course --out RUNS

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

Several GPUs: ``torchrun --nproc_per_node N -m lmnet_lib.train ...`` runs the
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
import contextlib
import json
import math
import os
import random
import sys
import time
from pathlib import Path

import numpy as np
import torch
from torch import nn

from . import losses
from .config import STAGES, ModelConfig, TrainConfig, check_stage, course_train_config, model_config, reference_train_config
from .fileio import atomic_open, write_text_atomic
from .metrics import table_chamfer
from .models import ImageEncoder, PointDecoder, PointEncoder, ProbabilisticImageEncoder

IMAGE_STAGES = ("baseline", "lm-chamfer", "lm-l2", "lm-l1", "plm")
NEEDS_AE = ("lm-chamfer", "lm-l2", "lm-l1", "plm")



def run_name(stage: str, train_config: TrainConfig) -> str:
    """Folder name of a run: the stage, ``plm-lambda0`` for Variant I."""
    if stage == "plm" and train_config.lambda_div == 0:
        return "plm-lambda0"
    return stage


# ---------------------------------------------------------------- the model


class StageModel(nn.Module):
    """The networks one stage trains or uses, with the frozen ones frozen.

    ae:          point_encoder + decoder, both trained.
    baseline:    image_encoder + decoder, both trained.
    lm-chamfer:  image_encoder trained; decoder frozen.
    lm-l1/l2:    image_encoder trained; point_encoder (and decoder) frozen.
    plm:         probabilistic image_encoder trained; point_encoder, decoder frozen.

    Frozen means requires_grad False *and* BatchNorm in inference mode:
    ``train()`` puts the frozen modules back into eval mode every time, so
    their running statistics never move.
    """

    def __init__(self, stage: str, config: ModelConfig):
        super().__init__()
        check_stage(stage)
        self.stage = stage
        self.config = config
        self.decoder = PointDecoder(config)
        if stage == "ae" or stage in NEEDS_AE:
            self.point_encoder = PointEncoder(config)
        if stage in IMAGE_STAGES:
            self.image_encoder = ProbabilisticImageEncoder(config) if stage == "plm" else ImageEncoder(config)
        self.frozen_names = []
        if stage in NEEDS_AE:
            self.frozen_names = ["point_encoder", "decoder"]
        for name in self.frozen_names:
            for parameter in getattr(self, name).parameters():
                parameter.requires_grad_(False)

    def train(self, mode: bool = True):
        super().train(mode)
        for name in self.frozen_names:
            getattr(self, name).eval()
        return self

    def trainable_parameters(self) -> list:
        return [p for p in self.parameters() if p.requires_grad]

    def load_autoencoder(self, state: dict) -> None:
        """Copy E_P and D_P weights (a StageModel('ae') state dict) into this model."""
        for name in ("point_encoder", "decoder"):
            if not hasattr(self, name):
                continue
            prefix = name + "."
            part = {key[len(prefix):]: value for key, value in state.items() if key.startswith(prefix)}
            if not part:
                raise ValueError(f"autoencoder checkpoint: has no '{name}' weights")
            getattr(self, name).load_state_dict(part)

    def forward(self, batch: dict, generator: torch.Generator | None = None, sample: bool = True,
                decode: bool = True, image_dtype: torch.dtype | None = None) -> dict:
        """Run the stage's networks on a batch.

        batch: {"image": (B, 3, H, W), "points": (B, N, 3), optionally
        "z_points": (B, k) z_P computed before (see ``latent_targets``)}.
        Returns {"points": (B, N, 3) prediction (unless ``decode=False``),
        "z": (B, k) predicted latent, and for plm "mu", "sigma" (B, k)}; z_P
        is added as "z_points" for the latent stages. ``sample=False`` uses
        z = mu for plm. ``image_dtype``: run the image encoder under autocast
        in that dtype (bfloat16 while training, see TrainConfig.precision);
        its outputs come back as float32.
        """
        out = {}
        if self.stage == "ae":
            z = self.point_encoder(batch["points"])
        else:
            images = batch["image"]
            with torch.autocast(images.device.type, dtype=image_dtype or torch.bfloat16, enabled=image_dtype is not None):
                if self.stage == "plm":
                    z, mu, sigma = self.image_encoder(images, generator=generator, sample=sample)
                else:
                    z = self.image_encoder(images)
            if self.stage == "plm":
                out["mu"], out["sigma"] = mu.float(), sigma.float()
            z = z.float()
        out["z"] = z
        if decode:
            out["points"] = self.decoder(z)
        if self.stage in NEEDS_AE:
            if "z_points" in batch:
                out["z_points"] = batch["z_points"]
            else:
                with torch.no_grad():
                    out["z_points"] = self.point_encoder(batch["points"])
        return out


# Stages whose loss is on the decoded cloud; the others match latents only,
# so training them needs neither the decoder's forward pass nor its output.
DECODED_LOSS = ("ae", "baseline", "lm-chamfer")
# Stages whose loss needs z_P of the frozen E_P: computed once per model.
LATENT_LOSS = ("lm-l2", "lm-l1", "plm")


def stage_loss(stage: str, out: dict, batch: dict, train_config: TrainConfig) -> torch.Tensor:
    """The training loss of a stage (a 0-d tensor)."""
    if stage in ("ae", "baseline", "lm-chamfer"):
        return losses.chamfer_loss(out["points"], batch["points"])
    if stage == "lm-l2":
        return losses.latent_l2(out["z"], out["z_points"])
    if stage == "lm-l1":
        return losses.latent_l1(out["z"], out["z_points"])
    loss = losses.latent_l2(out["z"], out["z_points"])
    if train_config.lambda_div > 0:
        loss = loss + train_config.lambda_div * losses.diversity_loss(
            out["sigma"], batch["azimuth"], train_config.eta, train_config.delta, train_config.phi_o, train_config.wrap
        )
    return loss


# ---------------------------------------------------------------- data


def make_dataset(data_root, split: str, model_cfg: ModelConfig, train_config: TrainConfig, views):
    """The ShapeNet-renderings dataset of ``split`` at the model's sizes."""
    from .data import ShapeNetDataset

    return ShapeNetDataset(
        data_root,
        split=split,
        categories=None if train_config.categories is None else list(train_config.categories),
        image_size=model_cfg.image_size,
        n_points=model_cfg.n_points,
        background=tuple(train_config.background),
        views=None if views is None else list(views),
    )


def in_memory(dataset, max_bytes: int = 2 * 1024 ** 3):
    """The dataset decoded into memory (``InMemoryShapeNet``) when its images
    fit in ``max_bytes`` as uint8, else the dataset itself (read from disk
    batch by batch: the real ShapeNet renderings are ~40 GB decoded)."""
    from .data import InMemoryShapeNet

    if dataset is None or isinstance(dataset, InMemoryShapeNet):
        return dataset
    if len(dataset) * 3 * dataset.image_size ** 2 > max_bytes:
        return dataset
    return InMemoryShapeNet.load(dataset)


def iterate_batches(dataset, batches: list, num_workers: int = 0):
    """Collated batches of ``dataset`` for lists of item indices."""
    if hasattr(dataset, "batch"):  # in memory: one indexing per batch
        return (dataset.batch(indices) for indices in batches)
    return _loader(dataset, batches, num_workers)


@torch.no_grad()
def latent_targets(point_encoder, dataset, device, batch_size: int = 64) -> torch.Tensor:
    """z_P of every model of an in-memory dataset: (n_models, k).

    The frozen E_P (eval mode) gives the same z_P for all 24 views of a
    model, so the latent stages compute it once per model instead of once
    per image and step.
    """
    was_training = point_encoder.training
    point_encoder.eval()
    parts = [point_encoder(dataset.points[i:i + batch_size].to(device)) for i in range(0, len(dataset.points), batch_size)]
    point_encoder.train(was_training)
    return torch.cat(parts)


def epoch_batches(n_items: int, batch_size: int, seed: int, epoch: int, rank: int = 0, world_size: int = 1) -> list:
    """This process's batches of one epoch: lists of item indices.

    The permutation is torch.randperm with a generator seeded by seed + epoch,
    the rule of ``torch.utils.data.DistributedSampler`` (which we use), so it
    depends only on (seed, epoch): a resumed run finds the same batches.
    Incomplete last batches are dropped (BatchNorm needs > 1 item); a split
    smaller than one batch gives one batch of all its items.
    """
    from torch.utils.data import DistributedSampler

    per_process = max(1, n_items // world_size)
    batch_size = min(batch_size, per_process)
    sampler = DistributedSampler(range(n_items), num_replicas=world_size, rank=rank, shuffle=True, seed=seed, drop_last=True)
    sampler.set_epoch(epoch)
    order = list(sampler)
    n_batches = len(order) // batch_size
    return [order[i * batch_size:(i + 1) * batch_size] for i in range(n_batches)]


def _loader(dataset, batches: list, num_workers: int):
    from torch.utils.data import DataLoader

    return DataLoader(dataset, batch_sampler=batches, num_workers=num_workers)


def _to_device(batch: dict, device) -> dict:
    return {key: value.to(device) if isinstance(value, torch.Tensor) else value for key, value in batch.items()}


# ---------------------------------------------------------------- validation


@torch.no_grad()
def validate(model: StageModel, dataset, device, batch_size: int = 32, max_items: int | None = None) -> float:
    """Mean validation Chamfer on bounding-box-normalised clouds (x100).

    The table metric without ICP and without EMD (cheap): Euclidean NN
    distances, mean per direction, both directions summed. plm uses z = mu.
    ``max_items``: a subset spread over every category and model of the
    split (``data.stratified_items``), not the first items, which would all
    be of one category; None = the whole split (the released code).
    """
    from .data import stratified_items

    model.eval()
    chosen = stratified_items(dataset, max_items)
    if not chosen:
        raise ValueError(f"validate: the validation set has no items ({dataset!r})")
    batches = [chosen[i:i + batch_size] for i in range(0, len(chosen), batch_size)]
    total, count = 0.0, 0
    for batch in iterate_batches(dataset, batches):
        batch = _to_device(batch, device)
        distance = table_chamfer(model(batch, sample=False)["points"], batch["points"])
        total += float(distance.sum())
        count += distance.shape[0]
    return total / max(count, 1)


# ---------------------------------------------------------------- checkpoints


def rng_state() -> dict:
    """torch, numpy and python RNG states as tensors / lists (weights_only safe)."""
    kind, keys, pos, has_gauss, cached = np.random.get_state()
    version, internal, gauss = random.getstate()
    return {
        "torch": torch.get_rng_state(),
        "numpy": {"kind": kind, "keys": torch.from_numpy(keys.astype(np.int64)), "pos": int(pos),
                  "has_gauss": int(has_gauss), "cached": float(cached)},
        "python": {"version": version, "internal": list(internal), "gauss": gauss},
    }


def set_rng_state(state: dict) -> None:
    torch.set_rng_state(state["torch"])
    numpy_state = state["numpy"]
    np.random.set_state((numpy_state["kind"], numpy_state["keys"].numpy().astype(np.uint32), numpy_state["pos"],
                         numpy_state["has_gauss"], numpy_state["cached"]))
    python_state = state["python"]
    random.setstate((python_state["version"], tuple(python_state["internal"]), python_state["gauss"]))


def save_checkpoint(path, state: dict) -> None:
    """torch.save to a temporary file, renamed over ``path`` when complete."""
    with atomic_open(path, "wb") as handle:
        torch.save(state, handle)


def load_checkpoint(path) -> dict:
    """A checkpoint written by ``save_checkpoint``, on the CPU.

    Raises ValueError for a missing file, ``lmnet_lib.cli.DataError`` (a
    ValueError naming the path) for a file that does not load (truncated,
    damaged) or is not one of our checkpoints.
    """
    from .cli import DataError

    path = Path(path)
    if not path.is_file():
        raise ValueError(f"checkpoint: no file {path}")
    try:
        state = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as error:  # torch raises RuntimeError, EOFError, UnpicklingError, ... for a damaged file
        reason = str(error).strip().split(". ")[0].splitlines()[0] if str(error).strip() else type(error).__name__
        raise DataError(f"{path}: cannot load the checkpoint, it is truncated or damaged ({reason}); "
                        f"delete it to train from the start") from None
    if not isinstance(state, dict) or not {"stage", "model_config", "model"} <= state.keys():
        raise DataError(f"{path}: not a checkpoint of lmnet_lib.train (expected a dict with 'stage', "
                        f"'model_config' and 'model')")
    return state


def missing_ae_message(stage: str, ae_path: Path, data_root, out_dir) -> str:
    return (
        f"stage {stage!r} needs the trained autoencoder, but {ae_path} does not exist. Train it first with:\n"
        f"    python -m lmnet_lib.train ae --data {data_root} --config course --out {out_dir}"
    )


# ---------------------------------------------------------------- devices and processes


def select_device(device: str = "auto") -> torch.device:
    """"auto": CUDA when present, else CPU; or "cpu" / "cuda" / "cuda:N"."""
    if device == "auto":
        return torch.device("cuda" if torch.cuda.is_available() else "cpu")
    if not (device == "cpu" or device.startswith("cuda")):
        raise ValueError(f"device: expected 'auto', 'cpu' or 'cuda', got {device!r}")
    if device.startswith("cuda") and not torch.cuda.is_available():
        raise ValueError(f"device: {device!r} requested but CUDA is not available")
    return torch.device(device)


def distributed_env(environ=None) -> tuple:
    """(rank, world_size, local_rank) from torchrun's variables; (0, 1, 0) without."""
    environ = os.environ if environ is None else environ
    world_size = int(environ.get("WORLD_SIZE", "1"))
    if world_size <= 1:
        return 0, 1, 0
    return int(environ["RANK"]), world_size, int(environ.get("LOCAL_RANK", "0"))


@contextlib.contextmanager
def deterministic(enabled: bool):
    """Turn torch's deterministic algorithms on for the block (CPU runs)."""
    previous = torch.are_deterministic_algorithms_enabled()
    previous_warn = torch.is_deterministic_algorithms_warn_only_enabled()
    if enabled:
        torch.use_deterministic_algorithms(True, warn_only=True)
    try:
        yield
    finally:
        torch.use_deterministic_algorithms(previous, warn_only=previous_warn)


# ---------------------------------------------------------------- training


def _progress(total: int, initial: int, desc: str, enabled: bool):
    if not enabled:
        return None
    from tqdm.auto import tqdm

    return tqdm(total=total, initial=initial, desc=desc, leave=False, dynamic_ncols=True)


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
    """Train one stage; returns its history.

    data_root: the dataset folder (ShapeNetRendering / ShapeNet_pointclouds / splits).
    out_dir: runs folder; this stage writes ``out_dir/<run_name>/``.
    ae_checkpoint: the autoencoder for lm-* / plm (default ``out_dir/ae/best.pt``).
    resume: continue from ``out_dir/<run_name>/last.pt`` (exactly); without it
      an existing run folder with a checkpoint is refused, never overwritten.
    progress: a tqdm bar with the running loss; False prints nothing.
    datasets: optional {"train": ..., "val": ...} already built (for example
      ``InMemoryShapeNet`` shared by several stages, decoded once); they are
      narrowed to the stage's categories and views. Default: read from
      ``data_root``, held in memory when they fit (``in_memory``).

    Returns {"stage", "run", "epochs": [...], "train_loss": [...],
    "val_chamfer": [...], "best_epoch", "best_val_chamfer", "checkpoint" (best.pt),
    "last_checkpoint", "steps", "seconds"}.
    """
    check_stage(stage)
    rank, world_size, local_rank = distributed_env()
    distributed = world_size > 1
    device = select_device(device)
    if distributed and device.type == "cuda":
        device = torch.device("cuda", local_rank)
    if distributed and not torch.distributed.is_initialized():
        torch.distributed.init_process_group("nccl" if device.type == "cuda" else "gloo")
    try:
        with deterministic(device.type == "cpu"):
            return _train(stage, Path(data_root), Path(out_dir), model_config, train_config, device,
                          progress and rank == 0, ae_checkpoint, resume, rank, world_size, datasets)
    finally:
        if distributed and torch.distributed.is_initialized():
            torch.distributed.destroy_process_group()


def training_dtype(train_config: TrainConfig, device: torch.device):
    """The image encoder's autocast dtype while training (None: float32); see TrainConfig.precision."""
    if train_config.precision == "float32":
        return None
    if train_config.precision == "bfloat16":
        return torch.bfloat16
    if device.type == "cuda":
        return torch.bfloat16 if torch.cuda.is_bf16_supported() else None
    native = torch.cpu._is_amx_tile_supported() or torch.cpu._is_avx512_bf16_supported()
    return torch.bfloat16 if native else None


def learning_rate(train_config: TrainConfig, step: int, total_steps: int) -> float:
    """The learning rate of step ``step`` (0-based) of a run of ``total_steps``.

    "constant": lr. "cosine": lr * (1 + cos(pi * step / total_steps)) / 2,
    from lr at the first step down towards 0 at the last.
    """
    if train_config.lr_schedule == "constant":
        return train_config.lr
    return train_config.lr * 0.5 * (1.0 + math.cos(math.pi * min(step, total_steps) / max(total_steps, 1)))


def _comparable(train_config: dict) -> dict:
    """The settings a resumed run must share with the interrupted one."""
    free = ("epochs", "stop_after_steps", "checkpoint_every", "num_workers")
    if train_config.get("lr_schedule") == "cosine":  # the epochs set the whole schedule
        free = free[1:]
    return {key: value for key, value in train_config.items() if key not in free}


def _stage_datasets(stage_datasets, data_root, model_cfg, train_cfg, rank):
    """(train, val) of a stage: the given ones narrowed to its categories and
    views, or read from ``data_root`` and held in memory when they fit."""
    if stage_datasets is None:
        train_set = in_memory(make_dataset(data_root, "train", model_cfg, train_cfg, train_cfg.train_views))
        val_set = in_memory(make_dataset(data_root, "val", model_cfg, train_cfg, train_cfg.val_views)) if rank == 0 else None
        return train_set, val_set
    categories = None if train_cfg.categories is None else list(train_cfg.categories)
    train_set = stage_datasets["train"].select(categories, train_cfg.train_views)
    val_set = stage_datasets["val"].select(categories, train_cfg.val_views) if rank == 0 else None
    return train_set, val_set


def _train(stage, data_root, out_dir, model_cfg, train_cfg, device, progress, ae_checkpoint, resume, rank, world_size,
           stage_datasets=None):
    run_dir = out_dir / run_name(stage, train_cfg)
    last_path, best_path = run_dir / "last.pt", run_dir / "best.pt"
    if stage in NEEDS_AE:
        ae_path = Path(ae_checkpoint) if ae_checkpoint is not None else out_dir / "ae" / "best.pt"
        if not ae_path.is_file():
            raise FileNotFoundError(missing_ae_message(stage, ae_path, data_root, out_dir))
    if not resume and last_path.exists():
        raise ValueError(f"out_dir: {run_dir} already holds a run; pass resume=True (--resume) or choose another folder")

    # Seed everything before building the model: same seed -> same weights.
    torch.manual_seed(train_cfg.seed)
    np.random.seed(train_cfg.seed % 2**32)
    random.seed(train_cfg.seed)
    model = StageModel(stage, model_cfg)
    if stage == "plm" and (train_cfg.sigma_init is not None or train_cfg.eta > 0):
        model.image_encoder.start_sigma_at(train_cfg.eta if train_cfg.sigma_init is None else train_cfg.sigma_init)
    if stage in NEEDS_AE:
        ae_state = load_checkpoint(ae_path)
        ae_model_cfg = ModelConfig.from_dict(ae_state["model_config"])
        if ae_model_cfg != model_cfg:
            raise ValueError(f"ae_checkpoint: {ae_path} was trained with config {ae_model_cfg.name!r} "
                             f"({ae_model_cfg}), not {model_cfg.name!r}")
        model.load_autoencoder(ae_state["model"])
    model.to(device)
    optimizer = torch.optim.Adam(model.trainable_parameters(), lr=train_cfg.lr)
    generator = torch.Generator(device=device).manual_seed(train_cfg.seed)  # eps of plm

    start_epoch, start_batch, global_step = 0, 0, 0
    history = {"stage": stage, "run": run_dir.name, "epochs": [], "train_loss": [], "val_chamfer": [],
               "best_epoch": None, "best_val_chamfer": None, "checkpoint": str(best_path),
               "last_checkpoint": str(last_path), "steps": 0, "seconds": 0.0}
    epoch_loss_sum, epoch_loss_count = 0.0, 0
    if resume and last_path.exists():
        state = load_checkpoint(last_path)
        if state["stage"] != stage or ModelConfig.from_dict(state["model_config"]) != model_cfg:
            raise ValueError(f"resume: {last_path} is a {state['stage']!r} run with another model config")
        saved, current = _comparable(state["train_config"]), _comparable(train_cfg.to_dict())
        if saved != current:
            changed = sorted(key for key in current if saved.get(key) != current[key])
            raise ValueError(f"resume: {last_path} was trained with other settings ({', '.join(changed)}); "
                             "use another --out folder")
        model.load_state_dict(state["model"])
        optimizer.load_state_dict(state["optimizer"])
        generator.set_state(state["generator"].to(generator.get_state().device))
        set_rng_state(state["rng"])
        start_epoch, start_batch, global_step = state["epoch"], state["batch"], state["global_step"]
        epoch_loss_sum, epoch_loss_count = state["epoch_loss_sum"], state["epoch_loss_count"]
        history = state["history"]

    train_set, val_set = _stage_datasets(stage_datasets, data_root, model_cfg, train_cfg, rank)
    # z_P of the frozen E_P, once per model (in memory only; else per batch).
    # LM-Chamfer's loss does not use z_P, but without the table its forward
    # pass would run E_P on every batch for nothing.
    z_table = latent_targets(model.point_encoder, train_set, device) \
        if stage in NEEDS_AE and hasattr(train_set, "points") else None
    if len(train_set) == 0:
        raise ValueError(f"data_root: {data_root} has no training items for categories {train_cfg.categories}")

    smallest_batch = min(train_cfg.batch_size, max(1, len(train_set) // world_size))
    if smallest_batch < 2 and stage in ("ae", "baseline"):
        raise ValueError(f"batch_size: the {stage} stage trains BatchNorm layers and needs at least 2 items per "
                         f"batch and process; {len(train_set)} training items for {world_size} process(es)")
    ddp_model = model
    if world_size > 1:
        ddp_model = nn.parallel.DistributedDataParallel(model, device_ids=[device.index] if device.type == "cuda" else None)

    seconds_before = history["seconds"]

    def checkpoint(epoch, batch_index):
        history["seconds"] = seconds_before + time.perf_counter() - started
        state = {
            "stage": stage, "model_config": model_cfg.to_dict(), "train_config": train_cfg.to_dict(),
            "model": model.state_dict(), "optimizer": optimizer.state_dict(),
            "generator": generator.get_state(), "rng": rng_state(),
            "epoch": epoch, "batch": batch_index, "global_step": global_step,
            "epoch_loss_sum": epoch_loss_sum, "epoch_loss_count": epoch_loss_count, "history": history,
        }
        save_checkpoint(last_path, state)
        return state

    started = time.perf_counter()
    stopped = False
    image_dtype = training_dtype(train_cfg, device)

    def batches_of(epoch):
        batches = epoch_batches(len(train_set), train_cfg.batch_size, train_cfg.seed, epoch, rank, world_size)
        return batches if train_cfg.steps_per_epoch is None else batches[:train_cfg.steps_per_epoch]

    total_steps = train_cfg.epochs * len(batches_of(0))  # every epoch has the same number of batches
    for epoch in range(start_epoch, train_cfg.epochs):
        batches = batches_of(epoch)
        first = start_batch if epoch == start_epoch else 0
        if first == 0:
            epoch_loss_sum, epoch_loss_count = 0.0, 0
        bar = _progress(len(batches), first, f"{stage} epoch {epoch + 1}/{train_cfg.epochs}", progress)
        model.train()
        batch_index = first
        for batch in iterate_batches(train_set, batches[first:], train_cfg.num_workers):
            if z_table is not None:
                batch["z_points"] = z_table[batch["model_index"].to(device)]
            batch = _to_device(batch, device)
            out = ddp_model(batch, generator=generator, decode=stage in DECODED_LOSS, image_dtype=image_dtype)
            if "points" in out and not torch.isfinite(out["points"]).all():  # before the Chamfer refuses it
                raise FloatingPointError(f"{stage}: the loss became nan at step {global_step} (non-finite prediction)")
            loss = stage_loss(stage, out, batch, train_cfg)
            if not torch.isfinite(loss):
                raise FloatingPointError(f"{stage}: the loss became {loss.item()} at step {global_step}")
            optimizer.zero_grad(set_to_none=True)
            loss.backward()
            for group in optimizer.param_groups:  # a function of the step alone: --resume needs no extra state
                group["lr"] = learning_rate(train_cfg, global_step, total_steps)
            optimizer.step()
            batch_index += 1
            global_step += 1
            epoch_loss_sum += loss.item()
            epoch_loss_count += 1
            if bar is not None:
                bar.update(1)
                bar.set_postfix(loss=f"{epoch_loss_sum / epoch_loss_count:.4g}")
            stop = train_cfg.stop_after_steps is not None and global_step >= train_cfg.stop_after_steps
            every = train_cfg.checkpoint_every and global_step % train_cfg.checkpoint_every == 0
            if rank == 0 and (stop or every):
                checkpoint(epoch, batch_index)
            if stop:
                stopped = True
                break
        if bar is not None:
            bar.close()
        if stopped:
            break
        if rank == 0:
            scored = (epoch + 1) % train_cfg.val_every == 0 or epoch + 1 == train_cfg.epochs
            val_chamfer = validate(model, val_set, device, train_cfg.batch_size, train_cfg.val_max_items) if scored else None
            history["epochs"].append(epoch + 1)
            history["train_loss"].append(epoch_loss_sum / max(epoch_loss_count, 1))
            history["val_chamfer"].append(val_chamfer)
            history["steps"] = global_step
            improved = (train_cfg.select_checkpoint == "last" or history["best_val_chamfer"] is None
                        or val_chamfer < history["best_val_chamfer"])
            if improved:
                history["best_epoch"], history["best_val_chamfer"] = epoch + 1, val_chamfer
            epoch_loss_sum, epoch_loss_count = 0.0, 0
            state = checkpoint(epoch + 1, 0)
            if improved:  # the weights and settings; the optimiser state is only needed in last.pt
                save_checkpoint(best_path, {key: value for key, value in state.items() if key != "optimizer"})
            if progress:
                score = "not validated" if val_chamfer is None else f"val chamfer x100 {val_chamfer:.3f}"
                print(f"{stage} epoch {epoch + 1}: train loss {history['train_loss'][-1]:.5g}, "
                      f"{score}{' (best)' if improved else ''}", file=sys.stderr)
        if world_size > 1:
            torch.distributed.barrier()
    history["steps"] = global_step
    history["seconds"] = seconds_before + time.perf_counter() - started
    if rank == 0:
        write_text_atomic(run_dir / "history.json", json.dumps(history, indent=2) + "\n")
    return history


# ---------------------------------------------------------------- using a trained model


def load_model(checkpoint_path, device: str = "cpu") -> StageModel:
    """Rebuild a trained StageModel (eval mode) from best.pt / last.pt.

    ``model.stage`` and ``model.config`` say what it is.
    """
    state = load_checkpoint(checkpoint_path)
    model = StageModel(state["stage"], ModelConfig.from_dict(state["model_config"]))
    model.load_state_dict(state["model"])
    return model.to(select_device(device)).eval()


@torch.no_grad()
def predict(model: StageModel, inputs: torch.Tensor, n_samples: int = 1, seed: int = 0) -> torch.Tensor:
    """Point clouds from a trained model.

    inputs: (B, 3, H, W) images in [0, 1] for the image stages, (B, N, 3)
    clouds for ``ae``; unbatched inputs are accepted too.
    Returns (B, N, 3); for plm with n_samples > 1, (B, n_samples, N, 3), one
    cloud per eps ~ N(0, 1) drawn from a generator seeded with ``seed``
    (n_samples=1 gives the mean prediction z = mu).
    """
    model.eval()
    device = next(model.parameters()).device
    key = "points" if model.stage == "ae" else "image"
    single = inputs.ndim == (2 if key == "points" else 3)
    inputs = (inputs.unsqueeze(0) if single else inputs).to(device)
    batch = {key: inputs}
    if model.stage != "plm" or n_samples == 1:
        out = _predict_once(model, batch)
        return out[0] if single else out
    generator = torch.Generator(device=device).manual_seed(seed)
    z_samples = []
    for _ in range(n_samples):
        z, _, _ = model.image_encoder(batch["image"], generator=generator)
        z_samples.append(model.decoder(z))
    out = torch.stack(z_samples, dim=1)
    return out[0] if single else out


def _predict_once(model: StageModel, batch: dict) -> torch.Tensor:
    if model.stage == "ae":
        return model.decoder(model.point_encoder(batch["points"]))
    if model.stage == "plm":
        return model.decoder(model.image_encoder(batch["image"], sample=False)[0])
    return model.decoder(model.image_encoder(batch["image"]))


# ---------------------------------------------------------------- command line


def build_parser() -> argparse.ArgumentParser:
    from .cli import ArgumentParser  # usage errors in one line, exit status 2

    parser = ArgumentParser(prog="python -m lmnet_lib.train", description="Train one stage of 3D-LMNet.",
                            epilog="Exit status: 0 done, 1 a data problem (dataset, splits, checkpoint) or a loss "
                                   "that became non-finite, 2 a usage error; each reported in one line.")
    parser.add_argument("stage", choices=STAGES)
    parser.add_argument("--data", required=True, help="dataset folder")
    parser.add_argument("--config", default="course", choices=("course", "paper", "tiny"))
    parser.add_argument("--out", required=True, help="runs folder; the stage writes OUT/<stage>/")
    parser.add_argument("--settings", default=None, choices=("course", "paper"),
                        help="training defaults (default: the same as --config)")
    parser.add_argument("--epochs", type=int)
    parser.add_argument("--batch-size", type=int)
    parser.add_argument("--lr", type=float)
    parser.add_argument("--lr-schedule", choices=("constant", "cosine"), help="constant (released code) or cosine decay to 0")
    parser.add_argument("--seed", type=int)
    parser.add_argument("--lambda", dest="lambda_div", type=float, help="diversity loss weight (plm; 0 = Variant I)")
    parser.add_argument("--categories", help="comma-separated category names, e.g. chair,sofa")
    parser.add_argument("--steps-per-epoch", type=int)
    parser.add_argument("--train-views", help="'all' or comma-separated view indices (default: ae 0, others all)")
    parser.add_argument("--checkpoint-every", type=int)
    parser.add_argument("--val-max-items", type=int)
    parser.add_argument("--num-workers", type=int)
    parser.add_argument("--ae-checkpoint", default=None)
    parser.add_argument("--resume", action="store_true")
    parser.add_argument("--device", default="auto")
    parser.add_argument("--no-progress", action="store_true")
    return parser


def config_from_args(args) -> tuple:
    """(ModelConfig, TrainConfig) from the parsed options; UsageError naming the option for a bad value."""
    from .cli import UsageError

    model_cfg = model_config(args.config)
    settings = args.settings or ("paper" if args.config == "paper" else "course")
    train_cfg = reference_train_config(args.stage) if settings == "paper" else course_train_config(args.stage)
    changes = {key: getattr(args, key) for key in ("epochs", "batch_size", "lr", "lr_schedule", "seed", "lambda_div", "steps_per_epoch",
                                                     "checkpoint_every", "val_max_items", "num_workers")
               if getattr(args, key) is not None}
    if args.train_views:
        try:
            changes["train_views"] = None if args.train_views == "all" else tuple(int(v) for v in args.train_views.split(","))
        except ValueError:
            raise UsageError(f"--train-views: expected 'all' or comma-separated view indices such as 0,6,12, "
                             f"got {args.train_views!r}") from None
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
    """The command line; returns the exit status (0 done, 1 data problem or non-finite loss, 2 usage error)."""
    import re

    from .cli import EXIT_DATA, EXIT_OK, DataError, check_input_folder, check_output_folder, one_line, report
    from .data import category_names, load_split, resolve_categories, split_path

    args = build_parser().parse_args(argv)
    try:
        model_cfg, train_cfg = config_from_args(args)
        data = check_input_folder(args.data, "--data")
        check_output_folder(args.out, "--out")
        # Validation must cover every category the run trains on: an empty or
        # partial val split would report a perfect (0.000) or partial score.
        train_split, val_split = load_split(data, "train"), load_split(data, "val")
        trained = resolve_categories(train_cfg.categories, train_split, category_names(data),
                                     str(split_path(data, "train")))
        unvalidated = [synset for synset in trained if synset not in val_split]
        if unvalidated:
            raise DataError(f"{split_path(data, 'val')}: no val models for synset(s) {', '.join(unvalidated)}, "
                            f"which the run trains on; expected val models for every trained category")
        history = train_stage(args.stage, args.data, args.out, model_cfg, train_cfg, device=args.device,
                              progress=not args.no_progress, ae_checkpoint=args.ae_checkpoint, resume=args.resume)
    except FloatingPointError as error:
        # The training loop raises "<stage>: the loss became nan at step N"; a
        # Chamfer stage can fail one step earlier, on the NaN prediction
        # (validation.NonFiniteError), where the step is not known.
        found = re.search(r"became (\S+) at step (\d+)", str(error))
        where = f"at step {found.group(2)} ({found.group(1)})" if found else f"({one_line(error)})"
        print(f"error: {args.stage}: loss became non-finite {where}; try a smaller --lr "
              f"(this run: {train_cfg.lr:g}) or check the data", file=sys.stderr)
        return EXIT_DATA
    except (ValueError, OSError) as error:  # one line; 1 for data problems, 2 for usage errors
        return report(error)
    if distributed_env()[0] == 0 and not args.no_progress:
        print(json.dumps({key: history[key] for key in ("run", "best_epoch", "best_val_chamfer", "checkpoint", "steps")}))
    return EXIT_OK


if __name__ == "__main__":
    sys.exit(main())
