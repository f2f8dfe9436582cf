"""The documentation's tables of measured numbers, generated from the files that hold the numbers.

    python -m lmnet_lib.pretrained docs            # rewrite every generated table in docs/*.md
    python -m lmnet_lib.pretrained docs --check    # exit 1 naming each table that differs from its source
    python -m lmnet_lib.pretrained docs NAME       # print one table

Every table of measured numbers in ``docs/`` sits between two markers::

    <!-- generated: python -m lmnet_lib.pretrained docs NAME -->
    | ... the table ... |
    <!-- end generated -->

and ``TABLES[NAME]`` makes it from one source: the shipped models' ``manifest.json``, ``reproduction.json``,
``latent_study.json``, or a benchmark's results file (``benchmarks/results/*.json``, written by the benchmark's
``--json`` option, with the machine and the date it ran on). Nobody types these numbers; ``tests/test_docs.py``
regenerates every table and compares.
"""

from __future__ import annotations

import json
import re
from pathlib import Path

from lmnet_lib.config import paper_train_config, steps_per_epoch_of
from lmnet_lib.paper import PAPER_TABLE1, PAPER_TABLE2, REAL_DATA
from lmnet_lib.pretrained import (
    HERE,
    read_ambiguity_study,
    read_converged_study,
    read_latent_study,
    read_manifest,
    read_regime_study,
    read_reproduction,
    read_variant_study,
)
from lmnet_lib.utils.cli import DataError

ROOT = HERE.parents[1]  # the checkout: docs/ and benchmarks/ beside the package
DOCS = ROOT / "docs"
BENCHMARK_RESULTS = ROOT / "benchmarks" / "results"
COMMAND = "python -m lmnet_lib.pretrained docs"
BLOCK = re.compile(
    r"(?P<start><!-- generated: python -m lmnet_lib\.pretrained docs (?P<name>[a-z0-9-]+) -->\n)"
    r"(?P<body>.*?)(?P<end><!-- end generated -->)",
    re.S,
)
TABLE1_NAMES = ("AE", "Baseline", "LM-Chamfer", "LM-L2", "LM-L1")


def _table(header: list, rows: list) -> str:
    """A Markdown table: a header row, the rule, one line per row."""
    lines = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    lines += ["| " + " | ".join(str(cell) for cell in row) + " |" for row in rows]
    return "\n".join(lines)


def _interval(entry: dict) -> str:
    low, high = entry["interval"]
    return f"{entry['margin']:+.2f} [{low:+.2f}, {high:+.2f}]"


# ----------------------------------------------------------------- the shipped models (manifest.json)


def shipped_training() -> str:
    """Each shipped run's steps, last validation Chamfer / F-score and the convergence rule (the manifest's curves)."""
    results = read_manifest()["results"]
    rows = []
    for run, curve in results["curves"].items():
        rule = results["convergence"][run]
        rows.append(
            [
                run,
                curve["steps"][-1],
                f"{curve['val_chamfer'][-1]:.2f}",
                f"{curve['val_fscore'][-1]:.3f}",
                f"{100 * rule['improvement_at_end']:.1f} %",
                "met" if rule["converged"] else "not met",
            ]
        )
    header = ["run", "steps", "val Chamfer x100", "val F@0.02", "improvement over the last 20 %", "2 % rule"]
    return _table(header, rows)


def shipped_heldout() -> str:
    """Table 1 of the shipped models on the held-out set (one view per shape), with our thin-part columns."""
    heldout = read_manifest()["shipped_results"]["heldout"]
    rows = []
    for name, row in heldout["table1"].items():
        legs = heldout["part_recall"][name]["legs"]
        rows.append(
            [
                name,
                f"{row['chamfer']:.2f}",
                f"{row['emd']:.2f}",
                f"{row['f_0.01']:.3f}",
                f"{row['f_0.02']:.3f}",
                f"{row['low_recall_0.02']:.3f}",
                f"{legs:.2f}",
                row["items"],
            ]
        )
    header = ["held-out", "Chamfer x100", "EMD x100", "F@0.01", "F@0.02", "low-zone recall", "legs", "images"]
    return _table(header, rows)


def shipped_table2() -> str:
    """Table 2 of the shipped models on the held-out set, the paper's beside it."""
    table2 = read_manifest()["shipped_results"]["heldout"]["table2"]
    rows = [
        [name, f"{row['l1']:.1f} ({PAPER_TABLE2[name]['l1']:.1f})", f"{row['l2']:.1f} ({PAPER_TABLE2[name]['l2']:.1f})"]
        for name, row in table2.items()
    ]
    return _table(["held-out (paper)", "L1 x100", "L2 x100"], rows)


