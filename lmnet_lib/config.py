"""Model and training settings: one dataclass each, passed in explicitly.

Two sizes of the *same* classes:

- ``paper_config()``  the paper's network: 2048 points, 128x128 images, a
  512-d latent, the released image encoder (PSGN's stack).
- ``course_config()`` a narrower, smaller version (1024 points, 64x64 images,
  a 128-d latent) that trains one stage in a minute or two on a 2-core laptop.

``tiny_config()`` is smaller still, for the unit tests.

Configurations are stored in checkpoints as plain dicts (``to_dict``) so a
checkpoint loads with ``torch.load(..., weights_only=True)``.

Parameter count (see ``lmnet_lib.models.parameter_counts(paper_config())``):
E_I 20.96M + D_P 1.78M = 22.73M, the paper's "22.7M" (PSGN: 42.9M); E_P adds
0.19M (22.92M with it), so the paper counted the network used at test time,
E_I + D_P. The image encoder dominates: its convs hold 16.76M (the four 512-
channel 3x3 convs 8.26M, the 5x5 stride-2 conv 6.55M) and its FC from
4x4x512 = 8192 to 512 holds 4.19M; the decoder's 256 -> 2048*3 FC holds 1.58M.
The supplementary table of the image encoder skips its rows 12-15 (it jumps
from row 11 to 16); the released code has them: a 3x3 stride-2 conv to 512
channels and three more 3x3 512-channel convs. Without them a 128x128 input
would end at 8x8x512 and the FC alone would hold 16.8M. The table's 64x64
maps and 128-d output describe a 64x64 input and a 128-d latent (the course
setting), not the paper's 128x128 / 512.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass

from lmnet_lib.paper import RELEASED
from lmnet_lib.utils.validation import check_positive_int


def _from_dict(cls, data: dict, what: str):
    """Rebuild a config dataclass from its ``to_dict``; unknown keys are an error naming them."""
    unknown = set(data) - {f.name for f in dataclasses.fields(cls)}
    if unknown:
        raise ValueError(f"{what}: unknown keys {sorted(unknown)}")
    return cls(**data)


# The released image encoder (PSGN's 128x128 stack): (out channels, stride,
# kernel) per conv, 'same' padding, ReLU, no BatchNorm.
PAPER_IMAGE_ENCODER = (
    (32, 1, 3),
    (32, 1, 3),
    (64, 2, 3),
    (64, 1, 3),
    (64, 1, 3),
    (128, 2, 3),
    (128, 1, 3),
    (128, 1, 3),
    (256, 2, 3),
    (256, 1, 3),
    (256, 1, 3),
    (512, 2, 3),
    (512, 1, 3),
    (512, 1, 3),
    (512, 1, 3),  # rows 12-15, missing from the table
    (512, 2, 5),
)

# Same pattern, fewer channels, one stride-2 stage less (64x64 -> 4x4).
COURSE_IMAGE_ENCODER = (
    (16, 1, 3),
    (32, 2, 3),
    (32, 1, 3),
    (64, 2, 3),
    (64, 1, 3),
    (128, 2, 3),
    (128, 1, 3),
    (128, 2, 5),
)


@dataclass(frozen=True)
class ModelConfig:
    """Sizes of the networks.

    n_points: N, points predicted by the decoder (and fed to the point encoder).
    image_size: H = W of the input images.
    latent_dim: k, the size of the latent vector z.
    point_encoder_widths: channels of E_P's 1x1 convs; the last equals k.
    decoder_widths: D_P's hidden FC sizes (the output layer is N*3).
    image_encoder_layers: E_I's convs as (channels, stride, kernel).
    """

    n_points: int = 2048
    image_size: int = 128
    latent_dim: int = 512
    point_encoder_widths: tuple = (64, 128, 128, 256, 512)
    decoder_widths: tuple = (256, 256)
    image_encoder_layers: tuple = PAPER_IMAGE_ENCODER
    name: str = "paper"

    def __post_init__(self):
        for key in ("n_points", "image_size", "latent_dim"):
            check_positive_int(getattr(self, key), key)
        # Normalise lists (from JSON / checkpoints) to tuples so configs compare equal.
        object.__setattr__(self, "point_encoder_widths", tuple(int(w) for w in self.point_encoder_widths))
        object.__setattr__(self, "decoder_widths", tuple(int(w) for w in self.decoder_widths))
        object.__setattr__(
            self, "image_encoder_layers", tuple(tuple(int(v) for v in layer) for layer in self.image_encoder_layers)
        )
        if not self.point_encoder_widths or self.point_encoder_widths[-1] != self.latent_dim:
            raise ValueError(
                f"point_encoder_widths: expected the last width to equal latent_dim={self.latent_dim}, "
                f"got {self.point_encoder_widths}"
            )
        if not self.decoder_widths:
            raise ValueError("decoder_widths: expected at least one hidden layer, got ()")
        if not self.image_encoder_layers or any(len(layer) != 3 for layer in self.image_encoder_layers):
            raise ValueError(
                f"image_encoder_layers: expected (channels, stride, kernel) triples, got {self.image_encoder_layers}"
            )
        size = self.image_size
        for channels, stride, kernel in self.image_encoder_layers:
            if size % stride:
                raise ValueError(
                    f"image_size: {self.image_size} does not halve evenly through the image encoder's strides"
                )
            size //= stride
        if size < 1:
            raise ValueError(f"image_size: {self.image_size} is too small for the image encoder")

    @property
    def feature_map_size(self) -> int:
        """Side of E_I's last feature map (4 for both paper and course)."""
        size = self.image_size
        for _, stride, _ in self.image_encoder_layers:
            size //= stride
        return size

    def to_dict(self) -> dict:
        """Plain dict (lists, ints, str) for JSON and weights_only checkpoints."""
        data = dataclasses.asdict(self)
        data["point_encoder_widths"] = list(self.point_encoder_widths)
        data["decoder_widths"] = list(self.decoder_widths)
        data["image_encoder_layers"] = [list(layer) for layer in self.image_encoder_layers]
        return data

    @classmethod
    def from_dict(cls, data: dict) -> "ModelConfig":
        return _from_dict(cls, data, "model config")


