"""Reproduce the paper's experiments at course scale on the synthetic dataset.

    python -m lmnet_lib.reproduce --data DATA --out RESULTS [--quick] [--seeds 0 1 2]

1. Data: if DATA is missing or empty, the synthetic dataset is generated
   there first (``lmnet_lib.synthetic.make_dataset``, preset ``small``, or
   ``tiny`` with --quick); an existing folder is used as it is. Its images are
   decoded once and held in memory (``data.InMemoryShapeNet``) for every stage.
2. Trains every stage (course config, ``course_train_config``) into
   ``RESULTS/runs/``: ae, baseline, lm-chamfer, lm-l2, lm-l1, plm (chairs) and
   plm with lambda 0 (Variant I). A re-run resumes / reuses finished stages.
   Each stage keeps the checkpoint with the best validation Chamfer, measured
   on a subset spread over every category and model of the val split.
3. Evaluates on the val split by the paper's protocol
   (``lmnet_lib.metrics.evaluate``: box normalisation, 1024 points, ICP,
   Chamfer and exact EMD, x100) and writes, next to the paper's numbers:

   - Table 1 (AE, Baseline, LM-Chamfer, LM-L2, LM-L1: Chamfer, EMD), the mean
     over categories of the per-category means, as the paper's mean row,
     with the mean over images beside it,
   - Table 2 (latent matching errors L1, L2 against z_P, x100),
   - the per-category table,
   - the diversity results: mean sigma per azimuth bin, spread of K sampled
     reconstructions per azimuth bin (mean pairwise Chamfer), back / front
     ratio, Variant II vs Variant I on chairs (each scored on one sampled z,
     as the released evaluation does, and on z = mu),
   - the hidden-attribute coverage: for val chairs whose base or arms are
     hidden from behind, which of the alternatives (the same chair with each
     value of the hidden attribute) the K samples land nearest to, per
     azimuth bin, for both variants,
   - ``findings``: which of the paper's findings held here, computed from
     the numbers,

   as ``results.json`` and ``results.md``, plus PNG figures.
4. ``--seeds 0 1 2`` runs steps 2-3 once per seed (``RESULTS/seed<s>/``) and
   writes the mean and standard deviation of every number to RESULTS; each
   finding is then judged on the seed means and says whether its margin is
   larger than the spread over seeds. Seed s trains with seed 1024 + s (1024
   is the released code's seed) and evaluates with seed s.

Budget (2 cores): the full run uses the ``small`` preset (700 models); see
the report at the end of results.md for the measured time of each part.
"""

from __future__ import annotations

import argparse
import itertools
import json
import math
import statistics
import sys
import time
from pathlib import Path

import numpy as np
import torch

from .config import ModelConfig, course_config, course_train_config, tiny_config
from .fileio import write_text_atomic
from .geometry import ground_truth_clouds
from .losses import azimuth_difference, target_sigma
from .metrics import evaluate, table_chamfer
from .train import load_model, run_name, train_stage

TABLE1_STAGES = {"AE": "ae", "Baseline": "baseline", "LM-Chamfer": "lm-chamfer", "LM-L2": "lm-l2", "LM-L1": "lm-l1"}
PAPER_TABLE1 = {
    "AE": {"chamfer": 4.46, "emd": 6.53},
    "Baseline": {"chamfer": 5.78, "emd": 9.20},
    "LM-Chamfer": {"chamfer": 5.99, "emd": 7.82},
    "LM-L2": {"chamfer": 5.54, "emd": 7.20},
    "LM-L1": {"chamfer": 5.40, "emd": 7.00},
}
# Table 2, "scaled by 0.01": rows are the error measured, columns the variant.
PAPER_TABLE2 = {
    "LM-Chamfer": {"l2": 56.7, "l1": 14.02},
    "LM-L2": {"l2": 1.32, "l1": 1.34},
    "LM-L1": {"l2": 1.38, "l1": 1.29},
}
PAPER_VARIANTS = {"Variant I": {"chamfer": 6.48, "emd": 8.10}, "Variant II": {"chamfer": 6.45, "emd": 8.04}}
STAGE_ORDER = ("ae", "baseline", "lm-chamfer", "lm-l2", "lm-l1", "plm", "plm-lambda0")
FRONT_BACK_HALF_WIDTH = math.radians(30.0)  # "back": within 30 deg of phi_o, "front": within 30 deg of the opposite view
RELEASED_SEED = 1024  # the released code seeds python, numpy and TF with 1024


def _settings(quick: bool) -> dict:
    """What the full and the quick run do."""
    if quick:
        return {"preset": "tiny", "model_config": tiny_config(), "epochs": {"ae": 2, "plm": 1, "other": 1},
                "steps_per_epoch": 3, "batch_size": 8, "val_max_items": 16, "eval_views": "rotate",
                "eval_max_models": 1, "eval_max_items": 3, "diversity_views": (0, 6, 12, 18), "diversity_max_models": 2, "samples": 3}
    return {"preset": "small", "model_config": course_config(), "epochs": None, "steps_per_epoch": None,
            "batch_size": 32, "val_max_items": 256, "eval_views": "rotate", "eval_max_models": None, "eval_max_items": None,
            "diversity_views": None, "diversity_max_models": None, "samples": 5}


def _train_config(stage: str, settings: dict, lambda_div=None, seed: int = 0):
    config = course_train_config(stage).replace(batch_size=settings["batch_size"], val_max_items=settings["val_max_items"],
                                                steps_per_epoch=settings["steps_per_epoch"], seed=RELEASED_SEED + seed)
    if settings["epochs"] is not None:
        config = config.replace(epochs=settings["epochs"].get(stage, settings["epochs"]["other"]))
    if lambda_div is not None:
        config = config.replace(lambda_div=lambda_div)
    return config


def ensure_dataset(data_root: Path, preset: str, progress: bool, workers: int) -> bool:
    """Generate the synthetic dataset if ``data_root`` is missing or empty; True if generated."""
    if data_root.is_dir() and any(data_root.iterdir()):
        return False
    from .synthetic import make_dataset

    make_dataset(data_root, preset=preset, workers=workers, progress=progress)
    return True


def _dataset_preset(data_root: Path, default: str) -> str:
    """The preset recorded in a synthetic dataset's manifest.json ("real/unknown" without one)."""
    manifest = data_root / "manifest.json"
    if not manifest.is_file():
        return "real/unknown"
    try:
        return str(json.loads(manifest.read_text(encoding="utf-8")).get("preset", default))
    except ValueError:
        return default


# ---------------------------------------------------------------- predictions on val


def _subset(dataset, views, max_models):
    """Item indices of the first ``max_models`` models, only ``views``."""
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


