"""Scoring trained models the paper's way: Tables 1 and 2, diversity, the findings.

- ``predict_split``: a trained model's clouds, latents, sigma and samples
  for dataset items, through ``StageModel.forward`` (``train.predict`` does
  it for a tensor of images or clouds).
- ``table1_row``: one Table 1 entry by the protocol of ``metrics.evaluate``
  (box-normalised, 1024 points, ICP, Chamfer and exact EMD, x100), the mean
  over categories like the paper's mean row.
- ``latent_errors``: one Table 2 column (L1 and L2 between z_I and z_P).
- ``azimuth_bins``, ``back_front_masks``, ``mean_pairwise_chamfer``: sigma
  and the spread of sampled reconstructions as a function of the view
  (Sec. 4.3, Fig. 4).
- ``hidden_attribute_coverage``: do the samples of one image cover the
  shapes its occluded part could be?
- ``evaluate_table1`` / ``evaluate_diversity``: the whole experiments, for a
  run's checkpoints or the shipped models alike.
- ``compute_findings``: the paper's claims, each checked against our numbers.

Taught in notebooks/03 (Tables 1 and 2) and 04 (diversity).
"""

from __future__ import annotations

import itertools
import math
from pathlib import Path
from typing import NamedTuple

import numpy as np
import torch

from lmnet_lib.config import ModelConfig, ReproductionSettings
from lmnet_lib.data import BACKGROUND, InMemoryShapeNet, ShapeNetDataset, load_points
from lmnet_lib.losses import azimuth_difference, target_sigma
from lmnet_lib.metrics import evaluate, f_score, part_recall, table_chamfer
from lmnet_lib.paper import PAPER_VARIANTS, RELEASED
from lmnet_lib.train import STAGE_TABLE, StageModel, collated_batches
from lmnet_lib.utils.validation import check_positive_int

# The rows of Table 1 and the stage that makes each.
EVAL_POINTS = 1024  # the tables' ground truth: the 1024-point FPS file (the released metrics.py)
TABLE1_STAGES = {"AE": "ae", "Baseline": "baseline", "LM-Chamfer": "lm-chamfer", "LM-L2": "lm-l2", "LM-L1": "lm-l1"}
FRONT_BACK_HALF_WIDTH = math.radians(
    30.0
)  # "back": within 30 deg of phi_o, "front": within 30 deg of the opposite view


CONFIDENCE = 0.95  # the bootstrap intervals of the findings' margins and of the coverage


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


class SplitPrediction(NamedTuple):
    """``predict_split``'s result for P dataset items; None where the stage has no such output.

    Attributes:
        pred: (P, N, 3) decoded (z = mu for plm).
        gt: (P, N, 3) the ground truth.
        category: [P] names.
        azimuth: (P,) radians.
        z_image: (P, k) z_I (the image stages).
        z_points: (P, k) z_P (ae's own; the frozen E_P's for the latent stages).
        sigma_mean: (P,) plm's sigma averaged over the k latent dimensions, one number per image.
        pred_sampled: (P, N, 3) plm decoded from one z = mu + eps * sigma (what the released evaluation scores).
        samples: (P, K, N, 3) plm's further K draws.
    """

    pred: torch.Tensor
    gt: torch.Tensor
    category: list
    azimuth: torch.Tensor
    z_image: torch.Tensor | None
    z_points: torch.Tensor | None = None
    sigma_mean: torch.Tensor | None = None
    pred_sampled: torch.Tensor | None = None
    samples: torch.Tensor | None = None


@torch.no_grad()
def predict_split(
    model: StageModel, dataset, indices, n_samples: int = 0, seed: int = 0, batch_size: int = 32
) -> SplitPrediction:
    """Predictions of a trained StageModel for ``dataset[indices]``.

    Args:
        model: a trained ``StageModel`` (put in eval mode).
        dataset: the dataset of the items.
        indices: the item indices.
        n_samples: plm only, the K further draws kept as ``samples``.
        seed: eps comes from a generator seeded with ``seed``: same seed, same samples.
        batch_size: items per forward pass.

    Returns:
        A ``SplitPrediction``.

    Taught in notebooks/04_latent_matching.ipynb, section 5.
    """
    model.eval()
    generator = torch.Generator().manual_seed(seed)
    parts = {name: [] for name in SplitPrediction._fields}
    chunks = [list(indices[start : start + batch_size]) for start in range(0, len(indices), batch_size)]
    for batch in collated_batches(dataset, chunks):
        out = model(batch, sample=False)
        parts["pred"].append(out.points)
        parts["gt"].append(batch["points"])
        parts["category"] += list(batch["category"])
        parts["azimuth"].append(batch["azimuth"])
        if out.z_image is not None:
            parts["z_image"].append(out.z_image)
        if out.z_points is not None:
            parts["z_points"].append(out.z_points)
        if out.sigma is not None:
            parts["sigma_mean"].append(out.sigma.mean(dim=1))
            images = {"image": batch["image"]}
            draws = [model(images, generator=generator).points for _ in range(1 + n_samples)]
            parts["pred_sampled"].append(draws[0])
            if n_samples:
                parts["samples"].append(torch.stack(draws[1:], dim=1))
    joined = {name: (torch.cat(values) if values else None) for name, values in parts.items() if name != "category"}
    return SplitPrediction(category=parts["category"], **joined)


def mean_pairwise_chamfer(samples: torch.Tensor) -> np.ndarray:
    """Spread of K reconstructions per image.

    Args:
        samples: (P, K, N, 3) tensor, K >= 2 clouds per image.

    Returns:
        (P,) float64 array.

    The mean over the K(K-1)/2 pairs of the table's Chamfer (box-normalised, Euclidean, mean per direction)
    x100, without ICP.

    Taught in notebooks/06_diverse_reconstructions.ipynb, section 2.
    """
    pairs = list(itertools.combinations(range(samples.shape[1]), 2))
    values = torch.zeros(samples.shape[0], dtype=torch.float64)
    for a, b in pairs:
        values += table_chamfer(samples[:, a], samples[:, b]).double()
    return (values / len(pairs)).numpy()