def paper_config() -> ModelConfig:
    """The paper's sizes: 2048 points, 128x128 input, 512-d latent."""
    return ModelConfig()


def course_config() -> ModelConfig:
    """Course sizes: 1024 points, 64x64 input, 128-d latent, narrower layers."""
    return ModelConfig(
        n_points=1024,
        image_size=64,
        latent_dim=128,
        point_encoder_widths=(32, 64, 64, 128, 128),
        decoder_widths=(256, 256),
        image_encoder_layers=COURSE_IMAGE_ENCODER,
        name="course",
    )


def tiny_config() -> ModelConfig:
    """Tests only: 1024 points (the smallest ground-truth file), 32x32 input, 32-d latent."""
    return ModelConfig(
        n_points=1024,
        image_size=32,
        latent_dim=32,
        point_encoder_widths=(16, 32, 32),
        decoder_widths=(64, 64),
        image_encoder_layers=((8, 2, 3), (16, 2, 3), (32, 2, 3), (32, 2, 5)),
        name="tiny",
    )


def with_latent_dim(config: ModelConfig, latent_dim: int) -> ModelConfig:
    """``config`` with a k = ``latent_dim`` latent (E_P's last width too), named "<name>-<k>d".

    The course uses it to test the paper's 512-d latent against its own 128-d one (notebook 04, section 7):
    with k = 512, D_P's first layer (k -> 256) has a null space that no output can see.
    """
    check_positive_int(latent_dim, "latent_dim")
    if latent_dim == config.latent_dim:
        return config
    widths = config.point_encoder_widths[:-1] + (latent_dim,)
    return dataclasses.replace(
        config, latent_dim=latent_dim, point_encoder_widths=widths, name=f"{config.name}-{latent_dim}d"
    )


MODEL_CONFIGS = {"paper": paper_config, "course": course_config, "tiny": tiny_config}


