"""Variant I against Variant II at convergence, over seeds; the price of diversity (eta); a multi-hypothesis method.

    python -m lmnet_lib.variant_study train --data DATA --out OUT [--seeds 0 1 2] [--etas 0.5 1.0] [--mhlm]
    python -m lmnet_lib.variant_study evaluate --data DATA --out OUT [--ambiguity DIR] [--heldout DIR]

The shipped Variant I / II (``lmnet_lib.pretrained``: plm-lambda0, plm) are one seed each, trained at a constant
rate with the last epoch kept, so their difference mixes the diversity loss with where the rate's noise left each
run. ``train`` trains both again at the converged length (``config.converged_train_config``: 45 epochs on the
chairs) with the learning rate annealed over the last 20 % of the steps (``lr_schedule="cosine-tail"``), for several
seeds, each decoding through the *shipped* autoencoder, so that the runs differ in the image stage only:

- ``OUT/variants-seed<s>/runs/plm`` and ``plm-lambda0``: Variant II and I of seed s (seed 0 = the shipped seed);
- ``OUT/eta<eta>-seed0/runs/plm``: Variant II with the diversity loss's eta (the largest sigma it asks for, behind
  the object) set to another value (the paper's is 0.2), seed 0: the price of diversity as a curve;
- ``OUT/mhlm-seed0/runs/mhlm``: the multi-hypothesis latent matcher (``train.STAGE_TABLE["mhlm"]``), K heads trained
  on the minimum over heads, the same chairs, steps and autoencoder.

A re-run reuses finished runs and resumes an interrupted one exactly. ``evaluate`` scores every finished run on the
held-out chairs (Table 1's protocol with z = mu and a sampled z) and on the ambiguity set
(``evaluation.ambiguity_study``: coverage, best-of-K), into ``OUT/variant_study.json``.
"""

from __future__ import annotations

import json
import sys
import time
from pathlib import Path

import numpy as np

from lmnet_lib import pretrained
from lmnet_lib.config import VARIANT_I_RUN, reproduction_settings, run_stage
from lmnet_lib.evaluation import cluster_bootstrap_interval, load_splits, predict_split, t_interval, verdict
from lmnet_lib.metrics import TABLE_METRICS, evaluate
from lmnet_lib.pretrained import HERE as PRETRAINED
from lmnet_lib.synthetic.shapenet import make_dataset
from lmnet_lib.train import STAGE_TABLE, load_model
from lmnet_lib.trainer import train_stage
from lmnet_lib.utils.cli import EXIT_OK, ArgumentParser, check_output_folder, non_negative_int, positive_int, report
from lmnet_lib.utils.fileio import write_text_atomic

SEEDS = (0, 1, 2)
# Chosen before any run: the paper's 0.2, then 2.5x and 5x it (the shipped Variant II's sigma peaks at 0.14).
ETAS = (0.5, 1.0)
LR_SCHEDULE = "cosine-tail"
VARIANT_RUNS = ("plm", VARIANT_I_RUN)


def variant_runs_dir(out_dir, kind: str, seed: int = 0, eta: float | None = None) -> Path:
    """Where a run of the study goes: ``OUT/variants-seed<s>/runs``, ``OUT/eta<eta>-seed<s>/runs`` or
    ``OUT/mhlm-seed<s>/runs``."""
    if kind == "variants":
        name = f"variants-seed{seed}"
    elif kind == "eta":
        name = f"eta{eta:g}-seed{seed}"
    elif kind == "mhlm":
        name = f"mhlm-seed{seed}"
    else:
        raise ValueError(f"kind: expected 'variants', 'eta' or 'mhlm', got {kind!r}")
    return Path(out_dir) / name / "runs"


def study_train_config(run: str, seed: int, eta: float | None = None):
    """The converged schedule's TrainConfig of ``run`` ("plm", "plm-lambda0" or "mhlm"), seeded with the released
    seed + ``seed``, the rate annealed over its last 20 %, and eta when given."""
    settings = reproduction_settings(schedule="converged")
    base = "plm" if run == "mhlm" else run
    config = settings.run_train_config(base, seed).replace(lr_schedule=LR_SCHEDULE)
    if run == "mhlm":
        config = config.replace(lambda_div=0.0)  # no sigma to shape: the heads carry the diversity
    return config if eta is None else config.replace(eta=float(eta))


def planned_runs(seeds=SEEDS, etas=ETAS, mhlm: bool = False) -> list:
    """[(kind, seed, eta, run)] in the order ``train_study`` trains them."""
    plan = [("variants", seed, None, run) for seed in seeds for run in VARIANT_RUNS]
    plan += [("eta", 0, eta, "plm") for eta in etas]
    if mhlm:
        plan.append(("mhlm", 0, None, "mhlm"))
    return plan


