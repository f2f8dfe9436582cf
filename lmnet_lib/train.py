"""Training 3D-LMNet: the six stages, their losses and the loop (Sec. 3, Fig. 2).

``STAGE_TABLE`` says what each stage trains, what it freezes and its loss:

- ``ae``          Stage I: E_P + D_P on the ground-truth clouds, Chamfer loss (Eq. 1).
- ``baseline``    E_I + a fresh D_P trained end to end on Chamfer (no prior).
- ``lm-chamfer``  E_I through the *frozen* D_P, Chamfer on the decoded cloud.
- ``lm-l2``       E_I matched to the frozen E_P's z_P, squared L2 loss (Sec. 3.2).
- ``lm-l1``       the same with the L1 loss (Sec. 3.2, the paper's best).
- ``plm``         ProbabilisticImageEncoder, L2 + lambda * L_div (Eq. 2 and 3,
                  Sec. 3.3, chairs); ``lambda_div=0`` is Variant I for comparison.

The loop, in three functions a student can read top to bottom:
``train_step`` (forward, loss, backward, Adam), ``train_one_epoch`` (the
steps of one epoch's batches) and ``fit`` (seed, build, epochs, validate,
keep the best). ``lmnet_lib.trainer`` runs this same ``fit`` with ``Hooks``
for what a long run needs besides: checkpoints, exact resume, several GPUs
and the command line.

Taught in notebooks/02, section "Training" and notebooks/03.
"""

from __future__ import annotations

import contextlib
import dataclasses
import math
import random
from pathlib import Path
from typing import Iterable, Iterator, NamedTuple

import numpy as np
import torch
from torch import nn
from torch.utils.data import DataLoader, DistributedSampler

from lmnet_lib import losses
from lmnet_lib.config import COSINE_TAIL, HYPOTHESES, VARIANT_I_RUN, ModelConfig, TrainConfig, check_stage
from lmnet_lib.data import stratified_items
from lmnet_lib.metrics import f_score, table_chamfer
from lmnet_lib.models import (
    ImageEncoder,
    MultiHypothesisImageEncoder,
    PointDecoder,
    PointEncoder,
    ProbabilisticImageEncoder,
)
from lmnet_lib.utils.cli import DataError
from lmnet_lib.utils.validation import check_points

# ---------------------------------------------------------------- the stages


class Stage(NamedTuple):
    """What one stage trains, freezes and minimises.

    Attributes:
        input: "points" (the autoencoder) or "image".
        trains: the networks it learns (``StageModel`` attribute names: "point_encoder", "decoder",
            "image_encoder").
        frozen: the networks copied from the trained autoencoder and kept fixed.
        loss: "chamfer" (on the decoded cloud), "latent_l2", "latent_l1", "latent_l2+diversity" or
            "latent_l2_min_over_heads" (beyond the paper).
        image_encoder: "deterministic", "probabilistic", "multi-hypothesis" or None.

    Taught in notebooks/04_latent_matching.ipynb, section 2.
    """

    input: str
    trains: tuple
    frozen: tuple
    loss: str
    image_encoder: str | None

    @property
    def decodes(self) -> bool:
        """Whether the loss needs the decoded cloud (else training skips D_P's forward pass)."""
        return self.loss == "chamfer"

    @property
    def needs_autoencoder(self) -> bool:
        """Whether it starts from the trained autoencoder's E_P / D_P (frozen)."""
        return bool(self.frozen)

    @property
    def matches_latents(self) -> bool:
        """Whether it is one of Table 2's latent-matching encoders: a deterministic E_I decoded by the frozen D_P."""
        return self.needs_autoencoder and self.image_encoder == "deterministic"

    @property
    def trains_batchnorm(self) -> bool:
        """Whether it trains a network with BatchNorm layers, so that every batch needs at least 2 items.

        E_P and D_P have them, E_I has none.
        """
        return any(name in AUTOENCODER for name in self.trains)


AUTOENCODER = ("point_encoder", "decoder")
STAGE_TABLE = {
    "ae": Stage("points", trains=AUTOENCODER, frozen=(), loss="chamfer", image_encoder=None),
    "baseline": Stage(
        "image", trains=("image_encoder", "decoder"), frozen=(), loss="chamfer", image_encoder="deterministic"
    ),
    "lm-chamfer": Stage(
        "image", trains=("image_encoder",), frozen=AUTOENCODER, loss="chamfer", image_encoder="deterministic"
    ),
    "lm-l2": Stage(
        "image", trains=("image_encoder",), frozen=AUTOENCODER, loss="latent_l2", image_encoder="deterministic"
    ),
    "lm-l1": Stage(
        "image", trains=("image_encoder",), frozen=AUTOENCODER, loss="latent_l1", image_encoder="deterministic"
    ),
    "plm": Stage(
        "image",
        trains=("image_encoder",),
        frozen=AUTOENCODER,
        loss="latent_l2+diversity",
        image_encoder="probabilistic",
    ),
    # Beyond the paper: K latents per image, trained on the nearest one (models.MultiHypothesisImageEncoder).
    "mhlm": Stage(
        "image",
        trains=("image_encoder",),
        frozen=AUTOENCODER,
        loss="latent_l2_min_over_heads",
        image_encoder="multi-hypothesis",
    ),
}