def model_config(name: str) -> ModelConfig:
    """``paper``, ``course`` or ``tiny`` by name."""
    if name not in MODEL_CONFIGS:
        raise ValueError(f"config: expected one of {sorted(MODEL_CONFIGS)}, got {name!r}")
    return MODEL_CONFIGS[name]()


PAPER_STAGES = ("ae", "baseline", "lm-chamfer", "lm-l2", "lm-l1", "plm")
# Beyond the paper: the multi-hypothesis latent matcher (``models.MultiHypothesisImageEncoder``), trained by
# ``lmnet_lib.variant_study`` and shipped, taught in notebook 06; no reproduction trains it.
STAGES = PAPER_STAGES + ("mhlm",)
HYPOTHESES = 5  # K, the multi-hypothesis matcher's heads: as many as the diversity experiment's samples
# The seven runs of a reproduction and of the shipped models: every stage of the
# paper once, and plm a second time with lambda = 0 (Variant I, Sec. 4.3), named
# as its folder (``train.run_name``).
VARIANT_I_RUN = "plm-lambda0"
RUNS = PAPER_STAGES + (VARIANT_I_RUN,)


def run_stage(run: str) -> str:
    """The stage a run trains: "plm" for Variant I's "plm-lambda0", else the run's own name."""
    if run not in RUNS:
        raise ValueError(f"run: expected one of {RUNS}, got {run!r}")
    return "plm" if run == VARIANT_I_RUN else run


LR_SCHEDULES = ("constant", "cosine", "cosine-tail")
COSINE_TAIL = 0.2  # "cosine-tail": the share of the steps, at the end, over which the rate anneals to 0
PRECISIONS = ("float32", "bfloat16", "auto")
# Which epoch best.pt keeps: the best validation Chamfer (plm: of z = mu), the best on one sampled
# z = mu + eps sigma (what the released train_plm.py selects on; for the deterministic stages the same as the
# first), or the last epoch.
CHECKPOINT_SELECTIONS = ("best_val_chamfer", "best_val_chamfer_sampled", "last")
# The validation subset of the paper-size schedule: the real val split has about 210,000 images (8,762 models x
# 24 views), which the released code scores after every epoch; a stratified subset (``data.stratified_items``:
# every category, spread over its models and views) costs a few seconds instead. A cost choice, the same for
# every stage; ``val_max_items=None`` (``--val-max-items all``) validates on the whole split as released.
PAPER_VAL_MAX_ITEMS = 2600


