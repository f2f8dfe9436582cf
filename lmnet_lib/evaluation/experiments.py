"""The whole experiments: which items are scored, and Tables 1 and 2 and the diversity study on them.

- ``view_subset``, ``per_category_subset``, ``table1_indices``: the items.
- ``load_splits``, ``table_ground_truth``: the splits in memory, and the
  1024-point ground truth the tables compare with.
- ``evaluate_table1`` / ``evaluate_diversity``: the experiments, for a run's
  checkpoints or the shipped models alike (``variant_scores``: one variant's
  per-image scores).

Read beside notebooks/04 (Table 1's items and ``evaluate_table1``) and 06
(``evaluate_diversity``).
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import torch

from lmnet_lib.config import ModelConfig, ReproductionSettings
from lmnet_lib.data import BACKGROUND, InMemoryShapeNet, ShapeNetDataset, load_points
from lmnet_lib.evaluation.scoring import (
    TABLE1_STAGES,
    SplitPrediction,
    azimuth_bins,
    back_front_masks,
    back_front_ratio,
    hidden_attribute_coverage,
    latent_errors,
    mean_pairwise_chamfer,
    predict_split,
    table1_row,
)
from lmnet_lib.evaluation.statistics import cluster_bootstrap_interval
from lmnet_lib.losses import target_sigma
from lmnet_lib.metrics import EVAL_POINTS, TABLE_METRICS, evaluate
from lmnet_lib.paper import PAPER_VARIANTS, RELEASED
from lmnet_lib.train import STAGE_TABLE
from lmnet_lib.utils.validation import check_positive_int


def view_subset(dataset, views, max_models):
    """Item indices of the first ``max_models`` models, only ``views``.

    Args:
        dataset: a dataset with ``items``, (model, view) pairs.
        views: the view indices to keep (None: all).
        max_models: the most models (None: all).

    Returns:
        A list of item indices, in the dataset's order.
    """
    keep = []
    models_seen = {}
    for index, (model, view) in enumerate(dataset.items):
        if views is not None and view not in views:
            continue
        if max_models is not None and model not in models_seen and len(models_seen) >= max_models:
            continue
        models_seen.setdefault(model, True)
        keep.append(index)
    return keep


def per_category_subset(dataset, views, max_models):
    """Like ``view_subset`` but ``max_models`` per category.

    Args:
        dataset: a dataset with ``items`` and ``models``.
        views: the view indices to keep, None for all, or "rotate": one view per model, view (7 * model) %
            n_views, so the evaluated images still cover all azimuths.
        max_models: the most models per category (None: all).

    Returns:
        A list of item indices, in the dataset's order.
    """
    keep, per_category = [], {}
    for index, (model, view) in enumerate(dataset.items):
        if views == "rotate":
            n_views = len(dataset.models[model]["views"])
            if view != dataset.models[model]["views"][(7 * model) % n_views]:
                continue
        elif views is not None and view not in views:
            continue
        if max_models is None:
            keep.append(index)
            continue
        category = dataset.models[model]["category"]
        chosen = per_category.setdefault(category, [])
        if model not in chosen:
            if len(chosen) >= max_models:
                continue
            chosen.append(model)
        keep.append(index)
    return keep


def load_splits(data_root: Path, model_cfg: ModelConfig) -> dict:
    """The whole train and val splits decoded into memory once, for every stage.

    Args:
        data_root: the dataset folder.
        model_cfg: its ``image_size`` and ``n_points``.

    Returns:
        {"train", "val"}: ``InMemoryShapeNet`` datasets.
    """
    return {
        split: InMemoryShapeNet.load(
            ShapeNetDataset(
                data_root, split, image_size=model_cfg.image_size, n_points=model_cfg.n_points, background=BACKGROUND
            )
        )
        for split in ("train", "val")
    }


def table1_indices(val, settings: ReproductionSettings) -> list:
    """The val items of Table 1: one view per model (rotating over the views) or every view, every model.

    Args:
        val: the val split.
        settings: its ``eval_views`` ("rotate" or "all"), ``eval_max_models`` and ``eval_max_items``.

    Returns:
        A list of item indices.
    """
    views = None if settings.eval_views == "all" else settings.eval_views
    indices = per_category_subset(val, views, settings.eval_max_models)
    return indices[: settings.eval_max_items]


def table_ground_truth(dataset, indices, gt: torch.Tensor) -> torch.Tensor:
    """The ground truth the tables score ``dataset[indices]`` against.

    Args:
        dataset: the dataset of the items.
        indices: the item indices.
        gt: the items' training clouds (P, N, 3), as ``predict_split`` returns them.

    Returns:
        (P, 1024, 3) tensor: ``gt`` when N is already 1024 (the course size), else each item's 1024-point file,
        read beside its N-point one.

    The released evaluation compares with the stored 1024-point FPS cloud of each model
    (``pointcloud_1024.npy``), whatever size the network was trained on (at the paper's 2048 points,
    ``metrics.evaluate`` would otherwise keep a random half of the 2048-point cloud).
    """
    if gt.shape[1] == EVAL_POINTS:
        return gt
    paths = [
        Path(dataset.models[dataset.items[i][0]]["points"]).with_name(f"pointcloud_{EVAL_POINTS}.npy") for i in indices
    ]
    return torch.stack([torch.from_numpy(load_points(path, EVAL_POINTS)) for path in paths])


def evaluate_table1(
    load_stage,
    val,
    settings: ReproductionSettings,
    seed: int = 0,
    workers: int = 2,
    emd_solver: str = "network_simplex",
) -> dict:
    """Table 1, Table 2 and the per-category table of the five Table 1 models.

    Args:
        load_stage: stage name -> trained StageModel (a run's best.pt, or a shipped model).
        val: the val split (``InMemoryShapeNet`` or dataset).
        settings: the ``ReproductionSettings`` (the items: ``table1_indices``).
        seed, workers, emd_solver: as in ``table1_row``.

    Returns:
        {"table1", "table2", "per_category", "indices", "examples", "lm_l1_chairs": (pred, gt) of LM-L1 on the
        chairs}: "table1" {row: ``table1_row`` less its "per_category"}, "table2" {row: ``latent_errors``} for
        the latent-matching rows, "per_category" {row: the rows' "per_category"}, "examples" the first two
        images, ground truths and image stages' predictions.

    Taught in notebooks/04_latent_matching.ipynb, section 7.
    """
    indices = table1_indices(val, settings)
    table1, table2, per_category, examples = {}, {}, {}, {"pred": {}}
    lm_l1_chairs, gt = None, None
    for name, stage in TABLE1_STAGES.items():
        out = predict_split(load_stage(stage), val, indices)
        gt = table_ground_truth(val, indices, out.gt) if gt is None else gt  # the same items for every stage: read once
        out = out._replace(gt=gt)
        table1[name] = table1_row(
            out.pred, out.gt, categories=out.category, seed=seed, workers=workers, emd_solver=emd_solver
        )
        per_category[name] = table1[name].pop("per_category")
        if STAGE_TABLE[stage].matches_latents:
            table2[name] = latent_errors(out.z_image, out.z_points)
        if stage == "lm-l1":
            chairs = [i for i, c in enumerate(out.category) if c == "chair"]
            lm_l1_chairs = (out.pred[chairs], out.gt[chairs])
        if STAGE_TABLE[stage].input == "image":
            examples["pred"][name] = out.pred[:2].numpy()
            examples["images"] = [val[i]["image"] for i in indices[:2]]
            examples["gt"] = out.gt[:2].numpy()
    return {
        "table1": table1,
        "table2": table2,
        "per_category": per_category,
        "indices": indices,
        "examples": examples,
        "lm_l1_chairs": lm_l1_chairs,
    }


def variant_scores(
    out: SplitPrediction, gt: torch.Tensor, seed: int = 0, workers: int = 2, emd_solver: str = "network_simplex"
) -> dict:
    """The tables' per-image scores of a probabilistic encoder's predictions, from one sampled z and from z = mu.

    Args:
        out: ``predict_split``'s result for a plm model (its ``pred_sampled`` and ``pred``).
        gt: (P, 1024, 3) the ground truth (``table_ground_truth``).
        seed, workers, emd_solver: as in ``metrics.evaluate``.

    Returns:
        {"sampled": {"chamfer": [P], "emd": [P]}, "mu": {...}}: x100, by the paper's protocol.
    """
    scores = {}
    for kind, pred in (("sampled", out.pred_sampled), ("mu", out.pred)):
        result = evaluate(
            pred,
            gt,
            n_points=EVAL_POINTS,
            align=True,
            seed=seed,
            emd_method="exact",
            workers=workers,
            emd_solver=emd_solver,
        )
        scores[kind] = {m: result[m].tolist() for m in TABLE_METRICS}
    return scores


def evaluate_diversity(
    load_stage,
    val,
    settings: ReproductionSettings,
    seed: int = 0,
    workers: int = 2,
    alternatives=None,
    variant_stride: int = 1,
    emd_solver: str = "network_simplex",
) -> tuple:
    """The diversity experiment of Variant II ("plm") and Variant I ("plm-lambda0") on the chairs of ``val``.

    Args:
        load_stage: stage name -> trained StageModel.
        val: the val split.
        settings: the ``ReproductionSettings`` (views, models, samples, evaluated items).
        seed: seeds the samples and the table protocol.
        workers: as in ``table1_row``.
        alternatives: the chairs' hidden-attribute alternatives for the coverage (see
            ``hidden_attribute_coverage``); None: no coverage (real data).
        variant_stride: the two variants are scored by the tables' protocol on every ``variant_stride``-th chair
            image (1, the default: every view of every chair, as the released evaluation scores them; a larger
            stride re-measures a few of them, as the notebooks do).
        emd_solver: the exact EMD's solver, as in ``metrics.evaluate`` (the same numbers either way).

    Returns:
        (diversity, data): the dict results.json keeps (sigma and sample spread per azimuth bin, the back /
        front spread ratio, both variants scored on every ``variant_stride``-th image: means in "variants"
        (one sampled z) and "variants_mu" (z = mu), per image in "variant_scores" (``variant_scores``) for the
        images "variant_positions" of the experiment, "variant_difference" {"sampled", "mu": {metric: {"mean",
        "interval"}}} Variant II - Variant I with its 95 % interval over chairs, the hidden-attribute
        coverage) and the per-image arrays
        {"azimuth", "sigma", "spread", "spread_variant1"}, with the samples ("samples", "samples_variant1")
        and the item "indices".

    Taught in notebooks/06_diverse_reconstructions.ipynb, section 3.
    """
    chairs = val.select(["chair"])
    chair_indices = view_subset(chairs, settings.diversity_views, settings.diversity_max_models)
    variant2 = predict_split(load_stage("plm"), chairs, chair_indices, n_samples=settings.samples, seed=seed)
    variant1 = predict_split(load_stage("plm-lambda0"), chairs, chair_indices, n_samples=settings.samples, seed=seed)
    phi_o = RELEASED["phi_o"]
    azimuth = variant2.azimuth.numpy().astype(np.float64)
    spread2, spread1 = mean_pairwise_chamfer(variant2.samples), mean_pairwise_chamfer(variant1.samples)
    back, front = back_front_masks(azimuth, phi_o)
    sigma_bins = azimuth_bins(azimuth, variant2.sigma_mean.numpy())
    # The table protocol on every view of every chair (the released evaluation scores every view):
    # one sampled z each (what the released evaluation scores), and z = mu.
    check_positive_int(variant_stride, "variant_stride")
    positions = list(range(0, len(chair_indices), variant_stride))
    eval_gt = table_ground_truth(chairs, [chair_indices[i] for i in positions], variant2.gt[positions])
    scores = {
        name: variant_scores(
            out._replace(pred=out.pred[positions], pred_sampled=out.pred_sampled[positions]),
            eval_gt,
            seed=seed,
            workers=workers,
            emd_solver=emd_solver,
        )
        for name, out in (("Variant I", variant1), ("Variant II", variant2))
    }
    variants, variants_mu = (
        {
            name: {metric: float(np.mean(per_image[kind][metric])) for metric in TABLE_METRICS}
            | {"items": len(positions)}
            for name, per_image in scores.items()
        }
        for kind in ("sampled", "mu")
    )
    # Variant II - Variant I per image (paired: the same image, ground truth and seed), with a 95 % interval
    # over chairs (the views of one chair are not independent): what the stride leaves of the comparison.
    chair_of = [chairs.items[chair_indices[i]][0] for i in positions]
    difference = {
        kind: {
            metric: {
                "mean": float(np.mean(diff)),
                "interval": list(cluster_bootstrap_interval(diff, chair_of, seed=seed)),
            }
            for metric in TABLE_METRICS
            for diff in [np.subtract(scores["Variant II"][kind][metric], scores["Variant I"][kind][metric])]
        }
        for kind in ("sampled", "mu")
    }
    coverage = (
        None
        if alternatives is None
        else hidden_attribute_coverage(
            alternatives,
            chairs,
            chair_indices,
            {"Variant II": variant2.samples, "Variant I": variant1.samples},
            azimuth,
            phi_o,
        )
    )
    diversity = {
        "phi_o_deg": math.degrees(phi_o),
        "samples": settings.samples,
        "images": len(chair_indices),
        "sigma_by_azimuth": sigma_bins,
        "target_sigma_by_bin": [target_sigma(math.radians(c), phi_o=phi_o) for c in sigma_bins["centre_deg"]],
        "spread_by_azimuth": azimuth_bins(azimuth, spread2),
        "spread_by_azimuth_variant1": azimuth_bins(azimuth, spread1),
        "back_front_spread_ratio": back_front_ratio(spread2, azimuth, phi_o),
        "back_front_spread_ratio_variant1": back_front_ratio(spread1, azimuth, phi_o),
        "back_views": int(back.sum()),
        "front_views": int(front.sum()),
        "variants": variants,
        "variants_mu": variants_mu,
        "variant_stride": variant_stride,
        "variant_difference": difference,
        "variant_positions": positions,
        "variant_scores": scores,
        "paper_variants": PAPER_VARIANTS,
        "coverage": coverage,
    }
    data = {
        "azimuth": azimuth,
        "sigma": variant2.sigma_mean.numpy(),
        "spread": spread2,
        "spread_variant1": spread1,
        "samples": variant2.samples,
        "samples_variant1": variant1.samples,
        "indices": chair_indices,
    }
    return diversity, data