def shipped_pix3d() -> str:
    """Table 4 of the shipped Baseline and LM-L1 on the synthetic Pix3D photos, and their paired margin."""
    from lmnet_lib.pix3d import compare_models

    pix3d = read_manifest()["shipped_results"]["heldout"]["pix3d"]
    models = pix3d["models"]
    columns = [*pix3d["categories"], "mean"]
    rows = [
        [name] + [f"{models[name][c]['chamfer']:.2f} / {models[name][c]['emd']:.2f}" for c in columns]
        for name in models
    ]
    margin = compare_models(pix3d, better="LM-L1", worse="Baseline")
    rows.append(
        ["Baseline - LM-L1 (95 % interval over records)"]
        + [""] * len(pix3d["categories"])
        + [f"{_interval(margin['chamfer'])} / {_interval(margin['emd'])}"]
    )
    kept = models[next(iter(models))]["mean"]["n"]
    return _table([f"Chamfer / EMD x100 ({kept} records)", *columns], rows)


# ----------------------------------------------------------------- the converged study (converged_study.json)


def _verdict_cell(entry: dict) -> str:
    return f"{_interval(entry)} {entry['verdict']}"


def converged_table1() -> str:
    """Table 1 of every row of the converged study: on every held-out view, or per shape for the autoencoders and
    the rows that are not networks."""
    table1 = read_converged_study()["table1"]
    rows = [[name, row["images"], f"{row['chamfer']:.2f}", f"{row['emd']:.2f}"] for name, row in table1.items()]
    return _table(["row", "images (or shapes)", "Chamfer x100", "EMD x100"], rows)


def converged_comparisons() -> str:
    """The shipped models' paired margins on every held-out view, with 95 % intervals over shapes."""
    study = read_converged_study()
    rows = [
        [name, *[_verdict_cell(entry[m]) for m in ("chamfer", "emd")]] for name, entry in study["comparisons"].items()
    ]
    return _table(["better vs worse (worse - better, x100)", "Chamfer", "EMD"], rows)


def _seed_cells(row: dict) -> list:
    """A ``studies.seed_rule`` row as [per seed, mean over seeds with its t-interval, verdict]."""
    seeds = "; ".join(
        f"{'shipped (seed 0)' if label == 'shipped' else 'seed ' + label}: {_interval(value)}"
        for label, value in row["per_seed"].items()
    )
    mean = f"{row['mean']:+.2f} [{row['t_interval'][0]:+.2f}, {row['t_interval'][1]:+.2f}]" if "mean" in row else ""
    return [seeds, mean, row["verdict"]]


SEED_HEADER = ["per seed (worse - better, 95 % over shapes)", "mean over seeds (95 % t)", "verdict"]


def converged_seeds() -> str:
    """Each converged seed's paired margin (intervals over shapes), their mean with a t-interval, the verdict."""
    study = read_converged_study()
    rows = [
        [f"{name}, {metric}", *_seed_cells(row)]
        for name, entry in study["seeds"].items()
        for metric, row in entry.items()
    ]
    return _table(["comparison", *SEED_HEADER], rows)


def regime_study() -> str:
    """LM-Chamfer - LM-L1 in each regime the study has (k = 512, the varied shapes) beside the shipped chain, and how
    near a twin each training set has for the held-out shapes (``regime_study.json``)."""
    study = read_regime_study()
    rows = []
    for label, entry in study["regimes"].items():
        change = entry.get("change")
        rows.append(
            [
                label,
                _verdict_cell(entry["LM-L1 vs LM-Chamfer"]["chamfer"]),
                _verdict_cell(entry["LM-L1 vs LM-Chamfer"]["emd"]),
                f"{entry['over_ae']['LM-Chamfer']:.2f} / {entry['over_ae']['LM-L1']:.2f}",
                "" if change is None else _verdict_cell(change["chamfer"]),
            ]
        )
    nearest = [
        [f"the {name} set", f"{entry['chamfer']:.2f}", f"{entry['emd']:.2f}"]
        for name, entry in study["nearest"].items()
    ]
    shipped = study["rows"]
    nearest.append(
        [
            "(the shipped AE's reconstruction)",
            f"{shipped['shipped AE']['chamfer']:.2f}",
            f"{shipped['shipped AE']['emd']:.2f}",
        ]
    )
    header = [
        f"regime (every third view, {len(study['views'])} of 24)",
        "Chamfer: LM-Chamfer - LM-L1 (x100, 95 % over shapes)",
        "EMD: LM-Chamfer - LM-L1",
        "Chamfer over its own AE (LM-Chamfer / LM-L1)",
        "change of the Chamfer margin from the shipped chain",
    ]
    twins = ["held-out shape to its nearest training shape (by Chamfer)", "Chamfer x100", "EMD x100"]
    tables = [_table(header, rows), _table(twins, nearest)]
    # The chains trained with more than one seed: LM-Chamfer - LM-L1 per seed and the verdict over seeds.
    seeds = [
        [f"{label}, {metric}", *_seed_cells(row)]
        for label, entry in study["regimes"].items()
        if "seeds" in entry
        for metric, row in entry["seeds"]["LM-L1 vs LM-Chamfer"].items()
    ]
    if seeds:
        tables.append(_table(["regime: LM-Chamfer - LM-L1", *SEED_HEADER], seeds))
    return "\n\n".join(tables)