def azimuth_bins(azimuth: np.ndarray, values: np.ndarray, n_bins: int = 12) -> dict:
    """Mean of ``values`` per azimuth bin (bins centred on 0, 30, ... deg).

    Args:
        azimuth: (P,) radians (the paper's phi).
        values: (P,).
        n_bins: bins of 360 / n_bins deg, the first centred on 0.

    Returns:
        {"centre_deg": [n_bins], "mean": [n_bins] (None for an empty bin), "count": [n_bins]}.

    Taught in notebooks/06_diverse_reconstructions.ipynb, section 1.
    """
    azimuth, values = np.asarray(azimuth, dtype=np.float64), np.asarray(values, dtype=np.float64)
    width = 2 * math.pi / n_bins
    index = np.floor(((azimuth + width / 2) % (2 * math.pi)) / width).astype(int) % n_bins
    centres = [round(math.degrees(i * width), 1) for i in range(n_bins)]
    means = [float(values[index == i].mean()) if (index == i).any() else None for i in range(n_bins)]
    counts = [int((index == i).sum()) for i in range(n_bins)]
    return {"centre_deg": centres, "mean": means, "count": counts}


FSCORE_TAUS = (0.01, 0.02)  # the F-score thresholds we report (shares of the unit box's side)
OURS = ("f_0.01", "f_0.02", "low_recall_0.02")  # Table 1's extra columns: ours, not the paper's
LOW_ZONE = 0.25  # the lowest quarter of the box height: legs, bases, stands


def low_zone_recall(pred: torch.Tensor, gt: torch.Tensor, tau: float = 0.02) -> np.ndarray:
    """Recall of the ground truth's lowest quarter (legs, bases) at ``tau``.

    Args:
        pred: (P, N, 3) tensor.
        gt: (P, M, 3) tensor.
        tau: the distance threshold (a share of the unit box's side).

    Returns:
        (P,) array; NaN for a cloud with no point there.

    The share of the ground-truth points in the lowest ``LOW_ZONE`` of the box height (ShapeNet is Y-up) with a
    predicted point within tau, clouds box-normalised: a geometric stand-in for "did it get the legs?" that
    needs no part labels, so it works on real data too.
    """
    low, high = gt[..., 1].amin(dim=1, keepdim=True), gt[..., 1].amax(dim=1, keepdim=True)
    in_zone = (gt[..., 1] <= low + LOW_ZONE * (high - low)).numpy()
    return part_recall(pred, gt, in_zone, tau=tau)[True]


def thin_part_scores(pred: torch.Tensor, gt: torch.Tensor) -> dict:
    """Our metrics beside the paper's, per pair.

    Args:
        pred: (P, N, 3) tensor.
        gt: (P, M, 3) tensor.

    Returns:
        {"f_0.01", "f_0.02", "low_recall_0.02"}: (P,) arrays.

    The F-score at 1 % and 2 % of the box's side (``metrics.f_score``) and ``low_zone_recall`` at 2 %, on
    box-normalised clouds without ICP (as the validation curves). Not in the paper: Chamfer and EMD average
    distances, so they rate a blob near the mean shape well; these count the surface hit.

    Taught in notebooks/03_evaluation_protocol.ipynb, section 3.
    """
    scores = {f"f_{tau}": f_score(pred, gt, tau=tau)["f"] for tau in FSCORE_TAUS}
    scores["low_recall_0.02"] = low_zone_recall(pred, gt, 0.02)
    return scores


LEG_CATEGORIES = ("bench", "chair", "table")  # the categories whose "leg" part is legs or a base on the floor


def part_recall_table(pred: torch.Tensor, gt: torch.Tensor, categories, parts, tau: float = 0.02) -> dict:
    """Part recall per category and part (synthetic data only: its generator knows each point's part).

    Args:
        pred: (P, N, 3) tensor.
        gt: (P, M, 3) tensor.
        categories: P names.
        parts: (P, M) the part of every ground-truth point (``synthetic.shapenet.ground_truth_parts``).
        tau: the distance threshold.

    Returns:
        {category: {part: mean recall at tau over that category's clouds}, "legs": the mean "leg" recall over
        the clouds of ``LEG_CATEGORIES`` (None without any)}, clouds box-normalised, no ICP.
    """
    recall = part_recall(pred, gt, np.asarray(parts), tau=tau)
    names = np.asarray(categories)
    table = {}
    for category in sorted(set(names.tolist())):
        mine = names == category
        table[category] = {
            str(part): float(np.nanmean(values[mine]))
            for part, values in recall.items()
            if not np.all(np.isnan(values[mine]))
        }
    legs = np.isin(names, LEG_CATEGORIES)
    table["legs"] = float(np.nanmean(recall["leg"][legs])) if "leg" in recall and legs.any() else None
    return table


def table1_row(pred: torch.Tensor, gt: torch.Tensor, categories=None, seed: int = 0, workers: int = 2) -> dict:
    """One Table 1 entry by the paper's protocol.

    Args:
        pred: (P, N, 3) tensor.
        gt: (P, M, 3) tensor.
        categories: optional list of P names.
        seed: as in ``metrics.evaluate``.
        workers: as in ``metrics.evaluate``.

    Returns:
        {"chamfer", "emd": the mean over categories of the per-category means, as the paper's mean row
        (5.40 = 70.19 / 13), "chamfer_items", "emd_items": the mean over the P pairs, "items": P, and our
        columns ``OURS`` (``thin_part_scores``: F-score at 0.01 and 0.02, low-zone recall; means over
        categories)}, and with ``categories`` also "per_category": {name: {"chamfer", "emd", "items", OURS...}}.

    Raises:
        ValueError: ``categories`` does not hold one name per prediction.

    Scores every pair with ``metrics.evaluate`` (box normalisation, 1024 points, ICP, Chamfer and exact EMD,
    x100). Without ``categories`` all pairs are one category, and both means are the same.

    Taught in notebooks/06_diverse_reconstructions.ipynb, section 4.
    """
    scores = evaluate(pred, gt, n_points=1024, align=True, seed=seed, emd_method="exact", workers=workers)
    if categories is not None and len(categories) != pred.shape[0]:
        raise ValueError(f"categories: expected {pred.shape[0]} names (one per prediction), got {len(categories)}")
    scores.update(thin_part_scores(pred, gt))
    names = np.asarray(["all"] * pred.shape[0] if categories is None else categories)
    per_category = {
        c: {
            "chamfer": float(scores["chamfer"][names == c].mean()),
            "emd": float(scores["emd"][names == c].mean()),
            "items": int((names == c).sum()),
        }
        for c in sorted(set(names.tolist()))
    }
    for c, entry in per_category.items():
        entry.update({key: float(np.nanmean(scores[key][names == c])) for key in OURS})
    row = {
        "chamfer": float(np.mean([v["chamfer"] for v in per_category.values()])),
        "emd": float(np.mean([v["emd"] for v in per_category.values()])),
        "chamfer_items": float(scores["chamfer"].mean()),
        "emd_items": float(scores["emd"].mean()),
        "items": int(pred.shape[0]),
    }
    row.update({key: float(np.mean([v[key] for v in per_category.values()])) for key in OURS})
    if categories is not None:
        row["per_category"] = per_category
    return row


