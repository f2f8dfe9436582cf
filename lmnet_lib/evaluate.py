"""Evaluate a folder of trained runs: Tables 1 and 2, the per-category table, the diversity experiment, Table 4.

    python -m lmnet_lib.evaluate RUNS --data DATA --out OUT [--views all|rotate] [--pix3d PIX3D]
                                 [--workers N] [--seed S] [--chunk N]

RUNS is the runs folder of ``python -m lmnet_lib.trainer`` or ``python -m lmnet_lib.reproduce`` (``OUT/runs``):
one ``best.pt`` for each of the seven runs (ae, baseline, lm-chamfer, lm-l2, lm-l1, plm, plm-lambda0), of any
model size (read from the checkpoints). DATA is the dataset they were trained on (the real ShapeNet renderings
or a synthetic set: the same layout). It writes ``results.json``, ``results.md`` and the figures into OUT, as the
reproduction does (``evaluation.report.write_results``).

- ``--views all`` (the released evaluation's protocol): every view of every val model; ``rotate`` (the course's
  default): one view per model, rotating over the views. On the real val split ``all`` is 8,762 models x 24
  views = 210,288 images per stage, five stages: about a million pairs, each box-normalised, ICP-aligned and
  scored with Chamfer and the exact EMD on 1024 points, on the CPU.
- Resumable: Table 1's pairs are scored in chunks of ``--chunk`` images; each finished chunk is written to
  ``OUT/evaluation/<stage>/`` at once, with the sha256 of the checkpoint it scored, so an interrupted run
  continues at the first missing chunk, and a chunk of another checkpoint or seed is refused, never mixed in.
  Pair i draws its random subsample from (seed, i) wherever its chunk starts (``metrics.evaluate``'s
  ``first_index``), and a chunk a multiple of the prediction batch (32) predicts in the same batches: chunked
  scores equal scores in one call (other chunk sizes move predictions in their last bits). The diversity
  experiment and Table 4 are kept whole once they finish (``diversity.json``, ``table4.json``).
- Cost: ``estimate_evaluation`` times a few pairs on this machine and prints the pairs and the hours, before it
  starts. The pairs run on ``--workers`` threads (the k-d trees and the assignment release the GIL).
- ``--pix3d PIX3D``: Table 4 (``pix3d.evaluate_pix3d``: the Baseline and LM-L1, "3D-LMNet", on the Pix3D chairs,
  sofas and tables, the same protocol).
"""

from __future__ import annotations

import functools
import hashlib
import json
import sys
import time
from pathlib import Path

import numpy as np
import torch

from lmnet_lib.config import RUNS, ModelConfig, ReproductionSettings, reproduction_settings
from lmnet_lib.data import BACKGROUND, ShapeNetDataset
from lmnet_lib.evaluation import (
    TABLE1_STAGES,
    evaluate_diversity,
    icp_direction_effect,
    predict_split,
    table1_indices,
    table_ground_truth,
)
from lmnet_lib.evaluation.report import write_results
from lmnet_lib.evaluation.scoring import pair_scores, row_from_scores
from lmnet_lib.evaluation.statistics import cluster_bootstrap_interval
from lmnet_lib.metrics import TABLE_METRICS
from lmnet_lib.paper import PAPER_TABLE1, PAPER_TABLE2
from lmnet_lib.pix3d import evaluate_pix3d, predict_fn_from_checkpoint
from lmnet_lib.pix3d_records import load_records
from lmnet_lib.synthetic.shapenet import alternatives_of
from lmnet_lib.train import STAGE_TABLE, load_checkpoint, load_model
from lmnet_lib.trainer import in_memory
from lmnet_lib.utils.cli import (
    EXIT_OK,
    ArgumentParser,
    DataFileNotFound,
    check_input_folder,
    check_output_folder,
    non_negative_int,
    positive_int,
    report,
)
from lmnet_lib.utils.fileio import atomic_open, write_text_atomic
from lmnet_lib.utils.machine import describe

CHUNK = 512  # images per resumable chunk of Table 1: a few minutes of exact EMD on 2 cores
ICP_DIRECTION_PAIRS = 256  # LM-L1 chair pairs of the ICP-direction check (all of them at paper size: ~100k)
TABLE4_MODELS = {"Baseline": "baseline", "LM-L1": "lm-l1"}  # the paper's Table 4: the baseline and 3D-LMNet


# ---------------------------------------------------------------- the runs


