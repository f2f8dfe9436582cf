"""The parts of ``python -m lmnet_lib.reproduce``, before and after its speed-ups, side by side.

    python benchmarks/bench_reproduce.py [--data DIR] [--models 14] [--steps 30] [--pairs 40]
    python benchmarks/bench_reproduce.py --data DATA --runs RESULTS/runs [--json PATH]

Each row times the same work done the old way and the new way in this one
run, so the ratio holds on a busy machine too:

- writing synthetic models: one ``Renderer.render`` per view and an fsync per
  file (before) vs ``render_views`` (the mesh handed to VTK once per model)
  and the per-model hash marker instead of per-file fsyncs (after);
- reading training batches: ``ShapeNetDataset`` items through a DataLoader,
  a PNG decoded per image per step (before) vs ``InMemoryShapeNet.batch``
  over images decoded once (after);
- a latent-matching step (lm-l1) and a plm step: z_P recomputed by the frozen
  E_P and the cloud decoded at every step (before) vs z_P once per model and
  no decoder pass, since the loss does not use it (after);
- an LM-Chamfer step: E_P run on every batch for a z_P its loss does not
  use (before) vs the z_P table (after);
- an image-encoder training step (bfloat16 autocast where native, as the
  course trains): NCHW convolutions (before) vs channels-last (after);
- the float32 image-encoder step with the options a faster step could come
  from: one thread instead of two, Adam's fused kernel, ``torch.compile``
  (a ratio below 1x means the option is slower);
- Table 1 scoring (``metrics.evaluate`` on prediction-like pairs, ICP and exact
  EMD): pairs per second with 1 and 2 worker threads.

--data: a synthetic dataset (made there with ``--models`` models per
category if the folder is missing or empty); the default is a temporary one.

With ``--runs`` (the runs folder of a finished ``python -m lmnet_lib.reproduce
--data DATA --out RESULTS``) it times the reproduction's evaluation instead,
on those trained models, the whole of it twice: before (the exact EMD through
scipy's ``linear_sum_assignment``, Variant I / II scored on every view of every
val chair) and after (POT's network simplex, the same optimum; the variants on
one view in three, ``ReproductionSettings.variant_stride``), and checks that
Table 1 and 2 are the same numbers and how far the Variant II - Variant I gap
moves. ``--json`` writes the rows with the machine and the date
(``python -m lmnet_lib.pretrained docs`` reads ``benchmarks/results/bench_reproduce.json``).
"""

from __future__ import annotations

import argparse
import dataclasses
import functools
import json
import tempfile
import time
from pathlib import Path

import numpy as np
import torch

from lmnet_lib.config import course_config, course_train_config, reproduction_settings
from lmnet_lib.data import InMemoryShapeNet, ShapeNetDataset
from lmnet_lib.evaluation import evaluate_diversity, evaluate_table1, load_splits
from lmnet_lib.geometry import ground_truth_clouds
from lmnet_lib.metrics import evaluate
from lmnet_lib.models import ImageEncoder
from lmnet_lib.synthetic import shapenet as synthetic
from lmnet_lib.synthetic.render import Renderer
from lmnet_lib.synthetic.shapes import make_shape
from lmnet_lib.train import (
    STAGE_TABLE,
    StageModel,
    collated_batches,
    latent_targets,
    load_model,
    stage_loss,
    training_dtype,
)
from lmnet_lib.utils.fileio import save_npy_atomic, write_bytes_atomic, write_text_atomic
from lmnet_lib.utils.machine import describe


def write_model_before(out: Path, job: dict, renderer) -> None:
    """The writer as it was: one render call per view, every file fsynced."""
    paths = synthetic.model_paths(job["synset"], job["model_id"], job["views"])
    shape = make_shape(job["category"], job["seed"])
    rows = synthetic.view_metadata(job)
    for image, (azimuth, elevation, _, ratio, fov) in zip(paths["images"], rows):
        rgba = renderer.render(shape.mesh, azimuth=azimuth, elevation=elevation, distance_ratio=ratio, fov=fov)
        write_bytes_atomic(out / image, synthetic.png_bytes(rgba))
    write_text_atomic(out / paths["metadata"], synthetic.metadata_text(rows))
    clouds = ground_truth_clouds(shape.mesh, seed=job["seed"])
    for size, path in paths["points"].items():
        save_npy_atomic(out / path, clouds[size])
    obj, mtl = synthetic.mesh_to_obj(shape.mesh)
    write_text_atomic(out / paths["obj"], obj)
    write_text_atomic(out / paths["mtl"], mtl)


