"""The ambiguity set: chairs whose back view hides an attribute, and what the K samples of plm do there.

The paper's second idea (Sec. 3.3, Fig. 4): a view that hides part of a shape should get several plausible
reconstructions. The synthetic chairs have the ambiguity built in (``synthetic.shapes``): from behind, a
floor-length back hides the base (three alternatives: four legs, swivel, sled) and a seat-to-top "solid" back
hides the armrests (two alternatives: none, open). This module defines a set of such chairs and measures, for
every view of each:

- the coverage (``coverage_scores``: the share of the alternatives that some of the K samples lands nearest
  to; 1/A when all K land on one answer) and the best-of-K Chamfer to the true shape, per attribute against its
  one-answer baseline, per azimuth bin, back against front, Variant II against Variant I, with 95 % intervals
  over chairs (``summarize_over_chairs``, ``paired_over_chairs``);
- the mechanism (``latent_spread``): z = mu + eps * sigma. Along the unit direction u from the true
  alternative's z_P towards another alternative's z_P, how far the K samples spread (z - mu), against their
  spread orthogonal to u (per dimension, so the two compare), and the distance along u from mu to the other
  alternative (the sigma along u a one-sigma draw would need to reach it) against the predicted sigma along u.

The set (``AMBIGUITY_GENERATION``): the first ``AMBIGUITY_GENERATION["models_per_category"]`` chairs of dataset
seed ``AMBIGUITY_SEED``, every one in the val split (as the held-out set, ``course.HELDOUT_GENERATION``, with a
seed of its own: no shape is in any training split, ``tests/test_ambiguity.py``). The rule
(``select_ambiguous``): in generation (index) order, keep the first ``PER_ATTRIBUTE`` chairs with a hidden base and
the first ``PER_ATTRIBUTE`` with hidden arms; the number of chairs generated is the smallest that holds that many
of each. The rule reads the seed and the chairs' attributes only, never a score.

Used only for evaluation; ``python -m lmnet_lib.pretrained ambiguity-study`` scores the shipped Variant I and II
on it (``ambiguity_study``) and writes ``lmnet_lib/pretrained/ambiguity_study.json``.
"""

from __future__ import annotations

import hashlib
from types import SimpleNamespace

import numpy as np
import torch

from lmnet_lib.evaluation.scoring import (
    azimuth_bins,
    back_front_masks,
    back_front_means,
    coverage_scores,
)
from lmnet_lib.evaluation.statistics import bootstrap_interval, cluster_bootstrap_interval, verdict
from lmnet_lib.paper import RELEASED
from lmnet_lib.train import collated_batches, decode_latents
from lmnet_lib.utils.validation import check_positive_int

AMBIGUITY_SEED = 2  # the dataset seed of the set: 0 trains the shipped models and the course, 1 is the held-out set
PER_ATTRIBUTE = 30  # chairs kept per hidden attribute
HIDDEN_ATTRIBUTES = ("base", "arms")  # synthetic.shapenet.hidden_attribute's two answers
# 152 chairs: the smallest number of chairs of seed 2 holding 30 with a hidden base (the 30th is chair 118) and 30
# with hidden arms (the 30th is chair 151); tests/test_ambiguity.py checks it against the generator.
AMBIGUITY_GENERATION = {
    "preset": "tiny",
    "categories": ["chair"],
    "models_per_category": 152,
    "seed": AMBIGUITY_SEED,
    "val_fraction": 1.0,
}
SAMPLES = 5  # K, as the diversity experiment (``config.ReproductionSettings.samples``)