def check_runs(runs) -> Path:
    """The runs folder, with a ``best.pt`` for every one of the seven ``RUNS``.

    Raises:
        DataFileNotFound: the folder or some runs are missing (named, with the command that trains them).
    """
    runs = Path(runs)
    missing = [run for run in RUNS if not (runs / run / "best.pt").is_file()]
    if missing:
        raise DataFileNotFound(
            f"RUNS: {runs} has no best.pt for {', '.join(missing)}; expected all seven runs ({', '.join(RUNS)}), "
            "as python -m lmnet_lib.reproduce writes them into OUT/runs"
        )
    return runs


def runs_model_config(runs: Path) -> ModelConfig:
    """The network sizes of the runs (from their checkpoints); ValueError when two runs differ."""
    configs = {run: ModelConfig.from_dict(load_checkpoint(runs / run / "best.pt")["model_config"]) for run in RUNS}
    first = configs["ae"]
    other = [run for run, config in configs.items() if config != first]
    if other:
        raise ValueError(f"RUNS: {', '.join(other)} have other model sizes than ae ({first.name!r}) in {runs}")
    return first


def file_digest(path: Path) -> str:
    """The sha256 of a file (a checkpoint: what a cached chunk was scored with)."""
    digest = hashlib.sha256()
    with open(path, "rb") as handle:
        for block in iter(lambda: handle.read(1 << 20), b""):
            digest.update(block)
    return digest.hexdigest()


def training_histories(runs: Path) -> dict:
    """Each run's ``history.json`` (the training curves of the report); a run without one is left out."""
    keys = ("epochs", "train_loss", "val_chamfer", "val_fscore", "best_epoch", "best_val_chamfer", "steps", "seconds")
    histories = {}
    for run in RUNS:
        path = runs / run / "history.json"
        if path.is_file():
            history = json.loads(path.read_text(encoding="utf-8"))
            histories[run] = {key: history.get(key) for key in keys}
    return histories


def read_splits(data_root: Path, model_cfg: ModelConfig, names=("train", "val")) -> dict:
    """The splits at the model's sizes, each decoded into memory once when it fits (``trainer.in_memory``: the
    synthetic sets), else read from disk batch by batch (the real val split is ~10 GB decoded at 128x128)."""
    return {
        name: in_memory(
            ShapeNetDataset(
                data_root, name, image_size=model_cfg.image_size, n_points=model_cfg.n_points, background=BACKGROUND
            )
        )
        for name in names
    }


# ---------------------------------------------------------------- Table 1, chunk by chunk


def _chunk_path(folder: Path, start: int) -> Path:
    return folder / f"chunk-{start:07d}.npz"


def score_stage(model, val, indices: list, folder: Path, digest: str, seed: int, workers: int, chunk: int) -> dict:
    """One stage's Table 1 pairs on ``val[indices]``, chunk by chunk, each chunk kept in ``folder``.

    Args:
        model: the stage's trained StageModel.
        val: the val split.
        indices: the items (``table1_indices``).
        folder: where the chunks go (``chunk-<start>.npz``: the items, their categories, ``pair_scores`` and each
            item's latent errors).
        digest: the checkpoint's sha256, written into each chunk; a chunk of another checkpoint or seed is refused.
        seed, workers: as in ``metrics.evaluate``.
        chunk: images per chunk.

    Returns:
        {"scores": {metric: (P,) array}, "categories": [P names], "l1", "l2": (P,) latent errors x100 or None}.

    Raises:
        ValueError: a chunk in ``folder`` was made with another checkpoint, seed or items.
    """
    folder.mkdir(parents=True, exist_ok=True)
    parts = []
    for start in range(0, len(indices), chunk):
        items = np.asarray(indices[start : start + chunk], dtype=np.int64)
        path = _chunk_path(folder, start)
        if path.is_file():
            with np.load(path, allow_pickle=False) as saved:
                part = {key: saved[key] for key in saved.files}
            made = (str(part["digest"]), int(part["seed"]))
            if made != (digest, seed) or not np.array_equal(part["items"], items):
                raise ValueError(
                    f"{path}: scored with another checkpoint, seed or items (seed {made[1]}); remove "
                    f"{folder} or evaluate into another --out"
                )
            parts.append(part)
            continue
        out = predict_split(model, val, items.tolist())
        gt = table_ground_truth(val, items.tolist(), out.gt)
        scores = pair_scores(out.pred, gt, seed=seed, workers=workers, first_index=start)
        part = {f"score_{key}": np.asarray(value, dtype=np.float64) for key, value in scores.items()}
        if out.z_image is not None and out.z_points is not None:
            diff = (out.z_image - out.z_points).double()
            part["l1"], part["l2"] = (diff.abs().mean(dim=1) * 100).numpy(), ((diff**2).mean(dim=1) * 100).numpy()
        part.update(items=items, categories=np.asarray(out.category), digest=np.asarray(digest), seed=np.asarray(seed))
        with atomic_open(path, "wb") as handle:  # a chunk is there whole or not at all
            np.savez(handle, **part)
        parts.append(part)
    keys = sorted(key[len("score_") :] for key in parts[0] if key.startswith("score_"))
    latent = "l1" in parts[0]
    return {
        "scores": {key: np.concatenate([p[f"score_{key}"] for p in parts]) for key in keys},
        "categories": [str(c) for p in parts for c in p["categories"]],
        "l1": np.concatenate([p["l1"] for p in parts]) if latent else None,
        "l2": np.concatenate([p["l2"] for p in parts]) if latent else None,
    }