@dataclass(frozen=True)
class TrainConfig:
    """Settings of one training stage.

    lr, batch_size, epochs, seed: the optimiser (Adam) and the run.
    lr_schedule: "constant" (the released code), "cosine": the learning rate
      falls from lr to 0 along half a cosine over all the steps of the run, or
      "cosine-tail": constant for the first 80 % of the steps, then half a
      cosine to 0 over the last ``COSINE_TAIL`` (a constant-rate run whose last
      epoch is annealed, not a random point of the rate's noise).
    lambda_div: lambda, weight of the diversity loss (plm; 0 = Variant I).
    eta, delta, phi_o: the diversity loss (radians); wrap: wrapped azimuth difference.
    sigma_init: plm starts with sigma about this for every image (the logvar
      head's bias); None: eta, the largest sigma the diversity loss asks for.
    categories: category names, None = all in the dataset.
    train_views / val_views: view indices used per model (None = all 24); the
      ae stage only needs the clouds, so it uses one view per model.
    steps_per_epoch: cap on the batches of one epoch (None = the whole split).
    val_max_items: cap on validation items (None = the whole split).
    val_every: validate after every this many epochs, and after the last one;
      the other epochs record a validation Chamfer of None. Only with
      select_checkpoint="last", which does not need a score every epoch.
    checkpoint_every: also write last.pt every this many steps (0 = per epoch only).
    stop_after_steps: stop once this many steps are done in total (simulates an
      interruption; the checkpoint written then resumes exactly).
    num_workers: DataLoader workers (0 = load in the training process).
    precision: the image encoder's arithmetic while training: "float32",
      "bfloat16" (autocast; the weights and the optimiser stay float32), or
      "auto": bfloat16 where the hardware does it natively (a CUDA GPU with
      bf16, a CPU with AMX or AVX512-BF16), float32 elsewhere, where
      emulated bf16 would be slower. Evaluation always runs in float32.
    select_checkpoint: which epoch best.pt keeps: "best_val_chamfer" (the
      released code's choice for every stage but plm; plm scored on z = mu),
      "best_val_chamfer_sampled" (plm scored on one sampled z, eps drawn
      from ``seed``: the released ``train_plm.py``) or "last".
    background: RGB the transparent renderings are composited onto: black,
      ``lmnet_lib.data.BACKGROUND``, the background of every test set too.
    """

    lr: float = RELEASED["lm_lr"]
    lr_schedule: str = "constant"
    batch_size: int = RELEASED["batch_size"]
    epochs: int = RELEASED["lm_epochs"]
    seed: int = RELEASED["seed"]
    lambda_div: float = RELEASED["lambda_div"]
    eta: float = RELEASED["eta"]
    delta: float = RELEASED["delta"]
    phi_o: float = RELEASED["phi_o"]
    wrap: bool = True
    sigma_init: float | None = None
    categories: tuple | None = None
    train_views: tuple | None = None
    val_views: tuple | None = None
    steps_per_epoch: int | None = None
    val_max_items: int | None = None
    val_every: int = 1
    checkpoint_every: int = 0
    stop_after_steps: int | None = None
    num_workers: int = 0
    background: tuple = (0, 0, 0)
    precision: str = "float32"
    select_checkpoint: str = "best_val_chamfer"

    def __post_init__(self):
        # Real, finite numbers: nan or inf would only show up as a broken run.
        for key, low, expected in (
            ("lr", None, "a positive finite number"),
            ("lambda_div", 0, "a finite number >= 0"),
            ("eta", 0, "a finite number >= 0"),
            ("delta", None, "a finite number"),
            ("phi_o", None, "a finite number"),
        ):
            value = getattr(self, key)
            if (
                isinstance(value, bool)
                or not isinstance(value, (int, float))
                or not math.isfinite(value)
                or (low is not None and value < low)
                or (key == "lr" and value <= 0)
            ):
                raise ValueError(f"{key}: expected {expected}, got {value!r}")
        if self.sigma_init is not None and (
            isinstance(self.sigma_init, bool)
            or not isinstance(self.sigma_init, (int, float))
            or not math.isfinite(self.sigma_init)
            or self.sigma_init <= 0
        ):
            raise ValueError(f"sigma_init: expected None or a positive finite number, got {self.sigma_init!r}")
        if self.lr_schedule not in LR_SCHEDULES:
            raise ValueError(f"lr_schedule: expected one of {LR_SCHEDULES}, got {self.lr_schedule!r}")
        if self.precision not in PRECISIONS:
            raise ValueError(f"precision: expected one of {PRECISIONS}, got {self.precision!r}")
        if self.select_checkpoint not in CHECKPOINT_SELECTIONS:
            raise ValueError(
                f"select_checkpoint: expected one of {CHECKPOINT_SELECTIONS}, got {self.select_checkpoint!r}"
            )
        if self.val_every != 1 and self.select_checkpoint != "last":
            raise ValueError(
                f"val_every: expected 1 with select_checkpoint={self.select_checkpoint!r} (choosing the best "
                f"epoch needs every epoch's score), got {self.val_every!r}"
            )
        for key, low in (
            ("batch_size", 1),
            ("epochs", 1),
            ("seed", 0),
            ("checkpoint_every", 0),
            ("num_workers", 0),
            ("val_every", 1),
        ):
            check_positive_int(getattr(self, key), key, minimum=low)
        for key in ("categories", "train_views", "val_views"):
            value = getattr(self, key)
            if value is not None:
                if isinstance(value, str):
                    raise ValueError(f"{key}: expected a list, got the string {value!r}")
                object.__setattr__(self, key, tuple(value))
        if self.categories is not None and (
            not self.categories or not all(isinstance(c, str) and c for c in self.categories)
        ):
            raise ValueError(f"categories: expected None or a non-empty list of names, got {self.categories!r}")
        for key in ("train_views", "val_views"):
            views = getattr(self, key)
            if views is not None and (
                not views
                or len(set(views)) != len(views)
                or any(isinstance(v, bool) or not isinstance(v, int) or v < 0 for v in views)
            ):
                raise ValueError(f"{key}: expected None (all) or distinct view indices >= 0, got {views!r}")
        try:
            background = tuple(int(v) for v in self.background)
        except (TypeError, ValueError):
            background = ()
        if len(background) != 3 or not all(0 <= v <= 255 for v in background):
            raise ValueError(f"background: expected an (R, G, B) colour of integers 0..255, got {self.background!r}")
        object.__setattr__(self, "background", background)
        for key in ("steps_per_epoch", "val_max_items", "stop_after_steps"):
            if getattr(self, key) is not None:
                check_positive_int(getattr(self, key), key)

    def replace(self, **changes) -> "TrainConfig":
        return dataclasses.replace(self, **changes)

    def to_dict(self) -> dict:
        data = dataclasses.asdict(self)
        for key in ("categories", "train_views", "val_views", "background"):
            if data[key] is not None:
                data[key] = list(data[key])
        return data

    @classmethod
    def from_dict(cls, data: dict) -> "TrainConfig":
        return _from_dict(cls, data, "train config")