def latent_errors(z_image: torch.Tensor, z_points: torch.Tensor) -> dict:
    """One Table 2 column.

    Args:
        z_image: (P, k) z_I.
        z_points: (P, k) z_P.

    Returns:
        {"l1", "l2"}: floats.

    Means over images and latent dims (the released reduction), x100: the paper's "scaled by 0.01".

    Taught in notebooks/04_latent_matching.ipynb, section 6.
    """
    diff = z_image - z_points
    return {"l1": float(diff.abs().mean() * 100), "l2": float((diff**2).mean() * 100)}


def null_space_errors(z_image: torch.Tensor, z_points: torch.Tensor, first_layer: torch.Tensor) -> dict:
    """Table 2's L2 error split into the part the decoder sees and the part it cannot.

    Args:
        z_image: (P, k) z_I.
        z_points: (P, k) z_P.
        first_layer: (h, k) the weight of D_P's first linear layer. D_P(z) depends on z only through
            ``first_layer @ z``, so a change of z in its null space (dimension k - rank, at least k - h) changes
            no output point, and no loss on the output (LM-Chamfer's) ever sees it.

    Returns:
        {"l1", "l2": ``latent_errors``, "null_dim": the null space's dimension, "row_l2", "null_l2": the L2 error
        of the error's projection on the row space and on the null space (x100, the same reduction, so
        row_l2 + null_l2 = l2), "null_share": null_l2 / l2}.

    With the course's 128-d latent and 256 hidden units the null space is empty; with the paper's 512-d
    latent it has 256 dimensions (notebook 04, section 7).
    """
    weight = first_layer.detach().to(torch.float64)
    _, singular, vh = torch.linalg.svd(weight, full_matrices=True)
    tolerance = singular.max() * max(weight.shape) * torch.finfo(torch.float64).eps
    rank = int((singular > tolerance).sum())
    diff = (z_image - z_points).detach().to(torch.float64)
    row = diff @ vh[:rank].T  # coordinates in an orthonormal basis of the row space
    null = diff @ vh[rank:].T
    size = diff.numel()
    errors = latent_errors(z_image, z_points)
    row_l2, null_l2 = float((row**2).sum() / size * 100), float((null**2).sum() / size * 100)
    return {
        **errors,
        "null_dim": weight.shape[1] - rank,
        "row_l2": row_l2,
        "null_l2": null_l2,
        "null_share": null_l2 / max(row_l2 + null_l2, 1e-300),
    }


def back_front_masks(azimuth, phi_o: float = RELEASED["phi_o"], half_width: float = FRONT_BACK_HALF_WIDTH):
    """The back and the front views among P azimuths.

    Args:
        azimuth: (P,) radians.
        phi_o: radians, the most occluded view.
        half_width: radians.

    Returns:
        (back, front): (P,) boolean arrays.

    back: within ``half_width`` of phi_o (the most occluded view); front: within ``half_width`` of
    phi_o + 180 deg. Both wrap around the circle.

    Taught in notebooks/06_diverse_reconstructions.ipynb, section 2.
    """
    azimuth = np.asarray(azimuth, dtype=np.float64)
    back = np.abs([azimuth_difference(a, phi_o) for a in azimuth]) <= half_width
    front = np.abs([azimuth_difference(a, phi_o + math.pi) for a in azimuth]) <= half_width
    return np.asarray(back, dtype=bool).reshape(-1), np.asarray(front, dtype=bool).reshape(-1)


def back_front_ratio(values, azimuth, phi_o: float = RELEASED["phi_o"]):
    """Mean of ``values`` over back views / mean over front views.

    Args:
        values: (P,).
        azimuth: (P,) radians.
        phi_o: radians, as in ``back_front_masks``.

    Returns:
        The ratio, a float; None when there are no back or no front views or the front mean is not positive.
    """
    values = np.asarray(values, dtype=np.float64)
    back, front = back_front_masks(azimuth, phi_o)
    if not back.any() or not front.any() or values[front].mean() <= 0:
        return None
    return float(values[back].mean() / values[front].mean())


def back_front_means(values, azimuth, phi_o: float = RELEASED["phi_o"]) -> dict:
    """The mean of ``values`` over back and over front views.

    Args:
        values, azimuth, phi_o: as in ``back_front_ratio``.

    Returns:
        {"back", "front"}: floats, None where there are no such views.
    """
    values = np.asarray(values, dtype=np.float64)
    back, front = back_front_masks(azimuth, phi_o)
    return {
        "back": float(values[back].mean()) if back.any() else None,
        "front": float(values[front].mean()) if front.any() else None,
    }


