"""What the notebooks share: the course settings and the cached data and runs.

The ``course`` subpackage is the course's machinery, not the paper:

- this module: the settings of a mode, the cache, load-or-train (``ensure_stage``)
- ``plotting``: the figures of the notebooks
- ``exercises``: release student copies of the notebooks and grade submissions
- ``checks``: the checks each exercise's cell runs on the student's code
- ``stored_outputs``: run the notebooks and compare copies by nbval's rules
  (does anything nbval checks depend on the machine?)
- ``site``: build the course website (Jupyter Book 1, offline, the student
  version of the notebooks with their stored outputs)
- ``colab``: the notebooks' first cell, which installs the course in Colab only

Every notebook runs top to bottom on its own. It asks for what it needs
(``ensure_dataset``, ``ensure_stage``...) and gets it from the cache folder
(``lmnet_lib.utils.paths.cache_dir``) when an earlier notebook already made it, or
makes it now. Both paths print nothing and return the same objects, so a
notebook shows the same outputs either way.

Three modes, chosen in each notebook's first cell from ``LMNET_COURSE_MODE``
(never from the hardware) and passed in from there (``MODES``; their times
in docs/modes.md):

- ``quick`` (default): the ``tiny`` synthetic set and short training, so all
  notebooks together run in minutes on a 2-core laptop (and in CI);
- ``full``: the ``small`` set and the course's 10-minute schedule of
  ``lmnet_lib.config.course_train_config`` (models that train in minutes and
  stay under-fitted: its autoencoder gets 340 steps);
- ``converged``: the ``small`` set and the shipped models' schedule
  (``lmnet_lib.config.converged_train_config``: every stage until its curve
  is flat; hours on 2 cores). Only ``LMNET_COURSE_MODE=converged`` chooses it.

Runs are cached under a folder named after a hash of every setting that
shapes them (``run_key``: the full TrainConfig with any override, the model
sizes, the autoencoder an image stage decodes through), so changing a setting
never reuses a stale checkpoint, and a cached run whose recorded key differs
from the request is refused.
"""

from __future__ import annotations

import contextlib
import dataclasses
import hashlib
import json
from dataclasses import dataclass
from pathlib import Path

from lmnet_lib.config import ModelConfig, TrainConfig, converged_train_config, course_config, course_train_config
from lmnet_lib.evaluation.ambiguity import AMBIGUITY_GENERATION
from lmnet_lib.synthetic import pix3d as synthetic_pix3d
from lmnet_lib.synthetic import shapenet as synthetic_shapenet
from lmnet_lib.train import STAGE_TABLE, load_model, run_name
from lmnet_lib.trainer import train_stage
from lmnet_lib.utils.fileio import write_text_atomic
from lmnet_lib.utils.paths import cache_dir

try:
    import fcntl
except ImportError:  # Windows: no POSIX locks; one notebook at a time there
    fcntl = None

MODES = ("quick", "full", "converged")

# Quick mode: the tiny set has 56 training models (7 categories x 8). The AE
# sees one view per model, so batches of 16 give 3 steps an epoch; an image
# epoch is 42 steps of 32 (1344 images); plm trains on the 8 training chairs
# (6 steps an epoch). These counts keep all training of the course to a few
# minutes on 2 cores. They are far too short for the paper's effects to show
# reliably: full mode (``LMNET_COURSE_MODE=full``) is for that.
#
# Quick mode trains in float32 on every CPU (``precision="float32"``): bfloat16
# autocast, where a CPU has it natively, is faster but takes another arithmetic
# path than a CPU without it, and the quick runs are what students and CI see.
# (Any CPU still moves the last digits of a training run: the notebooks compare
# what is exact and assert the trained numbers with a margin.)
QUICK_CHANGES = {
    "ae": {"epochs": 80, "batch_size": 16},
    "baseline": {"epochs": 2, "precision": "float32"},
    "lm-chamfer": {"epochs": 2, "precision": "float32"},
    "lm-l2": {"epochs": 2, "precision": "float32"},
    "lm-l1": {"epochs": 2, "precision": "float32"},
    "plm": {"epochs": 12, "precision": "float32"},
    "mhlm": {"epochs": 12, "precision": "float32"},  # as plm (beyond the paper; the notebooks load the shipped one)
}

