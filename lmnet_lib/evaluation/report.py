"""The reproduction's report: ``results.md`` and the figures beside ``results.json``.

``write_results`` writes what ``python -m lmnet_lib.reproduce`` and ``python -m lmnet_lib.evaluate`` measured:
the findings (``compute_findings``), the tables next to the paper's numbers, the training curves, the diversity
against azimuth and a few reconstructions.
"""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import torch

from lmnet_lib.evaluation.findings import compute_findings
from lmnet_lib.losses import target_sigma
from lmnet_lib.metrics import TABLE_METRICS
from lmnet_lib.paper import PAPER_TABLE1, PAPER_TABLE2, PAPER_VARIANTS
from lmnet_lib.utils.fileio import write_text_atomic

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


def _interval_text(interval) -> str:
    """ " [low, high]" of a 95 % interval, or "" without one."""
    return "" if not interval else f" [{interval[0]:.2f}, {interval[1]:.2f}]"


def results_markdown(results: dict) -> str:
    meta = results["meta"]
    lines = [f"# 3D-LMNet reproduction: {meta['model_config']} model, {meta.get('schedule', 'course')} schedule", ""]
    seeds = meta.get("seeds", [0])
    lines += [
        f"Data: `{meta['data_name']}` ({meta['preset']} preset), model config `{meta['model_config']}`, "
        f"{meta['eval_items']} val images per stage for Table 1 "
        f"({'every view of every model' if meta.get('eval_views') == 'all' else 'one view per model'}), "
        f"seed(s) {', '.join(map(str, seeds))}"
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
        "Mean over categories of the per-category means (the paper's mean row); the mean over images in brackets, "
        "with its 95 % interval over models where measured.",
        "",
        "| Metric | " + " | ".join(table1) + " |",
        "|---" * (len(table1) + 1) + "|",
    ]
    for metric in TABLE_METRICS:
        cells = [
            f"{_fmt(table1[n][metric], 2, table1[n].get(metric + '_sd'))} ({_fmt(table1[n][metric + '_items'])}"
            f"{_interval_text(table1[n].get(metric + '_items_interval'))}; "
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
    table4 = results.get("table4")
    if table4:
        categories = table4["categories"]
        lines += [
            "## Table 4: Pix3D (x100, Chamfer / EMD, mean over categories)",
            "",
            "| Model | " + " | ".join(categories) + " | mean |",
            "|---" * (len(categories) + 2) + "|",
        ]
        for name, row in table4["models"].items():
            cells = [
                "-" if (row.get(c) or {}).get("chamfer") is None else f"{row[c]['chamfer']:.2f} / {row[c]['emd']:.2f}"
                for c in [*categories, "mean"]
            ]
            lines.append(f"| {name} | " + " | ".join(cells) + " |")
        paper = table4["paper"]
        for name, row in paper.items():
            cells = [f"{row[c][0]:.2f} / {row[c][1]:.2f}" if c in row else "-" for c in [*categories, "mean"]]
            lines.append(f"| {name} (paper) | " + " | ".join(cells) + " |")
        lines += ["", f"{len(table4['skipped'])} records skipped (listed in results.json with the reason).", ""]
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