def coverage_scores(samples: torch.Tensor, alternatives: torch.Tensor, true_index: int) -> dict:
    """How K samples of one image spread over the alternatives of a hidden attribute.

    Args:
        samples: (K, N, 3) tensor.
        alternatives: (A, N, 3); alternatives[true_index] is the true shape.
        true_index: the index of the true shape.

    Returns:
        {"coverage": the share of the A alternatives that some sample is nearest to (1/A: one answer; 1: all
        covered), "best_of_k": min over samples of Chamfer x100 to the true shape, "nearest": [K] alternative
        indices}.

    Each sample is assigned to the alternative nearest to it by the table's Chamfer.
    """
    alternatives = torch.as_tensor(alternatives)
    k, a = samples.shape[0], alternatives.shape[0]
    distance = table_chamfer(samples.repeat_interleave(a, dim=0), alternatives.repeat(k, 1, 1)).view(k, a)
    nearest = distance.argmin(dim=1)
    return {
        "coverage": len(set(nearest.tolist())) / a,
        "best_of_k": float(distance[:, true_index].min()),
        "nearest": nearest.tolist(),
    }


def hidden_attribute_coverage(
    alternatives, dataset, indices, samples_by_variant: dict, azimuth, phi_o: float
) -> dict | None:
    """Coverage and best-of-K of each variant's samples, per azimuth bin and back / front.

    Args:
        alternatives: (model record of ``dataset.models``, n_points) -> the model's hidden-attribute alternatives
            {"attribute", "values", "true", "clouds": (A, n_points, 3)}, or None for a model without any (the
            synthetic data's ``synthetic.shapenet.alternatives_of`` knows them).
        dataset, indices: the chair items whose samples are in ``samples_by_variant``.
        samples_by_variant: {name: (P, K, N, 3)}, in the order of indices.
        azimuth: (P,) radians of the items.
        phi_o: radians, the most occluded view.

    Returns:
        {"images", "models": the images and models with a hidden attribute, "attributes": their names,
        "single_answer": the mean of 1 / (the attribute's values), the coverage of one answer, and per variant
        name {"coverage_by_azimuth", "best_of_k_by_azimuth": ``azimuth_bins``, "coverage", "best_of_k":
        ``back_front_means``}}; None when no evaluated chair has one (as on real ShapeNet).

    Only chairs with a hidden attribute count.
    """
    n_points = next(iter(samples_by_variant.values())).shape[2]
    per_model, chosen = {}, []  # model index -> alternatives (built once per model)
    for position, index in enumerate(indices):
        model = dataset.items[index][0]
        if model not in per_model:
            per_model[model] = alternatives(dataset.models[model], n_points)
        if per_model[model] is not None:
            chosen.append((position, per_model[model]))
    if not chosen:
        return None
    azimuth = np.asarray(azimuth, dtype=np.float64)[[position for position, _ in chosen]]
    result = {
        "images": len(chosen),
        "models": sum(v is not None for v in per_model.values()),
        "attributes": sorted({alt["attribute"] for _, alt in chosen}),
        "single_answer": float(np.mean([1.0 / len(alt["values"]) for _, alt in chosen])),
    }
    chairs = [dataset.items[indices[position]][0] for position, _ in chosen]
    back, front = back_front_masks(azimuth, phi_o)
    for name, samples in samples_by_variant.items():
        scores = [coverage_scores(samples[position], alt["clouds"], alt["true"]) for position, alt in chosen]
        coverage = np.array([score["coverage"] for score in scores])
        best = np.array([score["best_of_k"] for score in scores])
        result[name] = {
            "coverage_by_azimuth": azimuth_bins(azimuth, coverage),
            "best_of_k_by_azimuth": azimuth_bins(azimuth, best),
            "coverage": back_front_means(coverage, azimuth, phi_o),
            "best_of_k": back_front_means(best, azimuth, phi_o),
            # Over chairs, not images: the views of one chair share its shape and its alternatives.
            "coverage_interval": {
                side: None
                if not mask.any()
                else list(cluster_bootstrap_interval(coverage[mask], np.array(chairs)[mask]))
                for side, mask in (("back", back), ("front", front))
            },
        }
    return result


def cluster_bootstrap_interval(
    values, clusters, n_resamples: int = 2000, level: float = CONFIDENCE, seed: int = 0
) -> tuple:
    """Percentile bootstrap interval of the mean of ``values`` when the items come in clusters.

    Args:
        values: (P,) one number per item (e.g. the coverage of one image's samples).
        clusters: [P] the cluster of each item (e.g. the chair an image shows); each resample draws whole
            clusters with replacement, as many as there are, and takes the mean over all their items.
        n_resamples, level, seed: as in ``bootstrap_interval``.

    Returns:
        (low, high) floats.

    The views of one chair are not independent draws: resampling images would make five chairs look like a
    hundred. Resampling chairs says how the mean moves when other chairs are drawn.
    """
    values = np.asarray(values, dtype=np.float64)
    clusters = list(clusters)
    if values.ndim != 1 or len(values) == 0:
        raise ValueError(f"values: expected a non-empty (P,) array, got shape {values.shape}")
    if len(clusters) != len(values):
        raise ValueError(f"clusters: expected {len(values)} labels, one per value, got {len(clusters)}")
    check_positive_int(n_resamples, "n_resamples")
    names = sorted(set(clusters), key=str)
    members = [[i for i, c in enumerate(clusters) if c == name] for name in names]
    sums = np.array([values[m].sum() for m in members])
    counts = np.array([len(m) for m in members], dtype=np.float64)
    draws = np.random.default_rng(seed).integers(0, len(names), size=(n_resamples, len(names)))
    means = sums[draws].sum(axis=1) / counts[draws].sum(axis=1)
    tail = (1 - level) / 2 * 100
    low, high = np.percentile(means, [tail, 100 - tail])
    return float(low), float(high)


def _margin(a, b, sd_a=None, sd_b=None):
    """(margin |a - b|, seed spread or None): the spread is the larger of the two standard deviations."""
    spreads = [sd for sd in (sd_a, sd_b) if sd is not None]
    return abs(a - b), (max(spreads) if spreads else None)


