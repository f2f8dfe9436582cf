"""Studies of the converged models: do their Table 1 verdicts survive another seed and a longer baseline?

    python -m lmnet_lib.studies train --data DATA --out OUT [--seed 1] [--runs baseline lm-chamfer lm-l1]
        [--baseline-epochs N]

The shipped models (``lmnet_lib.pretrained``) are one converged seed, seed 0. A verdict over seeds needs a second
one: ``train`` trains the Table 1 image stages again with the converged schedule
(``config.converged_train_config``) and another seed, each latent-matching stage decoding through the *shipped*
autoencoder (``lmnet_lib/pretrained/ae.pt``, float32), so that seed 0 and seed s differ in the image stage only.
``--baseline-epochs`` trains the baseline for that many epochs instead of the schedule's 12 (the shipped baseline's
validation Chamfer still fell over its last 20 %: does a longer one change "LM-L1 beats the baseline"?).

Runs go to ``OUT/seed<s>/runs/<run>/`` (the trainer's layout); a re-run reuses finished runs and resumes an
interrupted one exactly. DATA is the shipped models' dataset (the ``small`` preset, dataset seed 0), generated there
when the folder is missing or empty.
"""

from __future__ import annotations

import sys
import time
from pathlib import Path

from lmnet_lib.config import reproduction_settings, run_stage
from lmnet_lib.evaluation import load_splits
from lmnet_lib.pretrained import HERE as PRETRAINED
from lmnet_lib.synthetic.shapenet import make_dataset
from lmnet_lib.train import STAGE_TABLE
from lmnet_lib.trainer import train_stage
from lmnet_lib.utils.cli import EXIT_OK, ArgumentParser, check_output_folder, non_negative_int, positive_int, report

SEED_RUNS = ("lm-l1", "lm-chamfer", "baseline")  # the converged verdicts' three image stages


def seed_runs_dir(out_dir, seed: int, baseline_epochs: int | None = None) -> Path:
    """Where ``train_converged_seed`` writes: ``OUT/seed<s>/runs`` (``OUT/baseline<N>-seed<s>/runs`` for a longer
    baseline)."""
    name = f"seed{seed}" if baseline_epochs is None else f"baseline{baseline_epochs}-seed{seed}"
    return Path(out_dir) / name / "runs"


def train_converged_seed(
    data_root,
    out_dir,
    seed: int,
    runs=SEED_RUNS,
    baseline_epochs: int | None = None,
    ae_checkpoint=None,
    device: str = "auto",
    progress: bool = False,
    workers: int = 2,
) -> dict:
    """Train ``runs`` with the converged schedule and seed ``seed`` (seed 0 is the shipped models' seed).

    Args:
        data_root: the shipped models' dataset (generated there if missing).
        out_dir: the study folder; see ``seed_runs_dir``.
        seed: added to the released seed, as ``ReproductionSettings.run_train_config`` does.
        runs: which of the image stages (their run names).
        baseline_epochs: None (the schedule's) or the baseline's epochs (only "baseline" is then allowed in runs).
        ae_checkpoint: the autoencoder the latent stages decode through (default: the shipped ``ae.pt``).

    Returns:
        {run: its history} (also in each run's history.json), with "seconds" per run.
    """
    settings = reproduction_settings(schedule="converged")
    if baseline_epochs is not None and set(runs) != {"baseline"}:
        raise ValueError(f"runs: --baseline-epochs trains only the baseline, got {list(runs)}")
    data_root = Path(data_root)
    if not (data_root.is_dir() and any(data_root.iterdir())):
        make_dataset(data_root, preset=settings.preset, workers=workers, progress=progress)
    splits = load_splits(data_root, settings.model_config)
    folder = seed_runs_dir(out_dir, seed, baseline_epochs)
    ae = Path(ae_checkpoint) if ae_checkpoint is not None else PRETRAINED / "ae.pt"
    histories = {}
    for run in runs:
        config = settings.run_train_config(run, seed)
        if baseline_epochs is not None:
            config = config.replace(epochs=baseline_epochs)
        started = time.perf_counter()
        histories[run] = train_stage(
            run_stage(run),
            data_root,
            folder,
            settings.model_config,
            config,
            device=device,
            progress=progress,
            ae_checkpoint=ae if STAGE_TABLE[run_stage(run)].needs_autoencoder else None,
            resume=True,
            datasets=splits,
        )
        histories[run]["wall_seconds"] = time.perf_counter() - started
    return histories


def main(argv=None) -> int:
    parser = ArgumentParser(prog="python -m lmnet_lib.studies", description=__doc__.split("\n\n")[0])
    sub = parser.add_subparsers(dest="command", required=True)
    train = sub.add_parser("train", help="train the converged image stages with another seed")
    train.add_argument("--data", required=True, help="the shipped models' dataset (small preset, seed 0)")
    train.add_argument("--out", required=True, help="the study folder (OUT/seed<s>/runs/)")
    train.add_argument("--seed", type=non_negative_int, default=1)
    train.add_argument("--runs", nargs="+", choices=SEED_RUNS, default=list(SEED_RUNS))
    train.add_argument("--baseline-epochs", type=positive_int, default=None)
    train.add_argument("--device", default="auto")
    train.add_argument("--no-progress", action="store_true")
    args = parser.parse_args(argv)
    try:
        check_output_folder(args.out, "--out")
        histories = train_converged_seed(
            args.data,
            args.out,
            args.seed,
            runs=args.runs,
            baseline_epochs=args.baseline_epochs,
            device=args.device,
            progress=not args.no_progress,
        )
    except (ValueError, OSError, FloatingPointError) as error:
        return report(error)
    for run, history in histories.items():
        print(f"{run}: {history['steps']} steps, best val Chamfer {history['best_val_chamfer']:.3f}")
    return EXIT_OK


if __name__ == "__main__":
    sys.exit(main())