def train_study(data_root, out_dir, seeds=SEEDS, etas=ETAS, mhlm: bool = False, device="auto", progress=False):
    """Train the study's runs (``planned_runs``), each resumable; returns {folder/run: history}."""
    settings = reproduction_settings(schedule="converged")
    data_root = Path(data_root)
    if not (data_root.is_dir() and any(data_root.iterdir())):
        make_dataset(data_root, preset=settings.preset, progress=progress)
    splits = load_splits(data_root, settings.model_config)
    histories = {}
    for kind, seed, eta, run in planned_runs(seeds, etas, mhlm):
        folder = variant_runs_dir(out_dir, kind, seed, eta)
        config = study_train_config(run, seed, eta)
        stage = "mhlm" if run == "mhlm" else run_stage(run)
        started = time.perf_counter()
        history = train_stage(
            stage,
            data_root,
            folder,
            settings.model_config,
            config,
            device=device,
            progress=progress,
            ae_checkpoint=PRETRAINED / "ae.pt" if STAGE_TABLE[stage].needs_autoencoder else None,
            resume=True,
            datasets=splits,
        )
        history["wall_seconds"] = time.perf_counter() - started
        histories[f"{folder.parent.name}/{run}"] = history
        print(f"{folder.parent.name}/{run}: {history['steps']} steps, {history['wall_seconds']:.0f} s", flush=True)
    return histories


# ---------------------------------------------------------------- scoring

STUDY = "variant_study.json"
METHOD = "multi-hypothesis"  # the mhlm run's name in the study's tables
NAMES = {"plm": "Variant II", VARIANT_I_RUN: "Variant I", "mhlm": METHOD}


def run_label(kind: str, seed: int, eta: float | None, run: str) -> str:
    """The name of a study run in its tables: "seed1 Variant II", "eta0.5 Variant II", "multi-hypothesis"."""
    if kind == "variants":
        return f"seed{seed} {NAMES[run]}"
    if kind == "eta":
        return f"eta{eta:g} {NAMES[run]}"
    return METHOD


def finished_runs(out_dir) -> dict:
    """{label: best.pt} of every run of the study folder whose training finished (its history.json written)."""
    found = {}
    for folder in sorted(Path(out_dir).glob("*/runs/*")):
        if not (folder / "history.json").is_file():
            continue
        group, run = folder.parent.parent.name, folder.name
        kind, _, seed = group.rpartition("-seed")
        if kind == "variants":
            found[run_label("variants", int(seed), None, run)] = folder / "best.pt"
        elif kind.startswith("eta"):
            found[run_label("eta", int(seed), float(kind[3:]), run)] = folder / "best.pt"
        elif kind == "mhlm":
            found[METHOD] = folder / "best.pt"
    return found


def heldout_chair_scores(models: dict, heldout, seed: int = 0, workers: int = 2) -> dict:
    """Table 1's protocol (ICP, exact EMD) on every view of the held-out chairs, with z = mu and with a sampled z.

    Returns {"items": {"model": [P], "azimuth_deg": [P]}, label: {"mu": {"chamfer", "emd"}, "sampled": {...}}}:
    one score per image (x100), the images in one order for every model, the samples drawn with ``seed``.
    """
    indices = [i for i, (model, _) in enumerate(heldout.items) if heldout.models[model]["category"] == "chair"]
    scores, items = {}, None
    for label, model in models.items():
        out = predict_split(model, heldout, indices, seed=seed)
        scores[label] = {}
        for name, pred in (("mu", out.pred), ("sampled", out.pred_sampled)):
            measured = evaluate(pred, out.gt, workers=workers)
            scores[label][name] = {metric: np.round(measured[metric], 4).tolist() for metric in TABLE_METRICS}
        if items is None:
            items = {
                "model": [heldout.models[heldout.items[i][0]]["model_id"] for i in indices],
                "azimuth_deg": np.round(np.degrees(out.azimuth.numpy()), 3).tolist(),
            }
    return {"items": items, **scores}