def compute_findings(results: dict) -> list:
    """The paper's findings, each checked against our numbers.

    Args:
        results: {"table1", "table2"} (``evaluate_table1``) and optionally "diversity" (``evaluate_diversity``);
            with several seeds, seed means beside "<metric>_sd" spreads.

    Returns:
        [{"finding": str, "held": bool | None, "detail": str, "margin_exceeds_spread": bool | None}]; "held" is
        None when the numbers needed are missing.

    With several seeds the numbers are seed means and "margin_exceeds_spread" says whether the smallest margin
    behind the finding is larger than the spread over seeds (the larger standard deviation of the two numbers
    compared); None with one seed.

    Taught in notebooks/04_latent_matching.ipynb, section 8.
    """
    findings = []
    table1 = results["table1"]

    def add(text, held, detail, margins=()):
        exceeds = None
        spreads = [(m, s) for m, s in margins if s is not None]
        if spreads:
            exceeds = all(m > s for m, s in spreads)
            smallest = min(spreads, key=lambda ms: ms[0] - ms[1])
            detail += f"; smallest margin {smallest[0]:.3g} vs seed sd {smallest[1]:.3g}"
        findings.append(
            {
                "finding": text,
                "held": None if held is None else bool(held),
                "detail": detail,
                "margin_exceeds_spread": exceeds,
            }
        )

    def compare(a_name, b_name, metric):
        a, b = table1[a_name], table1[b_name]
        return _margin(a[metric], b[metric], a.get(f"{metric}_sd"), b.get(f"{metric}_sd"))

    ae = table1["AE"]
    others = [name for name in table1 if name != "AE"]
    best_other = {m: min(others, key=lambda n: table1[n][m]) for m in ("chamfer", "emd")}
    add(
        "The autoencoder (an empirical reference, not a bound) is best in both metrics",
        all(ae[m] < table1[n][m] for n in others for m in ("chamfer", "emd")),
        f"AE CD {ae['chamfer']:.2f} EMD {ae['emd']:.2f}; best other CD "
        f"{table1[best_other['chamfer']]['chamfer']:.2f} EMD {table1[best_other['emd']]['emd']:.2f}",
        [compare("AE", best_other[m], m) for m in ("chamfer", "emd")],
    )

    def ordering(text, better, worse):
        """A finding "``better`` has the lower Chamfer and EMD than ``worse``"."""
        add(
            text,
            all(table1[better][m] < table1[worse][m] for m in ("chamfer", "emd")),
            f"{better} {table1[better]['chamfer']:.2f}/{table1[better]['emd']:.2f} vs {worse} "
            f"{table1[worse]['chamfer']:.2f}/{table1[worse]['emd']:.2f}",
            [compare(better, worse, m) for m in ("chamfer", "emd")],
        )

    for name in ("LM-L1", "LM-L2"):
        ordering(f"{name} is better than LM-Chamfer in both Chamfer and EMD", name, "LM-Chamfer")
    ordering("Latent matching (LM-L1) beats the end-to-end baseline in both metrics", "LM-L1", "Baseline")
    ordering(
        "LM-L1 is better than LM-L2 in both Chamfer and EMD (the paper's Table 1: the L1 loss matches best)",
        "LM-L1",
        "LM-L2",
    )
    ordering(
        "Latent matching with the L2 loss (LM-L2) also beats the end-to-end baseline in both metrics",
        "LM-L2",
        "Baseline",
    )
    table2 = results["table2"]
    ratios = {
        name: min(table2["LM-Chamfer"][e] / max(table2[name][e], 1e-12) for e in ("l1", "l2"))
        for name in ("LM-L1", "LM-L2")
    }
    add(
        "The latent errors of LM-L1 and LM-L2 are far below LM-Chamfer's (at least 2x lower in L1 and L2)",
        all(r >= 2 for r in ratios.values()),
        ", ".join(f"LM-Chamfer / {n} >= {r:.1f}x" for n, r in ratios.items()),
        [
            _margin(
                table2["LM-Chamfer"][e],
                2 * table2[n][e],
                table2["LM-Chamfer"].get(f"{e}_sd"),
                None if table2[n].get(f"{e}_sd") is None else 2 * table2[n][f"{e}_sd"],
            )
            for n in ("LM-L1", "LM-L2")
            for e in ("l1", "l2")
        ],
    )
    diversity = results.get("diversity")
    if diversity:
        bins = diversity["sigma_by_azimuth"]
        valid = [(c, m) for c, m in zip(bins["centre_deg"], bins["mean"]) if m is not None]
        peak = max(valid, key=lambda cm: cm[1])[0]
        phi_o = diversity["phi_o_deg"]
        off = abs(math.degrees(azimuth_difference(math.radians(peak), math.radians(phi_o))))
        add(
            "The predicted sigma peaks near phi_o (the peak azimuth bin within 30 deg of phi_o)",
            off <= 30,
            f"peak at the {peak:.0f} deg bin, {off:.0f} deg from phi_o = {phi_o:.0f} deg",
        )
        ratio = diversity["back_front_spread_ratio"]
        add(
            "Sampled reconstructions spread at least 3x more for back views than for front views",
            None if ratio is None else ratio >= 3,
            "no front or back views" if ratio is None else f"back / front spread ratio {ratio:.2f}",
            [] if ratio is None else [_margin(ratio, 3.0, diversity.get("back_front_spread_ratio_sd"))],
        )
        variants = diversity["variants"]
        if "Variant I" in variants and "Variant II" in variants:
            v1, v2 = variants["Variant I"], variants["Variant II"]
            add(
                "Variant II (diversity loss) is no worse than Variant I on chairs in both metrics (one sampled z each)",
                v2["chamfer"] <= v1["chamfer"] and v2["emd"] <= v1["emd"],
                f"Variant II {v2['chamfer']:.2f}/{v2['emd']:.2f} vs Variant I {v1['chamfer']:.2f}/{v1['emd']:.2f}",
                [_margin(v1[m], v2[m], v1.get(f"{m}_sd"), v2.get(f"{m}_sd")) for m in ("chamfer", "emd")],
            )
        coverage = diversity.get("coverage")
        if coverage and "Variant II" in coverage:
            c2 = coverage["Variant II"]["coverage"]
            intervals = coverage["Variant II"].get("coverage_interval") or {}
            back_ci, front_ci = intervals.get("back"), intervals.get("front")
            if c2["back"] is not None and c2["front"] is not None:
                # Held only when the 95 % intervals over chairs separate (a strict ">" of two means of a few
                # chairs is an accident as often as not); without intervals (older results), the means.
                separate = (
                    intervals_verdict(back_ci, front_ci) == "holds"
                    if back_ci and front_ci
                    else c2["back"] > c2["front"]
                )
                shown = (
                    f" [{back_ci[0]:.2f}, {back_ci[1]:.2f}] vs [{front_ci[0]:.2f}, {front_ci[1]:.2f}] over "
                    f"{coverage['models']:g} chairs"
                    if back_ci and front_ci
                    else ""
                )
                add(
                    "From behind, Variant II's samples cover more of the hidden alternatives than from the front "
                    "(the 95 % intervals over chairs separate)",
                    separate,
                    f"coverage back {c2['back']:.2f} vs front {c2['front']:.2f}{shown} (one answer: "
                    f"{coverage['single_answer']:.2f}; Variant I back {coverage['Variant I']['coverage']['back']:.2f})",
                )
    return findings