def check_stage(stage: str) -> None:
    """Raise ValueError unless ``stage`` is one of STAGES."""
    if stage not in STAGES:
        raise ValueError(f"stage: expected one of {STAGES}, got {stage!r}")


def reference_train_config(stage: str) -> TrainConfig:
    """The released code's settings (val-iisc/3d-lmnet: train_ae.py, train_lm.py, train_plm.py).

    AE: Adam lr 5e-4, batch 32, 500 epochs (the default of the released
    ``train_ae.py``, which its shell script does not override; the paper does
    not say). Latent matching (and the baseline, same network): lr 5e-5,
    batch 32, 50 epochs. plm: L2 + 5.5 * L_div on chairs, eta 0.2, delta 20
    deg, phi_o 180 deg. Validation on the whole val split, as released.
    """
    check_stage(stage)
    config = TrainConfig(lr=RELEASED["ae_lr"] if stage == "ae" else RELEASED["lm_lr"])
    if stage == "ae":
        config = config.replace(epochs=RELEASED["ae_epochs"], train_views=(0,), val_views=(0,))
    if stage in ("plm", "mhlm"):
        config = config.replace(categories=("chair",), lambda_div=0.0 if stage == "mhlm" else config.lambda_div)
    if stage == "plm":  # the released train_plm.py validates (and keeps its best) on a sampled z
        config = config.replace(select_checkpoint="best_val_chamfer_sampled")
    return config


def paper_train_config(stage: str) -> TrainConfig:
    """The paper-size schedule: the released code's settings (``reference_train_config``), validated on a
    stratified subset of ``PAPER_VAL_MAX_ITEMS`` images instead of the whole val split after every epoch."""
    return reference_train_config(stage).replace(val_max_items=PAPER_VAL_MAX_ITEMS)