# The notebook that teaches (and first trains) each stage of ``lmnet_lib.train.STAGE_TABLE``; 00's stage table agrees.
STAGE_NOTEBOOKS = {
    "ae": "02_autoencoder",
    "baseline": "04_latent_matching",
    "lm-chamfer": "04_latent_matching",
    "lm-l2": "04_latent_matching",
    "lm-l1": "04_latent_matching",
    "plm": "05_diversity_loss",
    "mhlm": "06_diverse_reconstructions",  # beyond the paper: loaded shipped, never trained in a notebook
}


@dataclass(frozen=True)
class CourseSettings:
    """Everything that decides what the notebooks generate and train.

    mode: "quick", "full" or "converged". cache: the cache folder. preset: the synthetic
    dataset preset. model: the network sizes. seed: the dataset seed.
    """

    mode: str
    cache: Path
    preset: str
    model: ModelConfig
    seed: int = 0

    def train_config(self, stage: str, **changes) -> TrainConfig:
        """The training settings of ``stage`` in this mode (``changes`` override)."""
        config = converged_train_config(stage) if self.mode == "converged" else course_train_config(stage)
        if self.mode == "quick":
            config = config.replace(**QUICK_CHANGES[stage])
        return config.replace(**changes)


def course_settings(mode: str = "quick", cache=None) -> CourseSettings:
    """The settings for ``mode`` ("quick", "full" or "converged"); cache defaults to ``cache_dir()``."""
    if mode not in MODES:
        raise ValueError(f"mode: expected one of {MODES}, got {mode!r}")
    return CourseSettings(
        mode=mode,
        cache=Path(cache) if cache is not None else cache_dir(),
        preset="tiny" if mode == "quick" else "small",
        model=course_config(),
    )


@contextlib.contextmanager
def cache_lock(folder: Path):
    """Hold an exclusive lock on ``folder`` (a cache entry) while it is made.

    Two notebooks run at once (two kernels, or the two workers of
    ``pytest -n 2``) may ask for the same dataset or run: the second waits
    here until the first has made it, then finds it complete. The lock is a
    file beside the folder (``<folder>.lock``), released when the process ends.
    On Windows (no ``fcntl``) nothing is locked.
    """
    folder.parent.mkdir(parents=True, exist_ok=True)
    if fcntl is None:
        yield
        return
    with open(folder.parent / f"{folder.name}.lock", "w") as handle:
        fcntl.flock(handle, fcntl.LOCK_EX)
        try:
            yield
        finally:
            fcntl.flock(handle, fcntl.LOCK_UN)


# The cache folders name the generator's version, so that a cache made by an older
# version of the package is left aside (and its runs retrained), not reused.
def dataset_dir(settings: CourseSettings) -> Path:
    version = synthetic_shapenet.FORMAT_VERSION
    return settings.cache / "data" / f"shapenet-{settings.preset}-seed{settings.seed}-v{version}"


def ensure_dataset(settings: CourseSettings) -> Path:
    """The synthetic ShapeNet-style dataset of this mode (generated if missing).

    Generation resumes where it stopped and skips complete models, so calling
    this again is cheap.
    """
    with cache_lock(dataset_dir(settings)):
        return synthetic_shapenet.make_dataset(
            dataset_dir(settings), preset=settings.preset, seed=settings.seed, progress=False
        )