def _per_category_subset(dataset, views, max_models):
    """Like ``_subset`` but ``max_models`` per category.

    views="rotate": one view per model, view (7 * model) % n_views, so the
    evaluated images still cover all azimuths.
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


def _batches(indices, size=32):
    for start in range(0, len(indices), size):
        yield indices[start:start + size]


def _collate(dataset, indices):
    if hasattr(dataset, "batch"):  # InMemoryShapeNet: one indexing per batch
        return dataset.batch(indices)
    items = [dataset[i] for i in indices]
    return {
        "image": torch.stack([item["image"] for item in items]),
        "points": torch.stack([item["points"] for item in items]),
        "azimuth": torch.tensor([item["azimuth"] for item in items]),
        "category": [item["category"] for item in items],
    }


@torch.no_grad()
def predict_split(model, dataset, indices, n_samples: int = 0, seed: int = 0) -> dict:
    """Predictions of a StageModel for ``dataset[indices]``.

    Returns {"pred": (P, N, 3), "gt": (P, N, 3), "category": [P], "azimuth": (P,),
    "z": (P, k), "z_points": (P, k) (latent stages), and for plm "sigma": (P,)
    mean sigma, "pred_sampled": (P, N, 3) decoded from one z = mu + eps * sigma
    (what the released evaluation scores), "samples": (P, n_samples, N, 3)
    (n_samples > 0) from further draws}. "pred" is decoded from z = mu.
    eps comes from a generator seeded with ``seed``: same seed, same samples.
    """
    model.eval()
    generator = torch.Generator().manual_seed(seed)
    parts = {"pred": [], "gt": [], "category": [], "azimuth": [], "z": [], "z_points": [], "sigma": [],
             "pred_sampled": [], "samples": []}
    encoder = model.point_encoder if hasattr(model, "point_encoder") else None
    for chunk in _batches(indices):
        batch = _collate(dataset, chunk)
        out = model(batch, sample=False)
        parts["pred"].append(out["points"])
        parts["gt"].append(batch["points"])
        parts["category"] += batch["category"]
        parts["azimuth"].append(batch["azimuth"])
        parts["z"].append(out["z"])
        if encoder is not None:
            parts["z_points"].append(encoder(batch["points"]))
        if "sigma" in out:
            parts["sigma"].append(out["sigma"].mean(dim=1))
            draws = [model.decoder(model.image_encoder(batch["image"], generator=generator)[0]) for _ in range(1 + n_samples)]
            parts["pred_sampled"].append(draws[0])
            if n_samples:
                parts["samples"].append(torch.stack(draws[1:], dim=1))
    result = {key: torch.cat(value) if value and isinstance(value[0], torch.Tensor) else value for key, value in parts.items()}
    return result


def mean_pairwise_chamfer(samples: torch.Tensor) -> np.ndarray:
    """Spread of K reconstructions per image: (P, K, N, 3) -> (P,).

    Mean over the K(K-1)/2 pairs of the table's Chamfer (box-normalised,
    Euclidean, mean per direction) x100, without ICP.
    """
    pairs = list(itertools.combinations(range(samples.shape[1]), 2))
    values = torch.zeros(samples.shape[0], dtype=torch.float64)
    for a, b in pairs:
        values += table_chamfer(samples[:, a], samples[:, b]).double()
    return (values / len(pairs)).numpy()


def azimuth_bins(azimuth: np.ndarray, values: np.ndarray, n_bins: int = 12) -> dict:
    """Mean of ``values`` per azimuth bin (bins centred on 0, 30, ... deg)."""
    azimuth, values = np.asarray(azimuth, dtype=np.float64), np.asarray(values, dtype=np.float64)
    width = 2 * math.pi / n_bins
    index = np.floor(((azimuth + width / 2) % (2 * math.pi)) / width).astype(int) % n_bins
    centres = [round(math.degrees(i * width), 1) for i in range(n_bins)]
    means = [float(values[index == i].mean()) if (index == i).any() else None for i in range(n_bins)]
    counts = [int((index == i).sum()) for i in range(n_bins)]
    return {"centre_deg": centres, "mean": means, "count": counts}


def table1_row(pred: torch.Tensor, gt: torch.Tensor, categories=None, seed: int = 0, workers: int = 2) -> dict:
    """One Table 1 entry by the paper's protocol.

    pred: (P, N, 3), gt: (P, M, 3); categories: optional list of P names.
    Scores every pair with ``metrics.evaluate`` (box normalisation, 1024
    points, ICP, Chamfer and exact EMD, x100). Returns {"chamfer", "emd":
    the mean over categories of the per-category means, as the paper's mean
    row (5.40 = 70.19 / 13), "chamfer_items", "emd_items": the mean over the
    P pairs, "items": P}, and with ``categories`` also "per_category":
    {name: {"chamfer", "emd", "items"}}. Without ``categories`` all pairs
    are one category, and both means are the same.
    """
    scores = evaluate(pred, gt, n_points=1024, align=True, seed=seed, emd_method="exact", workers=workers)
    if categories is not None and len(categories) != pred.shape[0]:
        raise ValueError(f"categories: expected {pred.shape[0]} names (one per prediction), got {len(categories)}")
    names = np.asarray(["all"] * pred.shape[0] if categories is None else categories)
    per_category = {c: {"chamfer": float(scores["chamfer"][names == c].mean()), "emd": float(scores["emd"][names == c].mean()),
                        "items": int((names == c).sum())} for c in sorted(set(names.tolist()))}
    row = {"chamfer": float(np.mean([v["chamfer"] for v in per_category.values()])),
           "emd": float(np.mean([v["emd"] for v in per_category.values()])),
           "chamfer_items": float(scores["chamfer"].mean()), "emd_items": float(scores["emd"].mean()),
           "items": int(pred.shape[0])}
    if categories is not None:
        row["per_category"] = per_category
    return row


def latent_errors(z_image: torch.Tensor, z_points: torch.Tensor) -> dict:
    """One Table 2 column: (P, k), (P, k) -> {"l1", "l2"}.

    Means over images and latent dims (the released reduction), x100: the
    paper's "scaled by 0.01".
    """
    diff = z_image - z_points
    return {"l1": float(diff.abs().mean() * 100), "l2": float((diff ** 2).mean() * 100)}


def back_front_masks(azimuth, phi_o: float = math.pi, half_width: float = FRONT_BACK_HALF_WIDTH):
    """(P,) radians -> (back, front) boolean arrays.

    back: within ``half_width`` of phi_o (the most occluded view); front:
    within ``half_width`` of phi_o + 180 deg. Both wrap around the circle.
    """
    azimuth = np.asarray(azimuth, dtype=np.float64)
    back = np.abs([azimuth_difference(a, phi_o) for a in azimuth]) <= half_width
    front = np.abs([azimuth_difference(a, phi_o + math.pi) for a in azimuth]) <= half_width
    return np.asarray(back, dtype=bool).reshape(-1), np.asarray(front, dtype=bool).reshape(-1)


def back_front_ratio(values, azimuth, phi_o: float = math.pi):
    """Mean of ``values`` (P,) over back views / mean over front views.

    None when there are no back or no front views or the front mean is not
    positive.
    """
    values = np.asarray(values, dtype=np.float64)
    back, front = back_front_masks(azimuth, phi_o)
    if not back.any() or not front.any() or values[front].mean() <= 0:
        return None
    return float(values[back].mean() / values[front].mean())


def back_front_means(values, azimuth, phi_o: float = math.pi) -> dict:
    """{"back", "front"}: the mean of ``values`` (P,) over back and front views (None if none)."""
    values = np.asarray(values, dtype=np.float64)
    back, front = back_front_masks(azimuth, phi_o)
    return {"back": float(values[back].mean()) if back.any() else None,
            "front": float(values[front].mean()) if front.any() else None}


# ---------------------------------------------------------------- hidden-attribute coverage


def hidden_attribute(attributes: dict):
    """(attribute, values) a chair hides from behind, or None.

    A floor-length back hides the base (tests/test_shapes.py shows the
    back-view pixels are the same for every base); a seat-to-top ("solid")
    back hides open armrests, so "none" and "open" look alike from behind.
    """
    from .shapes import attribute_names

    styles = attribute_names("chair")["styles"]
    if attributes["back"] == "to_floor":
        return "base", list(styles["base"])
    if attributes["back"] == "solid" and attributes["arms"] in ("none", "open"):
        return "arms", ["none", "open"]
    return None


def read_attributes(data_root, synset: str, model_id: str):
    """The attributes.json the synthetic writer stores with each model (None on real data)."""
    path = Path(data_root) / "ShapeNetCore" / synset / model_id / "attributes.json"
    if not path.is_file():
        return None
    return json.loads(path.read_text(encoding="utf-8"))


def alternative_clouds(record: dict, attribute: str, values: list, n_points: int) -> torch.Tensor:
    """(A, n_points, 3) ground truths of the same chair with each value of ``attribute``.

    record: an attributes.json ({"category", "seed", "attributes"}); each
    alternative is sampled like the dataset's clouds (same seed).
    """
    from .shapes import build_mesh

    attributes = {key: tuple(value) if isinstance(value, list) else value for key, value in record["attributes"].items()}
    clouds = []
    for value in values:
        mesh = build_mesh(record["category"], dict(attributes, **{attribute: value}))
        clouds.append(torch.from_numpy(ground_truth_clouds(mesh, seed=record["seed"])[n_points]).float())
    return torch.stack(clouds)


def coverage_scores(samples: torch.Tensor, alternatives: torch.Tensor, true_index: int) -> dict:
    """How K samples of one image spread over the alternatives of a hidden attribute.

    samples: (K, N, 3); alternatives: (A, N, 3), alternatives[true_index] is
    the true shape. Each sample is assigned to the alternative nearest to it
    by the table's Chamfer. Returns {"coverage": the share of the A
    alternatives that some sample is nearest to (1/A: one answer; 1: all
    covered), "best_of_k": min over samples of Chamfer x100 to the true
    shape, "nearest": [K] alternative indices}.
    """
    k, a = samples.shape[0], alternatives.shape[0]
    distance = table_chamfer(samples.repeat_interleave(a, dim=0), alternatives.repeat(k, 1, 1)).view(k, a)
    nearest = distance.argmin(dim=1)
    return {"coverage": len(set(nearest.tolist())) / a, "best_of_k": float(distance[:, true_index].min()),
            "nearest": nearest.tolist()}


def alternatives_of(data_root, model: dict, n_points: int):
    """The hidden-attribute alternatives of one val model (a dataset record), or None.

    Returns {"attribute", "values", "true" (index of the model's own value),
    "clouds": (A, n_points, 3)}; None for a model without a hidden attribute
    or without attributes.json (real data).
    """
    record = read_attributes(data_root, model["synset"], model["model_id"])
    if record is None or record.get("category") != "chair":
        return None
    hidden = hidden_attribute(record["attributes"])
    if hidden is None:
        return None
    attribute, values = hidden
    return {"attribute": attribute, "values": values, "true": values.index(record["attributes"][attribute]),
            "clouds": alternative_clouds(record, attribute, values, n_points)}


def hidden_attribute_coverage(data_root, dataset, indices, samples_by_variant: dict, azimuth, phi_o: float) -> dict | None:
    """Coverage and best-of-K of each variant's samples, per azimuth bin and back / front.

    dataset / indices: the chair items whose samples are in
    ``samples_by_variant`` ({name: (P, K, N, 3)}, in the order of indices).
    Only chairs with a hidden attribute (``hidden_attribute``) count.
    Returns None when no evaluated chair has one (or the data has no
    attributes.json, as real ShapeNet).
    """
    n_points = next(iter(samples_by_variant.values())).shape[2]
    per_model, chosen = {}, []  # model index -> alternatives (built once per model)
    for position, index in enumerate(indices):
        model = dataset.items[index][0]
        if model not in per_model:
            per_model[model] = alternatives_of(data_root, dataset.models[model], n_points)
        if per_model[model] is not None:
            chosen.append((position, per_model[model]))
    if not chosen:
        return None
    azimuth = np.asarray(azimuth, dtype=np.float64)[[position for position, _ in chosen]]
    result = {"images": len(chosen), "models": sum(v is not None for v in per_model.values()),
              "attributes": sorted({alt["attribute"] for _, alt in chosen}),
              "single_answer": float(np.mean([1.0 / len(alt["values"]) for _, alt in chosen]))}
    for name, samples in samples_by_variant.items():
        scores = [coverage_scores(samples[position], alt["clouds"], alt["true"]) for position, alt in chosen]
        coverage = np.array([score["coverage"] for score in scores])
        best = np.array([score["best_of_k"] for score in scores])
        result[name] = {"coverage_by_azimuth": azimuth_bins(azimuth, coverage),
                        "best_of_k_by_azimuth": azimuth_bins(azimuth, best),
                        "coverage": back_front_means(coverage, azimuth, phi_o),
                        "best_of_k": back_front_means(best, azimuth, phi_o)}
    return result


# ---------------------------------------------------------------- findings


def _margin(a, b, sd_a=None, sd_b=None):
    """(margin |a - b|, seed spread or None): the spread is the larger of the two standard deviations."""
    spreads = [sd for sd in (sd_a, sd_b) if sd is not None]
    return abs(a - b), (max(spreads) if spreads else None)


def compute_findings(results: dict) -> list:
    """The paper's findings, each checked against our numbers.

    Returns [{"finding": str, "held": bool | None, "detail": str,
    "margin_exceeds_spread": bool | None}]; "held" is None when the numbers
    needed are missing. With several seeds the numbers are seed means and
    "margin_exceeds_spread" says whether the smallest margin behind the
    finding is larger than the spread over seeds (the larger standard
    deviation of the two numbers compared); None with one seed.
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
        findings.append({"finding": text, "held": None if held is None else bool(held), "detail": detail,
                         "margin_exceeds_spread": exceeds})

    def compare(a_name, b_name, metric):
        a, b = table1[a_name], table1[b_name]
        return _margin(a[metric], b[metric], a.get(f"{metric}_sd"), b.get(f"{metric}_sd"))

    ae = table1["AE"]
    others = [name for name in table1 if name != "AE"]
    best_other = {m: min(others, key=lambda n: table1[n][m]) for m in ("chamfer", "emd")}
    add("The autoencoder (an empirical reference, not a bound) is best in both metrics",
        all(ae[m] < table1[n][m] for n in others for m in ("chamfer", "emd")),
        f"AE CD {ae['chamfer']:.2f} EMD {ae['emd']:.2f}; best other CD "
        f"{table1[best_other['chamfer']]['chamfer']:.2f} EMD {table1[best_other['emd']]['emd']:.2f}",
        [compare("AE", best_other[m], m) for m in ("chamfer", "emd")])
    for name in ("LM-L1", "LM-L2"):
        better = all(table1[name][m] < table1["LM-Chamfer"][m] for m in ("chamfer", "emd"))
        add(f"{name} is better than LM-Chamfer in both Chamfer and EMD", better,
            f"{name} {table1[name]['chamfer']:.2f}/{table1[name]['emd']:.2f} vs LM-Chamfer "
            f"{table1['LM-Chamfer']['chamfer']:.2f}/{table1['LM-Chamfer']['emd']:.2f}",
            [compare(name, "LM-Chamfer", m) for m in ("chamfer", "emd")])
    add("Latent matching (LM-L1) beats the end-to-end baseline in both metrics",
        all(table1["LM-L1"][m] < table1["Baseline"][m] for m in ("chamfer", "emd")),
        f"LM-L1 {table1['LM-L1']['chamfer']:.2f}/{table1['LM-L1']['emd']:.2f} vs Baseline "
        f"{table1['Baseline']['chamfer']:.2f}/{table1['Baseline']['emd']:.2f}",
        [compare("LM-L1", "Baseline", m) for m in ("chamfer", "emd")])
    table2 = results["table2"]
    ratios = {name: min(table2["LM-Chamfer"][e] / max(table2[name][e], 1e-12) for e in ("l1", "l2"))
              for name in ("LM-L1", "LM-L2")}
    add("The latent errors of LM-L1 and LM-L2 are far below LM-Chamfer's (at least 2x lower in L1 and L2)",
        all(r >= 2 for r in ratios.values()),
        ", ".join(f"LM-Chamfer / {n} >= {r:.1f}x" for n, r in ratios.items()),
        [_margin(table2["LM-Chamfer"][e], 2 * table2[n][e], table2["LM-Chamfer"].get(f"{e}_sd"),
                 None if table2[n].get(f"{e}_sd") is None else 2 * table2[n][f"{e}_sd"])
         for n in ("LM-L1", "LM-L2") for e in ("l1", "l2")])
    diversity = results.get("diversity")
    if diversity:
        bins = diversity["sigma_by_azimuth"]
        valid = [(c, m) for c, m in zip(bins["centre_deg"], bins["mean"]) if m is not None]
        peak = max(valid, key=lambda cm: cm[1])[0]
        phi_o = diversity["phi_o_deg"]
        off = abs(math.degrees(azimuth_difference(math.radians(peak), math.radians(phi_o))))
        add("The predicted sigma peaks near phi_o (the peak azimuth bin within 30 deg of phi_o)", off <= 30,
            f"peak at the {peak:.0f} deg bin, {off:.0f} deg from phi_o = {phi_o:.0f} deg")
        ratio = diversity["back_front_spread_ratio"]
        add("Sampled reconstructions spread at least 3x more for back views than for front views",
            None if ratio is None else ratio >= 3,
            "no front or back views" if ratio is None else f"back / front spread ratio {ratio:.2f}",
            [] if ratio is None else [_margin(ratio, 3.0, diversity.get("back_front_spread_ratio_sd"))])
        variants = diversity["variants"]
        if "Variant I" in variants and "Variant II" in variants:
            v1, v2 = variants["Variant I"], variants["Variant II"]
            add("Variant II (diversity loss) is no worse than Variant I on chairs in both metrics (one sampled z each)",
                v2["chamfer"] <= v1["chamfer"] and v2["emd"] <= v1["emd"],
                f"Variant II {v2['chamfer']:.2f}/{v2['emd']:.2f} vs Variant I {v1['chamfer']:.2f}/{v1['emd']:.2f}",
                [_margin(v1[m], v2[m], v1.get(f"{m}_sd"), v2.get(f"{m}_sd")) for m in ("chamfer", "emd")])
        coverage = diversity.get("coverage")
        if coverage and "Variant II" in coverage:
            c2 = coverage["Variant II"]["coverage"]
            if c2["back"] is not None and c2["front"] is not None:
                add("From behind, Variant II's samples cover more of the hidden alternatives than from the front",
                    c2["back"] > c2["front"],
                    f"coverage back {c2['back']:.2f} vs front {c2['front']:.2f} (one answer: "
                    f"{coverage['single_answer']:.2f}; Variant I back {coverage['Variant I']['coverage']['back']:.2f})")
    return findings


# ---------------------------------------------------------------- markdown and figures


def spread_note(held, exceeds) -> str:
    """What results.md says of a finding's margin against the seed spread ("" with one seed).

    For a finding that did not hold the margin is how far it missed, so
    "larger than the spread" means it failed clearly, not that it held.
    """
    if exceeds is None:
        return ""
    if held is False:
        return (" It failed by more than the seed spread." if exceeds else
                " It failed by less than the seed spread (within the noise).")
    return (" The margin is larger than the seed spread." if exceeds else
            " The margin is NOT larger than the seed spread (within the noise).")


def _fmt(value, digits=2, sd=None):
    if value is None:
        return "-"
    return f"{value:.{digits}f}" if sd is None else f"{value:.{digits}f} ± {sd:.{digits}f}"


def results_markdown(results: dict) -> str:
    lines = ["# 3D-LMNet reproduction at course scale", ""]
    meta = results["meta"]
    seeds = meta.get("seeds", [0])
    lines += [f"Data: `{meta['data_name']}` ({meta['preset']} preset), model config `{meta['model_config']}`, "
              f"{meta['eval_items']} val images per stage for Table 1, seed(s) {', '.join(map(str, seeds))}"
              + (" (mean ± standard deviation over seeds)" if len(seeds) > 1 else "") + ".", ""]
    lines += ["## Findings", ""]
    for item in results["findings"]:
        mark = {True: "held", False: "did NOT hold", None: "not measurable"}[item["held"]]
        spread = spread_note(item["held"], item.get("margin_exceeds_spread"))
        lines.append(f"- **{mark}**: {item['finding']} ({item['detail']}).{spread}")
    table1 = results["table1"]
    lines += ["", "## Table 1: reconstruction on val (x100)", "",
              "Mean over categories of the per-category means (the paper's mean row); the mean over images in brackets.", "",
              "| Metric | " + " | ".join(table1) + " |", "|---" * (len(table1) + 1) + "|"]
    for metric in ("chamfer", "emd"):
        cells = [f"{_fmt(table1[n][metric], 2, table1[n].get(metric + '_sd'))} ({_fmt(table1[n][metric + '_items'])}; "
                 f"paper {PAPER_TABLE1[n][metric]:.2f})" for n in table1]
        lines.append(f"| {metric} | {' | '.join(cells)} |")
    table2 = results["table2"]
    lines += ["", "## Table 2: latent matching errors against z_P (x100, the paper's \"scaled by 0.01\")", "",
              "| Error | " + " | ".join(table2) + " |", "|---" * (len(table2) + 1) + "|"]
    for error in ("l2", "l1"):
        cells = [f"{_fmt(table2[n][error], 3, table2[n].get(error + '_sd'))} (paper {PAPER_TABLE2[n][error]})" for n in table2]
        lines.append(f"| {error.upper()} | {' | '.join(cells)} |")
    lines += ["", "Errors are means over the batch and the latent dimensions (the released code's reduction).", ""]
    lines += ["## Per category (x100, Chamfer / EMD)", ""]
    categories = sorted({c for stage in results["per_category"].values() for c in stage})
    lines += ["| Category | " + " | ".join(results["per_category"]) + " |", "|---" * (len(results["per_category"]) + 1) + "|"]
    for category in categories:
        cells = []
        for stage in results["per_category"].values():
            entry = stage.get(category)
            cells.append("-" if entry is None else f"{entry['chamfer']:.2f} / {entry['emd']:.2f}")
        lines.append(f"| {category} | " + " | ".join(cells) + " |")
    diversity = results.get("diversity")
    if diversity:
        centres = diversity["sigma_by_azimuth"]["centre_deg"]
        lines += ["", "## Diversity (plm on chairs)", "",
                  f"phi_o {diversity['phi_o_deg']:.0f} deg, {int(diversity['samples'])} samples per image, "
                  f"{int(diversity['images'])} val images.", "",
                  "| Azimuth bin (deg) | " + " | ".join(f"{c:.0f}" for c in centres) + " |",
                  "|---" * (len(centres) + 1) + "|",
                  "| mean sigma (Variant II) | " + " | ".join(_fmt(v, 4) for v in diversity["sigma_by_azimuth"]["mean"]) + " |",
                  "| target sigma | " + " | ".join(_fmt(v, 4) for v in diversity["target_sigma_by_bin"]) + " |",
                  "| spread x100 (Variant II) | " + " | ".join(_fmt(v, 3) for v in diversity["spread_by_azimuth"]["mean"]) + " |",
                  "| spread x100 (Variant I) | " + " | ".join(_fmt(v, 3) for v in diversity["spread_by_azimuth_variant1"]["mean"]) + " |"]
        coverage = diversity.get("coverage")
        if coverage:
            for name in ("Variant II", "Variant I"):
                lines.append(f"| coverage ({name}) | " + " | ".join(_fmt(v) for v in coverage[name]["coverage_by_azimuth"]["mean"]) + " |")
            for name in ("Variant II", "Variant I"):
                lines.append(f"| best-of-K CD x100 ({name}) | " + " | ".join(_fmt(v) for v in coverage[name]["best_of_k_by_azimuth"]["mean"]) + " |")
        lines += ["", f"Back / front spread ratio: {_fmt(diversity['back_front_spread_ratio'], 2, diversity.get('back_front_spread_ratio_sd'))} "
                  f"(back: within 30 deg of phi_o, front: within 30 deg of the opposite view; Variant I: "
                  f"{_fmt(diversity['back_front_spread_ratio_variant1'])}).", ""]
        if coverage:
            lines += [f"Hidden-attribute coverage: {int(coverage['images'])} images of {int(coverage['models'])} val chairs whose "
                      f"{' or '.join(coverage['attributes'])} is hidden from behind; the share of the alternatives (the same chair "
                      f"with each value of the hidden attribute) that some of the K samples is nearest to. One answer gives "
                      f"{coverage['single_answer']:.2f}.", "",
                      "| | coverage back | coverage front | best-of-K CD back | best-of-K CD front |", "|---|---|---|---|---|"]
            for name in ("Variant I", "Variant II"):
                c, b = coverage[name]["coverage"], coverage[name]["best_of_k"]
                lines.append(f"| {name} | {_fmt(c['back'])} | {_fmt(c['front'])} | {_fmt(b['back'])} | {_fmt(b['front'])} |")
            lines.append("")
        lines += ["| Chairs | Chamfer (one sampled z) | EMD (one sampled z) | Chamfer (z = mu) | EMD (z = mu) |",
                  "|---|---|---|---|---|"]
        for name, values in diversity["variants"].items():
            paper, mu = PAPER_VARIANTS[name], diversity["variants_mu"][name]
            lines.append(f"| {name} | {_fmt(values['chamfer'], 2, values.get('chamfer_sd'))} (paper {paper['chamfer']:.2f}) | "
                         f"{_fmt(values['emd'], 2, values.get('emd_sd'))} (paper {paper['emd']:.2f}) | "
                         f"{_fmt(mu['chamfer'])} | {_fmt(mu['emd'])} |")
        lines += ["", "The released evaluation scores the probabilistic encoder on one sampled z = mu + eps sigma; "
                  "the paper's Variant I / II numbers most likely come from that.", ""]
    icp = results.get("icp_direction")
    if icp:
        lines += ["## ICP direction", "",
                  f"On {icp['pairs']} LM-L1 chair predictions, aligning the ground truth onto the prediction instead of the "
                  f"prediction onto the ground truth changes Chamfer by up to {icp['chamfer_max']:.2f} (mean {icp['chamfer_mean']:.2f}) "
                  f"and EMD by up to {icp['emd_max']:.2f} (mean {icp['emd_mean']:.2f}), x100.", ""]
    lines += ["## Training", "", "| Stage | epochs | steps | best epoch | best val Chamfer x100 | seconds |",
              "|---|---|---|---|---|---|"]
    for name, history in results["training"].items():
        lines.append(f"| {name} | {len(history['epochs'])} | {history['steps']} | {history['best_epoch']} | "
                     f"{_fmt(history['best_val_chamfer'])} | {history['seconds']:.0f} |")
    lines += ["", "## Time", "", "| Part | seconds |", "|---|---|"]
    for key, value in meta.get("seconds", {}).items():
        lines.append(f"| {key} | {value:.0f} |")
    lines += ["", "Figures: " + ", ".join(f"`{name}`" for name in results["figures"]), ""]
    return "\n".join(lines)


def write_figures(results: dict, diversity_data: dict, out_dir: Path) -> list:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    names = []
    fig, ax = plt.subplots(figsize=(6, 4))
    for name, history in results["training"].items():
        scored = [(e, v) for e, v in zip(history["epochs"], history["val_chamfer"]) if v is not None]  # plm: every 5th
        ax.plot([e for e, _ in scored], [v for _, v in scored], marker="o", label=name)
    ax.set_xlabel("epoch")
    ax.set_ylabel("val Chamfer x100 (no ICP)")
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(out_dir / "training_curves.png", dpi=100)
    plt.close(fig)
    names.append("training_curves.png")

    if diversity_data:
        azimuth = np.degrees(diversity_data["azimuth"])
        grid = np.linspace(0, 2 * math.pi, 361)
        fig, axes = plt.subplots(1, 2, figsize=(10, 4))
        axes[0].scatter(azimuth, diversity_data["sigma"], s=8, label="Variant II: mean sigma per image")
        axes[0].plot(np.degrees(grid), target_sigma(torch.from_numpy(grid), phi_o=math.radians(results["diversity"]["phi_o_deg"])).numpy(),
                     color="k", label="target eta exp(-dphi^2/delta^2)")
        axes[0].set_xlabel("azimuth (deg)")
        axes[0].set_ylabel("sigma")
        axes[0].legend(fontsize=8)
        axes[1].scatter(azimuth, diversity_data["spread"], s=8, label="Variant II")
        axes[1].scatter(azimuth, diversity_data["spread_variant1"], s=8, label="Variant I", marker="x")
        axes[1].set_xlabel("azimuth (deg)")
        axes[1].set_ylabel("mean pairwise Chamfer of samples x100")
        axes[1].legend(fontsize=8)
        fig.tight_layout()
        fig.savefig(out_dir / "diversity_vs_azimuth.png", dpi=100)
        plt.close(fig)
        names.append("diversity_vs_azimuth.png")

    coverage = results.get("diversity", {}).get("coverage")
    if coverage:
        fig, axes = plt.subplots(1, 2, figsize=(10, 4))
        for name, marker in (("Variant II", "o"), ("Variant I", "x")):
            for ax, key in zip(axes, ("coverage_by_azimuth", "best_of_k_by_azimuth")):
                bins = coverage[name][key]
                kept = [(c, m) for c, m in zip(bins["centre_deg"], bins["mean"]) if m is not None]
                ax.plot([c for c, _ in kept], [m for _, m in kept], marker=marker, label=name)
        axes[0].axhline(coverage["single_answer"], color="k", linestyle=":", label="one answer")
        axes[0].set_ylabel("coverage of the hidden alternatives")
        axes[1].set_ylabel("best-of-K Chamfer x100 to the true shape")
        for ax in axes:
            ax.set_xlabel("azimuth bin (deg)")
            ax.legend(fontsize=8)
        fig.tight_layout()
        fig.savefig(out_dir / "hidden_attribute_coverage.png", dpi=100)
        plt.close(fig)
        names.append("hidden_attribute_coverage.png")

    examples = results.get("_examples")
    if examples:
        columns = ["input", "ground truth"] + list(examples["pred"])
        rows = len(examples["images"])
        fig = plt.figure(figsize=(2.2 * len(columns), 2.2 * rows))
        for r in range(rows):
            for c, title in enumerate(columns):
                if c == 0:
                    ax = fig.add_subplot(rows, len(columns), r * len(columns) + 1)
                    ax.imshow(examples["images"][r].permute(1, 2, 0).numpy())
                    ax.axis("off")
                else:
                    cloud = examples["gt"][r] if c == 1 else examples["pred"][title][r]
                    ax = fig.add_subplot(rows, len(columns), r * len(columns) + c + 1, projection="3d")
                    ax.scatter(cloud[:, 2], cloud[:, 0], cloud[:, 1], s=0.5)  # ShapeNet is Y-up
                    ax.set_axis_off()
                if r == 0:
                    ax.set_title(title, fontsize=8)
        fig.tight_layout()
        fig.savefig(out_dir / "reconstructions.png", dpi=100)
        plt.close(fig)
        names.append("reconstructions.png")
    return names


# ---------------------------------------------------------------- ICP direction


def icp_direction_effect(pred: torch.Tensor, gt: torch.Tensor, seed: int = 0) -> dict:
    """How much the direction of ICP changes the table's numbers: (P, N, 3), (P, M, 3).

    ``metrics.evaluate`` aligns the prediction onto the ground truth. The
    other choice aligns the ground truth onto the prediction (scoring the
    same way afterwards). Returns {"pairs", "chamfer_max", "chamfer_mean",
    "emd_max", "emd_mean"}: absolute differences, x100.
    """
    ours = evaluate(pred, gt, n_points=1024, align=True, seed=seed, workers=2)
    # Swap the roles: the ground truth is moved onto the prediction.
    swapped = evaluate(gt, pred, n_points=1024, align=True, seed=seed, workers=2)
    chamfer = np.abs(ours["chamfer"] - swapped["chamfer"])
    emd = np.abs(ours["emd"] - swapped["emd"])
    return {"pairs": int(len(chamfer)), "chamfer_max": float(chamfer.max()), "chamfer_mean": float(chamfer.mean()),
            "emd_max": float(emd.max()), "emd_mean": float(emd.mean())}


# ---------------------------------------------------------------- the run


def load_splits(data_root: Path, model_cfg: ModelConfig) -> dict:
    """{"train", "val"}: the whole splits decoded into memory once, for every stage."""
    from .data import InMemoryShapeNet, ShapeNetDataset

    background = course_train_config("ae").background
    return {split: InMemoryShapeNet.load(ShapeNetDataset(data_root, split, image_size=model_cfg.image_size,
                                                         n_points=model_cfg.n_points, background=background))
            for split in ("train", "val")}


def table1_indices(val, settings: dict) -> list:
    """The val items of Table 1: one view per model (rotating over the views), every model."""
    indices = _per_category_subset(val, settings["eval_views"], settings["eval_max_models"])
    return indices[:settings["eval_max_items"]]


def evaluate_table1(load_stage, val, settings: dict, seed: int = 0, workers: int = 2) -> dict:
    """Table 1, Table 2 and the per-category table of the five Table 1 models.

    load_stage: stage name -> trained StageModel (a run's best.pt, or a
    shipped model). val: the val split (``InMemoryShapeNet`` or dataset).
    Returns {"table1", "table2", "per_category", "indices", "examples",
    "lm_l1_chairs": (pred, gt) of LM-L1 on the chairs}.
    """
    indices = table1_indices(val, settings)
    table1, table2, per_category, examples = {}, {}, {}, {"pred": {}}
    lm_l1_chairs = None
    for name, stage in TABLE1_STAGES.items():
        out = predict_split(load_stage(stage), val, indices)
        table1[name] = table1_row(out["pred"], out["gt"], categories=out["category"], seed=seed, workers=workers)
        per_category[name] = table1[name].pop("per_category")
        if stage in ("lm-chamfer", "lm-l2", "lm-l1"):
            table2[name] = latent_errors(out["z"], out["z_points"])
        if stage == "lm-l1":
            chairs = [i for i, c in enumerate(out["category"]) if c == "chair"]
            lm_l1_chairs = (out["pred"][chairs], out["gt"][chairs])
        if stage != "ae":
            examples["pred"][name] = out["pred"][:2].numpy()
            examples["images"] = [val[i]["image"] for i in indices[:2]]
            examples["gt"] = out["gt"][:2].numpy()
    return {"table1": table1, "table2": table2, "per_category": per_category, "indices": indices,
            "examples": examples, "lm_l1_chairs": lm_l1_chairs}


def evaluate_diversity(load_stage, val, data_root, settings: dict, seed: int = 0, workers: int = 2) -> tuple:
    """The diversity experiment of Variant II ("plm") and Variant I ("plm-lambda0") on the chairs of ``val``.

    load_stage: stage name -> trained StageModel. data_root: the dataset
    folder (the shapes' hidden attributes, for the coverage). Returns
    (diversity, data): the dict results.json keeps (sigma and sample spread
    per azimuth bin, the back / front spread ratio, both variants scored on
    the chairs' Table 1 views, the hidden-attribute coverage) and the
    per-image arrays {"azimuth", "sigma", "spread", "spread_variant1"}.
    """
    chairs = val.select(["chair"])
    chair_indices = _subset(chairs, settings["diversity_views"], settings["diversity_max_models"])
    variant2 = predict_split(load_stage("plm"), chairs, chair_indices, n_samples=settings["samples"], seed=seed)
    variant1 = predict_split(load_stage("plm-lambda0"), chairs, chair_indices, n_samples=settings["samples"], seed=seed)
    phi_o = course_train_config("plm").phi_o
    azimuth = variant2["azimuth"].numpy().astype(np.float64)
    spread2, spread1 = mean_pairwise_chamfer(variant2["samples"]), mean_pairwise_chamfer(variant1["samples"])
    back, front = back_front_masks(azimuth, phi_o)
    sigma_bins = azimuth_bins(azimuth, variant2["sigma"].numpy())
    # The table protocol on the chairs' evaluation views (the views of Table 1):
    # one sampled z each (the released evaluation), and z = mu.
    chosen = set(_per_category_subset(chairs, "rotate", None))
    eval_chairs = [i for i, index in enumerate(chair_indices) if index in chosen] or list(range(len(chair_indices)))
    eval_chairs = eval_chairs[:settings["eval_max_items"]]
    variants, variants_mu = {}, {}
    for name, out in (("Variant I", variant1), ("Variant II", variant2)):
        variants[name] = table1_row(out["pred_sampled"][eval_chairs], out["gt"][eval_chairs], seed=seed, workers=workers)
        variants_mu[name] = table1_row(out["pred"][eval_chairs], out["gt"][eval_chairs], seed=seed, workers=workers)
    coverage = hidden_attribute_coverage(data_root, chairs, chair_indices,
                                         {"Variant II": variant2["samples"], "Variant I": variant1["samples"]}, azimuth, phi_o)
    diversity = {
        "phi_o_deg": math.degrees(phi_o),
        "samples": settings["samples"],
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
        "paper_variants": PAPER_VARIANTS,
        "coverage": coverage,
    }
    data = {"azimuth": azimuth, "sigma": variant2["sigma"].numpy(), "spread": spread2, "spread_variant1": spread1,
            "samples": variant2["samples"], "samples_variant1": variant1["samples"], "indices": chair_indices}
    return diversity, data


def run_seed(data_root: Path, out_dir: Path, splits: dict, settings: dict, seed: int, device: str,
             progress: bool, workers: int) -> dict:
    """Train every stage with one seed into ``out_dir/runs`` and evaluate; the results dict (not written)."""
    model_cfg: ModelConfig = settings["model_config"]
    runs = out_dir / "runs"
    seconds = {}

    # 1. Train (resume=True: a finished stage is reused, an interrupted one continued).
    training = {}
    for stage in STAGE_ORDER:
        base = "plm" if stage.startswith("plm") else stage
        config = _train_config(base, settings, lambda_div=0.0 if stage == "plm-lambda0" else None, seed=seed)
        started = time.perf_counter()
        training[run_name(base, config)] = train_stage(base, data_root, runs, model_cfg, config, device=device,
                                                       progress=progress, resume=True, datasets=splits)
        seconds[f"train {stage}"] = time.perf_counter() - started

    # 2. Table 1, Table 2, per category.
    started = time.perf_counter()
    val_all = splits["val"]
    table = evaluate_table1(lambda stage: load_model(runs / stage / "best.pt"), val_all, settings, seed, workers)
    table1, table2, per_category, examples = table["table1"], table["table2"], table["per_category"], table["examples"]
    eval_indices, lm_l1_chairs = table["indices"], table["lm_l1_chairs"]
    seconds["evaluate Table 1 and 2"] = time.perf_counter() - started

    # 3. Diversity on chairs: sigma and spread against azimuth, Variant I vs II, coverage.
    started = time.perf_counter()
    diversity, diversity_data = evaluate_diversity(lambda stage: load_model(runs / stage / "best.pt"), val_all, data_root,
                                                   settings, seed, workers)
    seconds["evaluate diversity and coverage"] = time.perf_counter() - started
    started = time.perf_counter()
    icp = icp_direction_effect(*lm_l1_chairs, seed=seed) if lm_l1_chairs and len(lm_l1_chairs[0]) else None
    seconds["evaluate ICP direction"] = time.perf_counter() - started

    results = {
        "table1": table1, "paper_table1": PAPER_TABLE1,
        "table2": table2, "paper_table2": PAPER_TABLE2,
        "per_category": per_category,
        "diversity": diversity,
        "icp_direction": icp,
        "training": {name: {key: history[key] for key in ("epochs", "train_loss", "val_chamfer", "best_epoch",
                                                         "best_val_chamfer", "steps", "seconds")}
                     for name, history in training.items()},
        "meta": {"data_name": data_root.name, "preset": _dataset_preset(data_root, settings["preset"]),
                 "model_config": model_cfg.name, "eval_items": len(eval_indices), "seeds": [seed], "seconds": seconds},
    }
    results["_examples"] = examples
    results["_diversity_data"] = diversity_data
    return results


def _mean_tree(trees: list):
    """Element-wise mean of equally shaped dicts / lists of numbers (None stays None)."""
    first = trees[0]
    if isinstance(first, dict):
        return {key: _mean_tree([tree[key] for tree in trees]) for key in first}
    if isinstance(first, list) and first and not isinstance(first[0], str):
        return [_mean_tree([tree[i] for tree in trees]) for i in range(len(first))]
    if isinstance(first, (int, float)) and not isinstance(first, bool):
        if any(tree is None for tree in trees):
            return None
        return float(statistics.fmean(trees))
    return first


def _sd(values: list):
    values = [v for v in values if v is not None]
    return float(statistics.stdev(values)) if len(values) > 1 else None


def aggregate_seeds(per_seed: list) -> dict:
    """One results dict from several seeds' results: means everywhere, and
    standard deviations (``*_sd``) for the numbers the findings compare:
    Table 1, Table 2, Variant I / II, the back / front spread ratio."""
    keep = ("table1", "table2", "per_category", "diversity", "icp_direction")
    results = {key: _mean_tree([r[key] for r in per_seed]) if per_seed[0][key] is not None else None for key in keep}
    for name, row in results["table1"].items():
        for metric in ("chamfer", "emd"):
            row[f"{metric}_sd"] = _sd([r["table1"][name][metric] for r in per_seed])
    for name, row in results["table2"].items():
        for error in ("l1", "l2"):
            row[f"{error}_sd"] = _sd([r["table2"][name][error] for r in per_seed])
    diversity = results["diversity"]
    for name, row in diversity["variants"].items():
        for metric in ("chamfer", "emd"):
            row[f"{metric}_sd"] = _sd([r["diversity"]["variants"][name][metric] for r in per_seed])
    diversity["back_front_spread_ratio_sd"] = _sd([r["diversity"]["back_front_spread_ratio"] for r in per_seed])
    results.update(paper_table1=PAPER_TABLE1, paper_table2=PAPER_TABLE2)
    results["training"] = {f"{name} (seed {r['meta']['seeds'][0]})": history
                           for r in per_seed for name, history in r["training"].items()}
    meta = dict(per_seed[0]["meta"])
    meta["seeds"] = [r["meta"]["seeds"][0] for r in per_seed]
    meta["seconds"] = {f"{key} (seed {r['meta']['seeds'][0]})": value for r in per_seed for key, value in r["meta"]["seconds"].items()}
    results["meta"] = meta
    return results


def write_results(results: dict, out_dir: Path) -> None:
    """results.json, results.md and the figures into ``out_dir``."""
    out_dir.mkdir(parents=True, exist_ok=True)
    examples, diversity_data = results.pop("_examples", None), results.pop("_diversity_data", None)
    results["findings"] = compute_findings(results)
    results["_examples"] = examples
    results["figures"] = write_figures(results, diversity_data, out_dir)
    results.pop("_examples")
    write_text_atomic(out_dir / "results.json", json.dumps(results, indent=2) + "\n")
    write_text_atomic(out_dir / "results.md", results_markdown(results))


def reproduce(data_root, out_dir, quick: bool = False, device: str = "auto", progress: bool = True,
              workers: int = 2, seed: int = 0, seeds=None) -> dict:
    """Train every stage, evaluate, write results.json / results.md / figures; return the results.

    seed: the one seed of a default run (results in ``out_dir``). seeds: a
    list of seeds instead; each is run into ``out_dir/seed<s>/`` and the
    aggregated results (means, standard deviations) go to ``out_dir``.
    """
    started = time.perf_counter()
    data_root, out_dir = Path(data_root), Path(out_dir)
    settings = _settings(quick)
    model_cfg: ModelConfig = settings["model_config"]
    generated = ensure_dataset(data_root, settings["preset"], progress, workers)
    seconds = {"data (generate)" if generated else "data (found)": time.perf_counter() - started}
    decode_started = time.perf_counter()
    splits = load_splits(data_root, model_cfg)
    seconds["decode images into memory"] = time.perf_counter() - decode_started

    seed_list = [seed] if seeds is None else list(seeds)
    per_seed = []
    for s in seed_list:
        folder = out_dir if seeds is None else out_dir / f"seed{s}"
        results = run_seed(data_root, folder, splits, settings, s, device, progress, workers)
        if seeds is not None:  # each seed's own report, then the aggregate
            own = dict(results)
            own["meta"] = dict(results["meta"], seconds=dict(seconds, **results["meta"]["seconds"]))
            write_results(own, folder)
        per_seed.append(results)
    results = per_seed[0] if seeds is None else aggregate_seeds(per_seed)
    if seeds is not None:
        results["_examples"], results["_diversity_data"] = None, None
    results["meta"]["seconds"] = dict(seconds, **results["meta"]["seconds"])
    results["meta"].update(generated_data=generated, quick=quick, torch_threads=torch.get_num_threads())
    results["meta"]["seconds"]["total"] = time.perf_counter() - started
    write_results(results, out_dir)
    return results


def main(argv=None) -> int:
    """The command line; returns the exit status (0 done, 1 data problem or non-finite loss, 2 usage error)."""
    from .cli import EXIT_OK, ArgumentParser, check_output_folder, non_negative_int, positive_int, report

    parser = ArgumentParser(prog="python -m lmnet_lib.reproduce", description=__doc__.split("\n\n")[0],
                            epilog="Exit status: 0 done, 1 a data problem or a loss that became non-finite, "
                                   "2 a usage error; each reported in one line.")
    parser.add_argument("--data", required=True, help="dataset folder (generated there if missing or empty)")
    parser.add_argument("--out", required=True, help="results folder (runs/ inside it)")
    parser.add_argument("--quick", action="store_true", help="tiny preset and config, a few steps (tests)")
    parser.add_argument("--device", default="auto")
    parser.add_argument("--workers", type=positive_int, default=2)
    parser.add_argument("--seed", type=non_negative_int, default=0, help="the seed of a one-seed run (default 0)")
    parser.add_argument("--seeds", type=non_negative_int, nargs="+", default=None,
                        help="run every seed (e.g. 0 1 2) into OUT/seed<s>/ and report mean and standard deviation")
    parser.add_argument("--no-progress", action="store_true")
    args = parser.parse_args(argv)
    try:
        data = Path(args.data)
        if not (data.is_dir() and any(data.iterdir())):  # the dataset will be generated there
            check_output_folder(data, "--data")
        check_output_folder(args.out, "--out")
        results = reproduce(args.data, args.out, quick=args.quick, device=args.device,
                            progress=not args.no_progress, workers=args.workers, seed=args.seed,
                            seeds=args.seeds)
    except (ValueError, OSError, FloatingPointError) as error:  # one line; 1 for data problems, 2 for usage errors
        return report(error)
    if not args.no_progress:
        for item in results["findings"]:
            print(f"[{ {True: 'held', False: 'NOT held', None: 'n/a'}[item['held']] }] {item['finding']}: {item['detail']}")
    return EXIT_OK


if __name__ == "__main__":
    sys.exit(main())