def select_ambiguous(hidden, per_attribute: int = PER_ATTRIBUTE) -> dict:
    """The chairs of the set: the first ``per_attribute`` of each hidden attribute, in generation order.

    Args:
        hidden: [M] the hidden attribute of each generated chair in index order ("base", "arms", or None for a
            chair whose back view hides nothing; ``synthetic.shapenet.hidden_attribute``).
        per_attribute: chairs kept of each attribute.

    Returns:
        {"base": [per_attribute positions in ``hidden``], "arms": [...]}, ascending.

    Raises:
        ValueError: an unknown attribute in ``hidden``, or fewer than ``per_attribute`` chairs of one.
    """
    per_attribute = check_positive_int(per_attribute, "per_attribute")
    hidden = list(hidden)
    unknown = sorted({str(h) for h in hidden if h is not None and h not in HIDDEN_ATTRIBUTES})
    if unknown:
        raise ValueError(f"hidden: expected {HIDDEN_ATTRIBUTES} or None per chair, got {unknown}")
    chosen = {}
    for attribute in HIDDEN_ATTRIBUTES:
        positions = [i for i, h in enumerate(hidden) if h == attribute]
        if len(positions) < per_attribute:
            raise ValueError(
                f"hidden: expected at least {per_attribute} chairs with a hidden {attribute}, got {len(positions)} "
                f"among {len(hidden)} chairs; generate more"
            )
        chosen[attribute] = positions[:per_attribute]
    return chosen


def image_coverage(samples: torch.Tensor, alternatives: torch.Tensor, true_index: int) -> dict:
    """``coverage_scores`` for every view of one chair.

    Args:
        samples: (P, K, N, 3) the K samples of each of P images of the chair.
        alternatives: (A, N, 3) the chair with each value of its hidden attribute.
        true_index: the index of the chair's own value in ``alternatives``.

    Returns:
        {"coverage": (P,) float64, "best_of_k": (P,) float64 (Chamfer x100 to the true shape),
        "nearest": (P, K) int64, the alternative each sample is nearest to, "best": (P,) int64, the sample nearest
        to the true shape}.

    Raises:
        ValueError: wrong shapes, or ``true_index`` out of range.
    """
    samples, alternatives = torch.as_tensor(samples), torch.as_tensor(alternatives)
    if samples.ndim != 4 or samples.shape[-1] != 3 or 0 in samples.shape:
        raise ValueError(f"samples: expected a non-empty (P, K, N, 3) tensor, got shape {tuple(samples.shape)}")
    if alternatives.ndim != 3 or alternatives.shape[-1] != 3 or alternatives.shape[0] < 2:
        raise ValueError(f"alternatives: expected (A, N, 3) with A >= 2, got shape {tuple(alternatives.shape)}")
    if isinstance(true_index, bool) or not isinstance(true_index, (int, np.integer)):
        raise ValueError(f"true_index: expected an integer, got {true_index!r}")
    if not 0 <= true_index < alternatives.shape[0]:
        raise ValueError(f"true_index: expected 0 <= true_index < {alternatives.shape[0]}, got {true_index}")
    scores = [coverage_scores(image, alternatives, int(true_index)) for image in samples]
    return {
        "coverage": np.array([s["coverage"] for s in scores], dtype=np.float64),
        "best_of_k": np.array([s["best_of_k"] for s in scores], dtype=np.float64),
        "nearest": np.array([s["nearest"] for s in scores], dtype=np.int64),
        "best": np.array([s["best"] for s in scores], dtype=np.int64),
    }


def _interval(values, chairs, seed: int):
    return list(cluster_bootstrap_interval(values, chairs, seed=seed)) if len(values) else None