# ----------------------------------------------------------------- diversity (ambiguity_study.json, variant_study.json)


def _bounds(values) -> str:
    return f"[{values[0]:.2f}, {values[1]:.2f}]"


def ambiguity_coverage() -> str:
    """Coverage and best-of-K of the shipped Variant I, II and the multi-hypothesis matcher on the ambiguity set."""
    study = read_ambiguity_study()
    rows = []
    for attribute in ("base", "arms"):
        entry = study[attribute]
        for name in study["variants"]:
            c, b = entry[name]["coverage"], entry[name]["best_of_k"]
            rows.append(
                [
                    f"hidden {attribute} ({entry['chairs']} chairs, one answer {entry['single_answer']:.2f})",
                    name,
                    f"{c['back']:.2f} {_bounds(c['interval']['back'])}",
                    f"{c['front']:.2f} {_bounds(c['interval']['front'])}",
                    f"{b['back']:.2f} / {b['front']:.2f}",
                ]
            )
    header = [
        "chairs",
        "model",
        "coverage, back (95 % over chairs)",
        "coverage, front",
        "best-of-K Chamfer back / front",
    ]
    return _table(header, rows)


def variant_seeds() -> str:
    """Variant II - Variant I per converged seed and over the seeds (``variant_study.json``)."""
    study = read_variant_study()
    rows = []
    for key, row in study["seeds"].items():
        if key == "seeds":
            continue
        seeds = "; ".join(
            f"seed {seed}: {entry['mean']:+.3f} [{entry['interval'][0]:+.3f}, {entry['interval'][1]:+.3f}]"
            for seed, entry in row["per_seed"].items()
        )
        low, high = row["t_interval"]
        rows.append([key, seeds, f"{row['mean']:+.3f} [{low:+.3f}, {high:+.3f}]", row["verdict"]])
    header = ["Variant II - Variant I", "per seed (95 % over chairs)", "mean over seeds (95 % t)", "verdict"]
    return _table(header, rows)


def variant_eta() -> str:
    """The price of diversity: held-out Chamfer and ambiguity-set coverage against eta (``variant_study.json``)."""
    rows = [
        [
            f"{row['eta']:.1f}",
            row["run"],
            f"{row['chamfer_mu']['mean']:.2f} {_bounds(row['chamfer_mu']['interval'])}",
            f"{row['chamfer_sampled']['mean']:.2f} {_bounds(row['chamfer_sampled']['interval'])}",
            f"{row['coverage_back']['mean']:.2f} {_bounds(row['coverage_back']['interval'])}",
            f"{row['sigma_back']:.3f} / {row['sigma_front']:.3f}",
        ]
        for row in read_variant_study()["eta"]
    ]
    header = ["eta", "run", "Chamfer, z = mu", "Chamfer, sampled z", "coverage, back views", "sigma back / front"]
    return _table(header, rows)


# ----------------------------------------------------------------- the course-schedule reproduction (reproduction.json)


def reproduction_seeds() -> str:
    """Table 1 and 2 of the three-seed reproduction: mean ± sd over seeds, each seed's number and the paper's."""
    summary = read_reproduction()
    table1, table2 = summary["table1"], summary["table2"]
    rows = []
    for metric in ("chamfer", "emd"):
        rows.append(
            [f"Table 1 {metric}"]
            + [
                f"{table1[n][metric]:.2f} ± {table1[n][metric + '_sd']:.2f} (paper {PAPER_TABLE1[n][metric]:.2f})"
                for n in TABLE1_NAMES
            ]
        )
    for error in ("l1", "l2"):
        rows.append(
            [f"Table 2 {error}", "", ""]
            + [f"{table2[n][error]:.1f} ± {table2[n][error + '_sd']:.1f}" for n in TABLE1_NAMES[2:]]
        )
    return _table([f"seeds {', '.join(map(str, summary['seeds']))} (x100)", *TABLE1_NAMES], rows)


