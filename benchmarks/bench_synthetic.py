"""How long the synthetic ShapeNet takes to make, and where the time goes.

    python benchmarks/bench_synthetic.py [--workers 2] [--preset tiny]

Prints: the preset's total generation time into a fresh folder, the time of
a re-run (everything complete: only hashes are checked), and per-step times
measured in this process: building a mesh, rendering one view (reused
Renderer), encoding one PNG, and the ground truth of one model (16384 uniform
surface points -> farthest point sampling to 2048 and 1024).
"""

from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path

import numpy as np

from lmnet_lib.geometry import ground_truth_clouds
from lmnet_lib.synthetic.render import Renderer
from lmnet_lib.synthetic.shapenet import PRESETS, RENDERING_SIZE, make_dataset, model_seed, png_bytes, view_metadata
from lmnet_lib.synthetic.shapes import CATEGORIES, make_shape


def seconds(function, repeat: int) -> float:
    """Median wall time of ``function()`` over ``repeat`` calls."""
    times = []
    for _ in range(repeat):
        start = time.perf_counter()
        function()
        times.append(time.perf_counter() - start)
    return float(np.median(times))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--preset", default="tiny", choices=sorted(PRESETS))
    parser.add_argument("--workers", type=int, default=2)
    args = parser.parse_args()

    with tempfile.TemporaryDirectory() as folder:
        out = Path(folder) / "dataset"
        start = time.perf_counter()
        make_dataset(out, preset=args.preset, workers=args.workers, progress=False)
        total = time.perf_counter() - start
        start = time.perf_counter()
        make_dataset(out, preset=args.preset, workers=args.workers, progress=False)
        rerun = time.perf_counter() - start
    n_models = PRESETS[args.preset]["models_per_category"] * len(CATEGORIES)
    print(f"preset {args.preset}: {n_models} models x 24 views, {args.workers} worker(s)")
    print(f"  total generation (fresh folder): {total:7.1f} s  ({total / n_models * 1000:.0f} ms per model)")
    print(f"  re-run (all complete)          : {rerun:7.1f} s")

    print("per step, one process:")
    jobs = [
        {"category": name, "seed": model_seed(0, synset, 0), "views": 24} for name, synset in sorted(CATEGORIES.items())
    ]
    shapes = [make_shape(job["category"], job["seed"]) for job in jobs]
    mesh_time = np.median([seconds(lambda j=j: make_shape(j["category"], j["seed"]), 3) for j in jobs])
    print(f"  build one mesh                 : {mesh_time * 1000:7.1f} ms")
    with Renderer(size=RENDERING_SIZE) as renderer:
        rows = view_metadata(jobs[0])
        renderer.render(shapes[0].mesh, *rows[0, [0, 1, 3]], fov=rows[0, 4])  # warm-up
        per_view = []
        for job, shape in zip(jobs, shapes):
            rows = view_metadata(job)
            start = time.perf_counter()
            for azimuth, elevation, _, ratio, fov in rows:
                rgba = renderer.render(shape.mesh, azimuth, elevation, ratio, fov=fov)
            per_view.append((time.perf_counter() - start) / len(rows))
    print(f"  render one view (reused)       : {np.median(per_view) * 1000:7.1f} ms")
    print(f"  encode one PNG                 : {seconds(lambda: png_bytes(rgba), 20) * 1000:7.1f} ms")
    clouds = np.median(
        [seconds(lambda s=s, j=j: ground_truth_clouds(s.mesh, seed=j["seed"]), 3) for s, j in zip(shapes, jobs)]
    )
    print(f"  sampling + FPS of one model    : {clouds * 1000:7.1f} ms  (16384 -> 2048, 1024)")


if __name__ == "__main__":
    main()