def evaluate_study(out_dir, ambiguity_root, heldout_root, workers: int = 2, seed: int = 0) -> dict:
    """Score every finished run of ``out_dir`` on the held-out chairs and on the ambiguity set; write
    ``OUT/variant_study.json`` and return it."""
    start = time.perf_counter()
    runs = finished_runs(out_dir)
    if not runs:
        raise ValueError(f"--out: {out_dir} holds no finished run; run python -m lmnet_lib.variant_study train first")
    models = {label: load_model(path) for label, path in runs.items()}
    heldout = pretrained.heldout_split(heldout_root)
    result = {"runs": {label: str(path) for label, path in runs.items()}}
    result["heldout"] = heldout_chair_scores(models, heldout, seed, workers)
    seeds = sorted({int(label.split()[0][4:]) for label in runs if label.startswith("seed")})
    pairs = [(f"seed{s} Variant II", f"seed{s} Variant I") for s in seeds]
    pairs = [pair for pair in pairs if set(pair) <= set(runs)]
    if METHOD in runs:
        pairs += [(METHOD, name) for name in ("seed0 Variant II", "seed0 Variant I") if name in runs]
    ambiguity = pretrained.measure_ambiguity(
        ambiguity_root, load_stage=models.__getitem__, variants={label: label for label in runs}, pairs=pairs
    )
    ambiguity.pop("per_chair")  # per chair and view, for every run: the shipped study keeps those of the shipped ones
    result["ambiguity"] = ambiguity
    result["meta"] = {
        "seconds": round(time.perf_counter() - start, 1),
        "lr_schedule": LR_SCHEDULE,
        "etas": list(ETAS),
        "heldout": pretrained.dataset_record(heldout_root),
    }
    write_text_atomic(Path(out_dir) / STUDY, json.dumps(result) + "\n")
    return result


def _paired(study: dict, a: str, b: str, z: str, metric: str, seed: int = 0) -> dict:
    """a - b per held-out image (same image, same eps seed), mean and 95 % interval over chairs."""
    rows = study["heldout"]
    difference = np.array(rows[a][z][metric]) - np.array(rows[b][z][metric])
    interval = cluster_bootstrap_interval(difference, rows["items"]["model"], seed=seed)
    return {
        "mean": float(difference.mean()),
        "interval": list(interval),
        "a_above_b": verdict(difference.mean(), interval),
    }


SEED_METRICS = (
    ("heldout", "mu", "chamfer"),
    ("heldout", "mu", "emd"),
    ("heldout", "sampled", "chamfer"),
    ("heldout", "sampled", "emd"),
    ("ambiguity", "back", "coverage"),
    ("ambiguity", "back", "best_of_k"),
)


def seed_rule(per_seed: list) -> str:
    """The verdict over seeds: "holds" (a above b) or "fails" (a below b) only when every seed's interval over
    chairs excludes zero on the same side; otherwise "within the noise"."""
    verdicts = {entry["a_above_b"] for entry in per_seed}
    return verdicts.pop() if len(verdicts) == 1 and "within the noise" not in verdicts else "within the noise"


def seed_table(study: dict) -> dict:
    """Variant II - Variant I per seed and over seeds, for every ``SEED_METRICS`` row.

    Returns {"seeds": [s], "<where> <z or side> <metric>": {"per_seed": {s: {"mean", "interval", "a_above_b"}},
    "mean", "t_interval" (95 %, n - 1 degrees of freedom, over the per-seed means), "verdict": ``seed_rule``}}.
    For the errors (Chamfer, EMD, best-of-K) a positive difference means Variant II is worse.
    """
    seeds = sorted(
        int(a.split()[0][4:])
        for a, b in study["ambiguity"]["pairs"]
        if a.startswith("seed") and b.endswith("Variant I")
    )
    table = {"seeds": seeds}
    for where, z, metric in SEED_METRICS:
        per_seed = {}
        for s in seeds:
            a, b = f"seed{s} Variant II", f"seed{s} Variant I"
            if where == "heldout":
                per_seed[s] = _paired(study, a, b, z, metric)
            else:
                entry = study["ambiguity"]["all"]["differences"][f"{a} - {b}"][metric][z]
                per_seed[s] = {key: entry[key] for key in ("mean", "interval", "a_above_b")}
        row = {"per_seed": per_seed}
        if len(seeds) >= 2:
            row["mean"], row["t_interval"] = t_interval([per_seed[s]["mean"] for s in seeds])
        row["verdict"] = seed_rule(list(per_seed.values()))
        table[f"{where} {z} {metric}"] = row
    return table


def _mean_interval(values, chairs) -> dict:
    values = np.asarray(values, dtype=np.float64)
    return {"mean": float(values.mean()), "interval": list(cluster_bootstrap_interval(values, chairs))}


def eta_curve(study: dict) -> list:
    """The price of diversity: per eta (Variant I, lambda = 0, first; then the paper's 0.2 = seed 0's Variant II,
    then the sweep), the held-out Chamfer of z = mu and of a sampled z, and on the ambiguity set the back views'
    coverage, best-of-K and mean sigma."""
    rows = []
    for eta, label in [(0.0, "seed0 Variant I"), (0.2, "seed0 Variant II")] + [
        (e, f"eta{e:g} Variant II") for e in ETAS
    ]:
        if label not in study["heldout"]:
            continue
        chairs = study["heldout"]["items"]["model"]
        section = study["ambiguity"]["all"][label]
        rows.append(
            {
                "eta": eta,
                "lambda_div": 0.0 if label.endswith("Variant I") else 5.5,
                "run": label,
                "chamfer_mu": _mean_interval(study["heldout"][label]["mu"]["chamfer"], chairs),
                "chamfer_sampled": _mean_interval(study["heldout"][label]["sampled"]["chamfer"], chairs),
                "coverage_back": {
                    "mean": section["coverage"]["back"],
                    "interval": section["coverage"]["interval"]["back"],
                },
                "best_of_k_back": {
                    "mean": section["best_of_k"]["back"],
                    "interval": section["best_of_k"]["interval"]["back"],
                },
                "sigma_back": section["sigma"]["back"],
                "sigma_front": section["sigma"]["front"],
            }
        )
    return rows