def course_train_config(stage: str) -> TrainConfig:
    """The course schedule: the whole course-scale reproduction in minutes on 2 cores.

    About 10 minutes where the CPU has native bfloat16, longer in float32 (docs/reproduction.md gives the
    measured time on each kind of CPU).

    Sized for the ``small`` synthetic preset (560 training models x 24 views
    = 13,440 images: 420 steps of 32 per epoch of an image stage). A 10x
    larger learning rate than the paper's for the image stages (5e-4 instead
    of 5e-5) and few epochs: the synthetic dataset is small and we see it
    only a few times, so the paper's slow, 50-epoch schedule would leave the
    image encoder far from converged. The AE keeps the paper's 5e-4 but runs
    more epochs, because one epoch is only one view per model (17 batches).

    The AE and the four Table 1 image stages anneal their rate
    (``lr_schedule="cosine"``): at a constant rate their last steps still
    jump around the minimum, most of all LM-L1, whose gradient does not
    shrink near it (the sign of each error), and the AE, which otherwise
    ended no better than the end-to-end baseline's decoder.

    The image stages train the image encoder in bfloat16 where the hardware
    does it natively (``precision="auto"``): faster on a CPU with AMX,
    with validation scores that differ only in the noise.
    """
    check_stage(stage)
    if stage == "ae":
        return TrainConfig(lr=5e-4, lr_schedule="cosine", epochs=20, train_views=(0,), val_views=(0,))
    if stage == "mhlm":  # as plm, without a sigma to shape
        return course_train_config("plm").replace(lambda_div=0.0)
    if stage == "plm":
        # Chairs only: 1/7 of the data (60 steps per epoch). sigma learns its
        # dependence on the view much more slowly than mu learns the shape:
        # after 6 epochs it is still nearly flat over azimuth; it peaks at
        # phi_o after 20, and keeps narrowing (lower sigma at the front,
        # larger back / front sample spread) up to 30. A cosine schedule
        # freezes it too early, a larger rate (1e-3) makes it noisier. The
        # validation Chamfer (of z = mu) does not see sigma (it was best
        # while sigma was still flat), so the plm variants keep their last
        # epoch, both alike, and validate every 5 epochs for the curve.
        return TrainConfig(
            lr=5e-4, epochs=30, categories=("chair",), precision="auto", select_checkpoint="last", val_every=5
        )
    return TrainConfig(lr=5e-4, lr_schedule="cosine", epochs=2, precision="auto")


def converged_train_config(stage: str) -> TrainConfig:
    """The schedule of the course's shipped models: every stage trained until its curve is flat.

    The same stages, losses and learning rates as ``course_train_config``,
    run for many more steps on the ``small`` set (the budget: 100 minutes on
    2 cores for all seven runs; the autoencoder alone took 78 minutes on one
    thread of a busy 2-core machine, see docs/shipped-models.md). The course schedule leaves every model
    under-fitted (the autoencoder's 340 steps reconstruct blobs, and every
    latent-matching stage decodes through it); "converged" here means the
    validation Chamfer improved by less than 2 % over the last 20 % of a
    run's steps (``lmnet_lib.pretrained.converged``), checked on the curves
    the manifest records.

    - ae: 400 epochs of 17 batches (6800 steps, 20x the course schedule's
      340), cosine, validated every 10 epochs, the last epoch kept (the rate
      anneals to zero). Every other stage decodes through it.
    - baseline and the three latent-matching stages: 12 epochs of 420
      batches (5040 steps, 6x), cosine (at 6 epochs the baseline's
      validation Chamfer still fell 4.9 % over the last 20 % of its steps).
    - plm (both variants): 45 epochs of 60 batches on chairs (2700 steps, 1.5x),
      constant rate, the last epoch kept, validated every 5 (as in the course
      schedule: sigma keeps sharpening after the Chamfer of z = mu is flat).
    """
    config = course_train_config(stage)
    if stage == "ae":
        return config.replace(epochs=400, val_every=10, select_checkpoint="last")
    if stage in ("plm", "mhlm"):
        return config.replace(epochs=45)
    return config.replace(epochs=12)


# The schedules of a reproduction: the course's minutes, the shipped models' convergence, the released code's.
SCHEDULES = {"course": course_train_config, "converged": converged_train_config, "paper": paper_train_config}


def schedule_train_config(stage: str, schedule: str = "course") -> TrainConfig:
    """The training settings of ``stage`` in a named schedule: "course" (the course
    reproduction, ``course_train_config``), "converged" (the shipped models,
    ``converged_train_config``) or "paper" (the released code's, ``paper_train_config``)."""
    if schedule not in SCHEDULES:
        raise ValueError(f"schedule: expected one of {sorted(SCHEDULES)}, got {schedule!r}")
    return SCHEDULES[schedule](stage)