def reproduction_findings() -> str:
    """Which of the paper's findings held on each seed of the reproduction."""
    summary = read_reproduction()
    per_seed = summary["per_seed"]
    findings = list(per_seed[0]["held"])
    mark = {True: "held", False: "not held", None: "n/a"}
    rows = [[finding] + [mark[seed["held"].get(finding)] for seed in per_seed] for finding in findings]
    return _table(["finding", *[f"seed {seed['seed']}" for seed in per_seed]], rows)


def latent_study() -> str:
    """Table 2's gap against the latent size k (``latent_study.json``)."""
    study = read_latent_study()
    rows = []
    for k, row in study["rows"].items():
        c, l1 = row["LM-Chamfer"], row["LM-L1"]
        rows.append(
            [
                k,
                c["null_dim"],
                f"{c['l1']:.1f} / {l1['l1']:.1f}",
                f"{c['l1'] / l1['l1']:.1f}x",
                f"{100 * c['null_share']:.0f} %",
                f"{c['chamfer']:.2f} / {l1['chamfer']:.2f}",
            ]
        )
    header = [
        "k",
        "D_P's null space",
        "L1 error LM-Chamfer / LM-L1",
        "ratio (paper at 512: 10.9x)",
        "LM-Chamfer's L2 error in the null space",
        "Chamfer LM-Chamfer / LM-L1",
    ]
    return _table(header, rows)


# ----------------------------------------------------------------- benchmarks (benchmarks/results/*.json)


def read_benchmark(name: str) -> dict:
    """A benchmark's results file ``benchmarks/results/<name>.json`` (written by its ``--json`` option)."""
    path = BENCHMARK_RESULTS / f"{name}.json"
    if not path.is_file():
        raise DataError(f"{path}: missing; run python benchmarks/{name}.py --json {path}")
    return json.loads(path.read_text(encoding="utf-8"))


def _measured_on(results: dict) -> str:
    return f"{results['machine']}, {results['date']}, load {results['load']} at the start"


def benchmark_metrics() -> str:
    """Chamfer backends, EMD solvers and evaluate()'s pairs per second (``benchmarks/bench_metrics.py``)."""
    results = read_benchmark("bench_metrics")
    rows = [
        [
            f"Chamfer, {row['backend']}",
            f"{row['seconds']:.3f} s",
            f"{row['speedup']:.1f}x",
            f"+{row['extra_peak_mib']:.0f} MiB",
        ]
        for row in results["chamfer"]
    ]
    rows += [
        [
            f"EMD, {row['pairs']}",
            f"exact {row['exact_ms']:.0f} ms"
            + (
                f" (scipy's linear_sum_assignment {row['linear_sum_assignment_ms']:.0f} ms)"
                if "linear_sum_assignment_ms" in row
                else ""
            )
            + f", auction {row['auction_ms']:.0f} ms",
            "",
            "",
        ]
        for row in results["emd"]
    ]
    rows += [
        [
            f"evaluate(), {row['workers']} worker(s)" + (f", {row['solver']}" if "solver" in row else ""),
            f"{row['pairs_per_s']:.1f} pairs/s",
            "",
            "",
        ]
        for row in results["evaluate"]
    ]
    return _table([f"measured on {_measured_on(results)}", "time", "vs cdist", "extra peak memory"], rows)


def benchmark_train() -> str:
    """Seconds per training step of each stage at course and paper size (``benchmarks/bench_train.py``)."""
    results = read_benchmark("bench_train")
    rows = [[stage, f"{row['course']:.2f}", f"{row['paper']:.2f}"] for stage, row in results["steps"].items()]
    return _table([f"s per step, batch 32 ({_measured_on(results)})", "course size", "paper size"], rows)


def benchmark_reproduce() -> str:
    """The reproduction's evaluation before and after its speed-ups (``benchmarks/bench_reproduce.py --runs``)."""
    results = read_benchmark("bench_reproduce")
    pairs = results["pairs"]
    rows = [
        [row["part"], f"{row['before_s']:.0f}", f"{row['after_s']:.0f}", f"{row['before_s'] / row['after_s']:.1f}x"]
        for row in results["rows"]
    ]
    rows.append(
        [
            "pairs scored with ICP and exact EMD (Table 1; Variant I / II)",
            f"{pairs['before']['table1']}; {pairs['before']['variants']}",
            f"{pairs['after']['table1']}; {pairs['after']['variants']}",
            "",
        ]
    )
    return _table([f"seconds ({_measured_on(results)})", "before", "after", "speed-up"], rows)


