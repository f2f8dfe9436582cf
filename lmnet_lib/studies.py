"""Studies of the converged models: do their Table 1 verdicts survive another seed and a longer baseline?

    python -m lmnet_lib.studies train --data DATA --out OUT [--seed 1] [--runs baseline lm-chamfer lm-l1]
        [--baseline-epochs N] [--latent-dim 512] [--varied]

The shipped models (``lmnet_lib.pretrained``) are one converged seed, seed 0. A verdict over seeds needs a second
one: ``train`` trains the Table 1 image stages again with the converged schedule
(``config.converged_train_config``) and another seed, each latent-matching stage decoding through the *shipped*
autoencoder (``lmnet_lib/pretrained/ae.pt``, float32), so that seed 0 and seed s differ in the image stage only.
``--baseline-epochs`` trains the baseline for that many epochs instead of the schedule's 12 (the shipped baseline's
validation Chamfer still fell over its last 20 %: does a longer one change "LM-L1 beats the baseline"?).
``--latent-dim K`` trains the whole chain at latent size K instead (its own autoencoder first, converged, then the
image stages through it): does the paper's 512-d latent give the paper's order at convergence? ``--varied`` trains
the chain (its own autoencoder first) on the ``varied`` preset's richer shapes (DATA is then that dataset), with the
epochs scaled so that every stage takes the same steps as on the shipped models' set: does LM-L1's standing improve
when held-out shapes have no near twins among the training shapes?

Runs go to ``OUT/seed<s>/runs/<run>/`` (the trainer's layout); a re-run reuses finished runs and resumes an
interrupted one exactly. DATA is the shipped models' dataset (the ``small`` preset, dataset seed 0), generated there
when the folder is missing or empty.

    python -m lmnet_lib.studies regimes --data DATA [--varied-data VARIED] --out OUT [--heldout HELDOUT]

scores the chains of the other regimes (``--latent-dim 512``, ``--varied``) beside the shipped ones, paired on
every third view of the held-out shapes, and how near a twin each training set has, into ``OUT/regimes.json``
(shipped as ``regime_study.json`` by ``python -m lmnet_lib.pretrained regime-study``).

    python -m lmnet_lib.studies evaluate --data DATA --out OUT [--heldout HELDOUT]

scores every run of OUT, the shipped models and four rows that are not networks on **every view** of the held-out
set (``lmnet_lib.course.ensure_heldout``: 70 shapes x 24 views, the released evaluation's protocol), with Table 1's
protocol (``metrics.evaluate``), one score per image, into ``OUT/study.json``:

- the decoder's ceiling: z* = argmin_z CD(D_P(z), X), by Adam from z_P through the shipped D_P on the training
  Chamfer (``decoder_ceiling``): what LM-Chamfer's loss aims at, against the AE row (D_P(z_P)) that LM-L1 and LM-L2
  aim at;
- reconstruct or recognise (Tatarchenko et al., CVPR 2019): the training shape nearest to the ground truth (an
  oracle of any retrieval; also how close each held-out shape is to the training set), each category's medoid
  training shape (a classifier's best single answer), and the training shape whose z_P is nearest to the image's
  z_I (LM-L1's encoder, no ground truth needed).
"""

from __future__ import annotations

import json
import sys
import time
from pathlib import Path

import numpy as np
import torch

from lmnet_lib import pretrained
from lmnet_lib.config import reproduction_settings, run_stage, with_latent_dim
from lmnet_lib.evaluation import (
    CEILING_STEPS,
    TABLE1_STAGES,
    cluster_bootstrap_interval,
    decoder_ceiling,
    latent_errors,
    load_splits,
    null_space_errors,
    predict_split,
    t_interval,
    verdict,
)
from lmnet_lib.metrics import TABLE_METRICS, evaluate, table_chamfer
from lmnet_lib.pretrained import HERE as PRETRAINED
from lmnet_lib.synthetic.shapenet import dataset_splits, make_dataset, resolve_settings
from lmnet_lib.train import STAGE_TABLE, load_model
from lmnet_lib.trainer import train_stage
from lmnet_lib.utils.cli import EXIT_OK, ArgumentParser, check_output_folder, non_negative_int, positive_int, report
from lmnet_lib.utils.fileio import write_text_atomic

SEED_RUNS = ("lm-l1", "lm-chamfer", "baseline")  # the converged verdicts' three image stages


def seed_runs_dir(
    out_dir, seed: int, baseline_epochs: int | None = None, latent_dim: int | None = None, varied: bool = False
) -> Path:
    """Where ``train_converged_seed`` writes: ``OUT/seed<s>/runs``, ``OUT/baseline<N>-seed<s>/runs`` for a longer
    baseline, ``OUT/latent<K>-seed<s>/runs`` for another latent size, ``OUT/varied-seed<s>/runs`` for the varied
    shapes."""
    name = f"seed{seed}"
    if baseline_epochs is not None:
        name = f"baseline{baseline_epochs}-{name}"
    if latent_dim is not None:
        name = f"latent{latent_dim}-{name}"
    if varied:
        name = f"varied-{name}"
    return Path(out_dir) / name / "runs"


def train_models(preset: str) -> int:
    """How many training models a synthetic preset's dataset (dataset seed 0) has."""
    return sum(len(ids) for ids in dataset_splits(resolve_settings(preset))["train"].values())


def steps_matched_epochs(epochs: int, preset: str, reference: str = "small") -> int:
    """The epochs on ``preset`` that take as many steps as ``epochs`` on ``reference`` (the shipped models' set):
    the varied set has twice the training models, so half the epochs."""
    return max(1, round(epochs * train_models(reference) / train_models(preset)))