def run_train_config(run: str, schedule: str = "course") -> TrainConfig:
    """The training settings of one of the seven ``RUNS``: its stage's in ``schedule``, lambda = 0 for Variant I."""
    config = schedule_train_config(run_stage(run), schedule)
    return config.replace(lambda_div=0.0) if run == VARIANT_I_RUN else config


@dataclass(frozen=True)
class ReproductionSettings:
    """What the course-scale reproduction (``python -m lmnet_lib.reproduce``) trains and evaluates.

    preset: the synthetic dataset preset (used only to generate a missing dataset).
    model_config: the network sizes.
    schedule: "course" (minutes, what ``--seeds`` repeats), "converged"
      (the shipped models) or "paper" (the released code's), see ``SCHEDULES``.
    epochs: None (the schedule's) or {"ae": n, "plm": n, "other": n}.
    steps_per_epoch, batch_size, val_max_items: the runs' TrainConfig overrides.
    max_steps: None, or a cap on the steps of every stage (``cap_steps``): the
      whole path run quickly, to check it before the real run.
    plm_selection: None (the schedule's), or the ``select_checkpoint`` of both plm runs.
    num_workers: the runs' DataLoader workers (0: load in the training process).
    eval_views ("rotate": one view per model, rotating over the views; "all":
      every view, the released evaluation's protocol), eval_max_models,
      eval_max_items: the items of Table 1 (None: all).
    diversity_views, diversity_max_models: the chair views of the diversity
      experiment (None: all). samples: K, sampled reconstructions per image.
    variant_stride: Variant I and II are scored by the tables' protocol (ICP,
      exact EMD: most of the evaluation's time) on every ``variant_stride``-th
      of those images; sigma, the spread and the coverage use all of them.
    precision: None (the schedule's) or every run's ``TrainConfig.precision``.
    """

    preset: str
    model_config: ModelConfig
    schedule: str = "course"
    epochs: dict | None = None
    steps_per_epoch: int | None = None
    batch_size: int = 32
    val_max_items: int | None = 256
    max_steps: int | None = None
    plm_selection: str | None = None
    num_workers: int = 0
    eval_views: str = "rotate"
    eval_max_models: int | None = None
    eval_max_items: int | None = None
    diversity_views: tuple | None = None
    diversity_max_models: int | None = None
    samples: int = 5
    variant_stride: int = 1
    precision: str | None = None

    def __post_init__(self):
        if self.schedule not in SCHEDULES:
            raise ValueError(f"schedule: expected one of {sorted(SCHEDULES)}, got {self.schedule!r}")
        check_positive_int(self.variant_stride, "variant_stride")
        if self.max_steps is not None:
            check_positive_int(self.max_steps, "max_steps")
        check_positive_int(self.num_workers, "num_workers", minimum=0)
        if self.plm_selection is not None and self.plm_selection not in CHECKPOINT_SELECTIONS:
            raise ValueError(
                f"plm_selection: expected None or one of {CHECKPOINT_SELECTIONS}, got {self.plm_selection!r}"
            )
        if self.eval_views not in EVAL_VIEWS:
            raise ValueError(f"eval_views: expected one of {EVAL_VIEWS}, got {self.eval_views!r}")

    def run_train_config(self, run: str, seed: int = 0, train_items: int | None = None) -> TrainConfig:
        """The TrainConfig of one of the seven ``RUNS``: its schedule's (``run_train_config``) with
        these overrides, seeded with the released seed + ``seed``; with ``max_steps``, capped for a training
        set of ``train_items`` items (``cap_steps``)."""
        config = run_train_config(run, self.schedule).replace(
            batch_size=self.batch_size,
            val_max_items=self.val_max_items,
            steps_per_epoch=self.steps_per_epoch,
            seed=RELEASED["seed"] + seed,
            num_workers=self.num_workers,
        )
        if self.epochs is not None:
            config = config.replace(epochs=self.epochs.get(run_stage(run), self.epochs["other"]))
        if self.precision is not None:
            config = config.replace(precision=self.precision)
        if self.plm_selection is not None and run_stage(run) == "plm":
            config = config.replace(
                select_checkpoint=self.plm_selection, val_every=1 if self.plm_selection != "last" else config.val_every
            )
        if self.max_steps is not None:
            if train_items is None:
                raise ValueError("train_items: expected the training set's size to cap the steps, got None")
            config = cap_steps(config, self.max_steps, train_items)
        return config


