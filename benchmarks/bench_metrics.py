"""Benchmark of lmnet_lib.metrics, everything measured side by side in one run.

    .venv/bin/python benchmarks/bench_metrics.py [--quick] [--json benchmarks/results/bench_metrics.json]

1. Chamfer forward+backward at the training size (B=32, N=M=2048, float32,
   2 threads): the straightforward torch.cdist version ("brute") against the
   k-d tree and chunked backends. Each method runs in a fresh subprocess so
   its extra peak memory can be read from the peak resident set size
   (torch's CPU allocations are invisible to tracemalloc).
2. EMD at 1024 points: exact (POT's network simplex, the default, and scipy's
   linear_sum_assignment, the same optimum) and auction time per pair, and the
   auction's relative error against exact.
3. evaluate() throughput in pairs per second with workers=1 and workers=2, with
   each exact solver.

``--json PATH`` also writes the numbers, with the machine and the date, for the
documentation's tables (``python -m lmnet_lib.pretrained docs``).
"""

from __future__ import annotations

import argparse
import json
import math
import resource
import statistics
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import torch

from lmnet_lib.metrics import EXACT_SOLVERS, chamfer_distance, emd, evaluate
from lmnet_lib.utils.machine import describe

THREADS = 2


def peak_rss_mib() -> float:
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0  # Linux reports KiB


def chamfer_child(backend: str, batch: int, n: int, repeats: int) -> dict:
    """Runs inside a fresh process: time fwd+bwd and the peak RSS it adds."""
    torch.set_num_threads(THREADS)
    g = torch.Generator().manual_seed(0)
    x = torch.rand(batch, n, 3, generator=g).requires_grad_(True)
    y = torch.rand(batch, n, 3, generator=g).requires_grad_(True)
    before = peak_rss_mib()
    times = []
    for _ in range(repeats):
        start = time.perf_counter()
        loss = chamfer_distance(x, y, squared=True, reduction="sum", backend=backend).mean()
        loss.backward()
        times.append(time.perf_counter() - start)
        x.grad = y.grad = None
    return {"seconds": statistics.median(times), "extra_peak_mib": peak_rss_mib() - before, "loss": loss.item()}


def run_chamfer_child(backend: str, batch: int, n: int, repeats: int) -> dict:
    command = [sys.executable, __file__, "--child", backend, str(batch), str(n), str(repeats)]
    out = subprocess.run(command, check=True, capture_output=True, text=True).stdout
    return json.loads(out.strip().splitlines()[-1])


def bench_chamfer(batch: int, n: int, repeats: int) -> list:
    print(
        f"== Chamfer fwd+bwd, B={batch}, N=M={n}, float32, {THREADS} threads, median of {repeats} "
        f"(each method in a fresh process) =="
    )
    results = {b: run_chamfer_child(b, batch, n, repeats) for b in ("brute", "kdtree", "chunked")}
    base = results["brute"]
    print(f"{'backend':10s} {'time s':>9s} {'speed-up':>9s} {'extra peak MiB':>15s} {'memory ratio':>13s}")
    for name, r in results.items():
        ratio = r["extra_peak_mib"] / base["extra_peak_mib"] if base["extra_peak_mib"] > 0 else math.nan
        print(
            f"{name:10s} {r['seconds']:9.3f} {base['seconds'] / r['seconds']:8.1f}x "
            f"{r['extra_peak_mib']:15.1f} {ratio:13.3f}"
        )
    spread = max(abs(r["loss"] - base["loss"]) / abs(base["loss"]) for r in results.values())
    print(f"largest relative difference of the loss between backends: {spread:.1e}")
    names = {"brute": "torch.cdist + min", "kdtree": 'ours, backend="kdtree"', "chunked": 'ours, backend="chunked"'}
    return [
        {
            "backend": names[name],
            "seconds": r["seconds"],
            "speedup": base["seconds"] / r["seconds"],
            "extra_peak_mib": r["extra_peak_mib"],
        }
        for name, r in results.items()
    ]


def surface_cloud(rng: np.random.Generator, n: int) -> np.ndarray:
    """Points on the surface of an anisotropic ellipsoid: a stand-in for a shape."""
    directions = rng.standard_normal((n, 3))
    directions /= np.linalg.norm(directions, axis=1, keepdims=True)
    return directions * np.array([0.5, 0.3, 0.15])