def run_name(stage: str, train_config: TrainConfig) -> str:
    """Folder name of a run.

    Args:
        stage: a key of ``STAGE_TABLE``.
        train_config: the run's ``TrainConfig`` (its ``lambda_div``).

    Returns:
        The stage, or ``plm-lambda0`` for Variant I (the probabilistic stage with ``lambda_div == 0``).
    """
    if STAGE_TABLE[stage].image_encoder == "probabilistic" and train_config.lambda_div == 0:
        return VARIANT_I_RUN
    return stage


# ---------------------------------------------------------------- the model


class StageOutput(NamedTuple):
    """What ``StageModel`` returns; None where the stage has no such output.

    Attributes:
        points: (B, N, 3) decoded cloud (None with ``decode=False``); D_P decodes z_points for ae, z_image for
            every image stage.
        z_image: (B, k) z_I = E_I(image), the image stages' prediction (None for ae).
        z_points: (B, k) z_P = E_P(points): the ae's own latent, and the latent stages' target from the frozen E_P
            (None for the baseline, which has no E_P).
        mu: (B, k) plm's mean; for mhlm the mean of its K latents.
        sigma: (B, k) plm's standard deviation; for mhlm the standard deviation of its K latents.
        hypotheses: (B, K, k) mhlm's K latents (None for the other stages).
    """

    points: torch.Tensor | None
    z_image: torch.Tensor | None
    z_points: torch.Tensor | None = None
    mu: torch.Tensor | None = None
    sigma: torch.Tensor | None = None
    hypotheses: torch.Tensor | None = None


class StageModel(nn.Module):
    """The networks one stage trains or uses (``STAGE_TABLE``), the frozen ones frozen.

    Args:
        stage: a key of ``STAGE_TABLE`` (ValueError otherwise).
        config: a ``ModelConfig``, the network sizes.

    forward(batch, generator=None, sample=True, decode=True, image_dtype=None):
        batch: the stage's inputs (see ``StageModel.forward``).
        Returns: a ``StageOutput``.

    Frozen means requires_grad False *and* BatchNorm in inference mode: ``train()`` puts the frozen modules back
    into eval mode every time, so their running statistics never move.

    Taught in notebooks/04_latent_matching.ipynb, sections 2 and 3.
    """

    def __init__(self, stage: str, config: ModelConfig):
        super().__init__()
        check_stage(stage)
        self.stage = stage
        self.config = config
        spec = STAGE_TABLE[stage]
        self.decoder = PointDecoder(config)  # built first: the same seed gives the same D_P in every stage
        if "point_encoder" in spec.trains + spec.frozen:
            self.point_encoder = PointEncoder(config)
        if spec.image_encoder == "probabilistic":
            self.image_encoder = ProbabilisticImageEncoder(config)
        elif spec.image_encoder == "deterministic":
            self.image_encoder = ImageEncoder(config)
        elif spec.image_encoder == "multi-hypothesis":
            self.image_encoder = MultiHypothesisImageEncoder(config, HYPOTHESES)
        self.frozen_names = list(spec.frozen)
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
        """Copy E_P and D_P weights into this model.

        Args:
            state: a StageModel('ae') state dict; only the networks this model has are copied.

        Raises:
            ValueError: the state dict has no weights for one of them.
        """
        for name in AUTOENCODER:
            if not hasattr(self, name):
                continue
            prefix = name + "."
            part = {key[len(prefix) :]: value for key, value in state.items() if key.startswith(prefix)}
            if not part:
                raise ValueError(f"autoencoder checkpoint: has no '{name}' weights")
            getattr(self, name).load_state_dict(part)

    def forward(
        self,
        batch: dict,
        generator: torch.Generator | None = None,
        sample: bool = True,
        decode: bool = True,
        image_dtype: torch.dtype | None = None,
    ) -> StageOutput:
        """Run the stage's networks on a batch.

        Args:
            batch: {"image": (B, 3, H, W)} or, for ae, {"points": (B, N, 3)}; the latent stages also read "points"
                or "z_points": (B, k) computed before (see ``latent_targets``).
            generator: where eps comes from (plm), or which head is drawn (mhlm).
            sample: False uses z = mu for plm (for mhlm: the mean of its K latents); True draws z (mhlm: one head,
                uniformly, per image).
            decode: run D_P (False: ``points`` is None).
            image_dtype: run the image encoder under autocast in that dtype (bfloat16 while training, see
                TrainConfig.precision); its outputs come back as float32.

        Returns:
            A ``StageOutput``.
        """
        spec = STAGE_TABLE[self.stage]
        mu = sigma = z_image = z_points = hypotheses = None
        if spec.input == "points":
            z_points = self.point_encoder(batch["points"])
        else:
            images = batch["image"]
            with torch.autocast(
                images.device.type, dtype=image_dtype or torch.bfloat16, enabled=image_dtype is not None
            ):
                if spec.image_encoder == "probabilistic":
                    z_image, mu, sigma = self.image_encoder(images, generator=generator, sample=sample)
                    mu, sigma = mu.float(), sigma.float()
                elif spec.image_encoder == "multi-hypothesis":
                    hypotheses = self.image_encoder(images).float()  # (B, K, k)
                    mu, sigma = hypotheses.mean(dim=1), hypotheses.std(dim=1, unbiased=False)
                    z_image = mu if not sample else draw_head(hypotheses, generator)
                else:
                    z_image = self.image_encoder(images)
            z_image = z_image.float()
        if spec.needs_autoencoder:
            if "z_points" in batch:
                z_points = batch["z_points"]
            elif "points" in batch:
                with torch.no_grad():
                    z_points = self.point_encoder(batch["points"])
        decoded = z_points if spec.input == "points" else z_image
        points = self.decoder(decoded) if decode else None
        return StageOutput(points=points, z_image=z_image, z_points=z_points, mu=mu, sigma=sigma, hypotheses=hypotheses)