def time_writers(jobs: list) -> tuple:
    with (
        tempfile.TemporaryDirectory() as before_dir,
        tempfile.TemporaryDirectory() as after_dir,
        Renderer(137) as renderer,
    ):
        synthetic.write_model(Path(after_dir), jobs[0], renderer)  # warm-up (OpenGL context, caches)
        start = time.perf_counter()
        for job in jobs:
            write_model_before(Path(before_dir), job, renderer)
        before = time.perf_counter() - start
        start = time.perf_counter()
        for job in jobs:
            synthetic.write_model(Path(after_dir), job, renderer)
        after = time.perf_counter() - start
    return before / len(jobs), after / len(jobs)


def time_batches(dataset, memory, batches) -> tuple:
    start = time.perf_counter()
    for _ in collated_batches(dataset, batches, 0):
        pass
    before = time.perf_counter() - start
    start = time.perf_counter()
    for indices in batches:
        memory.batch(indices)
    after = time.perf_counter() - start
    return before / len(batches), after / len(batches)


def time_steps(stage: str, memory, batches, config) -> tuple:
    """Seconds per step: E_P (and the decoder) every step (before) vs the z_P table, and no
    decoder where the loss is on latents (after). For lm-chamfer only E_P goes: it decodes."""
    train_config = course_train_config(stage)
    torch.manual_seed(0)
    model = StageModel(stage, config).train()
    optimizer = torch.optim.Adam(model.trainable_parameters(), lr=1e-4)
    generator = torch.Generator().manual_seed(0)
    z_table = latent_targets(model.point_encoder, memory, "cpu")
    results = []
    for cached in (False, True):
        start = time.perf_counter()
        for indices in batches:
            batch = memory.batch(indices)
            if cached:
                batch["z_points"] = z_table[batch["model_index"]]
            out = model(batch, generator=generator, decode=not cached or STAGE_TABLE[stage].decodes)
            loss = stage_loss(stage, out, batch, train_config)
            optimizer.zero_grad(set_to_none=True)
            loss.backward()
            optimizer.step()
        results.append((time.perf_counter() - start) / len(batches))
    return tuple(results)


def time_channels_last(memory, batches, config) -> tuple:
    """Seconds per image-encoder step (L1 to a fixed target): NCHW (before) vs channels-last (after)."""
    dtype = training_dtype(course_train_config("lm-l1"), torch.device("cpu"))
    results = []
    for channels_last in (False, True):
        torch.manual_seed(0)
        encoder = ImageEncoder(config)
        if not channels_last:
            encoder.trunk.layers.to(memory_format=torch.contiguous_format)
        optimizer = torch.optim.Adam(encoder.parameters(), lr=1e-4)
        start = time.perf_counter()
        for indices in batches:
            images = memory.batch(indices)["image"]
            with torch.autocast("cpu", dtype=dtype or torch.bfloat16, enabled=dtype is not None):
                z = encoder(images) if channels_last else encoder.fc(encoder.trunk.layers(images).flatten(1))
            loss = z.float().abs().mean()
            optimizer.zero_grad(set_to_none=True)
            loss.backward()
            optimizer.step()
        results.append((time.perf_counter() - start) / len(batches))
    return tuple(results)