def summarize(study: dict) -> dict:
    """What the course ships from ``evaluate_study``'s dict: the seed table, the eta curve, each run's means, the
    ambiguity study's sections without the per-chair lists, and the multi-hypothesis model's slots."""
    chairs = study["heldout"]["items"]["model"]
    means = {
        label: {z: {m: _mean_interval(v[z][m], chairs) for m in TABLE_METRICS} for z in ("mu", "sampled")}
        for label, v in study["heldout"].items()
        if label != "items"
    }
    ambiguity = {key: value for key, value in study["ambiguity"].items() if key not in ("per_chair",)}
    return {
        "seeds": seed_table(study),
        "eta": eta_curve(study),
        "heldout": {"chairs": len(set(chairs)), "images": len(chairs), "means": means},
        "ambiguity": ambiguity,
        "runs": sorted(study["runs"]),
        "meta": study["meta"],
    }


def write_variant_study(study_dir, data_root, out=PRETRAINED) -> dict:
    """Write ``lmnet_lib/pretrained/variant_study.json`` (``python -m lmnet_lib.pretrained variant-study``):
    ``summarize`` of ``OUT/variant_study.json`` with the training set's record and the code version, as
    ``studies.ship_study`` does; read back by ``pretrained.read_variant_study``."""
    return pretrained.ship_summary(
        Path(study_dir) / STUDY,
        summarize,
        data_root,
        out,
        pretrained.VARIANT_STUDY,
        "python -m lmnet_lib.variant_study evaluate",
    )


def main(argv=None) -> int:
    parser = ArgumentParser(prog="python -m lmnet_lib.variant_study", description=__doc__.split("\n\n")[0])
    sub = parser.add_subparsers(dest="command", required=True)
    train = sub.add_parser("train", help="train Variant I / II over seeds, the eta sweep and the multi-hypothesis run")
    train.add_argument("--data", required=True, help="the shipped models' dataset (small preset, seed 0)")
    train.add_argument("--out", required=True, help="the study folder")
    train.add_argument("--seeds", nargs="+", type=non_negative_int, default=list(SEEDS))
    train.add_argument("--etas", nargs="*", type=float, default=list(ETAS))
    train.add_argument("--mhlm", action="store_true", help="also train the multi-hypothesis latent matcher")
    train.add_argument("--device", default="auto")
    train.add_argument("--progress", action="store_true")
    scoring = sub.add_parser("evaluate", help="score every finished run on the held-out chairs and the ambiguity set")
    scoring.add_argument(
        "--out", required=True, help="the study folder: its runs are scored, variant_study.json written"
    )
    scoring.add_argument("--ambiguity", default=None, help="the ambiguity set (default: made in the course cache)")
    scoring.add_argument("--heldout", default=None, help="the held-out set (default: made in the course cache)")
    scoring.add_argument("--workers", type=positive_int, default=2)
    args = parser.parse_args(argv)
    if args.command == "evaluate":
        return evaluate_command(args)
    try:
        check_output_folder(args.out, "--out")
        train_study(args.data, args.out, args.seeds, args.etas, args.mhlm, args.device, args.progress)
    except (ValueError, OSError, FloatingPointError) as error:
        return report(error)
    return EXIT_OK


def evaluate_command(args) -> int:
    from lmnet_lib.course import course_settings, ensure_ambiguity, ensure_heldout

    try:
        settings = course_settings("quick")
        ambiguity = Path(args.ambiguity) if args.ambiguity else ensure_ambiguity(settings)
        heldout = Path(args.heldout) if args.heldout else ensure_heldout(settings)
        study = evaluate_study(args.out, ambiguity, heldout, workers=args.workers)
    except (ValueError, OSError) as error:
        return report(error)
    table = seed_table(study)
    print(f"Variant II - Variant I per seed ({', '.join(str(s) for s in table['seeds'])}) and over seeds:")
    for key, row in table.items():
        if key != "seeds":
            seeds = "  ".join(f"{entry['mean']:+.3f} ({entry['a_above_b']})" for entry in row["per_seed"].values())
            over = f"mean {row['mean']:+.3f}" if "mean" in row else "one seed"
            print(f"  {key:28s} {seeds}  | {over}: {row['verdict']}")
    return EXIT_OK


if __name__ == "__main__":
    sys.exit(main())
