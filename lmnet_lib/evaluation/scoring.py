"""Scoring trained models the paper's way: each number of Tables 1 and 2 and of the diversity study.

- ``predict_split``: a trained model's clouds, latents, sigma and samples
  for dataset items, through ``StageModel.forward`` (``train.predict`` does
  it for a tensor of images or clouds).
- ``table1_row``: one Table 1 entry by the protocol of ``metrics.evaluate``
  (box-normalised, 1024 points, ICP, Chamfer and exact EMD, x100), the mean
  over categories like the paper's mean row; ``thin_part_scores`` and
  ``part_recall_table``: our columns beside it (F-score, leg recall).
- ``latent_errors``: one Table 2 column (L1 and L2 between z_I and z_P);
  ``null_space_errors``: the part of it the decoder cannot see.
- ``azimuth_bins``, ``back_front_masks``, ``mean_pairwise_chamfer``: sigma
  and the spread of sampled reconstructions as a function of the view
  (Sec. 4.3, Fig. 4), with ``back_front_ratio`` and its interval.
- ``coverage_scores``, ``hidden_attribute_coverage``: do the samples of one
  image cover the shapes its occluded part could be?
- ``icp_direction_effect``: how much the direction of ICP moves the numbers.

Read beside notebooks/03 (thin parts), 04 (Tables 1 and 2) and 06 (sigma,
spread and coverage by azimuth).
"""

from __future__ import annotations

import itertools
import math
from typing import NamedTuple

import numpy as np
import torch

from lmnet_lib.evaluation.statistics import CONFIDENCE, cluster_bootstrap_interval
from lmnet_lib.losses import azimuth_difference, chamfer_loss
from lmnet_lib.metrics import EVAL_POINTS, TABLE_METRICS, evaluate, f_score, part_recall, table_chamfer
from lmnet_lib.paper import RELEASED
from lmnet_lib.train import StageModel, collated_batches, decode_latents, draw_head
from lmnet_lib.utils.validation import check_positive_int

# The rows of Table 1 and the stage that makes each.
TABLE1_STAGES = {"AE": "ae", "Baseline": "baseline", "LM-Chamfer": "lm-chamfer", "LM-L2": "lm-l2", "LM-L1": "lm-l1"}
# "back": within 30 deg of phi_o, "front": within 30 deg of the opposite view.
FRONT_BACK_HALF_WIDTH = math.radians(30.0)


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
        n_samples: plm only, the K further draws kept as ``samples``; for mhlm its K heads, in order (n_samples
            must then be its K).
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
        if out.hypotheses is not None:  # mhlm: one head drawn, and the K heads themselves as the samples
            parts["sigma_mean"].append(out.sigma.mean(dim=1))
            parts["pred_sampled"].append(model.decoder(draw_head(out.hypotheses, generator)))
            if n_samples:
                if n_samples != out.hypotheses.shape[1]:
                    raise ValueError(
                        f"n_samples: the multi-hypothesis model has {out.hypotheses.shape[1]} heads, its samples "
                        f"are its heads; got n_samples={n_samples}"
                    )
                parts["samples"].append(decode_latents(model, out.hypotheses))  # the heads already computed
        elif out.sigma is not None:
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