def summarize_over_chairs(values, azimuth, chairs, phi_o: float = RELEASED["phi_o"], seed: int = 0) -> dict:
    """The mean of a per-image score per azimuth bin and back against front, with 95 % intervals over chairs.

    Args:
        values: (P,) one score per image (its coverage, its best-of-K Chamfer).
        azimuth: (P,) radians.
        chairs: [P] the chair of each image (the bootstrap resamples whole chairs).
        phi_o: radians, the most occluded view (``back_front_masks``).
        seed: the bootstrap's seed.

    Returns:
        {"by_azimuth": ``azimuth_bins`` with "interval": [n_bins] (low, high) or None, "back", "front":
        ``back_front_means``, "interval": {"back", "front"}, "back_minus_front": {"mean", "interval"}: the mean
        over chairs of (a chair's back mean - its front mean), its interval from resampling chairs; None when no
        chair has both}.

    Raises:
        ValueError: the three do not have one entry per image, or there are no back or no front views.
    """
    values, azimuth, chairs = np.asarray(values, dtype=np.float64), np.asarray(azimuth, dtype=np.float64), list(chairs)
    if values.ndim != 1 or azimuth.shape != values.shape or len(chairs) != len(values):
        raise ValueError(
            f"values, azimuth, chairs: expected one entry per image each, got shapes {values.shape}, "
            f"{azimuth.shape} and {len(chairs)} chairs"
        )
    back, front = back_front_masks(azimuth, phi_o)
    if not back.any() or not front.any():
        raise ValueError(f"azimuth: expected back and front views, got {int(back.sum())} and {int(front.sum())}")
    bins = azimuth_bins(azimuth, values)
    width = 2 * np.pi / len(bins["centre_deg"])  # the bins of azimuth_bins, the first centred on 0
    which = np.floor(((azimuth + width / 2) % (2 * np.pi)) / width).astype(int) % len(bins["centre_deg"])
    labels = np.array(chairs, dtype=object)
    bins["interval"] = [_interval(values[which == b], labels[which == b], seed) for b in range(len(bins["centre_deg"]))]
    per_chair = []
    for chair in sorted(set(chairs), key=str):
        mine = labels == chair
        if (mine & back).any() and (mine & front).any():
            per_chair.append(values[mine & back].mean() - values[mine & front].mean())
    return {
        "by_azimuth": bins,
        **back_front_means(values, azimuth, phi_o),
        "interval": {
            "back": _interval(values[back], labels[back], seed),
            "front": _interval(values[front], labels[front], seed),
        },
        "back_minus_front": None
        if not per_chair
        else {"mean": float(np.mean(per_chair)), "interval": list(bootstrap_interval(per_chair, seed=seed))},
    }


def paired_over_chairs(a, b, chairs, seed: int = 0) -> dict:
    """The mean of a - b (paired per image) and its 95 % interval over chairs.

    Args:
        a, b: (P,) the same images' scores by two models (the same image, samples drawn with the same seed).
        chairs: [P] the chair of each image.
        seed: the bootstrap's seed.

    Returns:
        {"mean", "interval": (low, high), "a_above_b": "holds" (a > b beyond the noise), "fails" (a < b) or
        "within the noise" (``statistics.verdict``)}.
    """
    a, b = np.asarray(a, dtype=np.float64), np.asarray(b, dtype=np.float64)
    if a.ndim != 1 or a.shape != b.shape or len(a) == 0:
        raise ValueError(f"a, b: expected two non-empty (P,) arrays of the same images, got {a.shape} and {b.shape}")
    difference = a - b
    interval = cluster_bootstrap_interval(difference, chairs, seed=seed)
    mean = float(difference.mean())
    return {"mean": mean, "interval": list(interval), "a_above_b": verdict(mean, interval)}


@torch.no_grad()
def latent_samples(model, dataset, indices, n_samples: int = SAMPLES, seed: int = 0, batch_size: int = 32) -> dict:
    """mu, sigma and the K sampled latents z of plm for ``dataset[indices]``, the image encoder run once per image.

    Args:
        model: a trained plm ``StageModel`` (Variant I or II), or mhlm (z: its K heads; mu, sigma: their mean and
            standard deviation).
        dataset, indices, n_samples, seed, batch_size: as in ``predict_split``.

    Returns:
        {"mu": (P, k), "sigma": (P, k), "z": (P, K, k), "gt": (P, N, 3), "azimuth": (P,)}. eps is drawn in the
        order ``predict_split`` draws it (one draw for ``pred_sampled``, then the K), so D_P(z[:, j]) is
        ``predict_split(...).samples[:, j]``.
    """
    n_samples = check_positive_int(n_samples, "n_samples")
    model.eval()
    generator = torch.Generator().manual_seed(seed)
    parts = {"mu": [], "sigma": [], "z": [], "gt": [], "azimuth": []}
    chunks = [list(indices[start : start + batch_size]) for start in range(0, len(indices), batch_size)]
    for batch in collated_batches(dataset, chunks):
        out = model({"image": batch["image"]}, sample=False, decode=False)
        if out.hypotheses is not None:  # mhlm: its K heads are its samples (predict_split's order)
            z = out.hypotheses
        else:  # z = mu + eps * sigma, eps as ProbabilisticImageEncoder draws it; the first draw is pred_sampled's
            eps = [torch.randn(out.mu.shape, generator=generator, dtype=out.mu.dtype) for _ in range(1 + n_samples)]
            z = torch.stack([out.mu + e.to(out.mu.device) * out.sigma for e in eps[1:]], dim=1)
        for key, value in (("mu", out.mu), ("sigma", out.sigma), ("z", z)):
            parts[key].append(value)
        parts["gt"].append(batch["points"])
        parts["azimuth"].append(batch["azimuth"])
    return {name: torch.cat(values) for name, values in parts.items()}


