"""Seconds per training step of every stage, course and paper size, on 2 CPU threads.

    python benchmarks/bench_train.py [--steps 3] [--threads 2] [--batch-size 32] [--json PATH]

Random inputs (images in [0, 1], Gaussian clouds), batch 32, one warm-up step
and then the mean of ``--steps`` timed steps (forward, loss, backward, Adam).
Also times the paper-size AE step with a torch.cdist Chamfer (all pairwise
distances, then min; the ``brute`` backend) next to ours (k-d tree nearest
neighbours, then distances recomputed for autograd). The cdist step measured 4.5 s
for the cdist version of that step on 2 cores; the target for ours is < 2 s.
``--json PATH`` also writes the seconds per step, with the machine and the date,
for the documentation's table (``python -m lmnet_lib.pretrained docs benchmark-train``).
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import torch

from lmnet_lib.config import STAGES, course_config, course_train_config, paper_config
from lmnet_lib.metrics import chamfer_distance
from lmnet_lib.train import StageModel, stage_loss
from lmnet_lib.utils.machine import describe


def random_batch(config, batch_size, generator):
    return {
        "image": torch.rand(batch_size, 3, config.image_size, config.image_size, generator=generator),
        "points": torch.randn(batch_size, config.n_points, 3, generator=generator),
        "azimuth": torch.rand(batch_size, generator=generator) * 6.283,
    }


def cdist_chamfer_loss(pred, gt):
    """The same loss as losses.chamfer_loss, by torch.cdist of all pairs."""
    return chamfer_distance(pred, gt, squared=True, reduction="mean", backend="brute").mean()


def seconds_per_step(stage, config, batch_size, steps, loss_fn=None):
    torch.manual_seed(0)
    generator = torch.Generator().manual_seed(0)
    model = StageModel(stage, config).train()
    optimizer = torch.optim.Adam(model.trainable_parameters(), lr=1e-4)
    train_config = course_train_config(stage)
    batch = random_batch(config, batch_size, generator)
    times = []
    for step in range(steps + 1):  # the first one is the warm-up
        start = time.perf_counter()
        out = model(batch, generator=generator)
        if loss_fn is None:
            loss = stage_loss(stage, out, batch, train_config)
        else:
            loss = loss_fn(out.points, batch["points"])
        optimizer.zero_grad(set_to_none=True)
        loss.backward()
        optimizer.step()
        if step:
            times.append(time.perf_counter() - start)
    return sum(times) / len(times)


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--steps", type=int, default=3)
    parser.add_argument("--threads", type=int, default=2)
    parser.add_argument("--batch-size", type=int, default=32)
    parser.add_argument("--json", default=None, help="also write the seconds per step here, with the machine")
    parser.add_argument(
        "--only-ae",
        action="store_true",
        help="only the paper-size AE step, ours and cdist alternately (robust on a busy machine)",
    )
    args = parser.parse_args(argv)
    torch.set_num_threads(args.threads)
    configs = {"course": course_config(), "paper": paper_config()}
    if args.only_ae:
        ours, cdist = [], []
        for _ in range(args.steps):  # alternate, so a load change hits both
            ours.append(seconds_per_step("ae", configs["paper"], args.batch_size, 1))
            cdist.append(seconds_per_step("ae", configs["paper"], args.batch_size, 1, loss_fn=cdist_chamfer_loss))
        ours_s, cdist_s = sorted(ours)[len(ours) // 2], sorted(cdist)[len(cdist) // 2]
        print(
            f"paper-size AE step, median of {args.steps} alternating runs: ours {ours_s:.3f} s, "
            f"torch.cdist Chamfer {cdist_s:.3f} s, ratio cdist/ours {cdist_s / ours_s:.1f}x"
        )
        return
    print(
        f"seconds per training step, batch {args.batch_size}, {args.threads} threads, "
        f"mean of {args.steps} steps after 1 warm-up"
    )
    print(f"{'stage':12s} {'course':>10s} {'paper':>10s}")
    results = {}
    for stage in STAGES:
        row = {name: seconds_per_step(stage, config, args.batch_size, args.steps) for name, config in configs.items()}
        results[stage] = row
        print(f"{stage:12s} {row['course']:10.3f} {row['paper']:10.3f}", flush=True)
    ours = results["ae"]["paper"]
    cdist = seconds_per_step("ae", configs["paper"], args.batch_size, args.steps, loss_fn=cdist_chamfer_loss)
    print(
        f"\npaper-size AE step: ours (k-d tree Chamfer) {ours:.3f} s, torch.cdist Chamfer {cdist:.3f} s, "
        f"ratio cdist/ours {cdist / ours:.1f}x (target: ours < 2 s; the cdist step took 4.5 s on this kind of machine)"
    )
    if args.json:
        record = {**describe(), "threads": args.threads, "batch_size": args.batch_size, "steps": results}
        record["paper_ae_cdist"] = cdist
        Path(args.json).parent.mkdir(parents=True, exist_ok=True)
        Path(args.json).write_text(json.dumps(record, indent=2) + "\n", encoding="utf-8")


if __name__ == "__main__":
    main()
