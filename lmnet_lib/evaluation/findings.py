"""The paper's findings, each defined once and checked against our numbers.

- ``FINDINGS``: the registry, one ``Finding`` each (its key, its one text,
  the rows it compares, its threshold); ``TABLE1_ORDERINGS`` the Table 1
  orderings among them.
- ``compute_findings``: every finding held or not on one results dict (a
  run's, the seed means of the reproduction's, the shipped models').
- ``ordering_table``, ``latent_table``, ``spread_ratio_table``: one table
  per finding, a row per source (your quick run, the shipped models with
  bootstrap intervals, the three-seed reproduction, the paper), and
  ``format_ordering_table``, ``format_latent_table``,
  ``format_spread_ratio_table`` that print them under the finding's text.

Read beside notebooks/04 (Table 1 and 2's findings, section 8) and 06 (the
back / front spread).
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np

from lmnet_lib.evaluation.scoring import TABLE1_STAGES
from lmnet_lib.evaluation.statistics import bootstrap_interval, intervals_verdict, verdict
from lmnet_lib.losses import azimuth_difference
from lmnet_lib.metrics import TABLE_METRICS


class Finding(NamedTuple):
    """One of the paper's findings, defined once: ``compute_findings`` checks it and its table shows it.

    Attributes:
        key: its short name, what the code and the notebooks index it by (and a table's row label).
        text: the one sentence every report and table prints (the shipped reproduction.json stores it as is).
        compares: the rows it compares: (better, worse) Table 1 rows for an ordering, (reference, variants...)
            Table 2 rows for the latent errors, (new, old) variants for the diversity findings.
        threshold: the factor, ratio or angle it asks for; None for a plain comparison.
        reported: whether ``compute_findings`` reports it (False: only its table in notebook 04 shows it).
    """

    key: str
    text: str
    compares: tuple = ()
    threshold: float | None = None
    reported: bool = True


# The paper's findings, in the order compute_findings reports them (and reproduction.json stores them).
FINDINGS = {
    finding.key: finding
    for finding in (
        Finding(
            "The autoencoder is best",
            "The autoencoder (an empirical reference, not a bound) is best in both metrics",
            ("AE",),
        ),
        Finding(
            "LM-L1 is better than LM-Chamfer",
            "LM-L1 is better than LM-Chamfer in both Chamfer and EMD",
            ("LM-L1", "LM-Chamfer"),
        ),
        Finding(
            "LM-L2 is better than LM-Chamfer",
            "LM-L2 is better than LM-Chamfer in both Chamfer and EMD",
            ("LM-L2", "LM-Chamfer"),
        ),
        Finding(
            "LM-L1 beats the end-to-end baseline",
            "Latent matching (LM-L1) beats the end-to-end baseline in both metrics",
            ("LM-L1", "Baseline"),
        ),
        Finding(
            "LM-L1 is better than LM-L2",
            "LM-L1 is better than LM-L2 in both Chamfer and EMD (the paper's Table 1: the L1 loss matches best)",
            ("LM-L1", "LM-L2"),
        ),
        Finding(
            "LM-L2 beats the end-to-end baseline",
            "Latent matching with the L2 loss (LM-L2) also beats the end-to-end baseline in both metrics",
            ("LM-L2", "Baseline"),
        ),
        # compute_findings checks the autoencoder against every row ("The autoencoder is best"); this table
        # shows it against the best image stage of the paper.
        Finding(
            "The autoencoder is better than LM-L1",
            "The autoencoder is better than LM-L1 in both Chamfer and EMD",
            ("AE", "LM-L1"),
            reported=False,
        ),
        Finding(
            "latent errors",
            "The latent errors of LM-L1 and LM-L2 are far below LM-Chamfer's (at least 2x lower in L1 and L2)",
            ("LM-Chamfer", "LM-L1", "LM-L2"),
            threshold=2.0,
        ),
        Finding(
            "sigma peaks near phi_o",
            "The predicted sigma peaks near phi_o (the peak azimuth bin within 30 deg of phi_o)",
            threshold=30.0,
        ),
        Finding(
            "back / front spread",
            "Sampled reconstructions spread at least 3x more for back views than for front views",
            threshold=3.0,
        ),
        Finding(
            "Variant II is no worse than Variant I",
            "Variant II (diversity loss) is no worse than Variant I on chairs in both metrics (one sampled z each)",
            ("Variant II", "Variant I"),
        ),
        Finding(
            "coverage from behind",
            "From behind, Variant II's samples cover more of the hidden alternatives than from the front "
            "(the 95 % intervals over chairs separate)",
            ("Variant II", "Variant I"),
        ),
    )
}
# Table 1's orderings, one table each: (key, better, worse); each holds when "better" is lower in both metrics.
TABLE1_ORDERINGS = tuple(
    (finding.key, *finding.compares)
    for finding in FINDINGS.values()
    if len(finding.compares) == 2 and all(name in TABLE1_STAGES for name in finding.compares)
)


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
        [{"finding": str, "held": bool | None, "detail": str, "margin_exceeds_spread": bool | None}], one per
        reported entry of ``FINDINGS`` whose numbers are in ``results``, in its order ("finding": its text);
        "held" is None when the numbers needed are missing.

    With several seeds the numbers are seed means and "margin_exceeds_spread" says whether the smallest margin
    behind the finding is larger than the spread over seeds (the larger standard deviation of the two numbers
    compared); None with one seed.

    Taught in notebooks/04_latent_matching.ipynb, section 8.
    """
    findings = []
    table1 = results["table1"]

    def add(key, held, detail, margins=()):
        exceeds = None
        spreads = [(m, s) for m, s in margins if s is not None]
        if spreads:
            exceeds = all(m > s for m, s in spreads)
            smallest = min(spreads, key=lambda ms: ms[0] - ms[1])
            detail += f"; smallest margin {smallest[0]:.3g} vs seed sd {smallest[1]:.3g}"
        findings.append(
            {
                "finding": FINDINGS[key].text,
                "held": None if held is None else bool(held),
                "detail": detail,
                "margin_exceeds_spread": exceeds,
            }
        )

    def compare(a_name, b_name, metric):
        a, b = table1[a_name], table1[b_name]
        return _margin(a[metric], b[metric], a.get(f"{metric}_sd"), b.get(f"{metric}_sd"))

    (best,) = FINDINGS["The autoencoder is best"].compares
    ae = table1[best]
    others = [name for name in table1 if name != best]
    best_other = {m: min(others, key=lambda n: table1[n][m]) for m in TABLE_METRICS}
    add(
        "The autoencoder is best",
        all(ae[m] < table1[n][m] for n in others for m in TABLE_METRICS),
        f"{best} CD {ae['chamfer']:.2f} EMD {ae['emd']:.2f}; best other CD "
        f"{table1[best_other['chamfer']]['chamfer']:.2f} EMD {table1[best_other['emd']]['emd']:.2f}",
        [compare(best, best_other[m], m) for m in TABLE_METRICS],
    )
    for key, better, worse in TABLE1_ORDERINGS:
        if FINDINGS[key].reported:
            add(
                key,
                all(table1[better][m] < table1[worse][m] for m in TABLE_METRICS),
                f"{better} {table1[better]['chamfer']:.2f}/{table1[better]['emd']:.2f} vs {worse} "
                f"{table1[worse]['chamfer']:.2f}/{table1[worse]['emd']:.2f}",
                [compare(better, worse, m) for m in TABLE_METRICS],
            )
    table2 = results["table2"]
    reference, *variants = FINDINGS["latent errors"].compares
    factor = FINDINGS["latent errors"].threshold
    ratios = {name: min(table2[reference][e] / max(table2[name][e], 1e-12) for e in ("l1", "l2")) for name in variants}
    add(
        "latent errors",
        all(r >= factor for r in ratios.values()),
        ", ".join(f"{reference} / {n} >= {r:.1f}x" for n, r in ratios.items()),
        [
            _margin(
                table2[reference][e],
                factor * table2[n][e],
                table2[reference].get(f"{e}_sd"),
                None if table2[n].get(f"{e}_sd") is None else factor * table2[n][f"{e}_sd"],
            )
            for n in variants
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
            "sigma peaks near phi_o",
            off <= FINDINGS["sigma peaks near phi_o"].threshold,
            f"peak at the {peak:.0f} deg bin, {off:.0f} deg from phi_o = {phi_o:.0f} deg",
        )
        ratio, threshold = diversity["back_front_spread_ratio"], FINDINGS["back / front spread"].threshold
        add(
            "back / front spread",
            None if ratio is None else ratio >= threshold,
            "no front or back views" if ratio is None else f"back / front spread ratio {ratio:.2f}",
            [] if ratio is None else [_margin(ratio, threshold, diversity.get("back_front_spread_ratio_sd"))],
        )
        variants = diversity["variants"]
        new, old = FINDINGS["Variant II is no worse than Variant I"].compares
        if old in variants and new in variants:
            v1, v2 = variants[old], variants[new]
            add(
                "Variant II is no worse than Variant I",
                all(v2[m] <= v1[m] for m in TABLE_METRICS),
                f"{new} {v2['chamfer']:.2f}/{v2['emd']:.2f} vs {old} {v1['chamfer']:.2f}/{v1['emd']:.2f}",
                [_margin(v1[m], v2[m], v1.get(f"{m}_sd"), v2.get(f"{m}_sd")) for m in TABLE_METRICS],
            )
        coverage = diversity.get("coverage")
        new, old = FINDINGS["coverage from behind"].compares
        if coverage and new in coverage:
            c2 = coverage[new]["coverage"]
            intervals = coverage[new].get("coverage_interval") or {}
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
                    "coverage from behind",
                    separate,
                    f"coverage back {c2['back']:.2f} vs front {c2['front']:.2f}{shown} (one answer: "
                    f"{coverage['single_answer']:.2f}; {old} back {coverage[old]['coverage']['back']:.2f})",
                )
    return findings


# The sources' labels: each names its protocol and its schedule (the course schedule's seeds are a regime of their
# own, under-trained, never the noise of a converged verdict).
SHIPPED_LABEL = "shipped, held-out (converged; one view per shape, 70 images)"
EVERY_VIEW_LABEL = "every view, shipped (converged; 24 views x 70 shapes = 1680 images, 95 % over shapes)"
REPRODUCTION_LABEL = "reproduction, 3 seeds (the course schedule, 10-20 minutes a seed: a regime of its own)"
PAPER_LABEL = "paper (ShapeNet, 13 categories)"


def _quick_label(quick_steps: int | None, mode: str = "quick") -> str:
    """Your run's row label: its mode (``course.MODES``) and its steps, "yours (quick, 84 steps)"."""
    return f"yours ({mode})" if quick_steps is None else f"yours ({mode}, {quick_steps} steps)"


def _finding_sources(quick, shipped_items, reproduction, paper, quick_steps, mode: str = "quick") -> list:
    """(label, table, per-item scores) of each source given, in the order of a finding's table."""
    sources = [
        (_quick_label(quick_steps, mode), quick, None),
        (SHIPPED_LABEL, None, shipped_items),
        (REPRODUCTION_LABEL, reproduction, None),
        (PAPER_LABEL, paper, None),
    ]
    return [source for source in sources if source[1] is not None or source[2] is not None]


def _row_verdict(verdicts: list) -> str:
    """A row's verdict: "holds" when every column holds, "fails" when one fails, else "within the noise"."""
    return "holds" if all(v == "holds" for v in verdicts) else "fails" if "fails" in verdicts else "within the noise"


def ordering_table(
    better: str,
    worse: str,
    quick: dict | None = None,
    shipped_items: dict | None = None,
    reproduction: dict | None = None,
    paper: dict | None = None,
    seed: int = 0,
    quick_steps: int | None = None,
    every_view: dict | None = None,
    mode: str = "quick",
) -> list:
    """The rows of one Table 1 ordering ("``better`` has the lower Chamfer and EMD"), one per source.

    Args:
        better, worse: Table 1 row names ("LM-L1", "Baseline", ...).
        quick: your run's Table 1 ({name: {"chamfer", "emd"}}), labelled with its steps by the caller.
        shipped_items: the shipped models' per-image scores on the held-out set: {"categories": [P],
            "scores": {stage: {"chamfer": [P], "emd": [P]}}} (the manifest's ``per_item``).
        reproduction: the three-seed Table 1 ({name: {"chamfer", "chamfer_sd", "emd", "emd_sd"}}).
        paper: the paper's Table 1.
        quick_steps, mode: the steps and the mode of your run, for its row's label "yours (quick, N steps)".
        every_view: the shipped models' margins on every view of the held-out shapes ({metric: {"margin",
            "interval", "verdict"}}, the converged study's ``comparisons`` entry, 95 % over shapes): a row after the
            one-view one, which stays as the quick check.

    Returns:
        [{"source", "chamfer", "emd", "verdict"}]: per metric {"margin" (worse - better, positive where the
        ordering holds), "interval" (95 % bootstrap over the held-out images, shipped only), "sd" (seed
        spread, reproduction only), "verdict"}; the row's verdict is "holds" when both metrics hold, "fails"
        when one fails, else "within the noise".
    """
    rows = []
    for source, table, items in _finding_sources(quick, shipped_items, reproduction, paper, quick_steps, mode):
        row = {"source": source}
        for metric in TABLE_METRICS:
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
        row["verdict"] = _row_verdict([row[metric]["verdict"] for metric in TABLE_METRICS])
        rows.append(row)
        if every_view is not None and items is not None:
            row = {"source": EVERY_VIEW_LABEL}
            for metric in TABLE_METRICS:
                row[metric] = {key: every_view[metric][key] for key in ("margin", "interval", "verdict")} | {"sd": None}
            row["verdict"] = _row_verdict([row[metric]["verdict"] for metric in TABLE_METRICS])
            rows.append(row)
    return rows


def format_ordering_table(finding: str, rows: list) -> str:
    """``format_finding_table`` of an ordering under the finding's text: margins x100, worse - better, 95 %
    intervals in brackets.

    Args:
        finding: the key of a Table 1 ordering (``TABLE1_ORDERINGS``), e.g. "LM-L1 is better than LM-Chamfer".
        rows: its ``ordering_table``.
    """
    keys = [key for key, _, _ in TABLE1_ORDERINGS]
    if finding not in keys:
        raise ValueError(f"finding: expected the key of a Table 1 ordering, one of {keys}, got {finding!r}")
    return format_finding_table(
        f"{FINDINGS[finding].text} (margin = worse - better, x100; > 0 where it holds)",
        rows,
        {metric: f"{label} margin" for metric, label in TABLE_METRICS.items()},
    )


def latent_table(
    quick: dict | None = None,
    shipped_items: dict | None = None,
    reproduction: dict | None = None,
    paper: dict | None = None,
    factor: float = FINDINGS["latent errors"].threshold,
    seed: int = 0,
    quick_steps: int | None = None,
    mode: str = "quick",
) -> list:
    """The rows of Table 2's finding ("LM-L1's and LM-L2's latent errors are ``factor`` x below LM-Chamfer's").

    Args:
        quick, reproduction, paper: Table 2s ({name: {"l1", "l2"}}; the reproduction's with "l1_sd", "l2_sd").
        shipped_items: per-image latent errors of the shipped models, {name: {"l1": [P], "l2": [P]}} (the mean
            over the latent dimensions per image, x100, as ``latent_errors``).
        factor, seed, quick_steps, mode: the finding's factor, the bootstrap's seed, your run's steps and mode.

    Returns:
        [{"source", "LM-L1 l1", "LM-L1 l2", "LM-L2 l1", "LM-L2 l2", "verdict", "ratios"}]: each entry as in
        ``ordering_table`` for the margin LM-Chamfer's error - ``factor`` x the variant's (> 0 where it holds);
        "ratios" {"LM-L1 l1", ...: LM-Chamfer's mean error / the variant's}, the number the paper's Table 2 gives
        (10.9x in L1 for LM-L1), printed beside the verdict.

    The rows compared and the factor are those of ``FINDINGS["latent errors"]``.
    """
    reference, *variants = FINDINGS["latent errors"].compares
    rows = []
    for source, table, items in _finding_sources(quick, shipped_items, reproduction, paper, quick_steps, mode):
        row = {"source": source, "ratios": {}}
        for name in variants:
            for error in ("l1", "l2"):
                means = (
                    (np.mean(items[reference][error]), np.mean(items[name][error]))
                    if items is not None
                    else (table[reference][error], table[name][error])
                )
                row["ratios"][f"{name} {error}"] = float(means[0] / max(means[1], 1e-12))
                if items is not None:
                    per_image = np.asarray(items[reference][error]) - factor * np.asarray(items[name][error])
                    entry = {
                        "margin": float(per_image.mean()),
                        "interval": bootstrap_interval(per_image, seed=seed),
                        "sd": None,
                    }
                else:
                    sd_a, sd_b = table[reference].get(f"{error}_sd"), table[name].get(f"{error}_sd")
                    spreads = [s for s in (sd_a, None if sd_b is None else factor * sd_b) if s is not None]
                    entry = {
                        "margin": table[reference][error] - factor * table[name][error],
                        "interval": None,
                        "sd": max(spreads) if spreads else None,
                    }
                entry["verdict"] = verdict(entry["margin"], entry["interval"], entry["sd"])
                row[f"{name} {error}"] = entry
        row["verdict"] = _row_verdict([row[f"{n} {e}"]["verdict"] for n in variants for e in ("l1", "l2")])
        rows.append(row)
    return rows


def format_finding_table(finding: str, rows: list, columns: dict, extra: dict | None = None) -> str:
    """A markdown table of a finding's rows (``ordering_table``, ``latent_table``, ...) under the title ``finding``:
    ``columns`` {row key: column title}; ``extra`` {column title: row -> text}, columns after the verdict."""
    extra = extra or {}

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
        "| source | " + " | ".join(columns.values()) + " | verdict |" + "".join(f" {t} |" for t in extra),
        "|---" * (len(columns) + 2 + len(extra)) + "|",
    ]
    for row in rows:
        lines.append(
            f"| {row['source']} | "
            + " | ".join(cell(row[key]) for key in columns)
            + f" | {row['verdict']} |"
            + "".join(f" {text(row)} |" for text in extra.values())
        )
    return "\n".join(lines)


