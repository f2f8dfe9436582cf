"""Pix3D: real photographs for testing a model trained on rendered ShapeNet.

The paper (Table 4) evaluates on Pix3D (Sun et al., CVPR 2018): real photos
of furniture with a segmentation mask, a bounding box and an exactly aligned
3D model for every image. This module reads the dataset as it is released and
reproduces 3D-LMNet's protocol:

1. ``lmnet_lib.pix3d_records.load_records``: parse and validate
   ``pix3d.json``; keep the categories chair, sofa and table and drop records
   that are truncated, occluded or slightly occluded. Nothing is dropped
   silently: every record left out is listed in ``records.skipped`` with its
   index, its ``img`` and the reason.
2. ``preprocess``: image x mask -> crop to the bbox -> resize (longer side 93
   of 128) -> centre-pad with black to 128 x 128.
3. ``ground_truth``: 16384 points on ``model.obj`` -> FPS 1024 -> rotate from
   Pix3D's model frame into our ShapeNet frame, cached as ``.npy``.
4. ``evaluate_pix3d``: predict, score with ``lmnet_lib.metrics.evaluate`` (the
   ShapeNet protocol), and build the per-category table next to the paper's.

The camera and the frames (``project``, ``PIX3D_TO_SHAPENET``,
``reference_rotation``, ``to_shapenet_frame``) sit beside the records, in
``lmnet_lib.pix3d_records``.
Likewise ``read_obj`` (the .obj reader, beside the writer in
``lmnet_lib.utils.fileio``) works as ``pix3d.read_obj``.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Callable

import numpy as np
import torch
from PIL import Image

from lmnet_lib.evaluation import bootstrap_interval, verdict
from lmnet_lib.geometry import N_DENSE, farthest_point_sample, sample_surface
from lmnet_lib.metrics import EVAL_POINTS, TABLE_METRICS, evaluate
from lmnet_lib.paper import PAPER_TABLE4
from lmnet_lib.pix3d_records import (
    PAPER_CATEGORIES,
    PIX3D_TO_SHAPENET,
    load_records,
    to_shapenet_frame,
)
from lmnet_lib.train import STAGE_TABLE, load_model, predict
from lmnet_lib.utils.cli import EXIT_OK, ArgumentParser, check_input_folder, check_output_folder, positive_int, report
from lmnet_lib.utils.fileio import read_obj, save_npy_atomic, write_text_atomic
from lmnet_lib.utils.validation import check_positive_int

# The object's longer side takes 93 of 128 pixels (128 - PAD, PAD = 35).
OBJECT_FRACTION = 93 / 128


# --------------------------------------------------------------------------- #
# Images
# --------------------------------------------------------------------------- #


def read_rgb(path) -> np.ndarray:
    """An image file (png/jpg; gray, RGB, RGBA or palette) as RGB.

    Args:
        path: the image file.

    Returns:
        (H, W, 3) uint8 RGB.

    Taught in notebooks/07_pix3d_evaluation.ipynb, section 2.
    """
    with Image.open(path) as image:
        return np.asarray(image.convert("RGB"), dtype=np.uint8)


def read_mask(path) -> np.ndarray:
    """A mask file as a boolean array.

    Args:
        path: the mask image file.

    Returns:
        (H, W) bool, True where any channel is non-zero.

    Taught in notebooks/07_pix3d_evaluation.ipynb, section 3.
    """
    with Image.open(path) as image:
        mask = np.asarray(image)
    return mask.any(axis=2) if mask.ndim == 3 else mask != 0


def _resized_shape(height: int, width: int, longer: int) -> tuple:
    """(h, w) with the longer side = ``longer`` and the aspect ratio kept."""
    ratio = longer / max(height, width)
    return max(1, round(height * ratio)), max(1, round(width * ratio))


def resize_bilinear_no_antialias(image: np.ndarray, width: int, height: int) -> np.ndarray:
    """Bilinear resize without antialiasing, as the released code's cv2.resize.

    Args:
        image: (H, W, C) uint8.
        width, height: the output size.

    Returns:
        (height, width, C) uint8, as the released code's
        ``cv2.resize(..., interpolation=INTER_LINEAR)``.

    Each output pixel centre maps to ``(j + 0.5) * W / width - 0.5`` in the
    input (clamped to the border) and is the bilinear blend of its 4
    neighbours. Pillow's BILINEAR (what ``preprocess`` uses) instead widens
    its filter when it shrinks, averaging every input pixel under the output
    pixel (antialiasing); OpenCV's samples only 4 pixels whatever the scale,
    so on a shrink by 2x or more it skips pixels and thin stripes alias. On a
    smooth photo the two differ by a few grey levels; on noise, by a lot.

    Taught in notebooks/07_pix3d_evaluation.ipynb, section 3.
    """
    image = np.asarray(image)
    in_h, in_w = image.shape[:2]

    def taps(n_out, n_in):
        centre = (np.arange(n_out) + 0.5) * (n_in / n_out) - 0.5
        centre = np.clip(centre, 0, n_in - 1)
        low = np.floor(centre).astype(int)
        high = np.minimum(low + 1, n_in - 1)
        return low, high, centre - low

    y0, y1, fy = taps(height, in_h)
    x0, x1, fx = taps(width, in_w)
    img = image.astype(np.float64)
    top = img[y0][:, x0] * (1 - fx)[None, :, None] + img[y0][:, x1] * fx[None, :, None]
    bottom = img[y1][:, x0] * (1 - fx)[None, :, None] + img[y1][:, x1] * fx[None, :, None]
    out = top * (1 - fy)[:, None, None] + bottom * fy[:, None, None]
    return np.clip(np.rint(out), 0, 255).astype(np.uint8)


def preprocess(record, root, size: int = 128, resize: str = "pillow") -> np.ndarray:
    """3D-LMNet's Pix3D input image.

    Args:
        record: a ``Pix3DRecord``.
        root: the Pix3D folder.
        size: side of the output image (at least 8).
        resize: "pillow" (Pillow's antialiased bilinear, the default) or
            "released" (``resize_bilinear_no_antialias``, the released code's
            cv2.resize).

    Returns:
        (size, size, 3) uint8.

    Raises:
        ValueError naming the record and the file for an image whose size
        is not ``img_size``, a mask of another size, an empty mask, or a bbox
        outside the image or with no mask pixel inside.

    Sec. 4.2 of the paper: "We crop the images to center-position the object
    of interest and mask the background". Step by step:
    1. RGB x (mask != 0): the background becomes black;
    2. crop to the bbox ``img[y0:y1, x0:x1]``;
    3. resize, keeping the aspect ratio, so the longer side is
       round(size * 93 / 128) (93 at 128; bilinear);
    4. centre-pad with black to size x size (the extra pixel of an odd margin
       goes to the bottom/right, as the reference's copyMakeBorder).
    The reference rounds the new size down (``int()``); we round to nearest.

    Taught in notebooks/07_pix3d_evaluation.ipynb, section 3.
    """
    size = check_positive_int(size, "size", minimum=8)
    if resize not in ("pillow", "released"):
        raise ValueError(f"resize: expected 'pillow' or 'released', got {resize!r}")
    root = Path(root)
    name = f"record {record.index} (img {record.img!r})"
    image_path, mask_path = root / record.img, root / record.mask
    rgb = read_rgb(image_path)
    mask = read_mask(mask_path)
    height, width = rgb.shape[:2]
    if (width, height) != tuple(record.img_size):
        raise ValueError(
            f"{name}: {image_path} is {width}x{height}, but img_size says {record.img_size[0]}x{record.img_size[1]}"
        )
    if mask.shape != (height, width):
        raise ValueError(
            f"{name}: mask {mask_path} is {mask.shape[1]}x{mask.shape[0]}, expected the image's size {width}x{height}"
        )
    if not mask.any():
        raise ValueError(f"{name}: mask {mask_path} is empty (no non-zero pixel)")
    x0, y0, x1, y1 = record.bbox
    if not (0 <= x0 < x1 <= width and 0 <= y0 < y1 <= height):
        raise ValueError(f"{name}: bbox {list(record.bbox)} is not inside the image {image_path} ({width}x{height})")
    if not mask[y0:y1, x0:x1].any():
        raise ValueError(f"{name}: bbox {list(record.bbox)} holds no pixel of the mask {mask_path}")
    crop = (rgb * mask[:, :, None])[y0:y1, x0:x1]
    new_h, new_w = _resized_shape(*crop.shape[:2], round(size * OBJECT_FRACTION))
    if resize == "pillow":
        resized = np.asarray(Image.fromarray(crop).resize((new_w, new_h), Image.BILINEAR))
    else:
        resized = resize_bilinear_no_antialias(crop, new_w, new_h)
    out = np.zeros((size, size, 3), dtype=np.uint8)
    top, left = (size - new_h) // 2, (size - new_w) // 2
    out[top : top + new_h, left : left + new_w] = resized
    return out


def to_tensor(images) -> torch.Tensor:
    """uint8 images -> the network input.

    Args:
        images: (B, H, W, 3) uint8 images.

    Returns:
        (B, 3, H, W) float32 in [0, 1].

    Taught in notebooks/07_pix3d_evaluation.ipynb, section 7.
    """
    images = np.asarray(images)
    if images.ndim != 4 or images.shape[3] != 3:
        raise ValueError(f"images: expected (B, H, W, 3), got shape {images.shape}")
    return torch.from_numpy(images).permute(0, 3, 1, 2).float().div_(255.0).contiguous()


# --------------------------------------------------------------------------- #
# Ground truth
# --------------------------------------------------------------------------- #


def model_cloud(model_path, n_points: int = EVAL_POINTS, n_dense: int = N_DENSE, seed: int = 0) -> np.ndarray:
    """The paper's GT recipe on one model: n_dense uniform points -> FPS n_points.

    Args:
        model_path: the model's .obj file.
        n_points: points kept by FPS (1024, the points the evaluation compares).
        n_dense: points of the uniform sample, at least n_points.
        seed: the seed of the sample and of the FPS start.

    Returns:
        (n_points, 3) float32, in the model's own (Pix3D) frame.

    The recipe of the supplementary's "Training Dataset Details" (16,384
    uniform points, then farthest point sampling).

    Taught in notebooks/07_pix3d_evaluation.ipynb, section 5.
    """
    n_points = check_positive_int(n_points, "n_points")
    n_dense = check_positive_int(n_dense, "n_dense", minimum=n_points)
    dense = sample_surface(read_obj(model_path), n_dense, seed)
    return dense[farthest_point_sample(dense, n_points, seed)].astype(np.float32)


def cache_path(cache_dir, record, n_points: int, n_dense: int, seed: int) -> Path:
    """Where the GT cloud of a record's model is cached (one file per model).

    Args:
        cache_dir: the cache folder.
        record: a ``Pix3DRecord``.
        n_points, n_dense, seed: as in ``model_cloud``.

    Returns:
        Path of the .npy file.
    """
    model = Path(record.model)
    return Path(cache_dir) / model.parent / f"{model.stem}_fps{n_points}_dense{n_dense}_seed{seed}.npy"


def ground_truth(
    record,
    root,
    cache_dir,
    n_points: int = EVAL_POINTS,
    n_dense: int = N_DENSE,
    seed: int = 0,
    rotation: np.ndarray = PIX3D_TO_SHAPENET,
) -> np.ndarray:
    """The GT cloud of a record, in the ShapeNet frame.

    Args:
        record: a ``Pix3DRecord``.
        root: the Pix3D folder.
        cache_dir: the cache folder.
        n_points, n_dense, seed: as in ``model_cloud``.
        rotation: (3, 3) from Pix3D's frame, as in ``to_shapenet_frame``.

    Returns:
        (n_points, 3) float32 in the ShapeNet frame.

    The cloud is sampled in the model frame once per model and cached (atomic
    write) under ``cache_dir``; the rotation is applied after reading, so the
    cache does not depend on it. Records sharing a model share the file.

    Taught in notebooks/07_pix3d_evaluation.ipynb, section 5.
    """
    path = cache_path(cache_dir, record, n_points, n_dense, seed)
    if path.exists():
        cloud = np.load(path, allow_pickle=False)
        if cloud.shape != (n_points, 3):
            raise ValueError(f"{path}: cached cloud has shape {cloud.shape}, expected ({n_points}, 3); delete it")
    else:
        cloud = model_cloud(Path(root) / record.model, n_points, n_dense, seed)
        save_npy_atomic(path, cloud)
    return to_shapenet_frame(cloud, rotation).astype(np.float32)


# --------------------------------------------------------------------------- #
# Evaluation: the Table 4 protocol
# --------------------------------------------------------------------------- #


def _predict(predict_fn, images: np.ndarray, name: str) -> list:
    """Run a predict_fn on (B, H, W, 3) uint8 images; return B clouds (N, 3) float64."""
    with torch.no_grad():
        clouds = predict_fn(to_tensor(images))
    if isinstance(clouds, torch.Tensor):
        clouds = clouds.detach().cpu().numpy()
    clouds = np.asarray(clouds, dtype=np.float64)
    if clouds.ndim != 3 or clouds.shape[0] != len(images) or clouds.shape[2] != 3:
        raise ValueError(f"predict_fns[{name!r}]: expected (B={len(images)}, N, 3) clouds, got shape {clouds.shape}")
    return list(clouds)


def evaluate_pix3d(
    records,
    root,
    predict_fns: dict,
    size: int = 128,
    cache_dir=None,
    batch_size: int = 16,
    n_points: int = EVAL_POINTS,
    seed: int = 0,
    align: bool = True,
    emd_method: str = "exact",
    workers: int = 2,
    rotation: np.ndarray = PIX3D_TO_SHAPENET,
    categories=PAPER_CATEGORIES,
) -> dict:
    """Table 4: predict every record with every model and score them.

    Args:
        records: Pix3DRecord list (``load_records``; its ``.skipped`` are
            carried into the result).
        root: the dataset folder.
        predict_fns: {name: fn}, fn((B, 3, size, size) float32 in [0, 1]) ->
            (B, N, 3) clouds (tensor or array), N >= n_points.
        size: side of the input images.
        cache_dir: where GT clouds are cached (required).
        batch_size: images per predict_fn call.
        n_points, seed, align, emd_method, workers: as in
            ``lmnet_lib.metrics.evaluate``.
        rotation: Pix3D frame -> ShapeNet frame, as in ``ground_truth``.
        categories: the categories of the table.

    Returns:
        A json-ready dict:
        ``{"categories": [...], "models": {name: {cat: {"chamfer", "emd", "n"}, "mean": {...}}},
        "paper": PAPER_TABLE4, "per_record": {name: [{"index", "img", "category", "chamfer", "emd"}]},
        "skipped": [[index, img, reason], ...], "protocol": {...}}``.
        "mean" is the mean over the categories (not over records), like the paper.

    Table 4 of the paper (Sec. 4.2). The scores are
    ``lmnet_lib.metrics.evaluate`` (box renormalisation, 1024 points, ICP when
    ``align``, Chamfer and EMD x100), the ShapeNet protocol. A record whose
    image, mask or model cannot be used is skipped and listed with the
    reason; nothing is dropped silently.

    Taught in notebooks/07_pix3d_evaluation.ipynb, section 7.
    """
    if cache_dir is None:
        raise ValueError("cache_dir: expected a folder for the ground-truth clouds, got None")
    if not isinstance(predict_fns, dict) or not predict_fns:
        raise ValueError(f"predict_fns: expected a non-empty dict name -> callable, got {predict_fns!r:.80}")
    batch_size = check_positive_int(batch_size, "batch_size")
    categories = tuple(categories)
    skipped = [list(s) for s in getattr(records, "skipped", [])]
    used, images, gts = [], [], []
    for record in records:
        try:
            image = preprocess(record, root, size)
            gt = ground_truth(record, root, cache_dir, n_points=n_points, seed=seed, rotation=rotation)
        except (ValueError, OSError) as error:
            skipped.append([record.index, record.img, f"unusable: {error}"])
            continue
        used.append(record)
        images.append(image)
        gts.append(gt)
    if not used:
        raise ValueError(f"records: none of the {len(records)} records could be used; see {skipped[:3]}")
    images = np.stack(images)

    models, per_record = {}, {}
    for name, fn in predict_fns.items():
        preds = []
        for start in range(0, len(images), batch_size):
            preds.extend(_predict(fn, images[start : start + batch_size], name))
        scores = evaluate(preds, gts, n_points=n_points, align=align, seed=seed, emd_method=emd_method, workers=workers)
        per_record[name] = [
            {"index": r.index, "img": r.img, "category": r.category, "chamfer": float(c), "emd": float(e)}
            for r, c, e in zip(used, scores["chamfer"], scores["emd"])
        ]
        models[name] = category_means(per_record[name], categories)
    return {
        "categories": list(categories),
        "models": models,
        "paper": {name: {k: list(v) for k, v in row.items()} for name, row in PAPER_TABLE4.items()},
        "per_record": per_record,
        "skipped": skipped,
        "protocol": {
            "size": size,
            "n_points": n_points,
            "seed": seed,
            "align": align,
            "emd_method": emd_method,
            "mean": "mean over categories",
            "scale": "x100",
        },
    }


def category_means(rows, categories=PAPER_CATEGORIES) -> dict:
    """Per-category means of per-record scores and their mean over categories.

    Args:
        rows: [{"category", "chamfer", "emd"}, ...].
        categories: the categories of the table.

    Returns:
        {category: {"chamfer", "emd", "n"}, "mean": {"chamfer", "emd", "n",
        "categories"}}. A category without records gets n = 0 and None
        scores, and the mean is then over the others (its "categories" entry
        says which).

    The "mean" row of the paper's Table 4: the mean over the categories.

    Taught in notebooks/07_pix3d_evaluation.ipynb, section 7.
    """
    table = {}
    for category in categories:
        picked = [r for r in rows if r["category"] == category]
        table[category] = {
            "chamfer": float(np.mean([r["chamfer"] for r in picked])) if picked else None,
            "emd": float(np.mean([r["emd"] for r in picked])) if picked else None,
            "n": len(picked),
        }
    present = [c for c in categories if table[c]["n"] > 0]
    table["mean"] = {
        "chamfer": float(np.mean([table[c]["chamfer"] for c in present])) if present else None,
        "emd": float(np.mean([table[c]["emd"] for c in present])) if present else None,
        "n": sum(table[c]["n"] for c in present),
        "categories": present,
    }
    return table


def _cell(value) -> str:
    return "-" if value is None else f"{value:.2f}"


def compare_models(table: dict, better: str = "LM-L1", worse: str = "Baseline", seed: int = 0) -> dict:
    """Is ``better`` better than ``worse`` on these photos? The paired margin with its 95 % interval.

    Args:
        table: the dict of ``evaluate_pix3d`` (its "per_record" scores of both models, the same records).
        better, worse: model names of the table; the margin is positive where ``better`` is lower.
        seed: the bootstrap's seed.

    Returns:
        {"chamfer": {"margin", "interval", "verdict"}, "emd": {...}}: margin = worse - better on the table's
        mean row (the mean over categories of each record's difference), interval = its 95 % bootstrap
        interval over records (resampled within each category, ``evaluation.bootstrap_interval``), verdict =
        "holds" / "fails" / "within the noise" (``evaluation.verdict``).

    Both models saw the same photos, so the per-record differences take out how hard each photo is: the
    interval is narrower than the two tables' intervals would suggest.

    Taught in notebooks/07_pix3d_evaluation.ipynb, section 7.
    """
    missing = [name for name in (better, worse) if name not in table["per_record"]]
    if missing:
        raise ValueError(f"better, worse: {missing} not in the table's models {sorted(table['per_record'])}")
    rows = {name: table["per_record"][name] for name in (better, worse)}
    if [r["img"] for r in rows[better]] != [r["img"] for r in rows[worse]]:
        raise ValueError(f"table: {better!r} and {worse!r} were not scored on the same records")
    categories = [r["category"] for r in rows[better]]
    differences = [
        {"category": b["category"], **{metric: w[metric] - b[metric] for metric in TABLE_METRICS}}
        for b, w in zip(rows[better], rows[worse])
    ]
    mean_row = category_means(differences, sorted(set(categories)))["mean"]  # the table's mean row, of the differences
    out = {}
    for metric in TABLE_METRICS:
        margin = mean_row[metric]
        interval = bootstrap_interval([d[metric] for d in differences], categories, seed=seed)
        out[metric] = {"margin": margin, "interval": list(interval), "verdict": verdict(margin, interval)}
    return out


def format_table_markdown(table: dict, paper: bool = True) -> str:
    """The table as markdown: one row per model, Chamfer / EMD (x100) per category.

    Args:
        table: the dict of ``evaluate_pix3d``.
        paper: add the paper's Table 4 rows (PSGN, Baseline, 3D-LMNet) below ours.

    Returns:
        The markdown text, a str.

    Taught in notebooks/07_pix3d_evaluation.ipynb, section 7.
    """
    columns = list(table["categories"]) + ["mean"]
    header = "| model | " + " | ".join(f"{c} CD | {c} EMD" for c in columns) + " |"
    lines = [header, "|" + " --- |" * (1 + 2 * len(columns))]
    for name, row in table["models"].items():
        cells = [f"{_cell(row[c]['chamfer'])} | {_cell(row[c]['emd'])}" for c in columns]
        counts = ", ".join(f"{c} {row[c]['n']}" for c in table["categories"])
        lines.append(f"| {name} (ours; {counts}) | " + " | ".join(cells) + " |")
    if paper:
        for name, row in table["paper"].items():
            cells = [f"{row[c][0]:.2f} | {row[c][1]:.2f}" if c in row else "- | -" for c in columns]
            lines.append(f"| {name} (paper) | " + " | ".join(cells) + " |")
    lines.append("")
    lines.append("Chamfer (CD) and EMD x100; mean = mean over the categories.")
    if table.get("skipped"):
        lines.append(f'{len(table["skipped"])} records skipped (see the json\'s "skipped").')
    return "\n".join(lines) + "\n"


def save_table(table: dict, out_dir, stem: str = "pix3d_table") -> tuple:
    """Write ``stem.json`` and ``stem.md`` atomically.

    Args:
        table: the dict of ``evaluate_pix3d``.
        out_dir: the output folder.
        stem: the file names without extension.

    Returns:
        (json_path, md_path).
    """
    out_dir = Path(out_dir)
    json_path, md_path = out_dir / f"{stem}.json", out_dir / f"{stem}.md"
    write_text_atomic(json_path, json.dumps(table, indent=2) + "\n")
    write_text_atomic(md_path, format_table_markdown(table))
    return json_path, md_path


def predict_fn_from_checkpoint(path, device: str = "cpu") -> Callable:
    """A predict_fn for ``evaluate_pix3d`` from a checkpoint of ``lmnet_lib.trainer``.

    Args:
        path: the checkpoint of an image model (ValueError for an autoencoder).
        device: where the model runs.

    Returns:
        predict_fn: images (B, 3, H, W) -> clouds (B, N, 3) on the CPU, with
        ``predict_fn.image_size`` the input size the model was trained on.

    ``lmnet_lib.train.load_model`` rebuilds the model (eval mode) and
    ``lmnet_lib.train.predict`` runs it; for the probabilistic model that
    is the mean prediction z = mu.
    """
    model = load_model(path, device=device)
    if STAGE_TABLE[model.stage].input != "image":
        raise ValueError(f"checkpoint: {path} is an autoencoder (stage 'ae'); Pix3D needs an image model")

    def predict_fn(images: torch.Tensor) -> torch.Tensor:
        return predict(model, images).cpu()

    predict_fn.image_size = model.config.image_size  # the input size the model was trained on
    return predict_fn


def main(argv=None) -> int:
    """``python -m lmnet_lib.pix3d --root DIR --model NAME=CHECKPOINT ... --cache DIR --out DIR``.

    Args:
        argv: the command-line arguments (None: sys.argv[1:]).

    Returns:
        Exit status: 0 done, 1 a data problem (pix3d.json, a record, a
        checkpoint), 2 a usage error; each reported in one line.

    Computes the paper's Table 4 for trained models (``evaluate_pix3d``).
    """
    parser = ArgumentParser(description="Evaluate trained models on Pix3D (the paper's Table 4).")
    parser.add_argument("--root", required=True, help="Pix3D folder (holds pix3d.json)")
    parser.add_argument(
        "--model",
        action="append",
        required=True,
        metavar="NAME=CHECKPOINT",
        help="a model to evaluate, e.g. Baseline=runs/baseline/best.pt (repeatable)",
    )
    parser.add_argument("--cache", required=True, help="folder for the ground-truth clouds")
    parser.add_argument("--out", required=True, help="folder for pix3d_table.json and .md")
    parser.add_argument(
        "--size",
        type=positive_int,
        default=None,
        help="input image size (default: the models' own, e.g. 128 paper, 64 course)",
    )
    parser.add_argument("--categories", default=",".join(PAPER_CATEGORIES))
    parser.add_argument("--emd", default="exact", choices=("exact", "auction"))
    parser.add_argument(
        "--points", type=positive_int, default=EVAL_POINTS, help="points per cloud in the metrics (paper: 1024)"
    )
    parser.add_argument("--workers", type=positive_int, default=2)
    parser.add_argument("--device", default="cpu")
    args = parser.parse_args(argv)
    try:
        check_input_folder(args.root, "--root")
        check_output_folder(args.cache, "--cache")
        check_output_folder(args.out, "--out")
        fns = {}
        for item in args.model:
            name, sep, path = item.partition("=")
            if not sep or not name or not path:
                parser.error(f"--model: expected NAME=CHECKPOINT, got {item!r}")
            fns[name] = predict_fn_from_checkpoint(path, device=args.device)
        sizes = {fn.image_size for fn in fns.values()}
        if args.size is None and len(sizes) != 1:
            parser.error(f"--size: the models take different image sizes {sorted(sizes)}; evaluate them separately")
        size = args.size if args.size is not None else sizes.pop()
        categories = tuple(args.categories.split(","))
        records = load_records(args.root, categories=categories, strict=False)
        table = evaluate_pix3d(
            records,
            args.root,
            fns,
            size=size,
            cache_dir=args.cache,
            n_points=args.points,
            emd_method=args.emd,
            workers=args.workers,
            categories=categories,
        )
        json_path, md_path = save_table(table, args.out)
    except (ValueError, OSError) as error:  # one line; 1 for data problems, 2 for usage errors
        return report(error)
    print(format_table_markdown(table), end="")
    print(f"wrote {json_path} and {md_path}")
    return EXIT_OK


if __name__ == "__main__":
    raise SystemExit(main())
