"""python -m lmnet_lib.pretrained train --data DATA --results RESULTS [--resume]
python -m lmnet_lib.pretrained build --results RESULTS --data DATA
python -m lmnet_lib.pretrained reproduction --results SEEDS --data DATA
python -m lmnet_lib.pretrained latent-study --results STUDY --data DATA
python -m lmnet_lib.pretrained converged-study --results STUDY --data DATA
python -m lmnet_lib.pretrained regime-study --results OUT --data DATA
python -m lmnet_lib.pretrained ambiguity-study --data DIR [--out FILE]
python -m lmnet_lib.pretrained multi-hypothesis --run RUN --data DATA
python -m lmnet_lib.pretrained variant-study --results OUT --data DATA
python -m lmnet_lib.pretrained docs [NAME ...] [--check]

``reproduction`` writes lmnet_lib/pretrained/reproduction.json, the seed means,
spreads and per-seed numbers of a finished ``python -m lmnet_lib.reproduce
--data DATA --out SEEDS --seeds 0 1 2`` (the course schedule), which the
notebooks read for each finding's "reproduction, 3 seeds" row. ``latent-study``
writes lmnet_lib/pretrained/latent_study.json from a finished ``python -m
lmnet_lib.reproduce --data DATA --out STUDY --latent-study 128 512`` (Table 2's
gap and D_P's null space, notebook 04). ``ambiguity-study`` generates the
ambiguity set (``evaluation.AMBIGUITY_GENERATION``) into DIR unless it is
there, scores the shipped Variant I and II on it (``pretrained.measure_ambiguity``)
and writes lmnet_lib/pretrained/ambiguity_study.json (or FILE). ``multi-hypothesis``
adds the multi-hypothesis matcher of a finished ``python -m lmnet_lib.variant_study
train --mhlm`` (RUN = OUT/mhlm-seed0/runs/mhlm) to the shipped models
(``pretrained.ship_multi_hypothesis``; run ``ambiguity-study`` after it);
``regime-study`` writes lmnet_lib/pretrained/regime_study.json from a finished ``python -m
lmnet_lib.studies regimes --out OUT`` (LM-L1 against LM-Chamfer at k = 512 and on the varied shapes);
``variant-study`` writes lmnet_lib/pretrained/variant_study.json from a finished
``python -m lmnet_lib.variant_study evaluate --out OUT``.

``train`` runs the converged reproduction (``lmnet_lib.reproduce`` with
``--schedule converged``) and then does what ``build`` does.

Writes the shipped models (float16) and manifest.json into lmnet_lib/pretrained/
from a finished ``python -m lmnet_lib.reproduce --data DATA --out RESULTS`` run
(seed 0), after checking that every Table 1 / Table 2 number measured with
the float16 files is within TOLERANCE of the run's float32 one.
Exit status: 0 done, 1 a missing or inconsistent run, 2 a usage error.
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

import torch

from lmnet_lib.config import reproduction_settings
from lmnet_lib.course import course_settings, ensure_heldout, ensure_pix3d
from lmnet_lib.evaluation import AMBIGUITY_GENERATION, evaluate_table1, load_splits
from lmnet_lib.pretrained import (
    AMBIGUITY_STUDY,
    CONVERGED_STUDY,
    HERE,
    LATENT_STUDY,
    MULTI_HYPOTHESIS,
    PIX3D_PER_CATEGORY,
    REGIME_STUDY,
    REPRODUCTION,
    TOLERANCE,
    VARIANT_STUDY,
    PretrainedError,
    build,
    check_items,
    docs,
    heldout_numbers,
    load,
    score_items,
    ship_multi_hypothesis,
    write_ambiguity_study,
    write_latent_study,
    write_reproduction,
)
from lmnet_lib.reproduce import reproduce
from lmnet_lib.studies import ship_regimes, ship_study
from lmnet_lib.synthetic.shapenet import make_dataset
from lmnet_lib.utils.cli import ArgumentParser, UsageError, check_output_folder, positive_int, report


def measure_on(data_root: Path, quick: bool, heldout_root: Path | None = None, pix3d_root: Path | None = None):
    """callable(folder) -> Table 1 and Table 2 of the shipped (float16) models of ``folder``
    on the run's val split, the per-item scores of ``check_items``, and with
    ``heldout_root`` what the notebooks show of them on the held-out set
    (``heldout_numbers``)."""
    settings = reproduction_settings(quick)
    val = load_splits(data_root, settings.model_config)["val"]

    def measure(folder):
        def load_stage(stage):
            return load(stage, folder=folder)

        table = evaluate_table1(load_stage, val, settings, seed=0)
        items = check_items(val)
        check = {
            "items": [
                {
                    "synset": val.models[val.items[i][0]]["synset"],
                    "model_id": val.models[val.items[i][0]]["model_id"],
                    "view": val.items[i][1],
                }
                for i in items
            ],
            "scores": score_items(load_stage, val, items),
        }
        measured = {"table1": table["table1"], "table2": table["table2"], "check": check}
        if heldout_root is not None:
            measured["heldout"] = heldout_numbers(
                load_stage, heldout_root, settings.model_config, quick=quick, pix3d_root=pix3d_root
            )
        return measured

    return measure


def changes(a: dict, b: dict, where: str = "") -> list:
    """[(absolute difference, "table1/LM-L1/chamfer"), ...] between the numbers of two equally shaped dicts."""
    if isinstance(a, dict):
        return [change for key in a if key in b for change in changes(a[key], b[key], f"{where}/{key}".lstrip("/"))]
    if isinstance(a, (int, float)) and isinstance(b, (int, float)) and not isinstance(a, bool):
        return [(abs(float(a) - float(b)), where)]
    return []


def largest_change(a: dict, b: dict) -> float:
    """Largest absolute difference between the numbers of two equally shaped dicts."""
    return max((change for change, _ in changes(a, b)), default=0.0)


def _add_build_options(parser) -> None:
    parser.add_argument("--results", required=True, help="the reproduction's --out folder (runs/ inside it)")
    parser.add_argument("--data", required=True, help="the reproduction's --data folder")
    parser.add_argument("--out", default=str(HERE), help="where to write (default: the package's pretrained/)")
    parser.add_argument(
        "--heldout",
        default=None,
        help="the held-out set the notebooks score the shipped models on (default: made in the "
        "course cache, as lmnet_lib.course.ensure_heldout does)",
    )
    parser.add_argument(
        "--pix3d",
        default=None,
        help="the Pix3D folder the manifest scores the shipped models on (default: the synthetic Pix3D "
        "with PIX3D_PER_CATEGORY = 48 records per category in the course cache, "
        "lmnet_lib.course.ensure_pix3d(..., per_category=48); the notebooks re-measure its first records)",
    )
    parser.add_argument(
        "--dtype",
        choices=("float16", "float32"),
        default="float16",
        help="weight storage (float16 unless it moves a reported number by more than TOLERANCE)",
    )


def train_converged(data_root: Path, results_dir: Path, resume: bool, progress: bool = True) -> dict:
    """Train every shipped stage with the converged schedule into ``results_dir`` (``reproduce``, seed 0).

    Without ``resume`` a results folder that already holds a run is refused,
    never overwritten; with it, finished stages are reused and an interrupted
    one continues exactly from its last checkpoint.
    """
    runs = results_dir / "runs"
    if not resume and runs.is_dir() and any(runs.glob("*/last.pt")):
        raise UsageError(
            f"--results: {results_dir} already holds a run ({runs}); pass --resume to continue it "
            f"or choose another folder"
        )
    return reproduce(data_root, results_dir, schedule="converged", progress=progress, seed=0)


def ambiguity_command(args) -> int:
    """``ambiguity-study``: make the ambiguity set in --data unless it is complete, score it, write the file."""
    try:
        data_root = make_dataset(
            Path(args.data), workers=args.workers, progress=not args.no_progress, **AMBIGUITY_GENERATION
        )
        study = write_ambiguity_study(data_root, Path(args.out))
    except (ValueError, OSError) as error:
        return report(error)

    def interval(bounds):
        return f"[{bounds[0]:.3f}, {bounds[1]:.3f}]"

    lines = [f"wrote {args.out}: {study['all']['chairs']} chairs, {study['images']} images, {study['seconds']} s"]
    for group in ("base", "arms"):
        section = study[group]
        for name in study["variants"]:
            coverage = section[name]["coverage"]
            lines.append(
                f"  {group} ({section['chairs']} chairs, one answer {section['single_answer']:.3f}) {name}: coverage "
                f"back {coverage['back']:.3f} {interval(coverage['interval']['back'])}, front "
                f"{coverage['front']:.3f} {interval(coverage['interval']['front'])}"
            )
    print("\n".join(lines))
    return 0


def docs_command(args) -> int:
    """``docs``: print the tables named, or check / rewrite every generated table of the pages."""
    try:
        if args.names:
            for name in args.names:
                print(docs.render(name))
            return 0
        if args.check:
            stale = docs.stale_tables(args.docs)
            for page, name in stale:
                print(f"{page}: the table {name!r} differs from its source; run {docs.COMMAND}")
            return 1 if stale else 0
        for page in docs.update(args.docs):
            print(f"rewrote the generated tables of {page}")
    except (ValueError, OSError) as error:
        return report(error)
    return 0


def main(argv=None) -> int:
    parser = ArgumentParser(prog="python -m lmnet_lib.pretrained", description=__doc__.split("\n\n")[0])
    sub = parser.add_subparsers(dest="command", required=True)
    train_parser = sub.add_parser(
        "train",
        help="train every stage with the converged schedule (hours on 2 cores), then build the shipped models from it",
    )
    _add_build_options(train_parser)
    train_parser.add_argument("--resume", action="store_true", help="continue an interrupted run in --results")
    train_parser.add_argument("--no-progress", action="store_true")
    build_parser = sub.add_parser("build", help="write the shipped models from a finished reproduction (seed 0)")
    _add_build_options(build_parser)
    seeds_parser = sub.add_parser("reproduction", help="write reproduction.json from a finished several-seed run")
    seeds_parser.add_argument("--results", required=True, help="the --out folder of reproduce --seeds 0 1 2")
    seeds_parser.add_argument("--data", required=True, help="the run's --data folder (its version is recorded)")
    seeds_parser.add_argument("--out", default=str(HERE), help="where reproduction.json goes (default: the package)")
    study_parser = sub.add_parser("latent-study", help="write latent_study.json from a finished --latent-study run")
    study_parser.add_argument("--results", required=True, help="the --out folder of reproduce --latent-study 128 512")
    study_parser.add_argument("--data", required=True, help="the run's --data folder (its version is recorded)")
    study_parser.add_argument("--out", default=str(HERE), help="where latent_study.json goes (default: the package)")
    converged_parser = sub.add_parser(
        "converged-study", help="write converged_study.json from a finished python -m lmnet_lib.studies evaluate"
    )
    converged_parser.add_argument("--results", required=True, help="the --out folder of lmnet_lib.studies")
    converged_parser.add_argument("--data", required=True, help="the study's --data folder (its version is recorded)")
    converged_parser.add_argument("--out", default=str(HERE), help="where the file goes (default: the package)")
    regime_parser = sub.add_parser(
        "regime-study", help="write regime_study.json from a finished python -m lmnet_lib.studies regimes"
    )
    regime_parser.add_argument("--results", required=True, help="the --out folder of lmnet_lib.studies regimes")
    regime_parser.add_argument("--data", required=True, help="the shipped models' dataset (its version is recorded)")
    regime_parser.add_argument("--out", default=str(HERE), help="where the file goes (default: the package)")
    ambiguity_parser = sub.add_parser(
        "ambiguity-study", help="make the ambiguity set, score the shipped Variant I and II on it, write the file"
    )
    ambiguity_parser.add_argument("--data", required=True, help="the ambiguity set's folder (made there if missing)")
    ambiguity_parser.add_argument(
        "--out", default=str(HERE / AMBIGUITY_STUDY), help="the file to write (default: the package's)"
    )
    ambiguity_parser.add_argument("--workers", type=positive_int, default=2, help="rendering processes")
    ambiguity_parser.add_argument("--no-progress", action="store_true")
    mh_parser = sub.add_parser("multi-hypothesis", help="add a finished multi-hypothesis run to the shipped models")
    mh_parser.add_argument("--run", required=True, help="OUT/mhlm-seed0/runs/mhlm of lmnet_lib.variant_study")
    mh_parser.add_argument("--data", required=True, help="its training set (its version is recorded)")
    variant_parser = sub.add_parser("variant-study", help="write variant_study.json from lmnet_lib.variant_study")
    variant_parser.add_argument("--results", required=True, help="the --out folder of lmnet_lib.variant_study")
    variant_parser.add_argument("--data", required=True, help="the study's --data folder (its version is recorded)")
    variant_parser.add_argument("--out", default=str(HERE), help="where the file goes (default: the package)")
    docs_parser = sub.add_parser("docs", help="regenerate the documentation's tables from the shipped results")
    docs_parser.add_argument("names", nargs="*", metavar="NAME", help="print these tables instead (docs.TABLES)")
    docs_parser.add_argument("--check", action="store_true", help="change nothing; exit 1 if a table is stale")
    docs_parser.add_argument("--docs", default=str(docs.DOCS), help="the folder of the pages (default: docs/)")
    args = parser.parse_args(argv)
    if args.command == "docs":
        return docs_command(args)
    if args.command == "ambiguity-study":
        return ambiguity_command(args)
    if args.command == "multi-hypothesis":
        try:
            manifest = ship_multi_hypothesis(Path(args.run), Path(args.data))
        except (ValueError, OSError) as error:
            return report(error)
        entry = manifest["files"][MULTI_HYPOTHESIS]
        print(f"wrote {HERE / entry['file']} ({entry['size'] / 2**20:.1f} MiB) and its manifest entry")
        return 0
    if args.command == "variant-study":
        from lmnet_lib.variant_study import write_variant_study

        try:
            summary = write_variant_study(Path(args.results), Path(args.data), Path(args.out))
        except (ValueError, OSError) as error:
            return report(error)
        print(f"wrote {Path(args.out) / VARIANT_STUDY}: {len(summary['runs'])} runs, seeds {summary['seeds']['seeds']}")
        return 0
    if args.command == "regime-study":
        try:
            summary = ship_regimes(Path(args.results), Path(args.data), Path(args.out))
        except (ValueError, OSError) as error:
            return report(error)
        print(f"wrote {Path(args.out) / REGIME_STUDY}: regimes {list(summary['regimes'])}")
        return 0
    if args.command == "converged-study":
        try:
            summary = ship_study(Path(args.results), Path(args.data), Path(args.out))
        except (ValueError, OSError) as error:
            return report(error)
        print(f"wrote {Path(args.out) / CONVERGED_STUDY}: {len(summary['table1'])} rows")
        return 0
    if args.command == "latent-study":
        try:
            study = write_latent_study(Path(args.results), Path(args.data), Path(args.out))
        except (ValueError, OSError) as error:
            return report(error)
        print(f"wrote {Path(args.out) / LATENT_STUDY}: latent sizes {study['latent_dims']}")
        return 0
    if args.command == "reproduction":
        try:
            summary = write_reproduction(Path(args.results), Path(args.data), Path(args.out))
        except (ValueError, OSError) as error:
            return report(error)
        held = [sum(bool(h) for h in seed["held"].values()) for seed in summary["per_seed"]]
        print(f"wrote {Path(args.out) / REPRODUCTION}: seeds {summary['seeds']}, findings held per seed {held}")
        return 0
    try:
        results_dir, data_root = Path(args.results), Path(args.data)
        if args.command == "train":
            if not (data_root.is_dir() and any(data_root.iterdir())):  # the dataset will be generated there
                check_output_folder(data_root, "--data")
            check_output_folder(results_dir, "--results")
            train_converged(data_root, results_dir, args.resume, progress=not args.no_progress)
        results_file = results_dir / "results.json"
        if not results_file.is_file():
            raise PretrainedError(f"--results: {results_file} not found; run python -m lmnet_lib.reproduce first")
        results = json.loads(results_file.read_text(encoding="utf-8"))
        if results["meta"].get("seeds", [0]) != [0]:
            raise PretrainedError(f"--results: {results_file} is not a one-seed (seed 0) run")
        quick = results["meta"].get("quick", False)

        heldout_root = Path(args.heldout) if args.heldout is not None else ensure_heldout(course_settings("quick"))
        pix3d_root = (
            Path(args.pix3d)
            if args.pix3d is not None
            else ensure_pix3d(course_settings("quick"), per_category=PIX3D_PER_CATEGORY)
        )
        manifest = build(
            results_dir,
            data_root,
            Path(args.out),
            dtype=getattr(torch, args.dtype),
            measure=measure_on(data_root, quick, heldout_root, pix3d_root),
        )
        change, where = max(
            changes({"table1": results["table1"], "table2": results["table2"]}, manifest["shipped_results"])
        )
        if change > TOLERANCE:
            raise PretrainedError(
                f"{args.dtype} storage changed {where} by {change:.3f} > {TOLERANCE}; use --dtype float32"
            )
    except (ValueError, OSError, FloatingPointError) as error:
        return report(error)
    print(
        f"wrote {len(manifest['files'])} models to {args.out} "
        f"({sum(f['size'] for f in manifest['files'].values()) / 2**20:.1f} MiB); "
        f"largest change of a reported number {change:.4f} ({args.dtype})"
    )
    return 0


if __name__ == "__main__":
    sys.exit(main())