def bench_emd(n: int, pairs_per_kind: int) -> list:
    print(f"\n== EMD, {n} points, {pairs_per_kind} pairs per kind (time per pair, auction error vs exact) ==")
    rng = np.random.default_rng(0)
    kinds = {
        "unrelated": lambda: (rng.random((n, 3)) - 0.5, surface_cloud(rng, n)),
        "noisy copy": lambda: _noisy_copy(rng, n),
    }
    print(
        f"{'pairs':11s} {'exact ms':>9s} {'scipy LSA ms':>13s} {'auction ms':>11s} {'rel. error %':>13s} "
        f"{'bound (eps/exact) %':>20s}"
    )
    rows = []
    for kind, make in kinds.items():
        exact_t, lsa_t, auction_t, errors, bounds = [], [], [], [], []
        for _ in range(pairs_per_kind):
            x, y = make()
            start = time.perf_counter()
            exact = emd(x, y, method="exact").item()
            exact_t.append(time.perf_counter() - start)
            start = time.perf_counter()
            lsa = emd(x, y, method="exact", solver="linear_sum_assignment").item()
            lsa_t.append(time.perf_counter() - start)
            assert abs(lsa - exact) <= 1e-12 * max(1.0, exact), (lsa, exact)  # the same optimum
            start = time.perf_counter()
            auction = emd(x, y, method="auction").item()
            auction_t.append(time.perf_counter() - start)
            errors.append((auction - exact) / exact)
            eps = np.linalg.norm(x[:, None] - y[None], axis=-1).max() / 1000  # the default eps
            bounds.append(eps / exact)
        print(
            f"{kind:11s} {1e3 * np.mean(exact_t):9.1f} {1e3 * np.mean(lsa_t):13.1f} {1e3 * np.mean(auction_t):11.1f} "
            f"{100 * np.mean(errors):13.4f} {100 * np.mean(bounds):20.2f}"
        )
        rows.append(
            {
                "pairs": f"{kind} ({n} points)",
                "exact_ms": 1e3 * float(np.mean(exact_t)),
                "linear_sum_assignment_ms": 1e3 * float(np.mean(lsa_t)),
                "auction_ms": 1e3 * float(np.mean(auction_t)),
                "auction_error": float(np.mean(errors)),
            }
        )
    return rows


def _noisy_copy(rng: np.random.Generator, n: int):
    gt = surface_cloud(rng, n)
    pred = gt + 0.01 * rng.standard_normal(gt.shape)
    return pred[rng.permutation(n)], gt


def bench_evaluate(pairs: int) -> list:
    print(f"\n== evaluate(): {pairs} prediction-like pairs (2048-point prediction, 1024-point GT, ICP, exact EMD) ==")
    rng = np.random.default_rng(1)
    gts, preds = [], []
    angle = math.radians(5.0)
    rotation = np.array([[math.cos(angle), -math.sin(angle), 0], [math.sin(angle), math.cos(angle), 0], [0, 0, 1]])
    for _ in range(pairs):
        gts.append(surface_cloud(rng, 1024))
        preds.append((surface_cloud(rng, 2048) + 0.01 * rng.standard_normal((2048, 3))) @ rotation.T)
    results, rows = {}, []
    for solver in EXACT_SOLVERS:
        for workers in (1, 2):
            start = time.perf_counter()
            results[solver, workers] = evaluate(preds, gts, n_points=1024, workers=workers, emd_solver=solver)
            seconds = time.perf_counter() - start
            print(f"{solver}, workers={workers}: {pairs / seconds:6.1f} pairs/s ({seconds:.2f} s)")
            rows.append({"solver": solver, "workers": workers, "pairs_per_s": pairs / seconds})
    first = results[EXACT_SOLVERS[0], 1]
    same = all(np.array_equal(first["chamfer"], r["chamfer"]) for r in results.values()) and all(
        np.allclose(first["emd"], r["emd"], rtol=1e-12, atol=0) for r in results.values()
    )
    print(
        f"the same results for workers=1 and 2 and either solver: {same}; mean Chamfer x100 "
        f"{first['chamfer'].mean():.3f}, mean EMD x100 {first['emd'].mean():.3f}"
    )
    return rows


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="smaller sizes, a few seconds")
    parser.add_argument("--json", default=None, help="also write the numbers here, with the machine and the date")
    parser.add_argument("--child", nargs=4, metavar=("BACKEND", "B", "N", "REPEATS"), help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.child:
        backend, batch, n, repeats = args.child
        print(json.dumps(chamfer_child(backend, int(batch), int(n), int(repeats))))
        return
    torch.set_num_threads(THREADS)
    sizes = (
        {"chamfer": (8, 1024, 2), "emd": (512, 1), "evaluate": 8}
        if args.quick
        else {"chamfer": (32, 2048, 3), "emd": (1024, 3), "evaluate": 40}
    )
    results = {
        "chamfer": bench_chamfer(*sizes["chamfer"]),
        "emd": bench_emd(*sizes["emd"]),
        "evaluate": bench_evaluate(sizes["evaluate"]),
    }
    if args.json:
        write_results(args.json, {**describe(), "quick": args.quick, **results})


def write_results(path, results: dict) -> None:
    """The numbers as JSON, for ``python -m lmnet_lib.pretrained docs``."""
    Path(path).parent.mkdir(parents=True, exist_ok=True)
    Path(path).write_text(json.dumps(results, indent=2) + "\n", encoding="utf-8")


if __name__ == "__main__":
    main()