def draw_head(hypotheses: torch.Tensor, generator: torch.Generator | None = None) -> torch.Tensor:
    """One of each image's K latents, uniformly at random: (B, K, k) -> (B, k); from ``generator`` if given."""
    pick = torch.randint(hypotheses.shape[1], (hypotheses.shape[0],), generator=generator)
    return hypotheses[torch.arange(hypotheses.shape[0]), pick.to(hypotheses.device)]


def stage_loss(stage: str, out: StageOutput, batch: dict, train_config: TrainConfig) -> torch.Tensor:
    """The training loss of a stage, as ``STAGE_TABLE`` names it.

    Args:
        stage: a key of ``STAGE_TABLE``.
        out: the StageModel's output on ``batch`` (points (B, N, 3), z_image and z_points (B, k), sigma (B, k)).
        batch: "points" (B, N, 3), "azimuth" (B,).
        train_config: the run's ``TrainConfig`` (lambda_div, eta, delta, phi_o and wrap of the diversity loss).

    Returns:
        0-d tensor.

    "chamfer": Eq. 1 on the decoded cloud; "latent_l2" / "latent_l1": Sec. 3.2, between z_I and z_P;
    "latent_l2+diversity": Eq. 3, the L2 loss + lambda * L_div (Eq. 2), the L2 loss alone when ``lambda_div``
    is 0 (Variant I). "latent_l2_min_over_heads" (mhlm, beyond the paper): the L2 loss of each image's nearest
    head (``losses.min_over_heads_l2``).

    Taught in notebooks/04_latent_matching.ipynb, section 2.
    """
    loss_name = STAGE_TABLE[stage].loss
    if loss_name == "chamfer":
        return losses.chamfer_loss(out.points, batch["points"])
    if loss_name == "latent_l1":
        return losses.latent_l1(out.z_image, out.z_points)
    if loss_name == "latent_l2_min_over_heads":
        return losses.min_over_heads_l2(out.hypotheses, out.z_points)
    loss = losses.latent_l2(out.z_image, out.z_points)
    if loss_name == "latent_l2+diversity" and train_config.lambda_div > 0:
        loss = loss + train_config.lambda_div * losses.diversity_loss(
            out.sigma, batch["azimuth"], train_config.eta, train_config.delta, train_config.phi_o, train_config.wrap
        )
    return loss


def build_stage_model(
    stage: str, model_config: ModelConfig, train_config: TrainConfig, autoencoder: dict | None = None
) -> StageModel:
    """A fresh StageModel, seeded (same seed, same weights), with the autoencoder's weights copied in.

    Args:
        stage: a key of ``STAGE_TABLE``.
        model_config: the network sizes.
        train_config: its ``seed`` seeds torch, numpy and python; for plm the starting sigma is ``sigma_init``,
            or ``eta`` when sigma_init is None and eta > 0 (``ProbabilisticImageEncoder.start_sigma_at``).
        autoencoder: a trained StageModel("ae") state dict; needed by the stages whose ``STAGE_TABLE`` entry
            ``needs_autoencoder``.

    Returns:
        The ``StageModel``.

    Raises:
        ValueError: the stage needs the autoencoder and ``autoencoder`` is None.
    """
    if STAGE_TABLE[stage].needs_autoencoder and autoencoder is None:
        raise ValueError(f"autoencoder: stage {stage!r} needs the trained autoencoder's weights")
    torch.manual_seed(train_config.seed)
    np.random.seed(train_config.seed % 2**32)
    random.seed(train_config.seed)
    model = StageModel(stage, model_config)
    if STAGE_TABLE[stage].image_encoder == "probabilistic" and (
        train_config.sigma_init is not None or train_config.eta > 0
    ):
        model.image_encoder.start_sigma_at(
            train_config.eta if train_config.sigma_init is None else train_config.sigma_init
        )
    if autoencoder is not None and STAGE_TABLE[stage].needs_autoencoder:
        model.load_autoencoder(autoencoder)
    return model


# ---------------------------------------------------------------- trained models