# The shipped models (``lmnet_lib.pretrained``) were trained on the small set of
# dataset seed 0, and the tiny set of seed 0 holds the same first 10 shapes of
# each category, some of them in that training split. So the notebooks score
# the shipped models on a set of their own: dataset seed 1, whose shapes all
# differ from seed 0's (each shape's seed is a hash of the dataset seed), every
# model in its val split. tests/test_pretrained.py checks that none of its
# shapes is in any training split of the shipped models or of either mode.
HELDOUT_SEED = 1


HELDOUT_GENERATION = {"preset": "tiny", "seed": HELDOUT_SEED, "val_fraction": 1.0}


def heldout_dir(settings: CourseSettings) -> Path:
    return settings.cache / "data" / f"shapenet-heldout-seed{HELDOUT_SEED}-v{synthetic_shapenet.FORMAT_VERSION}"


def ensure_heldout(settings: CourseSettings) -> Path:
    """The held-out set the notebooks score the shipped models on (made if missing).

    The tiny preset (10 models per category, 24 views each) with dataset seed
    ``HELDOUT_SEED`` and every model in the val split; the same in both modes.
    """
    with cache_lock(heldout_dir(settings)):
        return synthetic_shapenet.make_dataset(heldout_dir(settings), progress=False, **HELDOUT_GENERATION)


def ambiguity_dir(settings: CourseSettings, generation: dict = AMBIGUITY_GENERATION) -> Path:
    name = f"shapenet-ambiguity-seed{generation['seed']}"
    if generation != AMBIGUITY_GENERATION:  # the set's first models only (pretrained.ambiguity_prefix)
        name += f"-first{generation['models_per_category']}"
    return settings.cache / "data" / f"{name}-v{synthetic_shapenet.FORMAT_VERSION}"


def ensure_ambiguity(settings: CourseSettings, generation: dict = AMBIGUITY_GENERATION) -> Path:
    """The ambiguity set (``evaluation.AMBIGUITY_GENERATION``: chairs of dataset seed ``AMBIGUITY_SEED``, every
    one in the val split), made in the cache if missing; the same in both modes. ``pretrained.ambiguity_chairs``
    names the chairs of it that are scored, ``pretrained.read_ambiguity_study`` their published scores.
    generation: the set's first models only, ``pretrained.ambiguity_prefix(n)``: enough for a live check of its
    first n chairs per attribute, made in seconds instead of minutes."""
    if {key: value for key, value in generation.items() if key != "models_per_category"} != {
        key: value for key, value in AMBIGUITY_GENERATION.items() if key != "models_per_category"
    }:
        raise ValueError(f"generation: expected the ambiguity set's settings or its first models, got {generation}")
    folder = ambiguity_dir(settings, generation)
    with cache_lock(folder):
        return synthetic_shapenet.make_dataset(folder, progress=False, **generation)


def _digest(data) -> str:
    return hashlib.sha256(json.dumps(data, sort_keys=True, default=str).encode()).hexdigest()[:12]


def runs_dir(settings: CourseSettings) -> Path:
    """The runs folder of this mode: one sub-folder per stage, as ``lmnet_lib.trainer`` writes."""
    key = {
        "mode": settings.mode,
        "preset": settings.preset,
        "seed": settings.seed,
        "data_version": synthetic_shapenet.FORMAT_VERSION,
        "model": settings.model.to_dict(),
        "train": {stage: settings.train_config(stage).to_dict() for stage in QUICK_CHANGES},
    }
    return settings.cache / "runs" / f"{settings.mode}-{_digest(key)}"


def run_key(stage: str, settings: CourseSettings, **changes) -> dict:
    """Everything that makes a run of ``stage``: its full TrainConfig, the model sizes and the autoencoder it decodes
    through (that run's folder name, itself a hash of its own key)."""
    key = {
        "stage": stage,
        "model": settings.model.to_dict(),
        "train": settings.train_config(stage, **changes).to_dict(),
    }
    if STAGE_TABLE[stage].needs_autoencoder:
        key["autoencoder"] = stage_dir("ae", settings).name
    return key