def check_varied_dataset(data_root) -> None:
    """A ValueError naming --data unless DATA is a dataset of the varied shape space."""
    manifest = Path(data_root) / "manifest.json"
    settings = json.loads(manifest.read_text(encoding="utf-8")).get("settings", {}) if manifest.is_file() else {}
    if settings.get("variety") != "varied":
        raise ValueError(
            f"--data: {data_root} is not a dataset of the varied shape space (its manifest's settings have "
            f"variety {settings.get('variety', 'standard')!r}); make one with python "
            "data_scripts/make_synthetic_shapenet.py --preset varied, or give an empty folder"
        )


def train_converged_seed(
    data_root,
    out_dir,
    seed: int,
    runs=SEED_RUNS,
    baseline_epochs: int | None = None,
    latent_dim: int | None = None,
    varied: bool = False,
    ae_checkpoint=None,
    device: str = "auto",
    progress: bool = False,
    workers: int = 2,
) -> dict:
    """Train ``runs`` with the converged schedule and seed ``seed`` (seed 0 is the shipped models' seed).

    Args:
        data_root: the shipped models' dataset (generated there if missing).
        out_dir: the study folder; see ``seed_runs_dir``.
        seed: added to the released seed, as ``ReproductionSettings.run_train_config`` does.
        runs: which of the image stages (their run names).
        baseline_epochs: None (the schedule's) or the baseline's epochs (only "baseline" is then allowed in runs).
        latent_dim: None (the shipped models' k) or another latent size: the run folder's own autoencoder is
            trained first (converged schedule) and the latent stages decode through it.
        varied: data_root is (or is made as) the ``varied`` preset: the folder's own autoencoder is trained first,
            and every stage's epochs are scaled to the shipped set's steps (``steps_matched_epochs``).
        ae_checkpoint: the autoencoder the latent stages decode through (default: the shipped ``ae.pt``, or the
            folder's own with ``latent_dim`` or ``varied``).

    Returns:
        {run: its history} (also in each run's history.json), with "seconds" per run.
    """
    settings = reproduction_settings(schedule="converged")
    if baseline_epochs is not None and set(runs) != {"baseline"}:
        raise ValueError(f"runs: --baseline-epochs trains only the baseline, got {list(runs)}")
    data_root = Path(data_root)
    preset = "varied" if varied else settings.preset
    if not (data_root.is_dir() and any(data_root.iterdir())):
        make_dataset(data_root, preset=preset, workers=workers, progress=progress)
    if varied:
        check_varied_dataset(data_root)
    model_config = settings.model_config if latent_dim is None else with_latent_dim(settings.model_config, latent_dim)
    splits = load_splits(data_root, model_config)  # the images and clouds do not depend on k
    folder = seed_runs_dir(out_dir, seed, baseline_epochs, latent_dim, varied)
    if latent_dim is not None or varied:
        runs = ("ae", *[run for run in runs if run != "ae"])
        ae = folder / "ae" / "best.pt"
    else:
        ae = PRETRAINED / "ae.pt"
    ae = Path(ae_checkpoint) if ae_checkpoint is not None else ae
    histories = {}
    for run in runs:
        config = settings.run_train_config(run, seed)
        if baseline_epochs is not None:
            config = config.replace(epochs=baseline_epochs)
        if varied:
            config = config.replace(epochs=steps_matched_epochs(config.epochs, preset))
        started = time.perf_counter()
        histories[run] = train_stage(
            run_stage(run),
            data_root,
            folder,
            model_config,
            config,
            device=device,
            progress=progress,
            ae_checkpoint=ae if STAGE_TABLE[run_stage(run)].needs_autoencoder else None,
            resume=True,
            datasets=splits,
        )
        histories[run]["wall_seconds"] = time.perf_counter() - started
    return histories


# ---------------------------------------------------------------- scoring on every view of the held-out set

STUDY = "study.json"
RUN_NAMES = {stage: name for name, stage in TABLE1_STAGES.items()}  # "lm-l1" -> "LM-L1"
# The study's own runs (other seeds, the longer baseline, k = 512) are scored on every third view of each held-out
# shape (8 of 24, 560 images: the time of the exact EMD), the shipped models and the retrieval on all 24 (1680).
RUN_VIEWS = tuple(range(0, 24, 3))


def score(pred: torch.Tensor, gt: torch.Tensor, workers: int = 2) -> dict:
    """Table 1's protocol for each (prediction, ground truth) pair: {"chamfer": [P], "emd": [P]} x100, rounded to
    1e-4 (the numbers a study file keeps)."""
    scores = evaluate(pred, gt, workers=workers)
    return {metric: np.round(scores[metric], 4).tolist() for metric in TABLE_METRICS}


def nearest_shapes(queries: torch.Tensor, pool: torch.Tensor) -> tuple:
    """For each query cloud, the pool's nearest one by the tables' Chamfer (no ICP).

    Args:
        queries: (M, N, 3). pool: (T, N, 3).

    Returns:
        (index (M,) long, chamfer (M,) x100).
    """
    distances = torch.stack([table_chamfer(query.expand_as(pool), pool) for query in queries])  # (M, T)
    best = distances.min(dim=1)
    return best.indices, best.values


def category_medoids(pool: torch.Tensor, categories: list) -> dict:
    """{category: the index (into pool) of its medoid: the shape with the lowest mean Chamfer to the others}."""
    medoids = {}
    for name in sorted(set(categories)):
        members = [i for i, c in enumerate(categories) if c == name]
        shapes = pool[members]
        distances = torch.stack([table_chamfer(shape.expand_as(shapes), shapes) for shape in shapes])
        medoids[name] = members[int(distances.mean(dim=1).argmin())]
    return medoids