def chair_seed(seed: int, model_id: str) -> int:
    """The seed of one chair's samples: from the study's seed and the chair's id, so that scoring a few chairs
    gives each the samples it has in the whole study."""
    return int(hashlib.sha256(f"{seed}:{model_id}".encode()).hexdigest()[:8], 16)


def latent_spread(z, mu, sigma, z_true, z_other) -> dict:
    """The K samples' spread towards another alternative, and orthogonal to it.

    Args:
        z: (P, K, k) sampled latents z = mu + eps * sigma of P images.
        mu: (P, k) their mean.
        sigma: (P, k) their predicted standard deviation.
        z_true: (k,) z_P = E_P(the true alternative's cloud).
        z_other: (k,) z_P of another alternative.

    Returns:
        (P,) float64 arrays, u the unit vector from z_true to z_other:
        "distance": ||z_other - z_true||;
        "length": sqrt(mean over K of |z - mu|^2), the noise's whole length (about sqrt(k) sigma);
        "along": sqrt(mean over K of ((z - mu) . u)^2), the samples' spread along u;
        "orthogonal": sqrt(mean over K of |(z - mu) orthogonal to u|^2 / (k - 1)), per dimension, so it compares
        with "along" (equal for isotropic noise);
        "sigma_along": sqrt(sum_j sigma_j^2 u_j^2), the predicted sigma along u;
        "needed": (z_other - mu) . u, the distance along u from mu to the other alternative: the sigma along u a
        one-sigma draw would need to reach it;
        "position": (mu - z_true) . u / distance, where mu lies on the way (0: the true z_P, 1: the other's).

    Raises:
        ValueError: shapes that do not fit, k < 2, or z_other equal to z_true.
    """
    z, mu, sigma = (torch.as_tensor(x, dtype=torch.float64) for x in (z, mu, sigma))
    z_true, z_other = torch.as_tensor(z_true, dtype=torch.float64), torch.as_tensor(z_other, dtype=torch.float64)
    if z.ndim != 3 or z.shape[2] < 2 or 0 in z.shape:
        raise ValueError(f"z: expected a non-empty (P, K, k) tensor with k >= 2, got shape {tuple(z.shape)}")
    p, _, k = z.shape
    for name, value in (("mu", mu), ("sigma", sigma)):
        if tuple(value.shape) != (p, k):
            raise ValueError(f"{name}: expected shape {(p, k)} (one per image of z), got {tuple(value.shape)}")
    for name, value in (("z_true", z_true), ("z_other", z_other)):
        if tuple(value.shape) != (k,):
            raise ValueError(f"{name}: expected shape {(k,)}, got {tuple(value.shape)}")
    distance = torch.linalg.vector_norm(z_other - z_true)
    if distance <= 0:
        raise ValueError("z_other: expected another alternative's z_P than z_true, got the same point")
    u = (z_other - z_true) / distance
    noise = z - mu[:, None, :]  # (P, K, k)
    along = noise @ u  # (P, K)
    orthogonal = noise - along[..., None] * u
    return {
        "distance": np.full(p, float(distance)),
        "length": noise.pow(2).sum(dim=2).mean(dim=1).sqrt().numpy(),
        "along": along.pow(2).mean(dim=1).sqrt().numpy(),
        "orthogonal": (orthogonal.pow(2).sum(dim=2).mean(dim=1) / (k - 1)).sqrt().numpy(),
        "sigma_along": (sigma.pow(2) @ u.pow(2)).sqrt().numpy(),
        "needed": ((z_other - mu) @ u).numpy(),
        "position": (((mu - z_true) @ u) / distance).numpy(),
    }


