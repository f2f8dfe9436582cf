"""Reproduce the paper's experiments at course scale on the synthetic dataset.

    python -m lmnet_lib.reproduce --data DATA --out RESULTS [--quick]

1. Data: if DATA is missing or empty, the synthetic dataset is generated
   there first (``lmnet_lib.synthetic.make_dataset``, preset ``small``, or
   ``tiny`` with --quick); an existing folder is used as it is.
2. Trains every stage (course config, ``course_train_config``) into
   ``RESULTS/runs/``: ae, baseline, lm-chamfer, lm-l2, lm-l1, plm (chairs) and
   plm with lambda 0 (Variant I). A re-run resumes / reuses finished stages.
3. Evaluates on the val split by the paper's protocol
   (``lmnet_lib.metrics.evaluate``: box normalisation, 1024 points, ICP,
   Chamfer and exact EMD, x100) and writes, next to the paper's numbers:

   - Table 1 (AE, Baseline, LM-Chamfer, LM-L2, LM-L1: Chamfer, EMD),
   - Table 2 (latent matching errors L1, L2 against z_P, x100 = "scaled by 0.01"),
   - the per-category table,
   - the diversity results: mean sigma per azimuth bin, spread of K sampled
     reconstructions per azimuth bin (mean pairwise Chamfer), back / front
     ratio, Variant II vs Variant I on chairs,
   - ``findings``: which of the paper's findings held here, computed from
     the numbers,

   as ``results.json`` and ``results.md``, plus PNG figures.

Budget (2 cores): the full run uses the ``small`` preset (600 models); see
the report at the end of results.md for the measured time of each part.
"""

from __future__ import annotations

import argparse
import itertools
import json
import math
import sys
import time
from pathlib import Path

import numpy as np
import torch

from .config import ModelConfig, course_config, course_train_config, tiny_config
from .fileio import write_text_atomic
from .geometry import normalize_unit_box
from .losses import azimuth_difference, target_sigma
from .metrics import chamfer_distance, evaluate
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


def _settings(quick: bool) -> dict:
    """What the full and the quick run do."""
    if quick:
        return {"preset": "tiny", "model_config": tiny_config(), "epochs": {"ae": 2, "plm": 1, "other": 1},
                "steps_per_epoch": 3, "batch_size": 8, "val_max_items": 16, "eval_views": "rotate",
                "eval_max_models": 1, "eval_max_items": 3, "diversity_views": (0, 6, 12, 18), "diversity_max_models": 2, "samples": 3}
    return {"preset": "small", "model_config": course_config(), "epochs": None, "steps_per_epoch": None,
            "batch_size": 32, "val_max_items": 256, "eval_views": "rotate", "eval_max_models": None, "eval_max_items": None,
            "diversity_views": None, "diversity_max_models": None, "samples": 5}