@torch.no_grad()
def predict(model: StageModel, inputs: torch.Tensor, n_samples: int = 1, seed: int = 0) -> torch.Tensor:
    """Point clouds from a trained model.

    Args:
        model: a trained ``StageModel`` (put in eval mode).
        inputs: (B, 3, H, W) images in [0, 1] for the image stages, (B, N, 3) clouds for ``ae``; unbatched
            inputs are accepted too.
        n_samples: plm only, the clouds per input.
        seed: seeds the generator of eps.

    Returns:
        (B, N, 3) tensor; for plm with n_samples > 1, (B, n_samples, N, 3), one cloud per eps ~ N(0, 1) drawn
        from a generator seeded with ``seed`` (n_samples=1 gives the mean prediction z = mu). Without the B
        axis for unbatched inputs.

    Taught in notebooks/02_autoencoder.ipynb, section 6.
    """
    key = STAGE_TABLE[model.stage].input
    if key == "points":
        check_points(inputs, "inputs")
    model.eval()
    device = next(model.parameters()).device
    single = inputs.ndim == (2 if key == "points" else 3)
    batch = {key: (inputs.unsqueeze(0) if single else inputs).to(device)}
    if STAGE_TABLE[model.stage].image_encoder not in ("probabilistic", "multi-hypothesis") or n_samples == 1:
        out = model(batch, sample=False).points
    else:
        generator = torch.Generator(device=device).manual_seed(seed)
        out = torch.stack([model(batch, generator=generator).points for _ in range(n_samples)], dim=1)
    return out[0] if single else out


@torch.no_grad()
def predict_hypotheses(model: StageModel, images: torch.Tensor) -> torch.Tensor:
    """Every head of a trained mhlm decoded: (B, 3, H, W) images -> (B, K, N, 3) clouds, head order kept."""
    if STAGE_TABLE[model.stage].image_encoder != "multi-hypothesis":
        raise ValueError(f"model: expected the multi-hypothesis stage 'mhlm', got {model.stage!r}")
    model.eval()
    device = next(model.parameters()).device
    hypotheses = model({"image": images.to(device)}, sample=False, decode=False).hypotheses  # (B, K, k)
    return decode_latents(model, hypotheses)


def decode_latents(model: StageModel, z: torch.Tensor) -> torch.Tensor:
    """D_P of K latents per item: (B, K, k) -> (B, K, N, 3) clouds (mhlm's heads, plm's samples)."""
    clouds = model.decoder(z.flatten(0, 1))
    return clouds.view(*z.shape[:2], *clouds.shape[1:])


def select_device(device: str = "auto") -> torch.device:
    """The torch device to run on.

    Args:
        device: "auto" (CUDA when present, else CPU), "cpu", "cuda" or "cuda:N".

    Returns:
        A ``torch.device``.

    Raises:
        ValueError: another name, or CUDA requested where it is not available.
    """
    if device == "auto":
        return torch.device("cuda" if torch.cuda.is_available() else "cpu")
    if not (device == "cpu" or device.startswith("cuda")):
        raise ValueError(f"device: expected 'auto', 'cpu' or 'cuda', got {device!r}")
    if device.startswith("cuda") and not torch.cuda.is_available():
        raise ValueError(f"device: {device!r} requested but CUDA is not available")
    return torch.device(device)


def load_checkpoint(path) -> dict:
    """A checkpoint written by ``lmnet_lib.trainer.save_checkpoint``, on the CPU.

    Args:
        path: the checkpoint file (best.pt / last.pt).

    Returns:
        The checkpoint's dict, with at least "stage", "model_config" and "model".

    Raises:
        ValueError: a missing file.
        lmnet_lib.utils.cli.DataError: (a ValueError naming the path) a file that does not load (truncated,
            damaged) or is not one of our checkpoints.
    """
    path = Path(path)
    if not path.is_file():
        raise ValueError(f"checkpoint: no file {path}")
    try:
        state = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as error:  # torch raises RuntimeError, EOFError, UnpicklingError, ... for a damaged file
        reason = str(error).strip().split(". ")[0].splitlines()[0] if str(error).strip() else type(error).__name__
        raise DataError(
            f"{path}: cannot load the checkpoint, it is truncated or damaged ({reason}); "
            f"delete it to train from the start"
        ) from None
    if not isinstance(state, dict) or not {"stage", "model_config", "model"} <= state.keys():
        raise DataError(
            f"{path}: not a checkpoint of lmnet_lib.trainer (expected a dict with 'stage', 'model_config' and 'model')"
        )
    return state


def load_model(checkpoint_path, device: str = "cpu") -> StageModel:
    """Rebuild a trained StageModel (eval mode) from best.pt / last.pt.

    Args:
        checkpoint_path: the checkpoint file (``load_checkpoint``).
        device: as in ``select_device``.

    Returns:
        The ``StageModel``, in eval mode on ``device``; ``model.stage`` and ``model.config`` say what it is.
    """
    state = load_checkpoint(checkpoint_path)
    model = StageModel(state["stage"], ModelConfig.from_dict(state["model_config"]))
    model.load_state_dict(state["model"])
    return model.to(select_device(device)).eval()


# ---------------------------------------------------------------- batches