MECHANISM_KEYS = ("distance", "length", "along", "orthogonal", "sigma_along", "needed", "position")


def _mean_and_interval(values, chairs, seed: int) -> dict:
    values = np.asarray(values, dtype=np.float64)
    return {"mean": float(values.mean()), "interval": _interval(values, chairs, seed)}


def mechanism_summary(rows: dict, chairs, seed: int = 0) -> dict:
    """``latent_spread``'s numbers over the (image, other alternative) pairs of some chairs.

    Args:
        rows: {key of ``latent_spread``: (R,)} for R (back image, other alternative) pairs.
        chairs: [R] the chair of each pair.
        seed: the bootstrap's seed.

    Returns:
        {key: {"mean", "interval"}} with the 95 % interval over chairs, and the ratios per pair
        "along_over_orthogonal" (1 for isotropic noise) and "needed_over_sigma_along" (how many predicted
        sigmas away the other alternative is along u), each {"mean", "interval"}.
    """
    missing = [key for key in MECHANISM_KEYS if key not in rows]
    if missing:
        raise ValueError(f"rows: expected the keys {MECHANISM_KEYS} of latent_spread, missing {missing}")
    summary = {key: _mean_and_interval(rows[key], chairs, seed) for key in MECHANISM_KEYS}
    ratios = {
        "along_over_orthogonal": np.asarray(rows["along"]) / np.asarray(rows["orthogonal"]),
        "needed_over_sigma_along": np.asarray(rows["needed"]) / np.asarray(rows["sigma_along"]),
    }
    summary.update({name: _mean_and_interval(values, chairs, seed) for name, values in ratios.items()})
    return summary


VARIANTS = {"Variant II": "plm", "Variant I": "plm-lambda0"}
PAIRS = (("Variant II", "Variant I"),)  # the paired differences a study reports, a - b


def _rounded(values, digits: int = 6) -> list:
    return [round(float(v), digits) for v in values]


def _chair_scores(models: dict, outputs: dict, latents: dict, mine: slice, back: np.ndarray, alt: dict) -> tuple:
    """One chair's images: (per variant {"coverage", "best_of_k", "nearest"} of ``image_coverage``, per variant
    {key of ``latent_spread``: [values]} over its back views and the other alternatives)."""
    clouds = torch.as_tensor(alt["clouds"], dtype=torch.float32)
    others = [other for other in range(len(alt["values"])) if other != alt["true"]]
    scores, rows = {}, {}
    for name, model in models.items():
        scores[name] = image_coverage(outputs[name].samples[mine], clouds, alt["true"])
        z_alternatives = model.point_encoder(clouds)  # (A, k): z_P by E_P, the frozen autoencoder's
        here = {key: value[mine][back] for key, value in latents[name].items()}
        rows[name] = {key: [] for key in MECHANISM_KEYS}
        for other in others:
            spread = latent_spread(
                here["z"], here["mu"], here["sigma"], z_alternatives[alt["true"]], z_alternatives[other]
            )
            for key in MECHANISM_KEYS:
                rows[name][key].extend(spread[key].tolist())
    return scores, rows