def time_encoder_options(memory, batches, config) -> list:
    """Seconds per image-encoder step (float32, L1 to a fixed target) with the options a faster float32
    step could come from: 1 thread against 2 (what two stages trained at once, one thread each, would
    get), Adam's fused kernel against its default, ``torch.compile`` against eager (its compile time
    apart)."""

    def run(threads=2, fused=False, compiled=False):
        previous = torch.get_num_threads()
        torch.set_num_threads(threads)
        torch.manual_seed(0)
        encoder = ImageEncoder(config)
        forward = torch.compile(encoder) if compiled else encoder
        optimizer = torch.optim.Adam(encoder.parameters(), lr=1e-4, fused=True if fused else None)
        images = [memory.batch(indices)["image"] for indices in batches]
        compile_started = time.perf_counter()
        for image in images[:2]:  # warm-up (and the compilation)
            loss = forward(image).abs().mean()
            optimizer.zero_grad(set_to_none=True)
            loss.backward()
            optimizer.step()
        warm_up = time.perf_counter() - compile_started
        start = time.perf_counter()
        for image in images[2:]:
            loss = forward(image).abs().mean()
            optimizer.zero_grad(set_to_none=True)
            loss.backward()
            optimizer.step()
        torch.set_num_threads(previous)
        return (time.perf_counter() - start) / len(images[2:]), warm_up

    eager, _ = run()
    one_thread, _ = run(threads=1)
    fused, _ = run(fused=True)
    compiled, compile_seconds = run(compiled=True)
    return [
        ("image encoder step, 2 threads -> 1 (s)", eager, one_thread),
        ("image encoder step, Adam -> fused Adam (s)", eager, fused),
        (f"image encoder step, eager -> compiled (s; +{compile_seconds:.0f} s to compile)", eager, compiled),
    ]


def time_evaluate(memory, n_pairs: int) -> tuple:
    generator = torch.Generator().manual_seed(0)
    gt = memory.points[:n_pairs]
    pred = gt + 0.03 * torch.randn(gt.shape, generator=generator)  # prediction-like: near the shape
    rates = []
    for workers in (1, 2):
        start = time.perf_counter()
        evaluate(pred, gt, n_points=1024, align=True, seed=0, emd_method="exact", workers=workers)
        rates.append(n_pairs / (time.perf_counter() - start))
    return tuple(rates)


def time_evaluation(data: Path, runs: Path, workers: int = 2) -> dict:
    """The reproduction's evaluation of one seed's runs, before and after, side by side."""
    settings = reproduction_settings()
    splits = load_splits(data, settings.model_config)
    load_stage = functools.lru_cache(maxsize=None)(lambda stage: load_model(runs / stage / "best.pt"))
    alternatives = functools.partial(synthetic.alternatives_of, data)
    ways = {
        "before": (dataclasses.replace(settings, variant_stride=1), "linear_sum_assignment"),
        "after": (settings, "network_simplex"),
    }
    measured = {}
    for way, (way_settings, solver) in ways.items():
        started = time.perf_counter()
        table = evaluate_table1(load_stage, splits["val"], way_settings, 0, workers, emd_solver=solver)
        table1_seconds = time.perf_counter() - started
        started = time.perf_counter()
        diversity, _ = evaluate_diversity(
            load_stage,
            splits["val"],
            way_settings,
            0,
            workers,
            alternatives=alternatives,
            variant_stride=way_settings.variant_stride,
            emd_solver=solver,
        )
        measured[way] = {
            "table1": table["table1"],
            "table2": table["table2"],
            "diversity": diversity,
            "seconds": {"evaluate Table 1 and 2": table1_seconds, "evaluate diversity": time.perf_counter() - started},
        }
    before, after = measured["before"], measured["after"]
    table1_change = max(
        abs(before["table1"][row][metric] - after["table1"][row][metric])
        for row in before["table1"]
        for metric in ("chamfer", "emd")
    )
    gap = {
        way: {
            f"{kind} {metric}": measured[way]["diversity"]["variant_difference"][kind][metric]["mean"]
            for kind in ("sampled", "mu")
            for metric in ("chamfer", "emd")
        }
        for way in ways
    }
    return {
        "rows": [
            {"part": part, "before_s": before["seconds"][part], "after_s": after["seconds"][part]}
            for part in before["seconds"]
        ],
        "pairs": {
            way: {
                "table1": sum(row["items"] for row in measured[way]["table1"].values()),
                "variants": 4 * measured[way]["diversity"]["variants"]["Variant I"]["items"],
            }
            for way in ways
        },
        "table1_largest_change": table1_change,
        "table2_same": before["table2"] == after["table2"],
        "variant_gap": gap,
    }