def table1_row(
    pred: torch.Tensor,
    gt: torch.Tensor,
    categories=None,
    seed: int = 0,
    workers: int = 2,
    emd_solver: str = "network_simplex",
) -> dict:
    """One Table 1 entry by the paper's protocol.

    Args:
        pred: (P, N, 3) tensor.
        gt: (P, M, 3) tensor.
        categories: optional list of P names.
        seed: as in ``metrics.evaluate``.
        workers: as in ``metrics.evaluate``.
        emd_solver: the exact EMD's solver, as in ``metrics.evaluate`` (the same numbers either way).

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
    if categories is not None and len(categories) != pred.shape[0]:
        raise ValueError(f"categories: expected {pred.shape[0]} names (one per prediction), got {len(categories)}")
    return row_from_scores(pair_scores(pred, gt, seed=seed, workers=workers, emd_solver=emd_solver), categories)


def pair_scores(
    pred: torch.Tensor,
    gt: torch.Tensor,
    seed: int = 0,
    workers: int = 2,
    emd_solver: str = "network_simplex",
    first_index: int = 0,
) -> dict:
    """Each pair's Table 1 scores: {"chamfer", "emd" (x100, ``metrics.evaluate``), and ``OURS``}: (P,) arrays.

    first_index: as in ``metrics.evaluate`` (a chunk of a longer evaluation scores as it would in one call).
    """
    scores = evaluate(
        pred,
        gt,
        n_points=EVAL_POINTS,
        align=True,
        seed=seed,
        emd_method="exact",
        workers=workers,
        emd_solver=emd_solver,
        first_index=first_index,
    )
    scores.update(thin_part_scores(pred, gt))
    return scores


def row_from_scores(scores: dict, categories=None) -> dict:
    """One Table 1 entry (as ``table1_row`` returns it) from the pairs' ``pair_scores`` and their categories."""
    count = len(scores["chamfer"])
    names = np.asarray(["all"] * count if categories is None else list(categories))
    per_category = {
        c: {m: float(scores[m][names == c].mean()) for m in TABLE_METRICS} | {"items": int((names == c).sum())}
        for c in sorted(set(names.tolist()))
    }
    for c, entry in per_category.items():
        entry.update({key: float(np.nanmean(scores[key][names == c])) for key in OURS})
    row = {m: float(np.mean([v[m] for v in per_category.values()])) for m in TABLE_METRICS}
    row.update({f"{m}_items": float(np.mean(scores[m])) for m in TABLE_METRICS})
    row["items"] = count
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


CEILING_STEPS = 500  # Adam steps of the decoder's ceiling (the converged study's)


def decoder_ceiling(
    decoder, clouds: torch.Tensor, z_start: torch.Tensor, steps: int = CEILING_STEPS, lr: float = 1e-2
) -> torch.Tensor:
    """The latent D_P decodes closest to each cloud: z* = argmin_z CD(D_P(z), X), by Adam from z_start.

    Args:
        decoder: a trained D_P, kept frozen. clouds: (M, N, 3) the targets X. z_start: (M, k) where Adam starts
            (z_P = E_P(X)). steps, lr: Adam's.

    Returns:
        (M, k) z*. The loss is the training Chamfer (``losses.chamfer_loss``) and z is unconstrained: LM-Chamfer's
        loss aims at this point, LM-L1's and LM-L2's at z_P. Each cloud's z only moves its own term of the batch's
        mean, so the M problems are solved at once and stay independent.
    """
    decoder.eval()
    for parameter in decoder.parameters():
        parameter.requires_grad_(False)
    z = z_start.detach().clone().requires_grad_(True)
    optimizer = torch.optim.Adam([z], lr=lr)
    for _ in range(steps):
        optimizer.zero_grad(set_to_none=True)
        loss = chamfer_loss(decoder(z), clouds) * len(z)  # the sum: each z sees its own cloud's gradient at full size
        loss.backward()
        optimizer.step()
    return z.detach()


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
        indices, "best": the sample that gives best_of_k}.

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
        "best": int(distance[:, true_index].argmin()),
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
    ours = evaluate(pred, gt, n_points=EVAL_POINTS, align=True, seed=seed, workers=2)
    # Swap the roles: the ground truth is moved onto the prediction.
    swapped = evaluate(gt, pred, n_points=EVAL_POINTS, align=True, seed=seed, workers=2)
    effect = {"pairs": int(len(ours["chamfer"]))}
    for m in TABLE_METRICS:
        difference = np.abs(ours[m] - swapped[m])
        effect.update({f"{m}_max": float(difference.max()), f"{m}_mean": float(difference.mean())})
    return effect
