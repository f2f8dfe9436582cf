"""Reproduce the paper's experiments: at course scale on the synthetic dataset, or at paper size on the real one.

    python -m lmnet_lib.reproduce --data DATA --out RESULTS [--quick] [--seeds 0 1 2]
    python -m lmnet_lib.reproduce --config paper --data SHAPENET --out RESULTS [--pix3d PIX3D] [--max-steps N]

Model size (``--config``), schedule (``--schedule course|converged|paper``) and dataset are independent choices;
before it trains it checks the dataset's frames (``lmnet_lib.frames``) and prints what it will cost (each stage's
steps, a step time measured on this device, the hours, the disk, the evaluation's pairs). The steps below are
those of the course-scale default.

1. Data: if DATA is missing or empty, the synthetic dataset is generated
   there first (``lmnet_lib.synthetic.shapenet.make_dataset``, preset ``small``, or
   ``tiny`` with --quick); an existing folder is used as it is. Its images are
   decoded once and held in memory (``data.InMemoryShapeNet``) for every stage
   when they fit (the real renderings are read from disk).
2. Trains every stage (``lmnet_lib.trainer.train_stage``, course config,
   ``course_train_config``) into
   ``RESULTS/runs/``: ae, baseline, lm-chamfer, lm-l2, lm-l1, plm (chairs) and
   plm with lambda 0 (Variant I). A re-run resumes / reuses finished stages.
   Each stage keeps the checkpoint its ``select_checkpoint`` names (as
   ``best.pt``): the best validation Chamfer, measured on a subset spread over
   every category and model of the val split, or, for the two plm runs, the
   last epoch (sigma keeps sharpening after the Chamfer of z = mu is flat).
3. Evaluates on the val split (``lmnet_lib.evaluate.evaluate_runs``, kept chunk by chunk) by the paper's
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

import dataclasses
import json
import statistics
import sys
import time
from pathlib import Path

import torch

from lmnet_lib.config import (
    CHECKPOINT_SELECTIONS,
    RUNS,
    ModelConfig,
    ReproductionSettings,
    TrainConfig,
    reproduction_settings,
    run_stage,
    steps_per_epoch_of,
    with_latent_dim,
)
from lmnet_lib.evaluate import (
    dataset_preset,
    estimate_evaluation,
    evaluate_runs,
    format_evaluation_estimate,
    read_splits,
)
from lmnet_lib.evaluation import (
    load_splits,
    null_space_errors,
    predict_split,
    table1_indices,
    table1_row,
    table_ground_truth,
)
from lmnet_lib.evaluation.report import write_results
from lmnet_lib.frames import check_pix3d_frames, check_shapenet_frames, format_frame_report
from lmnet_lib.metrics import TABLE_METRICS
from lmnet_lib.paper import PAPER_TABLE1, PAPER_TABLE2
from lmnet_lib.synthetic.shapenet import make_dataset
from lmnet_lib.train import load_model, select_device
from lmnet_lib.trainer import checkpoint_bytes, default_num_workers, seconds_per_step, train_stage
from lmnet_lib.utils.cli import (
    EXIT_OK,
    ArgumentParser,
    check_input_folder,
    check_output_folder,
    non_negative_int,
    positive_int,
    report,
)
from lmnet_lib.utils.fileio import write_text_atomic
from lmnet_lib.utils.machine import describe


def ensure_dataset(data_root: Path, preset: str, progress: bool, workers: int) -> bool:
    """Generate the synthetic dataset if ``data_root`` is missing or empty; True if generated."""
    if data_root.is_dir() and any(data_root.iterdir()):
        return False

    make_dataset(data_root, preset=preset, workers=workers, progress=progress)
    return True


def train_runs(
    data_root: Path, runs: Path, splits: dict, settings: ReproductionSettings, seed: int, device: str, progress: bool
) -> dict:
    """Train the seven ``RUNS`` in order into ``runs`` (resume=True: a finished run is reused, an interrupted one
    continued exactly); {run: seconds}."""
    seconds = {}
    for run in RUNS:
        started = time.perf_counter()
        config = run_config(settings, run, seed, splits)
        train_stage(
            run_stage(run),
            data_root,
            runs,
            settings.model_config,
            config,
            device=device,
            progress=progress,
            resume=True,
            datasets=splits,
        )
        seconds[f"train {run}"] = time.perf_counter() - started
    return seconds


def stage_train_set(splits: dict, config: TrainConfig):
    """The training items a run of ``config`` sees (its categories and views of the train split)."""
    return splits["train"].select(None if config.categories is None else list(config.categories), config.train_views)


def run_config(settings: ReproductionSettings, run: str, seed: int, splits: dict) -> TrainConfig:
    """The TrainConfig of ``run``, capped by ``settings.max_steps`` for its real training set."""
    if settings.max_steps is None:
        return settings.run_train_config(run, seed)
    uncapped = dataclasses.replace(settings, max_steps=None).run_train_config(run, seed)
    return settings.run_train_config(run, seed, train_items=len(stage_train_set(splits, uncapped)))


def estimate_training(settings: ReproductionSettings, splits: dict, seed: int, device: str) -> dict:
    """The steps of every run, their time from a few steps timed on this device, and the disk the runs take.

    Returns:
        {"runs": {run: {"steps", "seconds_per_step", "hours"}}, "hours", "disk_bytes", "device"}: an estimate
        (``trainer.seconds_per_step``: the autoencoder's step for ae, the baseline's, which trains every image
        network, for the image stages; validation and data loading are not in it).
    """
    timed = {}
    rows, total, disk = {}, 0.0, 0
    for run in RUNS:
        config = run_config(settings, run, seed, splits)
        train_set = stage_train_set(splits, config)
        steps = config.epochs * steps_per_epoch_of(config, len(train_set))
        kind = "ae" if run == "ae" else "baseline"
        if kind not in timed:
            timed[kind] = seconds_per_step(kind, settings.model_config, config, train_set, select_device(device))
        hours = steps * timed[kind] / 3600
        rows[run] = {"steps": steps, "seconds_per_step": timed[kind], "hours": hours}
        total += hours
        disk += checkpoint_bytes(run_stage(run), settings.model_config)
    return {"runs": rows, "hours": total, "disk_bytes": disk, "device": str(select_device(device))}


def format_training_estimate(estimate: dict) -> str:
    """The estimate as a few lines (labelled as one)."""
    lines = [f"training (an estimate, from steps timed on {estimate['device']}):"]
    for run, row in estimate["runs"].items():
        lines.append(f"  {run:12s} {row['steps']:>8d} steps x {row['seconds_per_step']:.3f} s = {row['hours']:.2f} h")
    lines.append(
        f"  all runs: about {estimate['hours']:.2f} h; checkpoints about {estimate['disk_bytes'] / 2**30:.2f} GiB"
    )
    return "\n".join(lines)


def run_seed(
    data_root: Path,
    out_dir: Path,
    splits: dict,
    settings: ReproductionSettings,
    seed: int,
    device: str,
    progress: bool,
    workers: int,
    pix3d=None,
) -> dict:
    """Train every stage with one seed into ``out_dir/runs`` and evaluate (``evaluate.evaluate_runs``, kept chunk
    by chunk in ``out_dir/evaluation``); the results dict (not written)."""
    seconds = train_runs(data_root, out_dir / "runs", splits, settings, seed, device, progress)
    results = evaluate_runs(out_dir / "runs", data_root, out_dir, settings, seed, workers, pix3d, splits=splits)
    results["meta"]["seconds"] = dict(seconds, **results["meta"]["seconds"])
    results["meta"]["schedule"] = settings.schedule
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
    for row in results["table1"].values():  # one seed's interval over models: the seeds' spread instead
        for metric in TABLE_METRICS:
            row.pop(f"{metric}_items_interval", None)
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
    config: str = "course",
    pix3d=None,
    frame_check: bool = True,
    **changes,
) -> dict:
    """Train every stage, evaluate, write results.json / results.md / figures; return the results.

    seed: the one seed of a default run (results in ``out_dir``). seeds: a
    list of seeds instead; each is run into ``out_dir/seed<s>/`` and the
    aggregated results (means, standard deviations) go to ``out_dir``.
    schedule: "course" (minutes: about 10 with native bfloat16, about 20 in float32), "converged"
    (the shipped models' schedule, ``config.converged_train_config``) or "paper" (the released code's).
    config: the model sizes, "course" or "paper". pix3d: a Pix3D folder for Table 4.
    frame_check: check the dataset's frames first (``frames.check_shapenet_frames``, and Pix3D's
    ``frames.check_pix3d_frames``); a ``frames.FrameError`` stops the run before anything is trained.
    changes: other ``ReproductionSettings`` fields (``max_steps``, ``eval_views``, ``plm_selection``,
    ``num_workers``).
    """
    started = time.perf_counter()
    machine = describe()  # the CPU, the date and the load when the run started: its times depend on them
    data_root, out_dir = Path(data_root), Path(out_dir)
    settings = reproduction_settings(quick, schedule, config, **changes)
    model_cfg: ModelConfig = settings.model_config
    generated = ensure_dataset(data_root, settings.preset, progress, workers)
    seconds = {"data (generate)" if generated else "data (found)": time.perf_counter() - started}
    if frame_check:  # a dataset whose clouds are turned against its images stops here, before any training
        frame_started = time.perf_counter()
        reports = [check_shapenet_frames(data_root)] + ([check_pix3d_frames(pix3d)] if pix3d is not None else [])
        seconds["check frames"] = time.perf_counter() - frame_started
        for frames in reports:  # printed even without progress bars: what was checked, and how well it fit
            print(format_frame_report(frames), file=sys.stderr)
    decode_started = time.perf_counter()
    splits = read_splits(data_root, model_cfg)
    seconds["decode images into memory"] = time.perf_counter() - decode_started
    # The cost before it starts (also without progress bars): steps, a measured step time, hours, disk.
    print(format_training_estimate(estimate_training(settings, splits, seed, device)), file=sys.stderr)
    print(
        format_evaluation_estimate(estimate_evaluation(splits["val"], settings, seed, workers), workers),
        file=sys.stderr,
    )

    seed_list = [seed] if seeds is None else list(seeds)
    per_seed = []
    for s in seed_list:
        folder = out_dir if seeds is None else out_dir / f"seed{s}"
        results = run_seed(data_root, folder, splits, settings, s, device, progress, workers, pix3d)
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
        generated_data=generated,
        quick=quick,
        schedule=schedule,
        max_steps=settings.max_steps,
        torch_threads=torch.get_num_threads(),
        **machine,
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
            "preset": dataset_preset(data_root, settings.preset),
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
        "--config",
        choices=("course", "paper"),
        default="course",
        help="model sizes: course (1024 points, 64x64 images, 128-d latent; default) or paper (2048 points, "
        "128x128, 512-d, the released image encoder)",
    )
    parser.add_argument(
        "--schedule",
        choices=("course", "converged", "paper"),
        default=None,
        help="course: minutes, about 10 with native bfloat16, about 20 in float32 (default at --config course); "
        "converged: the shipped models' schedule (~100 min at course size); paper: the released code's "
        "(AE 500 epochs, image stages 50 at lr 5e-5; default at --config paper)",
    )
    parser.add_argument(
        "--max-steps",
        type=positive_int,
        default=None,
        help="cap every stage at this many steps: the whole path run quickly, to check it first",
    )
    parser.add_argument(
        "--batch-size", type=positive_int, default=None, help="every run's batch (default 32, the released code's)"
    )
    parser.add_argument(
        "--views",
        choices=("all", "rotate"),
        default=None,
        help="Table 1's val images: all (every view, the released protocol; default at --config paper) or "
        "rotate (one view per model; default at --config course)",
    )
    parser.add_argument("--pix3d", default=None, help="a Pix3D folder: Table 4 too")
    parser.add_argument(
        "--skip-frame-check",
        action="store_true",
        help="do not check the datasets' frames first (for data in another camera convention; see docs/real-data.md)",
    )
    parser.add_argument(
        "--num-workers",
        type=non_negative_int,
        default=None,
        help="DataLoader workers of the runs (default: 0, at --config paper one per core but one, at most 8)",
    )
    parser.add_argument(
        "--plm-select",
        choices=CHECKPOINT_SELECTIONS,
        default=None,
        help="which epoch the two plm runs keep (default: the schedule's; paper: best_val_chamfer_sampled, "
        "the released code's)",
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
        if args.pix3d is not None:
            check_input_folder(args.pix3d, "--pix3d")
        schedule = args.schedule or ("paper" if args.config == "paper" else "course")
        changes = {
            key: value
            for key, value in (
                ("max_steps", args.max_steps),
                ("batch_size", args.batch_size),
                ("eval_views", args.views),
                ("plm_selection", args.plm_select),
                ("num_workers", default_num_workers() if args.num_workers is None and args.config == "paper" else None),
            )
            if value is not None
        }
        if args.num_workers is not None:
            changes["num_workers"] = args.num_workers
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
            schedule=schedule,
            config=args.config,
            pix3d=args.pix3d,
            frame_check=not args.skip_frame_check,
            **changes,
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