def heldout_items(heldout) -> dict:
    """What a study file records of the held-out set it scored: {"items": {"model", "category", "azimuth_deg"} per
    image, "shapes": {"category"} per shape}; a re-run reuses a file's rows only when these are the same."""
    return {
        "items": {
            "model": heldout.item_model.tolist(),
            "category": [heldout.categories[m] for m in heldout.item_model.tolist()],
            "azimuth_deg": np.round(np.degrees(heldout.azimuth.numpy()), 3).tolist(),
        },
        "shapes": {"category": list(heldout.categories)},
    }


def trained_runs(out_dir) -> dict:
    """{"<folder> <row>": best.pt} of every finished run in ``OUT/*/runs/`` (e.g. "seed1 LM-L1")."""
    runs = {}
    for path in sorted(Path(out_dir).glob("*/runs/*/best.pt")):
        if (path.parent / "history.json").is_file():
            runs[f"{path.parents[2].name} {RUN_NAMES[path.parent.name]}"] = path
    return runs


def evaluate_study(
    data_root, heldout_root, out_dir, workers: int = 2, ceiling_steps: int = CEILING_STEPS, shipped_only: bool = False
) -> dict:
    """Score every row on every held-out view and write ``OUT/study.json``; the study dict.

    shipped_only: only the five shipped Table 1 models (``studies every-view``: their paired comparisons), not the
    study folder's runs and not the lookups (the ceiling, the training shapes as answers); ``data_root`` unused.

    Returns:
        {"items": {"model", "category", "azimuth_deg"} per image (P = 1680), "shapes": {"category"} per shape
        (70), "image_rows": {row: {"chamfer", "emd", "items": the images it scored (all, or ``RUN_VIEWS``)}},
        "shape_rows": {row: {"chamfer": [70], "emd": [70]}}
        (rows that do not depend on the view: the autoencoders, the ceiling, the oracle, the medoids),
        "latent": {"ceiling": ||z* - z_P|| as ``latent_errors``, "LM-L1", "LM-Chamfer", ...: Table 2's errors on
        every view}, "nearest_training_chamfer": [70] (no ICP), "meta": {"seconds", "ceiling_steps"}}.
    """
    started = time.perf_counter()
    heldout = pretrained.heldout_split(heldout_root)
    items = list(range(len(heldout)))
    run_items = [i for i, (_, view) in enumerate(heldout.items) if view in RUN_VIEWS]
    first_views = [int((heldout.item_model == m).nonzero()[0]) for m in range(len(heldout.models))]
    shapes = heldout.points  # (70, 1024, 3): the held-out ground truth, one per shape
    gt = shapes[heldout.item_model]  # (1680, 1024, 3)
    study = {
        **heldout_items(heldout),
        "image_rows": {},
        "shape_rows": {},
        "latent": {},
        "meta": {"ceiling_steps": ceiling_steps, "seconds": {}},
    }
    earlier = Path(out_dir) / STUDY
    if earlier.is_file():  # a re-run scores only the rows it does not have yet (a run finished since, say)
        done = json.loads(earlier.read_text(encoding="utf-8"))
        if done["items"] == study["items"] and done["meta"]["ceiling_steps"] == ceiling_steps:
            study = done

    def image_row(name, model, subset):
        out = predict_split(model, heldout, subset)
        study["image_rows"][name] = {**score(out.pred, gt[subset], workers), "items": subset}
        if out.z_image is not None and out.z_points is not None:
            study["latent"][name] = latent_errors(out.z_image, out.z_points)
        return out

    def shape_row(name, pred):
        study["shape_rows"][name] = score(pred, shapes, workers)

    def timed(label, work):
        begin = time.perf_counter()
        result = work()
        study["meta"]["seconds"][label] = time.perf_counter() - begin
        write_text_atomic(Path(out_dir) / STUDY, json.dumps(study) + "\n")  # an interrupted study keeps its rows
        return result

    def needed(name):
        return name not in study["image_rows"] and name not in study["shape_rows"]

    # The shipped models (seed 0), then every run of the study folder.
    rows = {f"shipped {name}": stage for name, stage in TABLE1_STAGES.items()}
    if not shipped_only:
        rows.update(trained_runs(out_dir))
    for name, source in rows.items():
        if not needed(name):
            continue
        model = load_model(source) if isinstance(source, Path) else pretrained.load(source)
        if model.stage == "ae":
            timed(name, lambda: shape_row(name, predict_split(model, heldout, first_views).pred))
        else:
            timed(name, lambda: image_row(name, model, items if name.startswith("shipped") else run_items))

    lookups = ("ceiling D_P(z*)", "nearest training shape (oracle)", "category medoid", "retrieval by LM-L1's z_I")
    if not shipped_only and any(needed(name) for name in lookups):
        # The decoder's ceiling, through the shipped D_P.
        ae = pretrained.load("ae")
        with torch.no_grad():
            z_points = ae.point_encoder(shapes)
        z_star = timed("ceiling (optimise z)", lambda: decoder_ceiling(ae.decoder, shapes, z_points, ceiling_steps))
        with torch.no_grad():
            timed("ceiling", lambda: shape_row(lookups[0], ae.decoder(z_star)))
        study["latent"]["ceiling"] = latent_errors(z_star, z_points)

        # Reconstruct or recognise: training shapes as answers.
        train = load_splits(data_root, ae.config)["train"]
        index, nearest = timed("nearest training shapes", lambda: nearest_shapes(shapes, train.points))
        study["nearest_training_chamfer"] = np.round(nearest.numpy(), 4).tolist()
        timed("oracle", lambda: shape_row(lookups[1], train.points[index]))
        medoids = category_medoids(train.points, train.categories)
        timed(
            "medoids",
            lambda: shape_row(lookups[2], torch.stack([train.points[medoids[c]] for c in heldout.categories])),
        )
        with torch.no_grad():
            z_train = ae.point_encoder(train.points)
        z_image = predict_split(pretrained.load("lm-l1"), heldout, items).z_image
        retrieved = torch.cdist(z_image, z_train).argmin(dim=1)
        timed(
            "retrieval",
            lambda: study["image_rows"].update(
                {lookups[3]: {**score(train.points[retrieved], gt, workers), "items": items}}
            ),
        )
    study["meta"]["seconds"]["total"] = time.perf_counter() - started
    write_text_atomic(Path(out_dir) / STUDY, json.dumps(study) + "\n")
    return study