def reproduction_time() -> str:
    """Each part of one whole ``python -m lmnet_lib.reproduce`` run from an empty folder (its ``meta.seconds``,
    recorded by ``benchmarks/bench_reproduce.py --runs``)."""
    results = read_benchmark("bench_reproduce")
    run = results["reproduction"]
    rows = [[part, f"{seconds:.0f}"] for part, seconds in run["seconds"].items()]
    return _table([f"seconds, one seed from an empty folder ({run['machine']}, {run['date']})", "s"], rows)


def paper_cost() -> str:
    """The paper-size schedule's steps on the real data (``config.paper_train_config``, ``paper.REAL_DATA``) and
    their hours on this machine's CPU at the step times of ``benchmarks/bench_train.py`` (an estimate)."""
    results = read_benchmark("bench_train")
    rows = []
    for run, stage, items in (
        ("ae", "ae", REAL_DATA["train_models"]),  # one view per model
        ("baseline", "baseline", REAL_DATA["train_models"] * REAL_DATA["views"]),
        ("lm-chamfer, lm-l2, lm-l1 (each)", "lm-l1", REAL_DATA["train_models"] * REAL_DATA["views"]),
        ("plm, plm-lambda0 (each; chairs)", "plm", REAL_DATA["train_chairs_about"] * REAL_DATA["views"]),
    ):
        config = paper_train_config(stage)
        steps = config.epochs * steps_per_epoch_of(config, items)
        seconds = results["steps"][stage]["paper"]
        rows.append(
            [
                run,
                f"{config.epochs} x {steps // config.epochs:,}",
                f"{steps:,}",
                f"{seconds:.2f}",
                f"{steps * seconds / 86400:.0f}",
            ]
        )
    return _table(["run", "epochs x steps", "steps", f"s a step ({_measured_on(results)})", "days on that CPU"], rows)


TABLES = {
    "shipped-training": shipped_training,
    "shipped-heldout": shipped_heldout,
    "shipped-table2": shipped_table2,
    "shipped-pix3d": shipped_pix3d,
    "converged-table1": converged_table1,
    "converged-comparisons": converged_comparisons,
    "converged-seeds": converged_seeds,
    "regime-study": regime_study,
    "ambiguity-coverage": ambiguity_coverage,
    "variant-seeds": variant_seeds,
    "variant-eta": variant_eta,
    "reproduction-seeds": reproduction_seeds,
    "reproduction-findings": reproduction_findings,
    "latent-study": latent_study,
    "benchmark-metrics": benchmark_metrics,
    "benchmark-train": benchmark_train,
    "paper-cost": paper_cost,
    "benchmark-reproduce": benchmark_reproduce,
    "reproduction-time": reproduction_time,
}


def render(name: str) -> str:
    """The Markdown of table ``name`` (a key of ``TABLES``)."""
    if name not in TABLES:
        raise ValueError(f"name: expected one of {sorted(TABLES)}, got {name!r}")
    return TABLES[name]()


def regenerate(text: str, where: str = "text") -> str:
    """``text`` with every generated block made again from its source."""

    def block(match):
        if match["name"] not in TABLES:
            raise DataError(f"{where}: no generated table named {match['name']!r} (expected one of {sorted(TABLES)})")
        return match["start"] + render(match["name"]) + "\n" + match["end"]

    return BLOCK.sub(block, text)


def stale_tables(docs=DOCS) -> list:
    """[(page, table name)] of every generated table in ``docs/*.md`` that differs from what its source gives."""
    stale = []
    for page in sorted(Path(docs).glob("*.md")):
        text = page.read_text(encoding="utf-8")
        for match in BLOCK.finditer(text):
            if match["name"] not in TABLES or match["body"] != render(match["name"]) + "\n":
                stale.append((page.name, match["name"]))
    return stale


def update(docs=DOCS) -> list:
    """Rewrite every generated table in ``docs/*.md``; the pages changed."""
    changed = []
    for page in sorted(Path(docs).glob("*.md")):
        text = page.read_text(encoding="utf-8")
        new = regenerate(text, str(page))
        if new != text:
            page.write_text(new, encoding="utf-8")
            changed.append(page.name)
    return changed