def icp_direction_effect(pred: torch.Tensor, gt: torch.Tensor, seed: int = 0) -> dict:
    """How much the direction of ICP changes the table's numbers.

    Args:
        pred: (P, N, 3) tensor.
        gt: (P, M, 3) tensor.
        seed: as in ``metrics.evaluate``.

    Returns:
        {"pairs": P, "chamfer_max", "chamfer_mean", "emd_max", "emd_mean"}: absolute differences, x100.

    ``metrics.evaluate`` aligns the prediction onto the ground truth. The other choice aligns the ground truth
    onto the prediction (scoring the same way afterwards).
    """
    ours = evaluate(pred, gt, n_points=1024, align=True, seed=seed, workers=2)
    # Swap the roles: the ground truth is moved onto the prediction.
    swapped = evaluate(gt, pred, n_points=1024, align=True, seed=seed, workers=2)
    chamfer = np.abs(ours["chamfer"] - swapped["chamfer"])
    emd = np.abs(ours["emd"] - swapped["emd"])
    return {
        "pairs": int(len(chamfer)),
        "chamfer_max": float(chamfer.max()),
        "chamfer_mean": float(chamfer.mean()),
        "emd_max": float(emd.max()),
        "emd_mean": float(emd.mean()),
    }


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
    """The val items of Table 1: one view per model (rotating over the views), every model.

    Args:
        val: the val split.
        settings: its ``eval_views``, ``eval_max_models`` and ``eval_max_items``.

    Returns:
        A list of item indices.
    """
    indices = per_category_subset(val, settings.eval_views, settings.eval_max_models)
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


def evaluate_table1(load_stage, val, settings: ReproductionSettings, seed: int = 0, workers: int = 2) -> dict:
    """Table 1, Table 2 and the per-category table of the five Table 1 models.

    Args:
        load_stage: stage name -> trained StageModel (a run's best.pt, or a shipped model).
        val: the val split (``InMemoryShapeNet`` or dataset).
        settings: the ``ReproductionSettings`` (the items: ``table1_indices``).
        seed, workers: as in ``table1_row``.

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
        table1[name] = table1_row(out.pred, out.gt, categories=out.category, seed=seed, workers=workers)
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


def variant_scores(out: SplitPrediction, gt: torch.Tensor, seed: int = 0, workers: int = 2) -> dict:
    """The tables' per-image scores of a probabilistic encoder's predictions, from one sampled z and from z = mu.

    Args:
        out: ``predict_split``'s result for a plm model (its ``pred_sampled`` and ``pred``).
        gt: (P, 1024, 3) the ground truth (``table_ground_truth``).
        seed, workers: as in ``metrics.evaluate``.

    Returns:
        {"sampled": {"chamfer": [P], "emd": [P]}, "mu": {...}}: x100, by the paper's protocol.
    """
    scores = {}
    for kind, pred in (("sampled", out.pred_sampled), ("mu", out.pred)):
        result = evaluate(pred, gt, n_points=1024, align=True, seed=seed, emd_method="exact", workers=workers)
        scores[kind] = {"chamfer": result["chamfer"].tolist(), "emd": result["emd"].tolist()}
    return scores


def evaluate_diversity(
    load_stage,
    val,
    settings: ReproductionSettings,
    seed: int = 0,
    workers: int = 2,
    alternatives=None,
    variant_stride: int = 1,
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

    Returns:
        (diversity, data): the dict results.json keeps (sigma and sample spread per azimuth bin, the back /
        front spread ratio, both variants scored on every view of every chair: means in "variants" (one
        sampled z) and "variants_mu" (z = mu), per image in "variant_scores" (``variant_scores``) for the
        images "variant_positions" of the experiment, the hidden-attribute coverage) and the per-image arrays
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
        )
        for name, out in (("Variant I", variant1), ("Variant II", variant2))
    }
    variants, variants_mu = (
        {
            name: {metric: float(np.mean(per_image[kind][metric])) for metric in ("chamfer", "emd")}
            | {"items": len(positions)}
            for name, per_image in scores.items()
        }
        for kind in ("sampled", "mu")
    )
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


# ---------------------------------------------------------------- one table per finding


def bootstrap_interval(
    values, categories=None, n_resamples: int = 2000, level: float = CONFIDENCE, seed: int = 0
) -> tuple:
    """Percentile bootstrap interval of the mean of ``values`` over categories.

    Args:
        values: (P,) one number per item (e.g. a per-image margin between two models).
        categories: [P] the items' categories; each resample draws, with replacement, as many items of each
            category as it has, and averages the category means (the mean row of Table 1). None: one category.
        n_resamples: bootstrap resamples. level: the interval's coverage. seed: the resampling's seed.

    Returns:
        (low, high) floats.

    The interval says how much the mean moves when other items of the same kind are drawn: a margin whose
    interval excludes 0 is not an accident of the few shapes scored.
    """
    values = np.asarray(values, dtype=np.float64)
    if values.ndim != 1 or len(values) == 0:
        raise ValueError(f"values: expected a non-empty (P,) array, got shape {values.shape}")
    categories = ["all"] * len(values) if categories is None else list(categories)
    if len(categories) != len(values):
        raise ValueError(f"categories: expected {len(values)} names, one per value, got {len(categories)}")
    check_positive_int(n_resamples, "n_resamples")
    if not 0 < level < 1:
        raise ValueError(f"level: expected a number between 0 and 1, got {level!r}")
    rng = np.random.default_rng(seed)
    groups = [values[[i for i, c in enumerate(categories) if c == name]] for name in sorted(set(categories))]
    means = np.zeros(n_resamples)
    for group in groups:
        draws = rng.integers(0, len(group), size=(n_resamples, len(group)))
        means += group[draws].mean(axis=1)
    means /= len(groups)
    tail = (1 - level) / 2 * 100
    low, high = np.percentile(means, [tail, 100 - tail])
    return float(low), float(high)


def verdict(margin: float, interval: tuple | None = None, spread: float | None = None) -> str:
    """ "holds", "fails" or "within the noise" for a margin that is positive where the finding holds.

    With an interval (the bootstrap over items): holds when all of it is above 0, fails when all of it is
    below, else within the noise. With a spread (the seed standard deviation): holds when the margin exceeds
    it, fails when it is below minus it, else within the noise. With neither (one run, or the paper):
    the margin's sign.
    """
    if interval is not None:
        low, high = interval
        return "holds" if low > 0 else "fails" if high < 0 else "within the noise"
    if spread is not None:
        return "holds" if margin > spread else "fails" if margin < -spread else "within the noise"
    return "holds" if margin > 0 else "fails"


def intervals_verdict(larger: tuple | None, smaller: tuple | None) -> str | None:
    """ "holds" when the interval of the number that should be larger lies wholly above the other's, "fails" when
    it lies wholly below, "within the noise" when they overlap; None without both intervals.

    Args:
        larger, smaller: (low, high) intervals (e.g. the coverage of back views and of front views).
    """
    if not larger or not smaller:
        return None
    return "holds" if larger[0] > smaller[1] else "fails" if larger[1] < smaller[0] else "within the noise"


def _quick_label(quick_steps: int | None) -> str:
    return "yours (quick)" if quick_steps is None else f"yours (quick, {quick_steps} steps)"


def _finding_sources(quick, shipped_items, reproduction, paper, quick_steps) -> list:
    """(label, table, per-item scores) of each source given, in the order of a finding's table."""
    sources = [
        (_quick_label(quick_steps), quick, None),
        ("shipped, held-out", None, shipped_items),
        ("reproduction, 3 seeds", reproduction, None),
        ("paper", paper, None),
    ]
    return [source for source in sources if source[1] is not None or source[2] is not None]