def _train_config(stage: str, settings: dict, lambda_div=None):
    config = course_train_config(stage).replace(batch_size=settings["batch_size"], val_max_items=settings["val_max_items"],
                                                steps_per_epoch=settings["steps_per_epoch"])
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
    "z": (P, k), "z_points": (P, k) (latent stages), "sigma": (P,) mean sigma (plm),
    "samples": (P, n_samples, N, 3) (plm, n_samples > 0)}.
    """
    model.eval()
    generator = torch.Generator().manual_seed(seed)
    parts = {"pred": [], "gt": [], "category": [], "azimuth": [], "z": [], "z_points": [], "sigma": [], "samples": []}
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
            if n_samples:
                samples = [model.decoder(model.image_encoder(batch["image"], generator=generator)[0]) for _ in range(n_samples)]
                parts["samples"].append(torch.stack(samples, dim=1))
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
        values += chamfer_distance(normalize_unit_box(samples[:, a]), normalize_unit_box(samples[:, b]),
                                   squared=False, reduction="mean").double()
    return (values / len(pairs) * 100).numpy()


def azimuth_bins(azimuth: np.ndarray, values: np.ndarray, n_bins: int = 12) -> dict:
    """Mean of ``values`` per azimuth bin (bins centred on 0, 30, ... deg)."""
    width = 2 * math.pi / n_bins
    index = np.floor(((azimuth + width / 2) % (2 * math.pi)) / width).astype(int) % n_bins
    centres = [round(math.degrees(i * width), 1) for i in range(n_bins)]
    means = [float(values[index == i].mean()) if (index == i).any() else None for i in range(n_bins)]
    counts = [int((index == i).sum()) for i in range(n_bins)]
    return {"centre_deg": centres, "mean": means, "count": counts}


def table1_row(pred: torch.Tensor, gt: torch.Tensor, categories=None, seed: int = 0, workers: int = 2) -> dict:
    """One Table 1 entry by the paper's protocol.

    pred: (P, N, 3), gt: (P, M, 3); categories: optional list of P names.
    Returns {"chamfer", "emd", "items"}: means over the P pairs of
    ``metrics.evaluate`` (box normalisation, 1024 points, ICP, Chamfer and
    exact EMD, x100), and with ``categories`` also "per_category":
    {name: {"chamfer", "emd"}} from the same per-pair scores.
    """
    scores = evaluate(pred, gt, n_points=1024, align=True, seed=seed, emd_method="exact", workers=workers)
    row = {"chamfer": float(scores["chamfer"].mean()), "emd": float(scores["emd"].mean()), "items": int(pred.shape[0])}
    if categories is not None:
        if len(categories) != pred.shape[0]:
            raise ValueError(f"categories: expected {pred.shape[0]} names (one per prediction), got {len(categories)}")
        names = np.asarray(categories)
        row["per_category"] = {c: {"chamfer": float(scores["chamfer"][names == c].mean()),
                                   "emd": float(scores["emd"][names == c].mean())} for c in sorted(set(categories))}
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


# ---------------------------------------------------------------- findings


def compute_findings(results: dict) -> list:
    """The paper's findings, each checked against our numbers.

    Returns [{"finding": str, "held": bool | None, "detail": str}]; None when
    the numbers needed are missing.
    """
    findings = []
    table1 = results["table1"]

    def add(text, held, detail):
        findings.append({"finding": text, "held": None if held is None else bool(held), "detail": detail})

    ae = table1["AE"]
    others = [name for name in table1 if name != "AE"]
    add("The autoencoder (upper bound) is best in both metrics",
        all(ae[m] < table1[n][m] for n in others for m in ("chamfer", "emd")),
        f"AE CD {ae['chamfer']:.2f} EMD {ae['emd']:.2f}; best other CD "
        f"{min(table1[n]['chamfer'] for n in others):.2f} EMD {min(table1[n]['emd'] for n in others):.2f}")
    for name in ("LM-L1", "LM-L2"):
        better = all(table1[name][m] < table1["LM-Chamfer"][m] for m in ("chamfer", "emd"))
        add(f"{name} is better than LM-Chamfer in both Chamfer and EMD", better,
            f"{name} {table1[name]['chamfer']:.2f}/{table1[name]['emd']:.2f} vs LM-Chamfer "
            f"{table1['LM-Chamfer']['chamfer']:.2f}/{table1['LM-Chamfer']['emd']:.2f}")
    add("Latent matching (LM-L1) beats the end-to-end baseline in both metrics",
        all(table1["LM-L1"][m] < table1["Baseline"][m] for m in ("chamfer", "emd")),
        f"LM-L1 {table1['LM-L1']['chamfer']:.2f}/{table1['LM-L1']['emd']:.2f} vs Baseline "
        f"{table1['Baseline']['chamfer']:.2f}/{table1['Baseline']['emd']:.2f}")
    table2 = results["table2"]
    ratios = {name: min(table2["LM-Chamfer"][e] / max(table2[name][e], 1e-12) for e in ("l1", "l2"))
              for name in ("LM-L1", "LM-L2")}
    add("The latent errors of LM-L1 and LM-L2 are far below LM-Chamfer's (at least 2x lower in L1 and L2)",
        all(r >= 2 for r in ratios.values()),
        ", ".join(f"LM-Chamfer / {n} >= {r:.1f}x" for n, r in ratios.items()))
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
            "no front or back views" if ratio is None else f"back / front spread ratio {ratio:.2f}")
        variants = diversity["variants"]
        if "Variant I" in variants and "Variant II" in variants:
            v1, v2 = variants["Variant I"], variants["Variant II"]
            add("Variant II (diversity loss) is no worse than Variant I on chairs in both metrics",
                v2["chamfer"] <= v1["chamfer"] and v2["emd"] <= v1["emd"],
                f"Variant II {v2['chamfer']:.2f}/{v2['emd']:.2f} vs Variant I {v1['chamfer']:.2f}/{v1['emd']:.2f}")
    return findings


# ---------------------------------------------------------------- markdown and figures


def _fmt(value, digits=2):
    return "-" if value is None else f"{value:.{digits}f}"


def results_markdown(results: dict) -> str:
    lines = ["# 3D-LMNet reproduction at course scale", ""]
    meta = results["meta"]
    lines += [f"Data: `{meta['data_name']}` ({meta['preset']} preset), model config `{meta['model_config']}`, "
              f"{meta['eval_items']} val images per stage for Table 1. Total time {meta['seconds_total']:.0f} s "
              f"(training {meta['seconds_training']:.0f} s, evaluation {meta['seconds_evaluation']:.0f} s).", ""]
    lines += ["## Findings", ""]
    for item in results["findings"]:
        mark = {True: "held", False: "did NOT hold", None: "not measurable"}[item["held"]]
        lines.append(f"- **{mark}**: {item['finding']} ({item['detail']})")
    lines += ["", "## Table 1: reconstruction on val (x100)", "",
              "| Metric | " + " | ".join(results["table1"]) + " |", "|---" * (len(results["table1"]) + 1) + "|"]
    for metric in ("chamfer", "emd"):
        ours = " | ".join(f"{_fmt(results['table1'][n][metric])} (paper {PAPER_TABLE1[n][metric]:.2f})" for n in results["table1"])
        lines.append(f"| {metric} | {ours} |")
    lines += ["", "## Table 2: latent matching errors against z_P (x100, the paper's \"scaled by 0.01\")", "",
              "| Error | " + " | ".join(results["table2"]) + " |", "|---" * (len(results["table2"]) + 1) + "|"]
    for error in ("l2", "l1"):
        ours = " | ".join(f"{_fmt(results['table2'][n][error], 3)} (paper {PAPER_TABLE2[n][error]})" for n in results["table2"])
        lines.append(f"| {error.upper()} | {ours} |")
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
        lines += ["", "## Diversity (plm on chairs)", "",
                  f"phi_o {diversity['phi_o_deg']:.0f} deg, {diversity['samples']} samples per image, "
                  f"{diversity['images']} val images.", "",
                  "| Azimuth bin (deg) | " + " | ".join(f"{c:.0f}" for c in diversity["sigma_by_azimuth"]["centre_deg"]) + " |",
                  "|---" * (len(diversity["sigma_by_azimuth"]["centre_deg"]) + 1) + "|",
                  "| mean sigma (Variant II) | " + " | ".join(_fmt(v, 4) for v in diversity["sigma_by_azimuth"]["mean"]) + " |",
                  "| target sigma | " + " | ".join(_fmt(v, 4) for v in diversity["target_sigma_by_bin"]) + " |",
                  "| spread x100 (Variant II) | " + " | ".join(_fmt(v, 3) for v in diversity["spread_by_azimuth"]["mean"]) + " |",
                  "| spread x100 (Variant I) | " + " | ".join(_fmt(v, 3) for v in diversity["spread_by_azimuth_variant1"]["mean"]) + " |",
                  "", f"Back / front spread ratio: {_fmt(diversity['back_front_spread_ratio'])} "
                  f"(back: within 30 deg of phi_o, front: within 30 deg of 0; Variant I: "
                  f"{_fmt(diversity['back_front_spread_ratio_variant1'])}).", "",
                  "| Chairs | Chamfer | EMD |", "|---|---|---|"]
        for name, values in diversity["variants"].items():
            paper = PAPER_VARIANTS[name]
            lines.append(f"| {name} | {values['chamfer']:.2f} (paper {paper['chamfer']:.2f}) | "
                         f"{values['emd']:.2f} (paper {paper['emd']:.2f}) |")
    lines += ["", "## Training", "", "| Stage | epochs | steps | best epoch | best val Chamfer x100 | seconds |",
              "|---|---|---|---|---|---|"]
    for name, history in results["training"].items():
        lines.append(f"| {name} | {len(history['epochs'])} | {history['steps']} | {history['best_epoch']} | "
                     f"{_fmt(history['best_val_chamfer'])} | {history['seconds']:.0f} |")
    lines += ["", "Figures: " + ", ".join(f"`{name}`" for name in results["figures"]), ""]
    return "\n".join(lines)


def write_figures(results: dict, diversity_data: dict, out_dir: Path) -> list:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    names = []
    fig, ax = plt.subplots(figsize=(6, 4))
    for name, history in results["training"].items():
        ax.plot(history["epochs"], history["val_chamfer"], marker="o", label=name)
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


# ---------------------------------------------------------------- the run


def reproduce(data_root, out_dir, quick: bool = False, device: str = "auto", progress: bool = True,
              workers: int = 2, seed: int = 0) -> dict:
    """Train every stage, evaluate, write results.json / results.md / figures; return the results."""
    from .data import ShapeNetDataset

    started = time.perf_counter()
    data_root, out_dir = Path(data_root), Path(out_dir)
    settings = _settings(quick)
    model_cfg: ModelConfig = settings["model_config"]
    generated = ensure_dataset(data_root, settings["preset"], progress, workers)
    runs = out_dir / "runs"
    seconds_data = time.perf_counter() - started

    # 1. Train (resume=True: a finished stage is reused, an interrupted one continued).
    training = {}
    for stage in STAGE_ORDER:
        base = "plm" if stage.startswith("plm") else stage
        config = _train_config(base, settings, lambda_div=0.0 if stage == "plm-lambda0" else None)
        training[run_name(base, config)] = train_stage(base, data_root, runs, model_cfg, config, device=device,
                                                       progress=progress, resume=True)
    seconds_training = time.perf_counter() - started - seconds_data

    # 2. Table 1, Table 2, per category.
    evaluation_started = time.perf_counter()
    val_all = ShapeNetDataset(data_root, "val", image_size=model_cfg.image_size, n_points=model_cfg.n_points)
    eval_indices = _per_category_subset(val_all, settings["eval_views"], settings["eval_max_models"])
    eval_indices = eval_indices[:settings["eval_max_items"]]
    gt_set = val_all if model_cfg.n_points == 1024 else ShapeNetDataset(data_root, "val", image_size=model_cfg.image_size, n_points=1024)
    table1, table2, per_category, examples = {}, {}, {}, {"pred": {}}
    for name, stage in TABLE1_STAGES.items():
        model = load_model(runs / stage / "best.pt")
        indices = eval_indices  # the AE ignores the image: same models, same clouds
        out = predict_split(model, val_all, indices)
        gt = torch.stack([gt_set[i]["points"] for i in indices]) if gt_set is not val_all else out["gt"]
        table1[name] = table1_row(out["pred"], gt, categories=out["category"], seed=seed, workers=workers)
        per_category[name] = table1[name].pop("per_category")
        if stage in ("lm-chamfer", "lm-l2", "lm-l1"):
            table2[name] = latent_errors(out["z"], out["z_points"])
        if stage != "ae":
            examples["pred"][name] = out["pred"][:2].numpy()
            examples["images"] = [val_all[i]["image"] for i in indices[:2]]
            examples["gt"] = out["gt"][:2].numpy()

    # 3. Diversity on chairs: sigma and spread against azimuth, Variant I vs II.
    chairs = ShapeNetDataset(data_root, "val", categories=["chair"], image_size=model_cfg.image_size, n_points=model_cfg.n_points)
    chair_indices = _subset(chairs, settings["diversity_views"], settings["diversity_max_models"])
    variant2 = predict_split(load_model(runs / "plm" / "best.pt"), chairs, chair_indices, n_samples=settings["samples"], seed=seed)
    variant1 = predict_split(load_model(runs / "plm-lambda0" / "best.pt"), chairs, chair_indices, n_samples=settings["samples"], seed=seed)
    phi_o = course_train_config("plm").phi_o
    azimuth = variant2["azimuth"].numpy().astype(np.float64)
    spread2, spread1 = mean_pairwise_chamfer(variant2["samples"]), mean_pairwise_chamfer(variant1["samples"])
    back, front = back_front_masks(azimuth, phi_o)
    sigma_bins = azimuth_bins(azimuth, variant2["sigma"].numpy())
    variants = {}
    # The table protocol on the chairs' evaluation views (the views of Table 1).
    chosen = set(_per_category_subset(chairs, "rotate", None))
    eval_chairs = [i for i, index in enumerate(chair_indices) if index in chosen] or list(range(len(chair_indices)))
    eval_chairs = eval_chairs[:settings["eval_max_items"]]
    for name, out in (("Variant I", variant1), ("Variant II", variant2)):
        variants[name] = table1_row(out["pred"][eval_chairs], out["gt"][eval_chairs], seed=seed, workers=workers)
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
        "paper_variants": PAPER_VARIANTS,
    }
    seconds_evaluation = time.perf_counter() - evaluation_started

    results = {
        "table1": table1, "paper_table1": PAPER_TABLE1,
        "table2": table2, "paper_table2": PAPER_TABLE2,
        "per_category": per_category,
        "diversity": diversity,
        "training": {name: {key: history[key] for key in ("epochs", "train_loss", "val_chamfer", "best_epoch",
                                                         "best_val_chamfer", "steps", "seconds")}
                     for name, history in training.items()},
        "meta": {"data_name": data_root.name, "preset": _dataset_preset(data_root, settings["preset"]), "generated_data": generated,
                 "model_config": model_cfg.name, "quick": quick, "eval_items": len(eval_indices),
                 "seconds_data": seconds_data, "seconds_training": seconds_training,
                 "seconds_evaluation": seconds_evaluation, "torch_threads": torch.get_num_threads()},
    }
    results["findings"] = compute_findings(results)
    out_dir.mkdir(parents=True, exist_ok=True)
    results["_examples"] = examples
    diversity_data = {"azimuth": azimuth, "sigma": variant2["sigma"].numpy(), "spread": spread2, "spread_variant1": spread1}
    results["figures"] = write_figures(results, diversity_data, out_dir)
    del results["_examples"]
    results["meta"]["seconds_total"] = time.perf_counter() - started
    write_text_atomic(out_dir / "results.json", json.dumps(results, indent=2) + "\n")
    write_text_atomic(out_dir / "results.md", results_markdown(results))
    return results


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(prog="python -m lmnet_lib.reproduce", description=__doc__.split("\n\n")[0])
    parser.add_argument("--data", required=True, help="dataset folder (generated there if missing or empty)")
    parser.add_argument("--out", required=True, help="results folder (runs/ inside it)")
    parser.add_argument("--quick", action="store_true", help="tiny preset and config, a few steps (tests)")
    parser.add_argument("--device", default="auto")
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--no-progress", action="store_true")
    args = parser.parse_args(argv)
    try:
        results = reproduce(args.data, args.out, quick=args.quick, device=args.device,
                            progress=not args.no_progress, workers=args.workers, seed=args.seed)
    except (FileNotFoundError, ValueError) as error:
        print(f"error: {error}", file=sys.stderr)
        return 2
    if not args.no_progress:
        for item in results["findings"]:
            print(f"[{ {True: 'held', False: 'NOT held', None: 'n/a'}[item['held']] }] {item['finding']}: {item['detail']}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