def print_evaluation(result: dict) -> None:
    print(f"{'part':28s} {'before s':>9s} {'after s':>9s} {'speed-up':>9s}")
    for row in result["rows"]:
        print(
            f"{row['part']:28s} {row['before_s']:9.1f} {row['after_s']:9.1f} {row['before_s'] / row['after_s']:8.1f}x"
        )
    pairs = result["pairs"]
    print(
        f"pairs scored by the tables' protocol: Table 1 {pairs['before']['table1']} -> {pairs['after']['table1']}, "
        f"Variant I / II {pairs['before']['variants']} -> {pairs['after']['variants']}"
    )
    print(
        f"Table 1: largest change {result['table1_largest_change']:.2e} (x100); "
        f"Table 2 the same: {result['table2_same']}"
    )
    for key, value in result["variant_gap"]["before"].items():
        print(f"Variant II - Variant I, {key}: {value:+.3f} (every view) -> {result['variant_gap']['after'][key]:+.3f}")


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--data", default=None)
    parser.add_argument("--models", type=int, default=14, help="models per category of a generated dataset")
    parser.add_argument("--steps", type=int, default=30, help="batches of 32 timed per row")
    parser.add_argument("--pairs", type=int, default=40, help="pairs scored by evaluate()")
    parser.add_argument("--runs", default=None, help="a finished reproduction's runs folder: time its evaluation")
    parser.add_argument("--json", default=None, help="with --runs: also write the rows here, with the machine")
    args = parser.parse_args(argv)
    torch.set_num_threads(2)
    if args.runs:
        if not args.data:
            parser.error("--runs: needs --data, the dataset the runs were trained on")
        machine = describe()  # the load at the start, before the evaluation loads the machine
        result = time_evaluation(Path(args.data), Path(args.runs))
        run_results = Path(args.runs).parent / "results.json"  # the reproduction's own timing of every part
        if run_results.is_file():
            meta = json.loads(run_results.read_text(encoding="utf-8"))["meta"]
            result["reproduction"] = {
                "machine": machine["machine"],
                "date": meta.get("date", machine["date"]),
                "seconds": meta["seconds"],
            }
        print_evaluation(result)
        if args.json:
            Path(args.json).parent.mkdir(parents=True, exist_ok=True)
            Path(args.json).write_text(json.dumps({**machine, **result}, indent=2) + "\n", encoding="utf-8")
        return
    config = course_config()
    with tempfile.TemporaryDirectory() as scratch:
        data = Path(args.data) if args.data else Path(scratch) / "data"
        if not (data.is_dir() and any(data.iterdir())):
            synthetic.make_dataset(data, models_per_category=args.models, progress=False)
        jobs = synthetic.plan_models(synthetic.resolve_settings("tiny"))[::5][: args.models]
        rows = []
        before, after = time_writers(jobs)
        rows.append(("write one synthetic model (s)", before, after))
        train = ShapeNetDataset(data, "train", image_size=config.image_size, n_points=config.n_points)
        memory = InMemoryShapeNet.load(train)
        order = np.random.default_rng(0).permutation(len(train))
        batches = [order[i * 32 : (i + 1) * 32].tolist() for i in range(min(args.steps, len(train) // 32))]
        before, after = time_batches(train, memory, batches)
        rows.append(("read one batch of 32 (s)", before, after))
        chairs = memory.select(["chair"])
        chair_order = np.random.default_rng(0).permutation(len(chairs))
        chair_batches = [chair_order[i * 32 : (i + 1) * 32].tolist() for i in range(min(args.steps, len(chairs) // 32))]
        for stage, subset, stage_batches in (
            ("lm-l1", memory, batches),
            ("plm", chairs, chair_batches),
            ("lm-chamfer", memory, batches),
        ):
            before, after = time_steps(stage, subset, stage_batches, config)
            rows.append((f"{stage} step, data in memory (s)", before, after))
        rows.append(("image encoder step, NCHW -> NHWC (s)", *time_channels_last(memory, batches, config)))
        rows += time_encoder_options(memory, batches, config)
        one, two = time_evaluate(memory, args.pairs)
    width = max(len(name) for name, _, _ in rows)
    print(f"{'part':{width}s} {'before':>10s} {'after':>10s} {'speed-up':>9s}")
    for name, before, after in rows:
        print(f"{name:{width}s} {before:10.4f} {after:10.4f} {before / after:8.2f}x")
    print(f"{'evaluate() pairs/s, 1 -> 2 workers':{width}s} {one:10.1f} {two:10.1f} {two / one:8.2f}x")


if __name__ == "__main__":
    main()
