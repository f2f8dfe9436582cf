"""Pix3D throughput on the synthetic set: records per second for each step.

    python benchmarks/bench_pix3d.py [--per-category 6] [--repeats 3]

Makes a synthetic Pix3D in a temporary folder, then times, side by side in
this one run:

- generation of the synthetic set (records/s),
- ``pix3d.preprocess`` at 128 and 64 px (records/s),
- ``pix3d.ground_truth``: first call (sample 16384 + FPS 1024, write the
  .npy) vs cached (read the .npy),
- the evaluation (``metrics.evaluate`` via ``evaluate_pix3d``, 1024 points,
  ICP) with exact EMD vs auction EMD, for a fixed prediction per record.

Ratios are within this run, so they hold on any machine; the absolute
numbers depend on it.
"""

from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path

import numpy as np
import torch

from lmnet_lib import pix3d, pix3d_records
from lmnet_lib.geometry import rotation_matrix
from lmnet_lib.synthetic.pix3d import make_synthetic_pix3d


def best_of(repeats: int, fn) -> float:
    """Shortest wall time of ``repeats`` calls of fn() (seconds)."""
    times = []
    for _ in range(repeats):
        start = time.perf_counter()
        fn()
        times.append(time.perf_counter() - start)
    return min(times)


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--per-category", type=int, default=6)
    parser.add_argument("--repeats", type=int, default=3)
    args = parser.parse_args(argv)
    torch.set_num_threads(1)
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        start = time.perf_counter()
        root = make_synthetic_pix3d(tmp / "pix3d", per_category=args.per_category, seed=0)
        generation = time.perf_counter() - start
        everything = pix3d_records.load_records(root, drop_flags=())
        records = pix3d_records.load_records(root)
        n = len(records)
        print(
            f"synthetic set: {len(everything)} records ({n} kept by the selection), "
            f"generated in {generation:.2f} s = {len(everything) / generation:.1f} records/s"
        )

        rows = []
        for size in (128, 64):
            t = best_of(args.repeats, lambda: [pix3d.preprocess(r, root, size) for r in records])
            rows.append((f"preprocess {size}px", n / t))
        sample = Path(__file__).resolve().parents[1].parent / "shared" / "fixtures" / "pix3d-sample"
        if (sample / "pix3d.json").is_file():
            real = pix3d_records.load_records(sample, categories=("bed",), drop_flags=())  # 395x244 .. 1024x768 photos
            t = best_of(args.repeats, lambda: [pix3d.preprocess(r, sample, 128) for r in real])
            rows.append(("preprocess 128px, real Pix3D sample photos", len(real) / t))
        counter = iter(range(10**6))
        t_first = best_of(
            args.repeats, lambda: [pix3d.ground_truth(r, root, tmp / f"cache{next(counter)}") for r in records]
        )
        pix3d_cache = tmp / "cache_shared"
        [pix3d.ground_truth(r, root, pix3d_cache) for r in records]
        t_cached = best_of(args.repeats, lambda: [pix3d.ground_truth(r, root, pix3d_cache) for r in records])
        rows.append(("ground truth, first (sample+FPS+save)", n / t_first))
        rows.append(("ground truth, cached (.npy)", n / t_cached))

        # A fixed, shape-like prediction per record: the GT cloud jittered and
        # turned by 10 degrees, with 2048 points (what the network outputs).
        rng = np.random.default_rng(0)
        gts = [pix3d.ground_truth(r, root, pix3d_cache) for r in records]
        turn = rotation_matrix("y", 10.0)
        preds = [np.concatenate([g, g]) @ turn.T + rng.normal(0, 0.01, (2048, 3)) for g in gts]
        queue = []

        def predict(images):
            return torch.from_numpy(np.stack([queue.pop(0) for _ in range(len(images))]))

        for method in ("exact", "auction"):

            def run():
                queue[:] = [p.astype(np.float32) for p in preds]
                pix3d.evaluate_pix3d(
                    records, root, {"fixed": predict}, cache_dir=pix3d_cache, emd_method=method, workers=2
                )

            t = best_of(args.repeats, run)
            rows.append((f"evaluate_pix3d (preprocess+GT cached+ICP+CD+EMD {method})", n / t))

        width = max(len(name) for name, _ in rows)
        base = rows[0][1]
        print(f"{'step':<{width}}  records/s  relative to preprocess 128px")
        for name, rate in rows:
            print(f"{name:<{width}}  {rate:9.1f}  {rate / base:6.2f}x")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