def _row_verdict(verdicts: list) -> str:
    """A row's verdict: "holds" when every column holds, "fails" when one fails, else "within the noise"."""
    return "holds" if all(v == "holds" for v in verdicts) else "fails" if "fails" in verdicts else "within the noise"


# The paper's Table 1 orderings: (finding, better, worse); each holds when "better" is lower in both metrics.
TABLE1_ORDERINGS = (
    ("LM-L1 is better than LM-Chamfer", "LM-L1", "LM-Chamfer"),
    ("LM-L2 is better than LM-Chamfer", "LM-L2", "LM-Chamfer"),
    ("LM-L1 beats the end-to-end baseline", "LM-L1", "Baseline"),
    ("LM-L1 is better than LM-L2", "LM-L1", "LM-L2"),
    ("LM-L2 beats the end-to-end baseline", "LM-L2", "Baseline"),
    ("The autoencoder is better than LM-L1", "AE", "LM-L1"),
)


def ordering_table(
    better: str,
    worse: str,
    quick: dict | None = None,
    shipped_items: dict | None = None,
    reproduction: dict | None = None,
    paper: dict | None = None,
    seed: int = 0,
    quick_steps: int | None = None,
) -> list:
    """The rows of one Table 1 ordering ("``better`` has the lower Chamfer and EMD"), one per source.

    Args:
        better, worse: Table 1 row names ("LM-L1", "Baseline", ...).
        quick: your run's Table 1 ({name: {"chamfer", "emd"}}), labelled with its steps by the caller.
        shipped_items: the shipped models' per-image scores on the held-out set: {"categories": [P],
            "scores": {stage: {"chamfer": [P], "emd": [P]}}} (the manifest's ``per_item``).
        reproduction: the three-seed Table 1 ({name: {"chamfer", "chamfer_sd", "emd", "emd_sd"}}).
        paper: the paper's Table 1.
        quick_steps: the steps of your quick run, for its row's label "yours (quick, N steps)".

    Returns:
        [{"source", "chamfer", "emd", "verdict"}]: per metric {"margin" (worse - better, positive where the
        ordering holds), "interval" (95 % bootstrap over the held-out images, shipped only), "sd" (seed
        spread, reproduction only), "verdict"}; the row's verdict is "holds" when both metrics hold, "fails"
        when one fails, else "within the noise".
    """
    rows = []
    for source, table, items in _finding_sources(quick, shipped_items, reproduction, paper, quick_steps):
        row = {"source": source}
        for metric in ("chamfer", "emd"):
            if items is not None:
                a = np.asarray(items["scores"][TABLE1_STAGES[better]][metric])
                b = np.asarray(items["scores"][TABLE1_STAGES[worse]][metric])
                margin_items = b - a
                margin = float(
                    np.mean(
                        [
                            margin_items[[i for i, c in enumerate(items["categories"]) if c == name]].mean()
                            for name in sorted(set(items["categories"]))
                        ]
                    )
                )
                interval = bootstrap_interval(margin_items, items["categories"], seed=seed)
                entry = {"margin": margin, "interval": interval, "sd": None}
            else:
                margin = table[worse][metric] - table[better][metric]
                spreads = [
                    s for s in (table[worse].get(f"{metric}_sd"), table[better].get(f"{metric}_sd")) if s is not None
                ]
                entry = {"margin": margin, "interval": None, "sd": max(spreads) if spreads else None}
            entry["verdict"] = verdict(entry["margin"], entry["interval"], entry["sd"])
            row[metric] = entry
        row["verdict"] = _row_verdict([row["chamfer"]["verdict"], row["emd"]["verdict"]])
        rows.append(row)
    return rows


def format_ordering_table(finding: str, rows: list) -> str:
    """``format_finding_table`` of an ordering: margins x100, worse - better, 95 % intervals in brackets."""
    return format_finding_table(
        f"{finding} (margin = worse - better, x100; > 0 where it holds)",
        rows,
        {"chamfer": "Chamfer margin", "emd": "EMD margin"},
    )