def shuffled_index_batches(
    n_items: int, batch_size: int, seed: int, epoch: int, rank: int = 0, world_size: int = 1
) -> list:
    """This process's batches of one epoch, as lists of item indices.

    Args:
        n_items: the items of the split.
        batch_size: items per batch (at most this process's share of the split).
        seed: the run's seed.
        epoch: the epoch, 0-based.
        rank: this process.
        world_size: the number of processes.

    Returns:
        A list of batches, each a list of item indices.

    The permutation is torch.randperm with a generator seeded by seed + epoch, the rule of
    ``torch.utils.data.DistributedSampler`` (which we use), so it depends only on (seed, epoch): a resumed run
    finds the same batches. Incomplete last batches are dropped (BatchNorm needs > 1 item); a split smaller
    than one batch gives one batch of all its items.
    """
    per_process = max(1, n_items // world_size)
    batch_size = min(batch_size, per_process)
    sampler = DistributedSampler(
        range(n_items), num_replicas=world_size, rank=rank, shuffle=True, seed=seed, drop_last=True
    )
    sampler.set_epoch(epoch)
    order = list(sampler)
    n_batches = len(order) // batch_size
    return [order[i * batch_size : (i + 1) * batch_size] for i in range(n_batches)]


def epoch_index_batches(
    n_items: int, train_config: TrainConfig, epoch: int, rank: int = 0, world_size: int = 1
) -> list:
    """A run's ``shuffled_index_batches`` of one epoch, cut to ``train_config.steps_per_epoch``.

    Args:
        n_items: the items of the split.
        train_config: the run's ``TrainConfig`` (batch_size, seed, steps_per_epoch).
        epoch: the epoch, 0-based.
        rank, world_size: as in ``shuffled_index_batches``.

    Returns:
        A list of batches of item indices (all of them when ``steps_per_epoch`` is None).
    """
    batches = shuffled_index_batches(n_items, train_config.batch_size, train_config.seed, epoch, rank, world_size)
    return batches if train_config.steps_per_epoch is None else batches[: train_config.steps_per_epoch]


def collated_batches(dataset, index_batches: list, num_workers: int = 0) -> Iterator[dict]:
    """The collated batches of ``dataset`` for lists of item indices.

    Args:
        dataset: an in-memory dataset (``InMemoryShapeNet``, indexed once per batch) or one read through a
            DataLoader.
        index_batches: lists of item indices, one per batch.
        num_workers: the DataLoader's worker processes (a dataset read from disk only).

    Returns:
        An iterator of batches, dicts of tensors.
    """
    if hasattr(dataset, "batch"):  # in memory: one indexing per batch
        return (dataset.batch(indices) for indices in index_batches)
    return iter(DataLoader(dataset, batch_sampler=index_batches, num_workers=num_workers))


def to_device(batch: dict, device) -> dict:
    return {key: value.to(device) if isinstance(value, torch.Tensor) else value for key, value in batch.items()}


@torch.no_grad()
def latent_targets(point_encoder, dataset, device, batch_size: int = 64) -> torch.Tensor:
    """z_P of every model of an in-memory dataset.

    Args:
        point_encoder: the frozen E_P (run in eval mode; its mode is restored afterwards).
        dataset: an in-memory dataset, its ``points`` one cloud per model.
        device: where E_P runs.
        batch_size: models per forward pass.

    Returns:
        (n_models, k) tensor.

    The frozen E_P (eval mode) gives the same z_P for all 24 views of a model, so the latent stages compute it
    once per model instead of once per image and step.
    """
    was_training = point_encoder.training
    point_encoder.eval()
    parts = [
        point_encoder(dataset.points[i : i + batch_size].to(device)) for i in range(0, len(dataset.points), batch_size)
    ]
    point_encoder.train(was_training)
    return torch.cat(parts)


def z_table_for(model: StageModel, train_set, device) -> torch.Tensor | None:
    """z_P of the frozen E_P once per model (in memory only; else computed per batch).

    Args:
        model: the run's StageModel.
        train_set: the training set; only an in-memory one (with ``points``) gets a table.
        device: where E_P runs.

    Returns:
        (n_models, k) tensor (``latent_targets``), or None for a stage without the autoencoder or a dataset
        read from disk.

    LM-Chamfer's loss does not use z_P, but without the table its forward pass would run E_P on every batch for
    nothing.
    """
    if STAGE_TABLE[model.stage].needs_autoencoder and hasattr(train_set, "points"):
        return latent_targets(model.point_encoder, train_set, device)
    return None


def device_batches(
    dataset, index_batches: list, device, z_table: torch.Tensor | None = None, num_workers: int = 0
) -> Iterator[dict]:
    """The collated batches of one epoch on ``device``, with "z_points" from ``z_table`` when given.

    Args:
        dataset: the training set.
        index_batches: the epoch's lists of item indices.
        device: where the batches go.
        z_table: (n_models, k) z_P per model (``z_table_for``), or None.
        num_workers: as in ``collated_batches``.

    Yields:
        Batches, dicts of tensors on ``device``.
    """
    for batch in collated_batches(dataset, index_batches, num_workers):
        if z_table is not None:
            batch["z_points"] = z_table[batch["model_index"].to(device)]
        yield to_device(batch, device)


# ---------------------------------------------------------------- the loop


def learning_rate(train_config: TrainConfig, step: int, total_steps: int) -> float:
    """The learning rate of one step of a run.

    Args:
        train_config: its ``lr`` and ``lr_schedule``.
        step: the step, 0-based.
        total_steps: the run's steps.

    Returns:
        The learning rate, a float.

    "constant": lr. "cosine": lr * (1 + cos(pi * step / total_steps)) / 2, from lr at the first step down
    towards 0 at the last. "cosine-tail": lr until the last ``config.COSINE_TAIL`` of the steps, then the same
    half cosine over those steps only.
    """
    if train_config.lr_schedule == "constant":
        return train_config.lr
    step = min(step, total_steps)
    if train_config.lr_schedule == "cosine-tail":
        tail = max(round(COSINE_TAIL * total_steps), 1)
        start = total_steps - tail
        if step < start:
            return train_config.lr
        return train_config.lr * 0.5 * (1.0 + math.cos(math.pi * (step - start) / tail))
    return train_config.lr * 0.5 * (1.0 + math.cos(math.pi * step / max(total_steps, 1)))


def training_dtype(train_config: TrainConfig, device: torch.device):
    """The image encoder's autocast dtype while training; see TrainConfig.precision.

    Args:
        train_config: its ``precision``.
        device: the training device.

    Returns:
        torch.bfloat16, or None for float32: "auto" gives bfloat16 where the hardware does it natively (a CUDA
        GPU with bf16, a CPU with AMX or AVX512-BF16).
    """
    if train_config.precision == "float32":
        return None
    if train_config.precision == "bfloat16":
        return torch.bfloat16
    if device.type == "cuda":
        return torch.bfloat16 if torch.cuda.is_bf16_supported() else None
    native = torch.cpu._is_amx_tile_supported() or torch.cpu._is_avx512_bf16_supported()
    return torch.bfloat16 if native else None


def unwrap(model: nn.Module) -> nn.Module:
    """The StageModel inside a DistributedDataParallel wrapper (or the model itself)."""
    return model.module if isinstance(model, nn.parallel.DistributedDataParallel) else model


def train_step(
    model: nn.Module,
    batch: dict,
    optimizer: torch.optim.Optimizer,
    train_config: TrainConfig,
    generator: torch.Generator,
    lr: float,
    step: int,
    image_dtype: torch.dtype | None = None,
) -> float:
    """One optimisation step on one batch.

    Args:
        model: a StageModel (or its DistributedDataParallel wrapper).
        batch: the stage's inputs on the model's device ("image" (B, 3, H, W), "points" (B, N, 3), ...).
        optimizer: the Adam of the trained parameters.
        train_config: the run's ``TrainConfig`` (the loss's settings).
        generator: the eps of plm.
        lr: this step's learning rate.
        step: the run's step count (named in the error of a non-finite loss).
        image_dtype: the image encoder's autocast dtype (``training_dtype``; None: float32).

    Returns:
        The loss, a float.

    Raises:
        FloatingPointError: a non-finite prediction or loss.

    Forward (without the decoder when the loss is on latents), the stage's loss, backward, one Adam step.

    Taught in notebooks/02_autoencoder.ipynb, section 5.
    """
    stage = unwrap(model).stage
    out = model(batch, generator=generator, decode=STAGE_TABLE[stage].decodes, image_dtype=image_dtype)
    if out.points is not None and not torch.isfinite(out.points).all():  # before the Chamfer refuses it
        raise FloatingPointError(f"{stage}: the loss became nan at step {step} (non-finite prediction)")
    loss = stage_loss(stage, out, batch, train_config)
    if not torch.isfinite(loss):
        raise FloatingPointError(f"{stage}: the loss became {loss.item()} at step {step}")
    optimizer.zero_grad(set_to_none=True)
    loss.backward()
    for group in optimizer.param_groups:  # a function of the step alone: a resumed run needs no extra state
        group["lr"] = lr
    optimizer.step()
    return loss.item()


def train_one_epoch(
    model: nn.Module,
    batches: Iterable[dict],
    optimizer: torch.optim.Optimizer,
    train_config: TrainConfig,
    generator: torch.Generator,
    first_step: int,
    total_steps: int,
    image_dtype: torch.dtype | None = None,
) -> Iterator[float]:
    """Train on every batch of one epoch.

    Args:
        model: a StageModel (or its DistributedDataParallel wrapper), put in training mode.
        batches: the epoch's batches on the model's device (``device_batches``).
        optimizer, train_config, generator, image_dtype: as in ``train_step``.
        first_step: the run's step count before these batches (it sets the learning rate of each step).
        total_steps: the run's steps.

    Yields:
        Each step's loss, a float.

    ``fit`` reads the losses one by one, so its hooks can act between steps.

    Taught in notebooks/02_autoencoder.ipynb, section 5.
    """
    model.train()
    for step, batch in enumerate(batches, start=first_step):
        lr = learning_rate(train_config, step, total_steps)
        yield train_step(model, batch, optimizer, train_config, generator, lr, step, image_dtype)


VAL_FSCORE_TAU = 0.02  # the F-score threshold of the training curves (a share of the unit box's side)


@torch.no_grad()
def validation_scores(
    model: StageModel,
    dataset,
    device,
    batch_size: int = 32,
    max_items: int | None = None,
    sampled: bool = False,
    seed: int = 0,
) -> tuple:
    """Mean validation Chamfer x100 and mean F-score at tau = 0.02, on bounding-box-normalised clouds.

    Args:
        model: the StageModel (put in eval mode).
        dataset: the validation set.
        device: the model's device.
        batch_size: items per forward pass.
        max_items: a subset spread over every category and model of the split (``data.stratified_items``), not
            the first items, which would all be of one category; None = the whole split (the released code).
        sampled: plm decodes one sampled z = mu + eps sigma per image (what the released ``train_plm.py``
            validates on), eps drawn from ``seed`` so that every epoch is scored on the same noise; False:
            z = mu. The deterministic stages give the same score either way.

    Returns:
        (chamfer, fscore), two floats.

    Raises:
        ValueError: the validation set has no items.

    The Chamfer is ``metrics.table_chamfer`` without ICP and without EMD (cheap): Euclidean NN distances, mean
    per direction, both directions summed; the F-score (``metrics.f_score``) is the share of the surface hit
    within 2 % of the box's side, which a blob near the mean shape does not get.
    """
    model.eval()
    chosen = stratified_items(dataset, max_items)
    if not chosen:
        raise ValueError(f"validate: the validation set has no items ({dataset!r})")
    index_batches = [chosen[i : i + batch_size] for i in range(0, len(chosen), batch_size)]
    generator = torch.Generator(device=device).manual_seed(seed) if sampled else None
    chamfer, fscore, count = 0.0, 0.0, 0
    for batch in collated_batches(dataset, index_batches):
        batch = to_device(batch, device)
        points = model(batch, generator=generator, sample=sampled).points
        chamfer += float(table_chamfer(points, batch["points"]).sum())
        fscore += float(f_score(points, batch["points"], tau=VAL_FSCORE_TAU)["f"].sum())
        count += points.shape[0]
    return chamfer / max(count, 1), fscore / max(count, 1)


def validate(model: StageModel, dataset, device, batch_size: int = 32, max_items: int | None = None) -> float:
    """Mean validation Chamfer on bounding-box-normalised clouds.

    Args:
        model, dataset, device, batch_size, max_items: as in ``validation_scores``.

    Returns:
        The Chamfer x100, a float (the first of ``validation_scores``).
    """
    return validation_scores(model, dataset, device, batch_size, max_items)[0]


def is_validated(train_config: TrainConfig, epoch: int) -> bool:
    """Whether an epoch ends with a validation score (every ``val_every``-th and the last).

    Args:
        train_config: its ``val_every`` and ``epochs``.
        epoch: the epoch, 1-based.

    Returns:
        A bool.
    """
    return epoch % train_config.val_every == 0 or epoch == train_config.epochs


def becomes_selected(train_config: TrainConfig, score: float | None, best: float | None) -> bool:
    """Whether this epoch's weights replace the selected ones.

    Args:
        train_config: its ``select_checkpoint``.
        score: this epoch's validation Chamfer.
        best: the best score so far (None: there is none yet).

    Returns:
        True always under ``select_checkpoint="last"``, else when ``score`` beats ``best`` (or there is none yet).
    """
    return train_config.select_checkpoint == "last" or best is None or score < best


@contextlib.contextmanager
def deterministic(enabled: bool):
    """Turn torch's deterministic algorithms on for the block (CPU runs: same seed, same weights).

    Args:
        enabled: turn them on (warn only); False leaves them as they are. The previous setting comes back after
            the block.
    """
    previous = torch.are_deterministic_algorithms_enabled()
    previous_warn = torch.is_deterministic_algorithms_warn_only_enabled()
    if enabled:
        torch.use_deterministic_algorithms(True, warn_only=True)
    try:
        yield
    finally:
        torch.use_deterministic_algorithms(previous, warn_only=previous_warn)


def new_history() -> dict:
    """An empty training history (see ``fit``)."""
    return {
        "epochs": [],
        "train_loss": [],
        "val_chamfer": [],
        "val_fscore": [],
        "best_epoch": None,
        "best_val_chamfer": None,
        "steps": 0,
    }


@dataclasses.dataclass
class Loop:
    """Where a run of ``fit`` stands: what its hooks read, and what a checkpoint must keep to resume it.

    Attributes:
        model: the StageModel (never a DDP wrapper).
        optimizer: its Adam.
        generator: the eps of plm.
        epoch: epochs finished.
        batch: batches of the current epoch done.
        step: optimisation steps done.
        loss_sum, loss_count: the current epoch's step losses so far (their sum and number).
        history: see ``fit``.
        selected: a copy of the selected weights (None until an epoch has ended).
    """

    model: nn.Module
    optimizer: torch.optim.Optimizer
    generator: torch.Generator
    epoch: int = 0
    batch: int = 0
    step: int = 0
    loss_sum: float = 0.0
    loss_count: int = 0
    history: dict = dataclasses.field(default_factory=new_history)
    selected: dict | None = None


class Hooks:
    """What a longer run adds around ``fit``'s loop; here every hook does nothing.

    ``lmnet_lib.trainer`` overrides them for checkpoints, exact resume, the
    progress bar, the print and the barrier of several processes.
    """

    def start(self, loop: Loop) -> None:
        """Before the first step (a resumed run restores ``loop`` here)."""

    def before_epoch(self, loop: Loop, n_batches: int) -> None:
        """Before the batches of an epoch.

        Args:
            loop: the run; the epoch is ``loop.epoch`` (0-based), of which ``loop.batch`` batches are done.
            n_batches: the epoch's batches.
        """

    def after_step(self, loop: Loop) -> bool:
        """After each step.

        Args:
            loop: the run, its counters counting this step.

        Returns:
            True to stop the run here, mid-epoch.
        """
        return False

    def after_epoch(self, loop: Loop, selected: bool) -> None:
        """After an epoch's validation.

        Args:
            loop: the run, ``loop.epoch`` counting this epoch.
            selected: its weights became the selected ones.
        """


def fit(
    stage: str,
    train_set,
    val_set,
    model_config: ModelConfig,
    train_config: TrainConfig,
    autoencoder: dict | None = None,
    device: str = "cpu",
    hooks: Hooks | None = None,
    rank: int = 0,
    world_size: int = 1,
) -> tuple:
    """Train one stage: seed, build, run the epochs, validate, keep the selected weights.

    Args:
        stage: a key of ``STAGE_TABLE``.
        train_set, val_set: datasets (``data.InMemoryShapeNet`` or ``data.ShapeNetDataset``) narrowed to the
            stage's categories and views (val_set None: no validation, as on the other processes of a DDP run).
        model_config: the network sizes.
        train_config: the run's ``TrainConfig``.
        autoencoder: the trained ae's state dict, for the stages whose ``STAGE_TABLE`` entry
            ``needs_autoencoder``.
        device: where to train.
        hooks: what runs around the loop (``Hooks``; ``lmnet_lib.trainer`` adds checkpoints and resume).
        rank, world_size: this process's share of each epoch's batches under DistributedDataParallel.

    Returns:
        (model, history): the StageModel with the selected weights, in eval mode, and history {"epochs":
        [1, 2, ...], "train_loss": [per epoch], "val_chamfer" and "val_fscore": [per epoch, None when not
        validated], "best_epoch", "best_val_chamfer", "steps"}.

    A run its hooks stopped mid-way keeps its current weights.

    Taught in notebooks/02_autoencoder.ipynb, section 5.
    """
    hooks = hooks or Hooks()
    device = torch.device(device)
    with deterministic(device.type == "cpu"):
        model = build_stage_model(stage, model_config, train_config, autoencoder).to(device)
        optimizer = torch.optim.Adam(model.trainable_parameters(), lr=train_config.lr)
        generator = torch.Generator(device=device).manual_seed(train_config.seed)  # eps of plm
        loop = Loop(model, optimizer, generator)
        hooks.start(loop)
        z_table = z_table_for(model, train_set, device)
        image_dtype = training_dtype(train_config, device)
        net = model  # what the steps run: the model, or its DDP wrapper that averages gradients
        if world_size > 1:
            net = nn.parallel.DistributedDataParallel(
                model, device_ids=[device.index] if device.type == "cuda" else None
            )
        n_batches = len(epoch_index_batches(len(train_set), train_config, 0, rank, world_size))
        total_steps = train_config.epochs * n_batches
        history = loop.history
        for epoch in range(loop.epoch, train_config.epochs):
            index_batches = epoch_index_batches(len(train_set), train_config, epoch, rank, world_size)
            if loop.batch == 0:
                loop.loss_sum, loop.loss_count = 0.0, 0
            hooks.before_epoch(loop, len(index_batches))
            batches = device_batches(train_set, index_batches[loop.batch :], device, z_table, train_config.num_workers)
            stopped = False
            for loss in train_one_epoch(
                net, batches, optimizer, train_config, generator, loop.step, total_steps, image_dtype
            ):
                loop.batch, loop.step = loop.batch + 1, loop.step + 1
                loop.loss_sum, loop.loss_count = loop.loss_sum + loss, loop.loss_count + 1
                if hooks.after_step(loop):
                    stopped = True
                    break
            if stopped:
                break
            validated = val_set is not None and is_validated(train_config, epoch + 1)
            score, fscore = (
                validation_scores(
                    model,
                    val_set,
                    device,
                    train_config.batch_size,
                    train_config.val_max_items,
                    sampled=train_config.select_checkpoint == "best_val_chamfer_sampled",
                    seed=train_config.seed,
                )
                if validated
                else (None, None)
            )
            history["epochs"].append(epoch + 1)
            history["train_loss"].append(loop.loss_sum / max(loop.loss_count, 1))
            history["val_chamfer"].append(score)
            history["val_fscore"].append(fscore)
            history["steps"] = loop.step
            selected = becomes_selected(train_config, score, history["best_val_chamfer"])
            if selected:
                history["best_epoch"], history["best_val_chamfer"] = epoch + 1, score
                loop.selected = {key: value.clone() for key, value in model.state_dict().items()}
            loop.epoch, loop.batch, loop.loss_sum, loop.loss_count = epoch + 1, 0, 0.0, 0
            hooks.after_epoch(loop, selected)
        history["steps"] = loop.step
        if loop.epoch == train_config.epochs and loop.selected is not None:
            model.load_state_dict(loop.selected)
    return model.eval(), history