# ---------------------------------------------------------------- the other regimes: k = 512, varied shapes

REGIMES = "regimes.json"
# The regimes the course compares, as (label, the study folder of the chain, the training set it learned from);
# "shipped" is the shipped models' chain (k = 128, the small set).
REGIME_CHAINS = (
    ("k = 128, small set (shipped)", "shipped", "small"),
    ("k = 512, small set", "latent512-seed0", "small"),
    ("k = 128, varied set", "varied-seed0", "varied"),
)


def regime_seed(folder: str) -> tuple | None:
    """(the ``REGIME_CHAINS`` folder, the seed) of a study folder that is a regime chain of any seed
    ("varied-seed1" -> ("varied-seed0", "1")), else None (the shipped chain is not one)."""
    prefix, _, seed = folder.rpartition("-seed")
    chains = {chain for _, chain, _ in REGIME_CHAINS}
    return (f"{prefix}-seed0", seed) if seed.isdigit() and f"{prefix}-seed0" in chains else None


def evaluate_regimes(training_sets: dict, heldout_root, out_dir, workers: int = 2) -> dict:
    """Score the chains trained in another regime beside the shipped ones and write ``OUT/regimes.json``.

    The chains are ``REGIME_CHAINS``' folders of OUT (``--latent-dim 512``, ``--varied``; any ``--seed``, in
    folders ``<chain>-seed<s>``) that have finished; each
    one's autoencoder on the 70 held-out shapes, its LM-Chamfer and LM-L1 on every third view (``RUN_VIEWS``, 560
    images), and the shipped models' on the same images, so that every comparison is paired. For each training set
    the shape nearest to each held-out shape (by the tables' Chamfer) is scored too: how near a twin the set has.

    Args:
        training_sets: {"small": the shipped models' dataset, "varied": the varied preset's} (those available).
        heldout_root: the held-out set (``course.ensure_heldout``). out_dir: the study folder.

    Returns:
        The dict written, as ``evaluate_study``'s ("image_rows", "shape_rows", "items", "shapes", "meta") with
        "nearest_training_chamfer": {set: [70]}, "training_sets": {set: its ``pretrained.dataset_record``} and
        "latent_rows": {image row: ``null_space_errors`` of its z_I against its autoencoder's z_P}. A re-run scores
        only the rows it does not have yet.
    """
    started = time.perf_counter()
    heldout = pretrained.heldout_split(heldout_root)
    run_items = [i for i, (_, view) in enumerate(heldout.items) if view in RUN_VIEWS]
    first_views = [int((heldout.item_model == m).nonzero()[0]) for m in range(len(heldout.models))]
    shapes = heldout.points
    gt = shapes[heldout.item_model]
    path = Path(out_dir) / REGIMES
    study = {
        **heldout_items(heldout),
        "image_rows": {},
        "shape_rows": {},
        "nearest_training_chamfer": {},
        "meta": {"seconds": {}},
    }
    if path.is_file():
        done = json.loads(path.read_text(encoding="utf-8"))
        if done["items"] == study["items"]:
            study = done

    def save(label, begin):
        study["meta"]["seconds"][label] = time.perf_counter() - begin
        write_text_atomic(path, json.dumps(study) + "\n")  # an interrupted study keeps its rows

    rows = {f"shipped {name}": name for name in ("AE", "LM-Chamfer", "LM-L1")}
    rows.update({name: run for name, run in trained_runs(out_dir).items() if regime_seed(name.split()[0])})
    # Each image stage's row comes with Table 2 on the same images, its L2 error split by D_P's null space (empty at
    # k = 128, 256-d at k = 512): how far it lands from z_P, and how much of that its decoder cannot see. A study
    # scored before the latent rows existed gets them on its next run.
    study.setdefault("latent_rows", {})
    for name, source in rows.items():
        scored = name in study["image_rows"] or name in study["shape_rows"]
        if scored and (name in study["latent_rows"] or name in study["shape_rows"]):
            continue
        begin = time.perf_counter()
        model = load_model(source) if isinstance(source, Path) else pretrained.load(TABLE1_STAGES[source])
        if model.stage == "ae":
            study["shape_rows"][name] = score(predict_split(model, heldout, first_views).pred, shapes, workers)
        else:
            out = predict_split(model, heldout, run_items)
            if not scored:
                study["image_rows"][name] = {**score(out.pred, gt[run_items], workers), "items": run_items}
            study["latent_rows"][name] = null_space_errors(out.z_image, out.z_points, model.decoder.layers[0].weight)
        save(name, begin)
    # What each training set was (its generator's settings): a test ties the shipped file to the current generator.
    study["training_sets"] = {set_name: pretrained.dataset_record(root) for set_name, root in training_sets.items()}
    for set_name, root in training_sets.items():
        name = f"nearest training shape ({set_name} set)"
        if name in study["shape_rows"]:
            continue
        begin = time.perf_counter()
        train = load_splits(root, pretrained.load("ae").config)["train"]
        index, nearest = nearest_shapes(shapes, train.points)
        study["nearest_training_chamfer"][set_name] = np.round(nearest.numpy(), 4).tolist()
        study["shape_rows"][name] = score(train.points[index], shapes, workers)
        save(name, begin)
    study["meta"]["seconds"]["total"] = time.perf_counter() - started
    write_text_atomic(path, json.dumps(study) + "\n")
    return study