def stage_dir(stage: str, settings: CourseSettings, **changes) -> Path:
    """The cache folder of one run: ``<runs_dir>/<run name>-<hash of run_key>/``.

    The trainer writes its usual ``<run name>/`` (best.pt, last.pt, history.json) inside it, beside ``key.json``.
    """
    name = run_name(stage, settings.train_config(stage, **changes))
    return runs_dir(settings) / f"{name}-{_digest(run_key(stage, settings, **changes))}"


def ensure_stage(stage: str, settings: CourseSettings, **changes) -> dict:
    """Train ``stage`` unless this exact run is cached; return its history.

    changes: TrainConfig overrides, e.g. ``lambda_div=0.0`` for Variant I of ``plm``; each request gets a run of its
    own (``stage_dir``). The default autoencoder is made first when a stage needs it.
    """
    train_config = settings.train_config(stage, **changes)
    key, folder = run_key(stage, settings, **changes), stage_dir(stage, settings, **changes)
    run = folder / run_name(stage, train_config)
    with cache_lock(folder):
        if (run / "history.json").is_file():  # made earlier, or by another process while this one waited
            check_run_key(folder, key)
            return json.loads((run / "history.json").read_text())
        ae = None
        if STAGE_TABLE[stage].needs_autoencoder:
            ae = stage_dir("ae", settings) / ensure_stage("ae", settings)["run"] / "best.pt"
        data = ensure_dataset(settings)
        if (folder / "key.json").is_file():  # an interrupted run (a kernel restart) resumes exactly where it stopped
            check_run_key(folder, key)
        else:
            write_text_atomic(folder / "key.json", json.dumps(key, indent=2, sort_keys=True) + "\n")
        resume = (run / "last.pt").is_file()
        return train_stage(
            stage, data, folder, settings.model, train_config, progress=False, ae_checkpoint=ae, resume=resume
        )


def check_run_key(folder: Path, key: dict) -> None:
    """Raise ValueError unless the run in ``folder`` was made for ``key`` (its ``key.json``)."""
    path = folder / "key.json"
    recorded = json.loads(path.read_text()) if path.is_file() else None
    if recorded != json.loads(json.dumps(key)):
        raise ValueError(f"course cache: {folder} holds a run made with other settings than requested; delete it")


def load_stage_model(stage: str, settings: CourseSettings, **changes):
    """The best checkpoint of ``stage`` as a model in eval mode (trained if missing)."""
    history = ensure_stage(stage, settings, **changes)
    return load_model(stage_dir(stage, settings, **changes) / history["run"] / "best.pt")


def describe(settings: CourseSettings) -> str:
    """One line for the notebooks' first cell (no machine-specific paths)."""
    model = dataclasses.asdict(settings.model)
    return (
        f"mode={settings.mode}, dataset preset={settings.preset}, model config={model['name']} "
        f"({model['n_points']} points, {model['image_size']}x{model['image_size']} images, "
        f"{model['latent_dim']}-d latent)"
    )


def ensure_pix3d(settings: CourseSettings, per_category: int | None = None) -> Path:
    """The Pix3D-format synthetic set of this mode (generated if missing, silently).

    ``lmnet_lib.synthetic.pix3d.make_synthetic_pix3d`` with chair, sofa and
    table; a complete folder is checked and reused. Records per category:
    8 in quick mode (about 20 s to make; the paper's filter keeps 4 per
    category and every drop reason appears), 24 in full mode, or
    ``per_category`` (the shipped models' table uses 48). Record k of a
    category is the same in every size, so a smaller set is the start of a
    larger one.
    """
    if per_category is None:
        per_category = {"quick": 8, "full": 24, "converged": 24}[settings.mode]
        name = settings.mode
    else:
        name = per_category
    out = settings.cache / "data" / f"pix3d-synthetic-{name}-v{synthetic_pix3d.VERSION}"
    with cache_lock(out):
        return synthetic_pix3d.make_synthetic_pix3d(out, per_category=per_category, seed=settings.seed, progress=False)