def _group_section(
    per_image: dict, sigma: dict, azimuth, labels, mask, n_values: list, phi_o: float, seed: int, pairs=PAIRS
):
    """Coverage, best-of-K and sigma of the images in ``mask`` per variant, and the paired differences: "difference"
    of the first pair (Variant II - Variant I), "differences" {"a - b"} of every pair."""
    back, front = back_front_masks(azimuth, phi_o)
    section = {"chairs": len(n_values), "single_answer": float(np.mean([1 / a for a in n_values]))}
    for name in per_image:
        section[name] = {
            metric: summarize_over_chairs(per_image[name][metric][mask], azimuth[mask], labels[mask], phi_o, seed)
            for metric in ("coverage", "best_of_k")
        }
        section[name]["sigma"] = back_front_means(sigma[name][mask], azimuth[mask], phi_o)
    section["differences"] = {
        f"{a} - {b}": {
            metric: {
                side: paired_over_chairs(
                    per_image[a][metric][mask & where], per_image[b][metric][mask & where], labels[mask & where], seed
                )
                for side, where in (("back", back), ("front", front), ("all", np.ones_like(back)))
            }
            for metric in ("coverage", "best_of_k")
        }
        for a, b in pairs
    }
    section["difference"] = section["differences"][f"{pairs[0][0]} - {pairs[0][1]}"]
    return section


def slot_summary(nearest: np.ndarray, best: np.ndarray, true: np.ndarray) -> dict:
    """Which of the K sample slots carry an answer (the collapse check of a multi-hypothesis model).

    Args:
        nearest: (P, K) the alternative each sample is nearest to. best: (P,) the sample nearest to the true
            shape. true: (P,) the true alternative of each image.

    Returns:
        {"wins": [K] the share of images whose best sample is slot j, "on_other": [K] the share of images whose
        slot j is nearest to another alternative than the true one, "slots_winning", "slots_on_other": how many
        slots ever do so}. For plm the slots are exchangeable draws (shares about 1/K each); for mhlm slot j is
        head j: a head that never wins and never lands on another answer is dead.
    """
    nearest, best, true = np.asarray(nearest), np.asarray(best), np.asarray(true)
    k = nearest.shape[1]
    wins = np.bincount(best, minlength=k) / max(len(best), 1)
    on_other = (nearest != true[:, None]).mean(axis=0) if len(best) else np.zeros(k)
    return {
        "wins": _rounded(wins),
        "on_other": _rounded(on_other),
        "slots_winning": int((wins > 0).sum()),
        "slots_on_other": int((on_other > 0).sum()),
    }