def evaluate_table1_resumable(
    runs: Path, val, settings: ReproductionSettings, folder: Path, seed: int, workers: int, chunk: int = CHUNK
) -> dict:
    """Table 1, Table 2 and the per-category table of the runs, as ``evaluation.evaluate_table1`` returns them,
    scored chunk by chunk into ``folder/<stage>/`` (``score_stage``)."""
    indices = table1_indices(val, settings)
    table1, table2, per_category, examples = {}, {}, {}, {"pred": {}}
    lm_l1_chairs = None
    for name, stage in TABLE1_STAGES.items():
        checkpoint = runs / stage / "best.pt"
        model = load_model(checkpoint)
        scored = score_stage(model, val, indices, folder / stage, file_digest(checkpoint), seed, workers, chunk)
        table1[name] = row_from_scores(scored["scores"], scored["categories"])
        per_category[name] = table1[name].pop("per_category")
        # What a subset of the models (--max-models) leaves: the mean over images' 95 % interval over models (the
        # views of one model are not independent).
        models = [val.items[i][0] for i in indices]
        for metric in TABLE_METRICS:
            low, high = cluster_bootstrap_interval(scored["scores"][metric], models, seed=seed)
            table1[name][f"{metric}_items_interval"] = [float(low), float(high)]
        if STAGE_TABLE[stage].matches_latents:
            table2[name] = {"l1": float(np.mean(scored["l1"])), "l2": float(np.mean(scored["l2"]))}
        first = predict_split(model, val, indices[:2])  # the report's example rows: two images, predicted again
        if STAGE_TABLE[stage].input == "image":
            examples["pred"][name] = first.pred.numpy()
            examples["images"] = [val[i]["image"] for i in indices[:2]]
            examples["gt"] = first.gt.numpy()
        if stage == "lm-l1":
            chairs = [i for i, c in zip(indices, scored["categories"]) if c == "chair"][:ICP_DIRECTION_PAIRS]
            if chairs:
                out = predict_split(model, val, chairs)
                lm_l1_chairs = (out.pred, table_ground_truth(val, chairs, out.gt))
    return {
        "table1": table1,
        "table2": table2,
        "per_category": per_category,
        "indices": indices,
        "examples": examples,
        "lm_l1_chairs": lm_l1_chairs,
    }


# ---------------------------------------------------------------- the diversity experiment and Table 4


def evaluate_diversity_kept(runs: Path, data_root: Path, val, settings, folder: Path, seed: int, workers: int):
    """``evaluation.evaluate_diversity`` of the two plm runs, kept in ``folder`` once it finishes (a rerun reads
    it back). The coverage needs the synthetic set's hidden attributes; on real data it is left out."""
    json_path, data_path = folder / "diversity.json", folder / "diversity_data.npz"
    digests = {run: file_digest(runs / run / "best.pt") for run in ("plm", "plm-lambda0")}
    if json_path.is_file() and data_path.is_file():
        kept = json.loads(json_path.read_text(encoding="utf-8"))
        if kept["digests"] != digests or kept["seed"] != seed:
            raise ValueError(f"{json_path}: made with other plm checkpoints or seed; remove it or use another --out")
        with np.load(data_path, allow_pickle=False) as saved:
            return kept["diversity"], {key: saved[key] for key in saved.files}
    synthetic = (data_root / "manifest.json").is_file()
    diversity, data = evaluate_diversity(
        lambda stage: load_model(runs / stage / "best.pt"),
        val,
        settings,
        seed,
        workers,
        alternatives=functools.partial(alternatives_of, data_root) if synthetic else None,
        variant_stride=settings.variant_stride,
    )
    folder.mkdir(parents=True, exist_ok=True)
    with atomic_open(data_path, "wb") as handle:
        np.savez(handle, **{key: np.asarray(value) for key, value in data.items()})
    write_text_atomic(json_path, json.dumps({"digests": digests, "seed": seed, "diversity": diversity}) + "\n")
    return diversity, data


