"""Rendering time per view: one reused Plotter vs a new Plotter for every view.

    python benchmarks/bench_render.py [--views 48] [--size 137]

Renders the views of one procedural chair (the 3D-R2N2 view sampling) both
ways, side by side in one run, and prints milliseconds per view and the ratio.
A new Plotter means a new OpenGL context for every image, which is what a
naive ``pyvista.Plotter(off_screen=True)`` per image costs.
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from lmnet_lib.synthetic.render import Renderer, sample_view_metadata
from lmnet_lib.synthetic.shapes import make_shape


def time_reused(mesh, views, size) -> float:
    """Seconds per view with one Renderer (one Plotter) for all views."""
    with Renderer(size=size) as renderer:
        renderer.render(mesh, *views[0, [0, 1, 3]])  # warm-up: first draw compiles shaders
        start = time.perf_counter()
        for azimuth, elevation, _, ratio, fov in views:
            renderer.render(mesh, azimuth, elevation, ratio, fov)
        return (time.perf_counter() - start) / len(views)


def time_new_per_view(mesh, views, size) -> float:
    """Seconds per view when every view creates (and closes) its own Renderer."""
    start = time.perf_counter()
    for azimuth, elevation, _, ratio, fov in views:
        with Renderer(size=size) as renderer:
            renderer.render(mesh, azimuth, elevation, ratio, fov)
    return (time.perf_counter() - start) / len(views)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--views", type=int, default=48)
    parser.add_argument("--size", type=int, default=137)
    args = parser.parse_args()

    shape = make_shape("chair", seed=0)
    views = sample_view_metadata(args.views, seed=0)
    print(f"chair with {len(shape.mesh.faces)} faces, {args.views} views at {args.size}x{args.size}")
    reused = time_reused(shape.mesh, views, args.size)
    new = time_new_per_view(shape.mesh, views, args.size)
    reused_again = time_reused(shape.mesh, views, args.size)  # check that the order did not matter
    print(f"one reused Plotter:     {1000 * reused:7.2f} ms/view (again: {1000 * reused_again:.2f})")
    print(f"new Plotter per view:   {1000 * new:7.2f} ms/view")
    print(f"ratio new / reused:     {new / np.mean([reused, reused_again]):7.1f} x")


if __name__ == "__main__":
    main()