def row_means(study: dict) -> dict:
    """{row: {"chamfer", "emd": its mean, "images": how many it scored}} of a study file's shape and image rows."""
    return {
        name: {m: float(np.mean(row[m])) for m in TABLE_METRICS} | {"images": len(row["chamfer"])}
        for kind in ("shape_rows", "image_rows")
        for name, row in study[kind].items()
    }


def summarize_regimes(study: dict) -> dict:
    """What the course ships from ``evaluate_regimes``' dict.

    Returns:
        {"rows": {row: {"chamfer", "emd", "images"}}, "regimes": {label: {"folder", "training_set",
        "LM-L1 vs LM-Chamfer": {metric: ``paired_margin``} (> 0 where LM-L1 is better: the paper's order),
        "over_ae": {"LM-Chamfer", "LM-L1": the stage's mean Chamfer over its own autoencoder's},
        "latent" (when the study has its latent rows): {"LM-Chamfer", "LM-L1": ``null_space_errors`` on the same
        images},
        and, but for the shipped chain, "change": {metric: the per-image margin minus the shipped chain's on the same
        images, its mean and 95 % interval over shapes} (> 0: LM-L1's standing improved), and where the chain was
        trained with two or more seeds, "seeds": {"LM-L1 vs LM-Chamfer": ``seed_rule``, "over_ae": {seed: {stage:
        ratio}}, "change": {seed: {metric: as "change"}}}}} (the entry's other numbers are seed 0's) of the chains
        the study has, "nearest": {set: {"chamfer", "emd"}: the mean distance of a held-out shape to its nearest
        training shape}, "views": the views of each shape scored, "training_sets": {set:
        ``pretrained.dataset_record``}}.
    """
    rows = row_means(study)
    images, shapes = study["image_rows"], study["shape_rows"]

    def per_image_margin(folder, metric):
        better, worse = images[f"{folder} LM-L1"], images[f"{folder} LM-Chamfer"]
        assert better["items"] == worse["items"] == images["shipped LM-L1"]["items"]
        return np.array(worse[metric]) - np.array(better[metric])

    models = [study["items"]["model"][i] for i in images["shipped LM-L1"]["items"]]

    def over_ae(folder):
        return {
            stage: rows[f"{folder} {stage}"]["chamfer"] / rows[f"{folder} AE"]["chamfer"]
            for stage in ("LM-Chamfer", "LM-L1")
        }

    def margin_change(folder, metric):
        change = per_image_margin(folder, metric) - per_image_margin("shipped", metric)
        interval = cluster_bootstrap_interval(change, models)
        return {"margin": float(change.mean()), "interval": interval, "verdict": verdict(change.mean(), interval)}

    regimes = {}
    for label, folder, training_set in REGIME_CHAINS:
        names = [f"{folder} {stage}" for stage in ("AE", "LM-Chamfer", "LM-L1")]
        if not (names[0] in shapes and all(name in images for name in names[1:])):
            continue  # not trained (or not scored) yet
        entry = {
            "folder": folder,
            "training_set": training_set,
            "LM-L1 vs LM-Chamfer": {
                m: paired_margin(study, f"{folder} LM-L1", f"{folder} LM-Chamfer", m) for m in TABLE_METRICS
            },
            "over_ae": over_ae(folder),
        }
        latents = study.get("latent_rows", {})
        if all(name in latents for name in names[1:]):
            entry["latent"] = {stage: latents[f"{folder} {stage}"] for stage in ("LM-Chamfer", "LM-L1")}
        if folder != "shipped":
            entry["change"] = {m: margin_change(folder, m) for m in TABLE_METRICS}
        # The chain's other seeds (``--seed``), beside its seed 0: the verdict over seeds, all of them counted.
        seeds = {}
        for seed_folder in {name.split()[0] for name in shapes}:
            chain = regime_seed(seed_folder)
            if chain and chain[0] == folder and all(f"{seed_folder} {s}" in images for s in ("LM-Chamfer", "LM-L1")):
                seeds[chain[1]] = seed_folder
        seeds = dict(sorted(seeds.items(), key=lambda item: int(item[0])))
        if len(seeds) >= 2:
            entry["seeds"] = {
                "LM-L1 vs LM-Chamfer": seed_rule(
                    study, {s: (f"{f} LM-L1", f"{f} LM-Chamfer") for s, f in seeds.items()}
                ),
                "over_ae": {s: over_ae(f) for s, f in seeds.items()},
                "change": {s: {m: margin_change(f, m) for m in TABLE_METRICS} for s, f in seeds.items()},
            }
        regimes[label] = entry
    nearest = {
        set_name: {m: rows[f"nearest training shape ({set_name} set)"][m] for m in TABLE_METRICS}
        for set_name in study["nearest_training_chamfer"]
    }
    return {
        "rows": rows,
        "regimes": regimes,
        "nearest": nearest,
        "views": list(RUN_VIEWS),
        "training_sets": study.get("training_sets", {}),
    }


def ship_regimes(out_dir, data_root, target=PRETRAINED) -> dict:
    """Write ``lmnet_lib/pretrained/regime_study.json`` (``python -m lmnet_lib.pretrained regime-study``):
    ``summarize_regimes`` of ``OUT/regimes.json`` with the data record and code version."""
    return pretrained.ship_summary(
        Path(out_dir) / REGIMES,
        summarize_regimes,
        data_root,
        target,
        pretrained.REGIME_STUDY,
        "python -m lmnet_lib.studies regimes",
    )


# ---------------------------------------------------------------- what the study says