def format_latent_table(rows: list) -> str:
    """``format_finding_table`` of ``latent_table``'s rows (made with the finding's own factor), under its text."""
    finding = FINDINGS["latent errors"]
    reference, *variants = finding.compares
    keys = [f"{name} {error}" for name in variants for error in ("l1", "l2")]
    return format_finding_table(
        f"{finding.text} (margin = {reference}'s - {finding.threshold:g} x the variant's, x100)",
        rows,
        {key: f"{key.split()[1].upper()}, {key.split()[0]}" for key in keys},
        {
            f"{reference}'s error / the variant's ("
            + ", ".join(f"{k.split()[1].upper()} {k.split()[0]}" for k in keys)
            + ")": lambda row: ", ".join(f"{row['ratios'][key]:.1f}x" for key in keys)
        },
    )


def spread_ratio_table(
    quick: float | None = None,
    shipped: tuple | None = None,
    reproduction: tuple | None = None,
    threshold: float = FINDINGS["back / front spread"].threshold,
    quick_steps: int | None = None,
    mode: str = "quick",
) -> list:
    """The rows of the finding "sampled reconstructions spread ``threshold`` x more for back views than for front".

    Args:
        quick: your run's back / front spread ratio.
        shipped: (ratio, (low, high)) of the shipped Variant II on the held-out chairs
            (``back_front_ratio_interval``).
        reproduction: (mean, sd) over the three seeds.
        threshold: the finding's factor. quick_steps, mode: your plm run's steps and mode, for its label.

    Returns:
        [{"source", "ratio": {"margin" (ratio - threshold), "interval", "sd", "verdict"}, "verdict"}].
    """
    rows = []
    label = _quick_label(quick_steps, mode)
    if quick is not None:
        rows.append((label, quick - threshold, None, None))
    if shipped is not None:
        ratio, (low, high) = shipped
        label = "shipped, held-out (converged; the held-out chairs)"
        rows.append((label, ratio - threshold, (low - threshold, high - threshold), None))
    if reproduction is not None:
        mean, sd = reproduction
        rows.append((REPRODUCTION_LABEL, mean - threshold, None, sd))
    table = []
    for source, margin, interval, sd in rows:
        entry = {"margin": margin, "interval": interval, "sd": sd, "verdict": verdict(margin, interval, sd)}
        table.append({"source": source, "ratio": entry, "verdict": entry["verdict"]})
    return table


def format_spread_ratio_table(rows: list) -> str:
    """``format_finding_table`` of ``spread_ratio_table``'s rows (made with the finding's own threshold), under its
    text."""
    finding = FINDINGS["back / front spread"]
    return format_finding_table(
        f"{finding.text} (margin = ratio - {finding.threshold:g})",
        rows,
        {"ratio": f"back / front ratio - {finding.threshold:g}"},
    )
