"""Reproduce the paper's experiments at course scale on the synthetic dataset.

    python -m lmnet_lib.reproduce --data DATA --out RESULTS [--quick] [--seeds 0 1 2]

1. Data: if DATA is missing or empty, the synthetic dataset is generated
   there first (``lmnet_lib.synthetic.shapenet.make_dataset``, preset ``small``, or
   ``tiny`` with --quick); an existing folder is used as it is. Its images are
   decoded once and held in memory (``data.InMemoryShapeNet``) for every stage.
2. Trains every stage (``lmnet_lib.trainer.train_stage``, course config,
   ``course_train_config``) into
   ``RESULTS/runs/``: ae, baseline, lm-chamfer, lm-l2, lm-l1, plm (chairs) and
   plm with lambda 0 (Variant I). A re-run resumes / reuses finished stages.
   Each stage keeps the checkpoint its ``select_checkpoint`` names (as
   ``best.pt``): the best validation Chamfer, measured on a subset spread over
   every category and model of the val split, or, for the two plm runs, the
   last epoch (sigma keeps sharpening after the Chamfer of z = mu is flat).
3. Evaluates on the val split with ``lmnet_lib.evaluation`` by the paper's
   protocol (``lmnet_lib.metrics.evaluate``: box normalisation, 1024 points, ICP,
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

import functools
import json
import math
import statistics
import sys
import time
from pathlib import Path

import numpy as np
import torch

from lmnet_lib.config import (
    RUNS,
    ModelConfig,
    ReproductionSettings,
    reproduction_settings,
    run_stage,
    with_latent_dim,
)
from lmnet_lib.evaluation import (
    compute_findings,
    evaluate_diversity,
    evaluate_table1,
    icp_direction_effect,
    load_splits,
    null_space_errors,
    predict_split,
    table1_indices,
    table1_row,
    table_ground_truth,
)
from lmnet_lib.losses import target_sigma
from lmnet_lib.metrics import TABLE_METRICS
from lmnet_lib.paper import PAPER_TABLE1, PAPER_TABLE2, PAPER_VARIANTS
from lmnet_lib.synthetic.shapenet import alternatives_of, make_dataset
from lmnet_lib.train import load_model
from lmnet_lib.trainer import train_stage
from lmnet_lib.utils.cli import EXIT_OK, ArgumentParser, check_output_folder, non_negative_int, positive_int, report
from lmnet_lib.utils.fileio import write_text_atomic
from lmnet_lib.utils.machine import describe


def ensure_dataset(data_root: Path, preset: str, progress: bool, workers: int) -> bool:
    """Generate the synthetic dataset if ``data_root`` is missing or empty; True if generated."""
    if data_root.is_dir() and any(data_root.iterdir()):
        return False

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


# ---------------------------------------------------------------- markdown and figures


def spread_note(held, exceeds) -> str:
    """What results.md says of a finding's margin against the seed spread ("" with one seed).

    For a finding that did not hold the margin is how far it missed, so
    "larger than the spread" means it failed clearly, not that it held.
    """
    if exceeds is None:
        return ""
    if held is False:
        return (
            " It failed by more than the seed spread."
            if exceeds
            else " It failed by less than the seed spread (within the noise)."
        )
    return (
        " The margin is larger than the seed spread."
        if exceeds
        else " The margin is NOT larger than the seed spread (within the noise)."
    )


def _fmt(value, digits=2, sd=None):
    if value is None:
        return "-"
    return f"{value:.{digits}f}" if sd is None else f"{value:.{digits}f} ± {sd:.{digits}f}"


def _stride_words(stride: int) -> str:
    return "every view" if stride == 1 else f"one view in {stride}"


def results_markdown(results: dict) -> str:
    lines = ["# 3D-LMNet reproduction at course scale", ""]
    meta = results["meta"]
    seeds = meta.get("seeds", [0])
    lines += [
        f"Data: `{meta['data_name']}` ({meta['preset']} preset), model config `{meta['model_config']}`, "
        f"{meta['eval_items']} val images per stage for Table 1, seed(s) {', '.join(map(str, seeds))}"
        + (" (mean ± standard deviation over seeds)" if len(seeds) > 1 else "")
        + ".",
        "",
    ]
    lines += ["## Findings", ""]
    for item in results["findings"]:
        mark = {True: "held", False: "did NOT hold", None: "not measurable"}[item["held"]]
        spread = spread_note(item["held"], item.get("margin_exceeds_spread"))
        lines.append(f"- **{mark}**: {item['finding']} ({item['detail']}).{spread}")
    table1 = results["table1"]
    lines += [
        "",
        "## Table 1: reconstruction on val (x100)",
        "",
        "Mean over categories of the per-category means (the paper's mean row); the mean over images in brackets.",
        "",
        "| Metric | " + " | ".join(table1) + " |",
        "|---" * (len(table1) + 1) + "|",
    ]
    for metric in TABLE_METRICS:
        cells = [
            f"{_fmt(table1[n][metric], 2, table1[n].get(metric + '_sd'))} ({_fmt(table1[n][metric + '_items'])}; "
            f"paper {PAPER_TABLE1[n][metric]:.2f})"
            for n in table1
        ]
        lines.append(f"| {metric} | {' | '.join(cells)} |")
    table2 = results["table2"]
    lines += [
        "",
        '## Table 2: latent matching errors against z_P (x100, the paper\'s "scaled by 0.01")',
        "",
        "| Error | " + " | ".join(table2) + " |",
        "|---" * (len(table2) + 1) + "|",
    ]
    for error in ("l2", "l1"):
        cells = [
            f"{_fmt(table2[n][error], 3, table2[n].get(error + '_sd'))} (paper {PAPER_TABLE2[n][error]})"
            for n in table2
        ]
        lines.append(f"| {error.upper()} | {' | '.join(cells)} |")
    lines += ["", "Errors are means over the batch and the latent dimensions (the released code's reduction).", ""]
    lines += ["## Per category (x100, Chamfer / EMD)", ""]
    categories = sorted({c for stage in results["per_category"].values() for c in stage})
    lines += [
        "| Category | " + " | ".join(results["per_category"]) + " |",
        "|---" * (len(results["per_category"]) + 1) + "|",
    ]
    for category in categories:
        cells = []
        for stage in results["per_category"].values():
            entry = stage.get(category)
            cells.append("-" if entry is None else f"{entry['chamfer']:.2f} / {entry['emd']:.2f}")
        lines.append(f"| {category} | " + " | ".join(cells) + " |")
    diversity = results.get("diversity")
    if diversity:
        centres = diversity["sigma_by_azimuth"]["centre_deg"]
        lines += [
            "",
            "## Diversity (plm on chairs)",
            "",
            f"phi_o {diversity['phi_o_deg']:.0f} deg, {int(diversity['samples'])} samples per image, "
            f"{int(diversity['images'])} val images.",
            "",
            "| Azimuth bin (deg) | " + " | ".join(f"{c:.0f}" for c in centres) + " |",
            "|---" * (len(centres) + 1) + "|",
            "| mean sigma (Variant II) | "
            + " | ".join(_fmt(v, 4) for v in diversity["sigma_by_azimuth"]["mean"])
            + " |",
            "| target sigma | " + " | ".join(_fmt(v, 4) for v in diversity["target_sigma_by_bin"]) + " |",
            "| spread x100 (Variant II) | "
            + " | ".join(_fmt(v, 3) for v in diversity["spread_by_azimuth"]["mean"])
            + " |",
            "| spread x100 (Variant I) | "
            + " | ".join(_fmt(v, 3) for v in diversity["spread_by_azimuth_variant1"]["mean"])
            + " |",
        ]
        coverage = diversity.get("coverage")
        if coverage:
            for name in ("Variant II", "Variant I"):
                lines.append(
                    f"| coverage ({name}) | "
                    + " | ".join(_fmt(v) for v in coverage[name]["coverage_by_azimuth"]["mean"])
                    + " |"
                )
            for name in ("Variant II", "Variant I"):
                lines.append(
                    f"| best-of-K CD x100 ({name}) | "
                    + " | ".join(_fmt(v) for v in coverage[name]["best_of_k_by_azimuth"]["mean"])
                    + " |"
                )
        lines += [
            "",
            "Back / front spread ratio: "
            f"{_fmt(diversity['back_front_spread_ratio'], 2, diversity.get('back_front_spread_ratio_sd'))} "
            f"(back: within 30 deg of phi_o, front: within 30 deg of the opposite view; Variant I: "
            f"{_fmt(diversity['back_front_spread_ratio_variant1'])}).",
            "",
        ]
        if coverage:
            lines += [
                f"Hidden-attribute coverage: {int(coverage['images'])} images of {int(coverage['models'])} val chairs "
                f"whose {' or '.join(coverage['attributes'])} is hidden from behind; "
                "the share of the alternatives (the same chair "
                f"with each value of the hidden attribute) that some of the K samples is nearest to. One answer gives "
                f"{coverage['single_answer']:.2f}.",
                "",
                "| | coverage back | coverage front | best-of-K CD back | best-of-K CD front |",
                "|---|---|---|---|---|",
            ]
            for name in ("Variant I", "Variant II"):
                c, b = coverage[name]["coverage"], coverage[name]["best_of_k"]
                lines.append(
                    f"| {name} | {_fmt(c['back'])} | {_fmt(c['front'])} | {_fmt(b['back'])} | {_fmt(b['front'])} |"
                )
            lines.append("")
        lines += [
            "| Chairs | Chamfer (one sampled z) | EMD (one sampled z) | Chamfer (z = mu) | EMD (z = mu) |",
            "|---|---|---|---|---|",
        ]
        for name, values in diversity["variants"].items():
            paper, mu = PAPER_VARIANTS[name], diversity["variants_mu"][name]
            lines.append(
                f"| {name} | {_fmt(values['chamfer'], 2, values.get('chamfer_sd'))} (paper {paper['chamfer']:.2f}) | "
                f"{_fmt(values['emd'], 2, values.get('emd_sd'))} (paper {paper['emd']:.2f}) | "
                f"{_fmt(mu['chamfer'])} | {_fmt(mu['emd'])} |"
            )
        lines += [
            "",
            f"Both variants are scored on {diversity['variants']['Variant I']['items']} of the "
            f"{int(diversity['images'])} chair images ({_stride_words(diversity.get('variant_stride', 1))} of every "
            "chair, in every azimuth bin). "
            "The released evaluation scores the probabilistic encoder on one sampled z = mu + eps sigma; "
            "the paper's Variant I / II numbers most likely come from that.",
            "",
        ]
        difference = diversity.get("variant_difference")
        if difference:
            lines += [
                "Variant II - Variant I, paired per image, with its 95 % interval over chairs (x100):",
                "",
                "| | Chamfer | EMD |",
                "|---|---|---|",
            ]
            for kind, label in (("sampled", "one sampled z"), ("mu", "z = mu")):
                cells = [
                    f"{_fmt(difference[kind][m]['mean'])} [{_fmt(difference[kind][m]['interval'][0])}, "
                    f"{_fmt(difference[kind][m]['interval'][1])}]"
                    for m in TABLE_METRICS
                ]
                lines.append(f"| {label} | {' | '.join(cells)} |")
            lines.append("")
    icp = results.get("icp_direction")
    if icp:
        lines += [
            "## ICP direction",
            "",
            f"On {icp['pairs']} LM-L1 chair predictions, aligning the ground truth onto the prediction instead of the "
            f"prediction onto the ground truth changes Chamfer by up to {icp['chamfer_max']:.2f} "
            f"(mean {icp['chamfer_mean']:.2f}) "
            f"and EMD by up to {icp['emd_max']:.2f} (mean {icp['emd_mean']:.2f}), x100.",
            "",
        ]
    lines += [
        "## Training",
        "",
        "| Stage | epochs | steps | best epoch | best val Chamfer x100 | seconds |",
        "|---|---|---|---|---|---|",
    ]
    for name, history in results["training"].items():
        lines.append(
            f"| {name} | {len(history['epochs'])} | {history['steps']} | {history['best_epoch']} | "
            f"{_fmt(history['best_val_chamfer'])} | {history['seconds']:.0f} |"
        )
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
        axes[0].plot(
            np.degrees(grid),
            target_sigma(torch.from_numpy(grid), phi_o=math.radians(results["diversity"]["phi_o_deg"])).numpy(),
            color="k",
            label="target eta exp(-dphi^2/delta^2)",
        )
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


def run_seed(
    data_root: Path,
    out_dir: Path,
    splits: dict,
    settings: ReproductionSettings,
    seed: int,
    device: str,
    progress: bool,
    workers: int,
) -> dict:
    """Train every stage with one seed into ``out_dir/runs`` and evaluate; the results dict (not written)."""
    model_cfg: ModelConfig = settings.model_config
    runs = out_dir / "runs"
    seconds = {}

    # 1. Train (resume=True: a finished stage is reused, an interrupted one continued).
    training = {}
    for run in RUNS:
        config = settings.run_train_config(run, seed)
        started = time.perf_counter()
        training[run] = train_stage(
            run_stage(run),
            data_root,
            runs,
            model_cfg,
            config,
            device=device,
            progress=progress,
            resume=True,
            datasets=splits,
        )
        seconds[f"train {run}"] = time.perf_counter() - started

    # 2. Table 1, Table 2, per category.
    started = time.perf_counter()
    val_all = splits["val"]
    table = evaluate_table1(lambda stage: load_model(runs / stage / "best.pt"), val_all, settings, seed, workers)
    table1, table2, per_category, examples = table["table1"], table["table2"], table["per_category"], table["examples"]
    eval_indices, lm_l1_chairs = table["indices"], table["lm_l1_chairs"]
    seconds["evaluate Table 1 and 2"] = time.perf_counter() - started

    # 3. Diversity on chairs: sigma and spread against azimuth, Variant I vs II, coverage.
    started = time.perf_counter()
    diversity, diversity_data = evaluate_diversity(
        lambda stage: load_model(runs / stage / "best.pt"),
        val_all,
        settings,
        seed,
        workers,
        alternatives=functools.partial(alternatives_of, data_root),
        variant_stride=settings.variant_stride,
    )
    seconds["evaluate diversity and coverage"] = time.perf_counter() - started
    started = time.perf_counter()
    icp = icp_direction_effect(*lm_l1_chairs, seed=seed) if lm_l1_chairs and len(lm_l1_chairs[0]) else None
    seconds["evaluate ICP direction"] = time.perf_counter() - started

    results = {
        "table1": table1,
        "paper_table1": PAPER_TABLE1,
        "table2": table2,
        "paper_table2": PAPER_TABLE2,
        "per_category": per_category,
        "diversity": diversity,
        "icp_direction": icp,
        "training": {
            name: {
                key: history.get(key)
                for key in (
                    "epochs",
                    "train_loss",
                    "val_chamfer",
                    "val_fscore",
                    "best_epoch",
                    "best_val_chamfer",
                    "steps",
                    "seconds",
                )
            }
            for name, history in training.items()
        },
        "meta": {
            "data_name": data_root.name,
            "preset": _dataset_preset(data_root, settings.preset),
            "model_config": model_cfg.name,
            "eval_items": len(eval_indices),
            "seeds": [seed],
            "seconds": seconds,
        },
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
        for metric in TABLE_METRICS:
            row[f"{metric}_sd"] = _sd([r["table1"][name][metric] for r in per_seed])
    for name, row in results["table2"].items():
        for error in ("l1", "l2"):
            row[f"{error}_sd"] = _sd([r["table2"][name][error] for r in per_seed])
    diversity = results["diversity"]
    # One seed's per-image scores and its intervals over chairs: no mean over seeds (the seeds' spread instead).
    for key in ("variant_positions", "variant_scores", "variant_difference"):
        diversity.pop(key, None)
    for name, row in diversity["variants"].items():
        for metric in TABLE_METRICS:
            row[f"{metric}_sd"] = _sd([r["diversity"]["variants"][name][metric] for r in per_seed])
    diversity["back_front_spread_ratio_sd"] = _sd([r["diversity"]["back_front_spread_ratio"] for r in per_seed])
    results.update(paper_table1=PAPER_TABLE1, paper_table2=PAPER_TABLE2)
    results["training"] = {
        f"{name} (seed {r['meta']['seeds'][0]})": history for r in per_seed for name, history in r["training"].items()
    }
    meta = dict(per_seed[0]["meta"])
    meta["seeds"] = [r["meta"]["seeds"][0] for r in per_seed]
    meta["seconds"] = {
        f"{key} (seed {r['meta']['seeds'][0]})": value for r in per_seed for key, value in r["meta"]["seconds"].items()
    }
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


def reproduce(
    data_root,
    out_dir,
    quick: bool = False,
    device: str = "auto",
    progress: bool = True,
    workers: int = 2,
    seed: int = 0,
    seeds=None,
    schedule: str = "course",
) -> dict:
    """Train every stage, evaluate, write results.json / results.md / figures; return the results.

    seed: the one seed of a default run (results in ``out_dir``). seeds: a
    list of seeds instead; each is run into ``out_dir/seed<s>/`` and the
    aggregated results (means, standard deviations) go to ``out_dir``.
    schedule: "course" (minutes: about 10 with native bfloat16, about 20 in float32) or "converged"
    (the shipped models' schedule, ``config.converged_train_config``).
    """
    started = time.perf_counter()
    machine = describe()  # the CPU, the date and the load when the run started: its times depend on them
    data_root, out_dir = Path(data_root), Path(out_dir)
    settings = reproduction_settings(quick, schedule)
    model_cfg: ModelConfig = settings.model_config
    generated = ensure_dataset(data_root, settings.preset, progress, workers)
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
    results["meta"].update(
        generated_data=generated, quick=quick, schedule=schedule, torch_threads=torch.get_num_threads(), **machine
    )
    results["meta"]["seconds"]["total"] = time.perf_counter() - started
    write_results(results, out_dir)
    return results


def format_latent_study(study: dict) -> str:
    """The latent study as a Markdown table: per k, LM-Chamfer and LM-L1's latent errors, their ratio, the
    null space's dimension and its share of the L2 error."""
    lines = [
        "| k | null dim | LM-Chamfer L1 | LM-L1 L1 | ratio L1 | LM-Chamfer L2 | LM-L1 L2 | ratio L2 "
        "| LM-Chamfer L2 in null space | Chamfer LM-Chamfer / LM-L1 |",
        "|---|---|---|---|---|---|---|---|---|---|",
    ]
    for k, row in study["rows"].items():
        c, l1 = row["LM-Chamfer"], row["LM-L1"]
        lines.append(
            f"| {k} | {c['null_dim']} | {c['l1']:.2f} | {l1['l1']:.2f} | {c['l1'] / l1['l1']:.1f}x | {c['l2']:.2f} "
            f"| {l1['l2']:.2f} | {c['l2'] / l1['l2']:.1f}x | {100 * c['null_share']:.0f} % "
            f"| {c['chamfer']:.2f} / {l1['chamfer']:.2f} |"
        )
    return "\n".join(lines)


LATENT_STUDY_RUNS = ("ae", "lm-chamfer", "lm-l1")  # Table 2's two extremes and the autoencoder they need


def latent_dim_study(
    data_root,
    out_dir,
    latent_dims=(128, 512),
    quick: bool = False,
    device: str = "auto",
    progress: bool = True,
    workers: int = 2,
    seed: int = 0,
) -> dict:
    """Table 2's gap against the latent size: ae, LM-Chamfer and LM-L1 trained with each k, their latent errors
    split by D_P's null space (``evaluation.null_space_errors``); written to ``out_dir/latent_study.json``.

    The paper's LM-Chamfer has about 11x LM-L1's L1 latent error, the course's about 3.6x. With the paper's
    512-d latent, D_P's first layer (512 -> 256) has a 256-d null space: the Chamfer loss never sees that part
    of z_I, the latent losses do fit it. Each k trains into ``out_dir/latent<k>/runs`` (course schedule,
    ``with_latent_dim``; a re-run resumes) and is scored on the val items of Table 1.

    Returns:
        {"latent_dims", "rows": {str(k): {"LM-Chamfer": ``null_space_errors`` + "chamfer", "emd", "LM-L1": ...,
        "AE": {"chamfer", "emd"}}}, "meta"}.
    """
    started = time.perf_counter()
    data_root, out_dir = Path(data_root), Path(out_dir)
    settings = reproduction_settings(quick)
    ensure_dataset(data_root, settings.preset, progress, workers)
    rows, seconds = {}, {}
    splits = load_splits(data_root, settings.model_config)  # decoded once: the images do not depend on k
    for latent_dim in latent_dims:
        model_cfg = with_latent_dim(settings.model_config, latent_dim)
        runs = out_dir / f"latent{latent_dim}" / "runs"
        for run in LATENT_STUDY_RUNS:
            run_started = time.perf_counter()
            train_stage(
                run,
                data_root,
                runs,
                model_cfg,
                settings.run_train_config(run, seed),
                device=device,
                progress=progress,
                resume=True,
                datasets=splits,
            )
            seconds[f"train {run} (k = {latent_dim})"] = time.perf_counter() - run_started
        val = splits["val"]
        indices = table1_indices(val, settings)
        gt = None
        row = {}
        for name, run in (("AE", "ae"), ("LM-Chamfer", "lm-chamfer"), ("LM-L1", "lm-l1")):
            model = load_model(runs / run / "best.pt")
            out = predict_split(model, val, indices)
            gt = table_ground_truth(val, indices, out.gt) if gt is None else gt
            scores = table1_row(out.pred, gt, seed=seed, workers=workers)
            row[name] = {metric: scores[metric] for metric in TABLE_METRICS}
            if run != "ae":
                row[name].update(null_space_errors(out.z_image, out.z_points, model.decoder.layers[0].weight))
        rows[str(latent_dim)] = row
    study = {
        "latent_dims": list(latent_dims),
        "rows": rows,
        "paper_table2": PAPER_TABLE2,
        "meta": {
            "data_name": data_root.name,
            "preset": _dataset_preset(data_root, settings.preset),
            "schedule": settings.schedule,
            "eval_items": len(indices),
            "seed": seed,
            "quick": quick,
            "seconds": dict(seconds, total=time.perf_counter() - started),
        },
    }
    out_dir.mkdir(parents=True, exist_ok=True)
    write_text_atomic(out_dir / "latent_study.json", json.dumps(study, indent=2) + "\n")
    return study


def main(argv=None) -> int:
    """The command line; returns the exit status (0 done, 1 data problem or non-finite loss, 2 usage error)."""
    parser = ArgumentParser(
        prog="python -m lmnet_lib.reproduce",
        description=__doc__.split("\n\n")[0],
        epilog="Exit status: 0 done, 1 a data problem or a loss that became non-finite, "
        "2 a usage error; each reported in one line.",
    )
    parser.add_argument("--data", required=True, help="dataset folder (generated there if missing or empty)")
    parser.add_argument("--out", required=True, help="results folder (runs/ inside it)")
    parser.add_argument("--quick", action="store_true", help="tiny preset and config, a few steps (tests)")
    parser.add_argument("--device", default="auto")
    parser.add_argument("--workers", type=positive_int, default=2)
    parser.add_argument("--seed", type=non_negative_int, default=0, help="the seed of a one-seed run (default 0)")
    parser.add_argument(
        "--seeds",
        type=non_negative_int,
        nargs="+",
        default=None,
        help="run every seed (e.g. 0 1 2) into OUT/seed<s>/ and report mean and standard deviation",
    )
    parser.add_argument(
        "--schedule",
        choices=("course", "converged"),
        default="course",
        help="course: minutes, about 10 with native bfloat16, about 20 in float32 (default); "
        "converged: the shipped models' schedule (~100 min)",
    )
    parser.add_argument(
        "--latent-study",
        type=positive_int,
        nargs="+",
        default=None,
        metavar="K",
        help="instead: train ae, lm-chamfer and lm-l1 with each latent size K (e.g. 128 512) and write "
        "OUT/latent_study.json (Table 2's gap and D_P's null space)",
    )
    parser.add_argument("--no-progress", action="store_true")
    args = parser.parse_args(argv)
    try:
        data = Path(args.data)
        if not (data.is_dir() and any(data.iterdir())):  # the dataset will be generated there
            check_output_folder(data, "--data")
        check_output_folder(args.out, "--out")
        if args.latent_study is not None:
            study = latent_dim_study(
                args.data,
                args.out,
                latent_dims=tuple(args.latent_study),
                quick=args.quick,
                device=args.device,
                progress=not args.no_progress,
                workers=args.workers,
                seed=args.seed,
            )
            if not args.no_progress:
                print(format_latent_study(study))
            return EXIT_OK
        results = reproduce(
            args.data,
            args.out,
            quick=args.quick,
            device=args.device,
            progress=not args.no_progress,
            workers=args.workers,
            seed=args.seed,
            seeds=args.seeds,
            schedule=args.schedule,
        )
    except (ValueError, OSError, FloatingPointError) as error:  # one line; 1 for data problems, 2 for usage errors
        return report(error)
    if not args.no_progress:
        for item in results["findings"]:
            print(
                f"[{ {True: 'held', False: 'NOT held', None: 'n/a'}[item['held']] }] "
                f"{item['finding']}: {item['detail']}"
            )
    return EXIT_OK


if __name__ == "__main__":
    sys.exit(main())