BIN_DEGREES = 30
# (better, worse): each comparison's margin is worse - better, per image, > 0 where ``better`` is lower.
# Every Table 1 ordering the course teaches (``evaluation.TABLE1_ORDERINGS``), the first two also per azimuth bin and
# per category.
COMPARISONS = (
    ("LM-L1", "LM-Chamfer"),
    ("LM-L2", "LM-Chamfer"),
    ("LM-L1", "LM-L2"),
    ("LM-L1", "Baseline"),
    ("LM-L2", "Baseline"),
    ("AE", "LM-L1"),
)
SEED_COMPARISONS = (("LM-L1", "LM-Chamfer"), ("LM-L1", "Baseline"))
# The other questions, as (label, better row, worse row) of the study; each is judged on the images both scored.
STUDY_QUESTIONS = (
    ("LM-L1 vs LM-Chamfer at k = 512", "latent512-seed0 LM-L1", "latent512-seed0 LM-Chamfer"),
    ("the baseline at 24 epochs vs at 12", "baseline24-seed0 Baseline", "shipped Baseline"),
    ("LM-L1 vs the baseline at 24 epochs", "shipped LM-L1", "baseline24-seed0 Baseline"),
    ("LM-L1 vs retrieval by its own z_I", "shipped LM-L1", "retrieval by LM-L1's z_I"),
    ("LM-Chamfer vs retrieval by LM-L1's z_I", "shipped LM-Chamfer", "retrieval by LM-L1's z_I"),
)


def image_scores(study: dict, name: str) -> dict:
    """A row's scores per image ({"chamfer", "emd", "items"}): an image row as it is; a shape row (an autoencoder,
    which sees no image) repeated for every view of its shape, so that it pairs with the image rows."""
    if name in study["image_rows"]:
        return study["image_rows"][name]
    shape = study["shape_rows"][name]
    models = study["items"]["model"]
    return {metric: [shape[metric][m] for m in models] for metric in TABLE_METRICS} | {
        "items": list(range(len(models)))
    }


def paired_margin(study: dict, better: str, worse: str, metric: str, subset=None, seed: int = 0) -> dict:
    """worse - better per image on the images both rows scored (``subset``: those of them to keep), its mean and
    95 % bootstrap interval over held-out shapes (the views of one shape are not independent draws)."""
    rows = {name: image_scores(study, name) for name in (better, worse)}
    shared = sorted(set(rows[better]["items"]) & set(rows[worse]["items"]))
    if subset is not None:
        shared = [i for i in shared if i in subset]
    at = {name: {item: k for k, item in enumerate(rows[name]["items"])} for name in (better, worse)}
    margin = np.array([rows[worse][metric][at[worse][i]] - rows[better][metric][at[better][i]] for i in shared])
    models = [study["items"]["model"][i] for i in shared]
    interval = cluster_bootstrap_interval(margin, models, seed=seed)
    return {"margin": float(margin.mean()), "interval": interval, "verdict": verdict(margin.mean(), interval)}