def evaluate_table4(runs: Path, pix3d_root, folder: Path, seed: int, workers: int, image_size: int) -> dict:
    """Table 4 on Pix3D (``pix3d.evaluate_pix3d``) for the Baseline and LM-L1, kept in ``folder/table4.json``."""
    path = folder / "table4.json"
    if path.is_file():
        return json.loads(path.read_text(encoding="utf-8"))
    records = load_records(pix3d_root, strict=False)
    fns = {name: predict_fn_from_checkpoint(runs / stage / "best.pt") for name, stage in TABLE4_MODELS.items()}
    table = evaluate_pix3d(
        records, pix3d_root, fns, size=image_size, cache_dir=folder / "pix3d_gt", seed=seed, workers=workers
    )
    folder.mkdir(parents=True, exist_ok=True)
    write_text_atomic(path, json.dumps(table) + "\n")
    return table


# ---------------------------------------------------------------- cost


def estimate_evaluation(val, settings: ReproductionSettings, seed: int, workers: int, timed_pairs: int = 4) -> dict:
    """The pairs the evaluation scores and an estimate of its hours, from a few pairs timed on this machine.

    Returns:
        {"table1_pairs" (five stages), "variant_pairs" (two plm variants, sampled z and z = mu), "seconds_per_pair",
        "hours" (all of them on ``workers`` threads, assuming they scale; an estimate)}.
    """
    indices = table1_indices(val, settings)
    views = settings.diversity_views
    chairs = sum(
        1 for model, view in val.items if val.models[model]["category"] == "chair" and (views is None or view in views)
    )
    variant_pairs = 4 * -(-chairs // settings.variant_stride)
    sample = indices[:timed_pairs]
    gt = table_ground_truth(val, sample, torch.stack([val[i]["points"] for i in sample]))
    noisy = gt + 0.01 * torch.randn(gt.shape, generator=torch.Generator().manual_seed(seed))
    started = time.perf_counter()
    pair_scores(noisy, gt, seed=seed, workers=1)
    per_pair = (time.perf_counter() - started) / max(len(sample), 1)
    pairs = len(TABLE1_STAGES) * len(indices) + variant_pairs
    return {
        "table1_pairs": len(TABLE1_STAGES) * len(indices),
        "variant_pairs": variant_pairs,
        "seconds_per_pair": per_pair,
        "hours": pairs * per_pair / workers / 3600,
    }


def format_evaluation_estimate(estimate: dict, workers: int) -> str:
    return (
        f"evaluation (an estimate): {estimate['table1_pairs']} Table 1 pairs + {estimate['variant_pairs']} variant "
        f"pairs, {estimate['seconds_per_pair']:.3f} s a pair measured here, about {estimate['hours']:.2f} h on "
        f"{workers} worker(s)"
    )


# ---------------------------------------------------------------- the whole evaluation


def evaluate_runs(
    runs,
    data_root,
    out_dir,
    settings: ReproductionSettings,
    seed: int = 0,
    workers: int = 2,
    pix3d=None,
    chunk: int = CHUNK,
    splits: dict | None = None,
) -> dict:
    """Every table of the paper for a folder of finished runs; the results dict (not written, see ``main``).

    Args:
        runs: the runs folder (``check_runs``).
        data_root: the dataset they were trained on.
        out_dir: where the kept chunks go (``out_dir/evaluation``).
        settings: which items (``eval_views``, ...), samples and variant stride.
        seed, workers: as in ``metrics.evaluate``.
        pix3d: a Pix3D folder for Table 4, or None.
        chunk: images per kept chunk of Table 1.
        splits: {"val": ...} already loaded (the reproduction's), or None to read it.

    Returns:
        The results dict of ``evaluation.report.write_results``.
    """
    runs, data_root, out_dir = check_runs(runs), Path(data_root), Path(out_dir)
    folder = out_dir / "evaluation"
    model_cfg = runs_model_config(runs)
    seconds = {}
    started = time.perf_counter()
    val = (splits or read_splits(data_root, model_cfg, ("val",)))["val"]
    seconds["read val"] = time.perf_counter() - started

    started = time.perf_counter()
    table = evaluate_table1_resumable(runs, val, settings, folder, seed, workers, chunk)
    seconds["evaluate Table 1 and 2"] = time.perf_counter() - started
    started = time.perf_counter()
    diversity, diversity_data = evaluate_diversity_kept(runs, data_root, val, settings, folder, seed, workers)
    seconds["evaluate diversity and coverage"] = time.perf_counter() - started
    started = time.perf_counter()
    icp = icp_direction_effect(*table["lm_l1_chairs"], seed=seed) if table["lm_l1_chairs"] else None
    seconds["evaluate ICP direction"] = time.perf_counter() - started
    table4 = None
    if pix3d is not None:
        started = time.perf_counter()
        table4 = evaluate_table4(runs, pix3d, folder, seed, workers, model_cfg.image_size)
        seconds["evaluate Table 4 (Pix3D)"] = time.perf_counter() - started

    results = {
        "table1": table["table1"],
        "paper_table1": PAPER_TABLE1,
        "table2": table["table2"],
        "paper_table2": PAPER_TABLE2,
        "per_category": table["per_category"],
        "diversity": diversity,
        "icp_direction": icp,
        "table4": table4,
        "training": training_histories(runs),
        "meta": {
            "data_name": data_root.name,
            "preset": dataset_preset(data_root, settings.preset),
            "model_config": model_cfg.name,
            "eval_items": len(table["indices"]),
            "eval_views": settings.eval_views,
            "seeds": [seed],
            "seconds": seconds,
        },
    }
    results["_examples"] = table["examples"]
    results["_diversity_data"] = diversity_data
    return results


def dataset_preset(data_root: Path, default: str) -> str:
    """The preset recorded in a synthetic dataset's manifest.json ("real/unknown" without one)."""
    manifest = data_root / "manifest.json"
    if not manifest.is_file():
        return "real/unknown"
    try:
        return str(json.loads(manifest.read_text(encoding="utf-8")).get("preset", default))
    except ValueError:
        return default


def main(argv=None) -> int:
    """The command line; returns the exit status (0 done, 1 a data problem, 2 a usage error)."""
    parser = ArgumentParser(
        prog="python -m lmnet_lib.evaluate",
        description=__doc__.split("\n\n")[0],
        epilog="Exit status: 0 done, 1 a data problem (runs, dataset, a kept chunk), 2 a usage error; each "
        "reported in one line.",
    )
    parser.add_argument("runs", help="runs folder with best.pt of the seven runs (reproduce's OUT/runs)")
    parser.add_argument("--data", required=True, help="the dataset the runs were trained on")
    parser.add_argument("--out", required=True, help="results folder (results.json, results.md, evaluation/)")
    parser.add_argument(
        "--views",
        choices=("all", "rotate"),
        default="all",
        help="all: every view of every val model (the released protocol, default); rotate: one view per model",
    )
    parser.add_argument(
        "--max-models",
        type=positive_int,
        default=None,
        help="score only the first N val models of each category (a cheaper Table 1: results.md gives each row's "
        "95 %% interval over models, what the cap leaves)",
    )
    parser.add_argument("--pix3d", default=None, help="a Pix3D folder: Table 4 too")
    parser.add_argument("--workers", type=positive_int, default=2, help="threads scoring pairs (default 2)")
    parser.add_argument("--seed", type=non_negative_int, default=0)
    parser.add_argument("--chunk", type=positive_int, default=CHUNK, help=f"images per kept chunk (default {CHUNK})")
    parser.add_argument("--no-progress", action="store_true")
    args = parser.parse_args(argv)
    try:
        runs = check_runs(check_input_folder(args.runs, "RUNS"))
        data = check_input_folder(args.data, "--data")
        if args.pix3d is not None:
            check_input_folder(args.pix3d, "--pix3d")
        out = Path(check_output_folder(args.out, "--out"))
        model_cfg = runs_model_config(runs)
        settings = reproduction_settings(
            config="paper" if model_cfg.name.startswith("paper") else "course",
            eval_views=args.views,
            eval_max_models=args.max_models,
        )
        splits = read_splits(data, model_cfg, ("val",))
        estimate = estimate_evaluation(splits["val"], settings, args.seed, args.workers)  # the cost, before it starts
        print(format_evaluation_estimate(estimate, args.workers), file=sys.stderr)
        started = time.perf_counter()
        results = evaluate_runs(runs, data, out, settings, args.seed, args.workers, args.pix3d, args.chunk, splits)
        results["meta"].update(describe())
        results["meta"]["seconds"]["total"] = time.perf_counter() - started
        write_results(results, out)
    except (ValueError, OSError) as error:  # one line; 1 for data problems, 2 for usage errors
        return report(error)
    if not args.no_progress:
        for name, row in results["table1"].items():
            print(f"{name}: " + ", ".join(f"{m} {row[m]:.2f}" for m in TABLE_METRICS))
        print(f"wrote {out / 'results.json'} and {out / 'results.md'}")
    return EXIT_OK


if __name__ == "__main__":
    sys.exit(main())