@torch.no_grad()
def ambiguity_study(
    load_stage,
    dataset,
    chairs: dict,
    alternatives,
    n_samples: int = SAMPLES,
    seed: int = 0,
    phi_o=RELEASED["phi_o"],
    variants: dict = VARIANTS,
    pairs=PAIRS,
) -> dict:
    """Coverage, best-of-K and the latent mechanism of Variant II and Variant I on the ambiguity set.

    Args:
        load_stage: stage name ("plm", "plm-lambda0") -> trained StageModel.
        dataset: the set's val split (an ``InMemoryShapeNet`` or ``ShapeNetDataset``).
        chairs: {"base": [model indices of ``dataset.models``], "arms": [...]}: the chairs of each hidden
            attribute (``select_ambiguous``); every view of each is scored.
        alternatives: (model record of ``dataset.models``, n_points) -> {"attribute", "values", "true", "clouds":
            (A, n_points, 3)} (``synthetic.shapenet.alternatives_of`` with the data root bound).
        n_samples: K. seed: the bootstrap's seed, and with each chair's id the seed of its samples (``chair_seed``).
            phi_o: radians, the most occluded view.
        variants: {name in the result: what ``load_stage`` loads} (default: the shipped Variant II and I; a
            multi-hypothesis model's samples are its K heads). pairs: the paired differences (a, b) to report, of
            names in ``variants``; "difference" is the first.

    Returns:
        {"samples", "seed", "phi_o_deg", "images", "back_views", "front_views", per attribute and "all":
        {"chairs", "single_answer", per variant {"coverage", "best_of_k": ``summarize_over_chairs``, "sigma":
        back / front means of sigma averaged over the k dimensions}, "difference": {"coverage", "best_of_k":
        Variant II - Variant I per image, ``paired_over_chairs``, on "back", "front" and "all" views (its
        "a_above_b": Variant II above Variant I; for best-of-K lower is better)}}, "mechanism": {attribute:
        {variant: ``mechanism_summary`` of the back views}}, "per_chair": [{"model_id", "attribute", "values",
        "true", "views", per variant {"coverage", "best_of_k": [per view], "nearest_back": [how many samples of
        the back views are nearest to each alternative]}}]}.

    Raises:
        ValueError: ``chairs`` names another attribute or a model the dataset lacks, or a chair's alternatives
            disagree with it (another attribute; a true alternative that is not its ground truth).
    """
    n_samples = check_positive_int(n_samples, "n_samples")
    items_of = {}
    for index, (model, _) in enumerate(dataset.items):
        items_of.setdefault(model, []).append(index)
    order = [(attribute, model) for attribute in HIDDEN_ATTRIBUTES for model in chairs.get(attribute, [])]
    if set(chairs) - set(HIDDEN_ATTRIBUTES) or not order or any(model not in items_of for _, model in order):
        raise ValueError(
            f"chairs: expected model indices of the dataset under {HIDDEN_ATTRIBUTES}, got {sorted(chairs)}"
        )
    indices = [index for _, model in order for index in items_of[model]]
    unknown = [name for pair in pairs for name in pair if name not in variants]
    if unknown or not pairs:
        raise ValueError(f"pairs: expected at least one pair of names in variants {list(variants)}, got {pairs}")
    models = {name: load_stage(stage) for name, stage in variants.items()}
    first = next(iter(variants))
    outputs, latents = {}, {}
    for name, net in models.items():
        parts = [  # each chair's samples from its own seed: the same with or without the other chairs
            latent_samples(
                net, dataset, items_of[model], n_samples, chair_seed(seed, dataset.models[model]["model_id"])
            )
            for _, model in order
        ]
        latents[name] = {key: torch.cat([part[key] for part in parts]) for key in ("mu", "sigma", "z")}
        outputs[name] = SimpleNamespace(
            samples=torch.cat([decode_latents(net, chunk) for chunk in latents[name]["z"].split(32)]),
            **{key: torch.cat([part[key] for part in parts]) for key in ("gt", "azimuth")},
        )
    azimuth = outputs[first].azimuth.numpy().astype(np.float64)
    back, front = back_front_masks(azimuth, phi_o)

    per_image = {name: {"coverage": [], "best_of_k": []} for name in variants}
    slots = {name: {"nearest": [], "best": [], "true": []} for name in variants}
    rows = {
        (attribute, name): {key: [] for key in MECHANISM_KEYS} for attribute in HIDDEN_ATTRIBUTES for name in variants
    }
    row_chairs = {attribute: [] for attribute in HIDDEN_ATTRIBUTES}
    attribute_of, chair_of, per_chair, start = [], [], [], 0
    for attribute, model in order:
        record, n_views = dataset.models[model], len(items_of[model])
        mine, start = slice(start, start + n_views), start + n_views
        alt = alternatives(record, outputs[first].samples.shape[2])
        if alt is None or alt["attribute"] != attribute:
            raise ValueError(
                f"chairs: model {record['model_id']} is listed with a hidden {attribute}, but its alternatives say "
                f"{None if alt is None else alt['attribute']}"
            )
        gap = float((torch.as_tensor(alt["clouds"][alt["true"]]) - outputs[first].gt[mine][0]).abs().max())
        if gap > 1e-5:
            raise ValueError(f"alternatives: the true alternative of {record['model_id']} is not its ground truth")
        scores, chair_rows = _chair_scores(models, outputs, latents, mine, back[mine], alt)
        entry = {
            "model_id": record["model_id"],
            "attribute": attribute,
            "values": list(alt["values"]),
            "true": int(alt["true"]),
            "views": [dataset.items[i][1] for i in items_of[model]],
        }
        for name in variants:
            per_image[name]["coverage"].append(scores[name]["coverage"])
            slots[name]["nearest"].append(scores[name]["nearest"][back[mine]])
            slots[name]["best"].append(scores[name]["best"][back[mine]])
            slots[name]["true"].append(np.full(int(back[mine].sum()), alt["true"]))
            per_image[name]["best_of_k"].append(scores[name]["best_of_k"])
            nearest = scores[name]["nearest"][back[mine]].reshape(-1)
            entry[name] = {
                "coverage": _rounded(scores[name]["coverage"]),
                "best_of_k": _rounded(scores[name]["best_of_k"]),
                "nearest_back": np.bincount(nearest, minlength=len(alt["values"])).tolist(),
            }
            for key in MECHANISM_KEYS:
                rows[(attribute, name)][key] += chair_rows[name][key]
        row_chairs[attribute] += [record["model_id"]] * len(chair_rows[first]["along"])
        attribute_of += [attribute] * n_views
        chair_of += [record["model_id"]] * n_views
        per_chair.append(entry)

    per_image = {name: {key: np.concatenate(v) for key, v in scores.items()} for name, scores in per_image.items()}
    sigma = {name: latents[name]["sigma"].mean(dim=1).numpy().astype(np.float64) for name in variants}
    attribute_of, labels = np.array(attribute_of), np.array(chair_of, dtype=object)
    result = {
        "samples": n_samples,
        "seed": seed,
        "phi_o_deg": float(np.degrees(phi_o)),
        "images": len(indices),
        "back_views": int(back.sum()),
        "front_views": int(front.sum()),
        "variants": list(variants),
        "pairs": [list(pair) for pair in pairs],
    }
    for group in (*HIDDEN_ATTRIBUTES, "all"):
        mask = np.ones(len(indices), dtype=bool) if group == "all" else attribute_of == group
        if mask.any():
            n_values = [len(entry["values"]) for entry in per_chair if group in ("all", entry["attribute"])]
            result[group] = _group_section(per_image, sigma, azimuth, labels, mask, n_values, phi_o, seed, pairs)
    result["mechanism"] = {
        attribute: {name: mechanism_summary(rows[(attribute, name)], row_chairs[attribute], seed) for name in variants}
        for attribute in HIDDEN_ATTRIBUTES
        if row_chairs[attribute]
    }
    result["slots"] = {
        name: slot_summary(*(np.concatenate(slots[name][key]) for key in ("nearest", "best", "true")))
        for name in variants
    }
    result["per_chair"] = per_chair
    return result