def azimuth_bin_items(study: dict) -> dict:
    """{bin centre in degrees: [image indices]}, bins of ``BIN_DEGREES`` centred on 0, 30, ..."""
    bins = {}
    for i, azimuth in enumerate(study["items"]["azimuth_deg"]):
        centre = int(round(azimuth / BIN_DEGREES)) % (360 // BIN_DEGREES) * BIN_DEGREES
        bins.setdefault(centre, set()).add(i)
    return dict(sorted(bins.items()))


def seed_rule(study: dict, pairs: dict) -> dict:
    """The verdict over seeds of one comparison, from the per-seed paired differences (notebook 04, section 8).

    Args:
        pairs: {seed label: (better row, worse row)} of the study's image rows; a "shipped" entry is shown beside
            the others but not counted (a retrained seed 0 shares its initialisation and batches).

    Returns:
        {metric: {"per_seed": {label: ``paired_margin``}, "images", "seeds" (how many counted), and with two or
        more: "mean", "t_interval" (95 %, n - 1 degrees of freedom), "verdict" (every counted seed's verdict where
        they agree, else "within the noise"); with one: "verdict" "one seed: no verdict over seeds"}}, each seed
        scored on the images every row has.
    """
    rows = study["image_rows"]
    common = set.intersection(*(set(rows[name]["items"]) for names in pairs.values() for name in names))
    entry = {}
    for metric in TABLE_METRICS:
        per_seed = {label: paired_margin(study, *names, metric, subset=common) for label, names in pairs.items()}
        counted = [value for label, value in per_seed.items() if label != "shipped"]
        verdicts = {value["verdict"] for value in counted}
        row = {"per_seed": per_seed, "images": len(common), "seeds": len(counted)}
        if len(counted) >= 2:
            row["mean"], row["t_interval"] = t_interval([value["margin"] for value in counted])
            row["verdict"] = verdicts.pop() if len(verdicts) == 1 else "within the noise"
        else:
            row["verdict"] = "one seed: no verdict over seeds"
        entry[metric] = row
    return entry


def summarize_study(study: dict) -> dict:
    """The numbers the course ships and teaches from a study (``evaluate_study``'s dict).

    Returns:
        {"table1": {row: {"chamfer", "emd", "images"}} (means over the row's images or shapes),
        "comparisons": {"<better> vs <worse>": {metric: ``paired_margin``}} of the shipped models on every view,
        "by_azimuth" / "by_category": the same per 30-degree bin / category,
        "seeds": {"<better> vs <worse>": {metric: {"per_seed": {seed: ``paired_margin``}, "mean", "t_interval",
        "verdict"}}} over the converged seeds the study has, "questions": {``STUDY_QUESTIONS`` label: {metric:
        ``paired_margin``}} of those whose rows the study has, "ceiling": the AE row against D_P(z*) and z*'s distance
        from z_P, "nearest_training_chamfer": its mean against the AE's, "latent": Table 2 on every view}.
    """
    table1 = row_means(study)
    shipped = {name: f"shipped {name}" for name in TABLE1_STAGES}

    def renamed(better, worse, **kwargs):
        return {m: paired_margin(study, shipped[better], shipped[worse], m, **kwargs) for m in TABLE_METRICS}

    comparisons = {f"{b} vs {w}": renamed(b, w) for b, w in COMPARISONS}
    bins = azimuth_bin_items(study)
    by_azimuth = {
        f"{b} vs {w}": {str(centre): renamed(b, w, subset=items) for centre, items in bins.items()}
        for b, w in COMPARISONS[:2]
    }
    categories = sorted(set(study["items"]["category"]))
    by_category = {
        f"{b} vs {w}": {
            c: renamed(b, w, subset={i for i, name in enumerate(study["items"]["category"]) if name == c})
            for c in categories
        }
        for b, w in COMPARISONS[:2]
    }

    # Converged seeds: the study's seed<s> folders, trained on one machine with one arithmetic path (their images:
    # every third view). The shipped models (seed 0, trained elsewhere) are shown beside them, not counted: a
    # retrained seed 0 shares their initialisation and batches. A verdict holds only where every seed's interval
    # excludes zero on the same side.
    folders = sorted({name.split()[0] for name in study["image_rows"]})
    seeds = {folder[len("seed") :]: folder for folder in folders if folder.startswith("seed")}
    seeds["shipped"] = "shipped"
    rows, seed_table = study["image_rows"], {}
    for better, worse in SEED_COMPARISONS:
        pairs = {label: (f"{folder} {better}", f"{folder} {worse}") for label, folder in seeds.items()}
        pairs = {label: names for label, names in pairs.items() if all(name in rows for name in names)}
        if set(pairs) <= {"shipped"}:
            continue  # no converged seed of the study has both rows yet
        seed_table[f"{better} vs {worse}"] = seed_rule(study, pairs)

    questions = {
        label: {m: paired_margin(study, better, worse, m) for m in TABLE_METRICS}
        for label, better, worse in STUDY_QUESTIONS
        if better in rows and worse in rows
    }
    shapes = study["shape_rows"]
    ceiling = {
        m: {
            "ae": float(np.mean(shapes["shipped AE"][m])),
            "ceiling": float(np.mean(shapes["ceiling D_P(z*)"][m])),
            "interval": cluster_bootstrap_interval(
                np.array(shapes["shipped AE"][m]) - np.array(shapes["ceiling D_P(z*)"][m]),
                list(range(len(shapes["shipped AE"][m]))),
            ),
        }
        for m in TABLE_METRICS
    }
    return {
        "table1": table1,
        "comparisons": comparisons,
        "by_azimuth": by_azimuth,
        "by_category": by_category,
        "seeds": seed_table,
        "questions": questions,
        "ceiling": ceiling,
        "latent": study["latent"],
        "nearest_training_chamfer": float(np.mean(study["nearest_training_chamfer"])),
        "views": {"shipped": 24, "runs": list(RUN_VIEWS)},
        "ceiling_steps": study["meta"]["ceiling_steps"],
        "seconds": study["meta"]["seconds"],
    }


def ship_study(out_dir, data_root, target=PRETRAINED) -> dict:
    """Write ``lmnet_lib/pretrained/converged_study.json`` (``python -m lmnet_lib.pretrained converged-study``):
    ``summarize_study`` of ``OUT/study.json`` with the data record and code version, as
    ``pretrained.write_latent_study`` does; read back by ``pretrained.read_converged_study``."""
    return pretrained.ship_summary(
        Path(out_dir) / STUDY,
        summarize_study,
        data_root,
        target,
        pretrained.CONVERGED_STUDY,
        "python -m lmnet_lib.studies evaluate",
    )


COMPARISON_TOLERANCE = 0.01  # x100: how far a re-scored comparison may move from the shipped one (another CPU)


def ship_comparisons(out_dir, target=PRETRAINED) -> dict:
    """Add every ordering of ``COMPARISONS`` to the shipped ``converged_study.json`` from a finished
    ``studies every-view`` (the five shipped models on every held-out view, ``OUT/study.json``).

    The comparisons the file already holds must come out the same (each margin within ``COMPARISON_TOLERANCE``,
    the same verdict): the shipped models are deterministic, so a difference means another held-out set or other
    models, and nothing is written. Returns the updated summary.

    Raises:
        ValueError: OUT/study.json is missing, or a comparison the file holds moved (named, with both margins).
    """
    study_path, shipped_path = Path(out_dir) / STUDY, Path(target) / pretrained.CONVERGED_STUDY
    if not study_path.is_file():
        raise ValueError(f"--results: {study_path} not found; run python -m lmnet_lib.studies every-view first")
    study = json.loads(study_path.read_text(encoding="utf-8"))
    shipped = json.loads(shipped_path.read_text(encoding="utf-8"))
    comparisons = {
        f"{b} vs {w}": {m: paired_margin(study, f"shipped {b}", f"shipped {w}", m) for m in TABLE_METRICS}
        for b, w in COMPARISONS
    }
    moved = 0.0
    for key, entry in shipped["comparisons"].items():
        for metric, old in entry.items():
            new = comparisons[key][metric]
            moved = max(moved, abs(new["margin"] - old["margin"]))
            if abs(new["margin"] - old["margin"]) > COMPARISON_TOLERANCE or new["verdict"] != old["verdict"]:
                raise ValueError(
                    f"{study_path}: {key} ({metric}) re-scored to {new['margin']:.4f} ({new['verdict']}), the "
                    f"shipped file says {old['margin']:.4f} ({old['verdict']}); expected the same shipped models and "
                    "held-out set"
                )
    shipped["comparisons"] = comparisons
    shipped["comparisons_source"] = {
        "command": "python -m lmnet_lib.studies every-view",
        "code_version": pretrained.code_version(),
        "largest_change_of_a_shipped_margin": moved,
    }
    write_text_atomic(shipped_path, json.dumps(shipped, indent=1) + "\n")
    return shipped


def main(argv=None) -> int:
    parser = ArgumentParser(prog="python -m lmnet_lib.studies", description=__doc__.split("\n\n")[0])
    sub = parser.add_subparsers(dest="command", required=True)
    train = sub.add_parser("train", help="train the converged image stages with another seed")
    train.add_argument("--data", required=True, help="the shipped models' dataset (small preset, seed 0)")
    train.add_argument("--out", required=True, help="the study folder (OUT/seed<s>/runs/)")
    train.add_argument("--seed", type=non_negative_int, default=1)
    train.add_argument("--runs", nargs="+", choices=SEED_RUNS, default=list(SEED_RUNS))
    train.add_argument("--baseline-epochs", type=positive_int, default=None)
    train.add_argument("--latent-dim", type=positive_int, default=None, help="train the chain at this latent size")
    train.add_argument("--varied", action="store_true", help="train the chain on the varied preset's shapes (DATA)")
    train.add_argument("--device", default="auto")
    train.add_argument("--no-progress", action="store_true")
    scoring = sub.add_parser("evaluate", help="score every run, the shipped models and the lookups on every view")
    scoring.add_argument("--data", required=True, help="the shipped models' dataset (its training shapes)")
    scoring.add_argument("--out", required=True, help="the study folder: its runs are scored, study.json written")
    scoring.add_argument("--heldout", default=None, help="the held-out set (default: made in the course cache)")
    scoring.add_argument("--workers", type=positive_int, default=2)
    every_view = sub.add_parser(
        "every-view", help="score the five shipped models on every held-out view; add their comparisons to the package"
    )
    every_view.add_argument("--out", required=True, help="a folder for study.json")
    every_view.add_argument("--heldout", default=None, help="the held-out set (default: made in the course cache)")
    every_view.add_argument("--workers", type=positive_int, default=2)
    regimes = sub.add_parser("regimes", help="score the k = 512 and varied-shape chains beside the shipped ones")
    regimes.add_argument("--data", required=True, help="the shipped models' dataset (its training shapes)")
    regimes.add_argument("--varied-data", default=None, help="the varied preset's dataset, if its chain was trained")
    regimes.add_argument("--out", required=True, help="the study folder: its chains are scored, regimes.json written")
    regimes.add_argument("--heldout", default=None, help="the held-out set (default: made in the course cache)")
    regimes.add_argument("--workers", type=positive_int, default=2)
    args = parser.parse_args(argv)
    if args.command == "evaluate":
        return evaluate_command(args)
    if args.command == "regimes":
        return regimes_command(args)
    if args.command == "every-view":
        return every_view_command(args)
    try:
        check_output_folder(args.out, "--out")
        histories = train_converged_seed(
            args.data,
            args.out,
            args.seed,
            runs=args.runs,
            baseline_epochs=args.baseline_epochs,
            latent_dim=args.latent_dim,
            varied=args.varied,
            device=args.device,
            progress=not args.no_progress,
        )
    except (ValueError, OSError, FloatingPointError) as error:
        return report(error)
    for run, history in histories.items():
        print(f"{run}: {history['steps']} steps, best val Chamfer {history['best_val_chamfer']:.3f}")
    return EXIT_OK


def evaluate_command(args) -> int:
    """``evaluate``: the held-out set (made in the course cache unless --heldout), every row, study.json."""
    from lmnet_lib.course import course_settings, ensure_heldout

    try:
        heldout = Path(args.heldout) if args.heldout else ensure_heldout(course_settings("quick"))
        study = evaluate_study(args.data, heldout, args.out, workers=args.workers)
    except (ValueError, OSError) as error:
        return report(error)
    for name, row in {**study["shape_rows"], **study["image_rows"]}.items():
        print(f"{name:40s} Chamfer {np.mean(row['chamfer']):6.2f}  EMD {np.mean(row['emd']):6.2f}")
    return EXIT_OK


def every_view_command(args) -> int:
    """``every-view``: the held-out set, the five shipped models on every view, their comparisons shipped."""
    from lmnet_lib.course import course_settings, ensure_heldout

    try:
        check_output_folder(args.out, "--out")
        heldout = Path(args.heldout) if args.heldout else ensure_heldout(course_settings("quick"))
        evaluate_study(None, heldout, args.out, workers=args.workers, shipped_only=True)
        summary = ship_comparisons(args.out)
    except (ValueError, OSError) as error:
        return report(error)
    for key, entry in summary["comparisons"].items():
        cells = ", ".join(f"{m} {entry[m]['margin']:+.3f} ({entry[m]['verdict']})" for m in TABLE_METRICS)
        print(f"{key:24s} {cells}")
    return EXIT_OK


def regimes_command(args) -> int:
    """``regimes``: the held-out set, every regime's chain, regimes.json."""
    from lmnet_lib.course import course_settings, ensure_heldout

    training_sets = {"small": Path(args.data)}
    if args.varied_data:
        training_sets["varied"] = Path(args.varied_data)
    try:
        for option, root in (("--data", args.data), ("--varied-data", args.varied_data)):
            if root and not (Path(root) / "manifest.json").is_file():
                raise ValueError(f"{option}: {root} has no manifest.json; expected a synthetic dataset folder")
        if args.varied_data:
            check_varied_dataset(args.varied_data)
        heldout = Path(args.heldout) if args.heldout else ensure_heldout(course_settings("quick"))
        study = evaluate_regimes(training_sets, heldout, args.out, workers=args.workers)
    except (ValueError, OSError) as error:
        return report(error)
    for label, entry in summarize_regimes(study)["regimes"].items():
        margin = entry["LM-L1 vs LM-Chamfer"]["chamfer"]
        print(f"{label:30s} LM-Chamfer - LM-L1 (Chamfer) {margin['margin']:+.3f} {margin['verdict']}")
    return EXIT_OK


if __name__ == "__main__":
    sys.exit(main())