def latent_table(
    quick: dict | None = None,
    shipped_items: dict | None = None,
    reproduction: dict | None = None,
    paper: dict | None = None,
    factor: float = 2.0,
    seed: int = 0,
    quick_steps: int | None = None,
) -> list:
    """The rows of Table 2's finding ("LM-L1's and LM-L2's latent errors are ``factor`` x below LM-Chamfer's").

    Args:
        quick, reproduction, paper: Table 2s ({name: {"l1", "l2"}}; the reproduction's with "l1_sd", "l2_sd").
        shipped_items: per-image latent errors of the shipped models, {name: {"l1": [P], "l2": [P]}} (the mean
            over the latent dimensions per image, x100, as ``latent_errors``).
        factor, seed, quick_steps: the finding's factor, the bootstrap's seed, your quick run's steps.

    Returns:
        [{"source", "LM-L1 l1", "LM-L1 l2", "LM-L2 l1", "LM-L2 l2", "verdict"}]: each entry as in
        ``ordering_table`` for the margin LM-Chamfer's error - ``factor`` x the variant's (> 0 where it holds).
    """
    rows = []
    for source, table, items in _finding_sources(quick, shipped_items, reproduction, paper, quick_steps):
        row = {"source": source}
        for name in ("LM-L1", "LM-L2"):
            for error in ("l1", "l2"):
                if items is not None:
                    per_image = np.asarray(items["LM-Chamfer"][error]) - factor * np.asarray(items[name][error])
                    entry = {
                        "margin": float(per_image.mean()),
                        "interval": bootstrap_interval(per_image, seed=seed),
                        "sd": None,
                    }
                else:
                    sd_a, sd_b = table["LM-Chamfer"].get(f"{error}_sd"), table[name].get(f"{error}_sd")
                    spreads = [s for s in (sd_a, None if sd_b is None else factor * sd_b) if s is not None]
                    entry = {
                        "margin": table["LM-Chamfer"][error] - factor * table[name][error],
                        "interval": None,
                        "sd": max(spreads) if spreads else None,
                    }
                entry["verdict"] = verdict(entry["margin"], entry["interval"], entry["sd"])
                row[f"{name} {error}"] = entry
        row["verdict"] = _row_verdict([row[f"{n} {e}"]["verdict"] for n in ("LM-L1", "LM-L2") for e in ("l1", "l2")])
        rows.append(row)
    return rows


def format_finding_table(finding: str, rows: list, columns: dict) -> str:
    """A markdown table of a finding's rows (``ordering_table``, ``latent_table``): {row key: column title}."""

    def cell(entry):
        text = f"{entry['margin']:+.2f}"
        if entry["interval"] is not None:
            text += f" [{entry['interval'][0]:+.2f}, {entry['interval'][1]:+.2f}]"
        if entry["sd"] is not None:
            text += f" (sd {entry['sd']:.2f})"
        return text

    lines = [
        f"**{finding}**",
        "",
        "| source | " + " | ".join(columns.values()) + " | verdict |",
        "|---" * (len(columns) + 2) + "|",
    ]
    for row in rows:
        lines.append(f"| {row['source']} | " + " | ".join(cell(row[key]) for key in columns) + f" | {row['verdict']} |")
    return "\n".join(lines)


def back_front_ratio_interval(
    values, azimuth, phi_o: float = RELEASED["phi_o"], n_resamples: int = 2000, level: float = CONFIDENCE, seed: int = 0
) -> tuple:
    """Percentile bootstrap interval of ``back_front_ratio``: back and front views resampled, each on its own.

    Args:
        values: (P,) one number per image (e.g. the spread of its samples). azimuth: (P,) radians.
        phi_o, n_resamples, level, seed: as in ``back_front_masks`` and ``bootstrap_interval``.

    Returns:
        (low, high) floats.
    """
    values = np.asarray(values, dtype=np.float64)
    back, front = back_front_masks(azimuth, phi_o)
    if not back.any() or not front.any():
        raise ValueError(
            f"azimuth: expected back and front views, got {int(back.sum())} back and {int(front.sum())} front views"
        )
    check_positive_int(n_resamples, "n_resamples")
    rng = np.random.default_rng(seed)
    back_values, front_values = values[back], values[front]
    back_means = back_values[rng.integers(0, len(back_values), (n_resamples, len(back_values)))].mean(axis=1)
    front_means = front_values[rng.integers(0, len(front_values), (n_resamples, len(front_values)))].mean(axis=1)
    tail = (1 - level) / 2 * 100
    low, high = np.percentile(back_means / front_means, [tail, 100 - tail])
    return float(low), float(high)


def spread_ratio_table(
    quick: float | None = None,
    shipped: tuple | None = None,
    reproduction: tuple | None = None,
    threshold: float = 3.0,
    quick_steps: int | None = None,
) -> list:
    """The rows of the finding "sampled reconstructions spread ``threshold`` x more for back views than for front".

    Args:
        quick: your run's back / front spread ratio.
        shipped: (ratio, (low, high)) of the shipped Variant II on the held-out chairs
            (``back_front_ratio_interval``).
        reproduction: (mean, sd) over the three seeds.
        threshold: the finding's factor. quick_steps: your plm run's steps, for its label.

    Returns:
        [{"source", "ratio": {"margin" (ratio - threshold), "interval", "sd", "verdict"}, "verdict"}].
    """
    rows = []
    label = _quick_label(quick_steps)
    if quick is not None:
        rows.append((label, quick - threshold, None, None))
    if shipped is not None:
        ratio, (low, high) = shipped
        rows.append(("shipped, held-out", ratio - threshold, (low - threshold, high - threshold), None))
    if reproduction is not None:
        mean, sd = reproduction
        rows.append(("reproduction, 3 seeds", mean - threshold, None, sd))
    table = []
    for source, margin, interval, sd in rows:
        entry = {"margin": margin, "interval": interval, "sd": sd, "verdict": verdict(margin, interval, sd)}
        table.append({"source": source, "ratio": entry, "verdict": entry["verdict"]})
    return table