EVAL_VIEWS = ("rotate", "all")


def steps_per_epoch_of(config: TrainConfig, train_items: int) -> int:
    """The optimisation steps of one epoch over ``train_items`` items: whole batches only (the training loop drops
    an incomplete last batch, ``train.shuffled_index_batches``; a split smaller than a batch is one batch)."""
    check_positive_int(train_items, "train_items")
    batches = train_items // min(config.batch_size, train_items)
    return batches if config.steps_per_epoch is None else min(batches, config.steps_per_epoch)


def cap_steps(config: TrainConfig, max_steps: int, train_items: int) -> TrainConfig:
    """``config`` shortened to at most ``max_steps`` steps in all (``--max-steps``), for a quick check of a path.

    Whole epochs where one fits (``max_steps // steps per epoch`` of them), else one epoch of ``max_steps``
    batches; the learning-rate schedule then spans the shortened run. A run that is already shorter is
    unchanged.
    """
    check_positive_int(max_steps, "max_steps")
    per_epoch = steps_per_epoch_of(config, train_items)
    if config.epochs * per_epoch <= max_steps:
        return config
    if max_steps < per_epoch:
        return config.replace(epochs=1, steps_per_epoch=max_steps)
    return config.replace(epochs=max_steps // per_epoch)


def reproduction_settings(
    quick: bool = False, schedule: str = "course", config: str = "course", **changes
) -> ReproductionSettings:
    """The reproduction's settings: full or quick, at course or paper size.

    Full: the small preset, the course model, every val model, 5 samples per
    image; Variant I and II scored by the tables' protocol on every third view
    of every val chair (views 0, 3, ..., 21: every azimuth bin and every chair,
    a third of the pairs; on the first seed's 480 images the Variant II -
    Variant I gap moved by at most 0.013 x100 against all of them, and no
    verdict changed). Quick (``--quick``): a smoke test of the whole pipeline in a minute,
    in float32 on every CPU (as the course's quick mode: a CPU with native
    bfloat16 would otherwise take another arithmetic path than one without).
    schedule: "course", "converged" or "paper" (see ``ReproductionSettings``).
    config: the model sizes, "course" or "paper" (``paper_config``; quick runs ``tiny_config``). At paper
    size every view of every val model is scored (the released protocol), the variants too, and the runs
    validate on ``PAPER_VAL_MAX_ITEMS`` images.
    changes: any other ``ReproductionSettings`` field (``max_steps``, ``eval_views``, ...).
    """
    if config not in ("course", "paper"):
        raise ValueError(f"config: expected 'course' or 'paper', got {config!r}")
    if quick:
        if config != "course":
            raise ValueError("config: --quick runs the tiny test config; leave --config out (or use --max-steps)")
        return ReproductionSettings(
            preset="tiny",
            model_config=tiny_config(),
            schedule=schedule,
            epochs={"ae": 2, "plm": 1, "other": 1},
            steps_per_epoch=3,
            batch_size=8,
            val_max_items=16,
            eval_max_models=1,
            eval_max_items=3,
            diversity_views=(0, 6, 12, 18),
            diversity_max_models=2,
            samples=3,
            precision="float32",
            **changes,
        )
    if config == "paper":
        return ReproductionSettings(
            **{
                "preset": "small",
                "model_config": paper_config(),
                "schedule": schedule,
                "val_max_items": PAPER_VAL_MAX_ITEMS,
                "eval_views": "all",
                **changes,
            }
        )
    return ReproductionSettings(
        **{"preset": "small", "model_config": course_config(), "schedule": schedule, "variant_stride": 3, **changes}
    )