def study_verdicts(study: dict) -> dict:
    """The verdicts the study's intervals give, per attribute and variant, plainly.

    Args:
        study: ``ambiguity_study``'s result.

    Returns:
        {group: {variant: {"back_above_front": the coverage's back - front per chair,
        "back_above_single_answer": the back coverage against 1/A, "best_of_k_back_below_front"}, "variant_ii_above_i":
        the back views' paired coverage difference, "variant_ii_best_of_k_below_i": the same for best-of-K (lower
        is better)}}: each "holds", "fails" or "within the noise" (``statistics.verdict``).
    """
    verdicts = {}
    for group in (*HIDDEN_ATTRIBUTES, "all"):
        if group not in study:
            continue
        section, out = study[group], {}
        for name in study.get("variants", VARIANTS):
            coverage, best = section[name]["coverage"], section[name]["best_of_k"]
            low, high = coverage["interval"]["back"]
            margin = coverage["back"] - section["single_answer"]
            out[name] = {
                "back_above_front": verdict(
                    coverage["back_minus_front"]["mean"], coverage["back_minus_front"]["interval"]
                ),
                "back_above_single_answer": verdict(
                    margin, (low - section["single_answer"], high - section["single_answer"])
                ),
                "best_of_k_back_below_front": verdict(
                    -best["back_minus_front"]["mean"], [-x for x in best["back_minus_front"]["interval"][::-1]]
                ),
            }
        difference = section["difference"]
        out["variant_ii_above_i"] = difference["coverage"]["back"]["a_above_b"]
        best = difference["best_of_k"]["back"]
        out["variant_ii_best_of_k_below_i"] = verdict(-best["mean"], [-x for x in best["interval"][::-1]])
        out["pairs"] = {
            label: {
                "coverage_back_above": pair["coverage"]["back"]["a_above_b"],
                "best_of_k_back_below": verdict(
                    -pair["best_of_k"]["back"]["mean"], [-x for x in pair["best_of_k"]["back"]["interval"][::-1]]
                ),
            }
            for label, pair in section.get("differences", {}).items()
        }
        verdicts[group] = out
    return verdicts
