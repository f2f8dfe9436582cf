"""A synthetic stand-in for ShapeNet, written in the real data's layout.

The real training data (3D-R2N2 renderings of ShapeNet, 12 GB, plus the
3D-LMNet point clouds) cannot be downloaded everywhere, so the course makes its
own: procedural shapes (``lmnet_lib.synthetic.shapes``), rendered the way 3D-R2N2
rendered ShapeNet (``lmnet_lib.synthetic.render``), with ground-truth clouds made by the
paper's recipe (``lmnet_lib.geometry.ground_truth_clouds``: 16,384 uniform
surface points -> farthest point sampling to 2048 and 1024). Every file is in
the format of the real one, so ``lmnet_lib.data.ShapeNetDataset`` reads both::

    OUT/ShapeNetRendering/<synset>/<model_id>/rendering/00.png ..  (137x137 RGBA)
                                                        renderings.txt
                                                        rendering_metadata.txt
    OUT/ShapeNet_pointclouds/<synset>/<model_id>/pointcloud_{2048,1024}.npy
    OUT/ShapeNetCore/<synset>/<model_id>/model.obj, model.mtl, attributes.json
    OUT/splits/train_models.json, val_models.json
    OUT/manifest.json           settings, versions, sha256 of every file
    OUT/.markers/<synset>/<model_id>.json   "this model is complete" (internal)

Model ids. ShapeNet ids are 32 hex digits; ours are
``sha1("lmnet-synthetic:<seed>:<synset>:<index>").hexdigest()[:32]``, and the
shape's own seed is the first 8 hex digits of the sha256 of the same string.
So model ``index`` of a category is the same shape (same id, same images, same
points) whatever the preset or the number of models asked for.

Views. ``render.sample_view_metadata``: azimuth stratified over the circle (one
view per 15 degree sector for 24 views), elevation U[25, 30), distance ratio
U[0.65, 0.95), fov 25, as 3D-R2N2. The rows are rounded to the 6 decimals of
the text file before rendering, so the file says exactly what was rendered.

Splits. Per category a seeded permutation puts 20% of the models (at least
one when there are two or more) into val, the rest into train (3D-R2N2: 80/20).

Resuming. Every file is written atomically (``lmnet_lib.utils.fileio``), and a
model's marker, holding the sha256 of each of its files, is written last. A
re-run skips every model whose marker exists and whose files still have the
recorded hashes, and makes again any other one; so an interrupted run is
resumed, and a complete folder is left untouched. A folder made with other
settings is refused (use another folder, or ``force=True`` to replace it).
Settings are compared, not code: after changing the shapes or the renderer,
regenerate with ``force=True`` (``--force``), and bump ``FORMAT_VERSION`` (it is
one of the settings, so a folder of the old version is refused, not reused).
"""

from __future__ import annotations

import concurrent.futures
import hashlib
import json
import multiprocessing
import platform
import shutil
from importlib import metadata as importlib_metadata
from pathlib import Path

import numpy as np
from tqdm.auto import tqdm

import lmnet_lib
from lmnet_lib.data import POINT_CLOUD_SIZES
from lmnet_lib.geometry import N_DENSE, ground_truth_clouds
from lmnet_lib.synthetic.render import Renderer, sample_view_metadata
from lmnet_lib.synthetic.shapes import CATEGORIES, attribute_names, build_mesh, face_parts, make_shape
from lmnet_lib.utils import fileio
from lmnet_lib.utils.fileio import obj_text, save_npy_atomic, sha256_file, write_bytes_atomic, write_text_atomic
from lmnet_lib.utils.validation import check_positive_int, check_seed

GENERATOR = "lmnet_lib.synthetic.shapenet"
# 1: the first release. 2: the part colours (shapes.PALETTE) without the three near
# black; the shapes, their point clouds and the splits are those of version 1.
FORMAT_VERSION = 2
RENDERING_SIZE = 137  # as the 3D-R2N2 renderings
# POINT_CLOUD_SIZES (lmnet_lib.data) and N_DENSE (lmnet_lib.geometry) are imported above.
VAL_FRACTION = 0.2

# Models per category of each preset (all categories of lmnet_lib.synthetic.shapes).
PRESETS = {
    "tiny": {"models_per_category": 10},  # 70 models: under a minute on 2 cores, for trying things out
    "small": {"models_per_category": 100},  # 700 models: a few minutes, enough to train the course models
    # 1400 models from the richer shape space (synthetic.shapes.VARIETIES): the data-variety study
    "varied": {"models_per_category": 200, "variety": "varied"},
}

# What a synthetic dataset folder consists of (what force=True deletes).
DATASET_ENTRIES = ("ShapeNetRendering", "ShapeNet_pointclouds", "ShapeNetCore", "splits", ".markers", "manifest.json")


# --------------------------------------------------------------------------- #
# Ids, seeds, settings
# --------------------------------------------------------------------------- #


def _key(seed: int, synset: str, index: int) -> bytes:
    return f"lmnet-synthetic:{seed}:{synset}:{index}".encode()


def model_id(seed: int, synset: str, index: int) -> str:
    """The ShapeNet-like id (32 hex digits) of model ``index`` of a category."""
    return hashlib.sha1(_key(seed, synset, index)).hexdigest()[:32]


def model_seed(seed: int, synset: str, index: int) -> int:
    """The seed of the shape, its views and its point cloud (a 32-bit integer)."""
    return int(hashlib.sha256(_key(seed, synset, index)).hexdigest()[:8], 16)


def resolve_settings(
    preset="tiny", categories=None, models_per_category=None, views=24, seed=0, val_fraction=VAL_FRACTION
) -> dict:
    """The full generation settings (what the manifest records and compares).

    preset: "tiny", "small" or "varied" (the default number of models per category; "varied" also draws
        from the richer shape space, recorded as "variety" in the settings).
    categories: None (all of ``lmnet_lib.synthetic.shapes.CATEGORIES``), or a list or
        comma-separated string of names or synsets.
    val_fraction: the share of each category's models in the val split; 1.0
        puts every model there (a held-out test set). Recorded in the settings
        only when it is not the default, so folders made before it still match.
    """
    if preset not in PRESETS:
        raise ValueError(f"preset: expected one of {sorted(PRESETS)}, got {preset!r}")
    if models_per_category is None:
        models_per_category = PRESETS[preset]["models_per_category"]
    models_per_category = check_positive_int(models_per_category, "models_per_category")
    views = check_positive_int(views, "views")
    seed = check_seed(seed)
    if isinstance(val_fraction, bool) or not isinstance(val_fraction, (int, float)) or not 0 < val_fraction <= 1:
        raise ValueError(f"val_fraction: expected a number in (0, 1], got {val_fraction!r}")
    if categories is None:
        chosen = dict(CATEGORIES)
    else:
        if isinstance(categories, str):
            categories = [c.strip() for c in categories.split(",") if c.strip()]
        by_synset = {synset: name for name, synset in CATEGORIES.items()}
        chosen = {}
        for category in categories:
            name = category if category in CATEGORIES else by_synset.get(category)
            if name is None:
                raise ValueError(
                    f"categories: unknown category {category!r}; expected names or synsets of {dict(CATEGORIES)}"
                )
            chosen[name] = CATEGORIES[name]
        if not chosen:
            raise ValueError("categories: expected at least one category, got none")
    return {
        "format_version": FORMAT_VERSION,
        "categories": dict(sorted(chosen.items())),
        "models_per_category": models_per_category,
        "views": views,
        "seed": int(seed),
        "rendering_size": RENDERING_SIZE,
        "point_cloud_sizes": list(POINT_CLOUD_SIZES),
        "n_dense": N_DENSE,
        **({} if val_fraction == VAL_FRACTION else {"val_fraction": float(val_fraction)}),
        # Recorded only for the varied space, so folders of the standard one made before it still match.
        **({"variety": PRESETS[preset]["variety"]} if "variety" in PRESETS[preset] else {}),
    }


def plan_models(settings: dict) -> list:
    """One job per model, sorted by (synset, index): dict(category, synset, index, model_id, seed, views)."""
    jobs = []
    for name, synset in sorted(settings["categories"].items(), key=lambda item: item[1]):
        for index in range(settings["models_per_category"]):
            jobs.append(
                {
                    "category": name,
                    "synset": synset,
                    "index": index,
                    "model_id": model_id(settings["seed"], synset, index),
                    "seed": model_seed(settings["seed"], synset, index),
                    "views": settings["views"],
                    "format_version": settings["format_version"],
                    **({"variety": settings["variety"]} if "variety" in settings else {}),
                }
            )
    return jobs


def dataset_splits(settings: dict) -> dict:
    """The splits a dataset of these (``resolve_settings``) settings has, without generating it."""
    return make_splits(plan_models(settings), settings["seed"], settings.get("val_fraction", VAL_FRACTION))


def make_splits(jobs: list, seed: int, val_fraction: float = VAL_FRACTION) -> dict:
    """{"train": {synset: ["synset/id", ...]}, "val": {...}}: a seeded 80/20 split per category."""
    splits = {"train": {}, "val": {}}
    for synset in sorted({job["synset"] for job in jobs}):
        ids = [job["model_id"] for job in jobs if job["synset"] == synset]
        if val_fraction >= 1:
            n_val = len(ids)  # a held-out set: every model is for evaluation
        else:
            n_val = max(1, round(val_fraction * len(ids))) if len(ids) >= 2 else 0
        order = np.random.default_rng([seed, int(synset)]).permutation(len(ids))
        val = {ids[i] for i in order[:n_val]}
        for split, members in (("train", [m for m in ids if m not in val]), ("val", sorted(val))):
            if members:
                splits[split][synset] = [f"{synset}/{m}" for m in sorted(members)]
    return splits


def library_versions() -> dict:
    """Versions of what shapes the files (recorded in the manifest)."""
    versions = {"python": platform.python_version(), "lmnet_lib": lmnet_lib.__version__}
    for package in ("numpy", "trimesh", "pyvista", "vtk", "fpsample", "pillow"):
        try:
            versions[package] = importlib_metadata.version(package)
        except importlib_metadata.PackageNotFoundError:
            versions[package] = None
    return versions


# --------------------------------------------------------------------------- #
# Writing one model
# --------------------------------------------------------------------------- #


def model_paths(synset: str, model_id: str, views: int) -> dict:
    """Relative paths of one model's files: {"images": [...], "renderings", "metadata", "points": {size: ...},
    "obj", "mtl", "attributes", "marker"}."""
    rendering = f"ShapeNetRendering/{synset}/{model_id}/rendering"
    core = f"ShapeNetCore/{synset}/{model_id}"
    width = max(2, len(str(views - 1)))  # 00.png .. 23.png as 3D-R2N2
    return {
        "images": [f"{rendering}/{v:0{width}d}.png" for v in range(views)],
        "renderings": f"{rendering}/renderings.txt",
        "metadata": f"{rendering}/rendering_metadata.txt",
        "points": {
            size: f"ShapeNet_pointclouds/{synset}/{model_id}/pointcloud_{size}.npy" for size in POINT_CLOUD_SIZES
        },
        "obj": f"{core}/model.obj",
        "mtl": f"{core}/model.mtl",
        "attributes": f"{core}/attributes.json",
        "marker": f".markers/{synset}/{model_id}.json",
    }


def mesh_to_obj(mesh, mtl_name: str = "model.mtl") -> tuple:
    """(obj text, mtl text) of a trimesh with face colours: one material per colour."""
    colours = np.asarray(mesh.visual.face_colors, dtype=np.uint8)[:, :3]
    unique, which = np.unique(colours, axis=0, return_inverse=True)
    which = np.asarray(which).reshape(-1)
    names = [f"colour_{r:02x}{g:02x}{b:02x}" for r, g, b in unique]
    header = [f"# synthetic ShapeNet-style shape written by {GENERATOR}", f"mtllib {mtl_name}"]
    materials = [(name, np.flatnonzero(which == material)) for material, name in enumerate(names)]
    obj = obj_text(np.asarray(mesh.vertices), np.asarray(mesh.faces), header=header, materials=materials)
    mtl = []
    for name, (r, g, b) in zip(names, unique / 255.0):
        mtl += [f"newmtl {name}", f"Kd {r:.6f} {g:.6f} {b:.6f}", f"Ka {r:.6f} {g:.6f} {b:.6f}", "Ks 0 0 0", "d 1", ""]
    return obj, "\n".join(mtl)


def _jsonable(value):
    """Attributes (numpy scalars/arrays, tuples) -> plain JSON values."""
    if isinstance(value, dict):
        return {str(k): _jsonable(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_jsonable(v) for v in value]
    if isinstance(value, np.ndarray):
        return value.tolist()
    if isinstance(value, np.generic):
        return value.item()
    return value


def png_bytes(rgba: np.ndarray) -> bytes:
    """(H, W, 4) uint8 -> PNG file bytes (deterministic), by ``lmnet_lib.utils.fileio.png_bytes``.

    zlib level 1: the same pixels as the default level 6 in a few more
    bytes, encoded and decoded faster, which a 16,800-image set feels
    (``benchmarks/bench_reproduce.py`` measures it).
    """
    rgba = np.asarray(rgba)
    if rgba.ndim != 3 or rgba.shape[2] != 4:
        raise ValueError(f"rgba: expected (H, W, 4) uint8, got {rgba.dtype} {rgba.shape}")
    return fileio.png_bytes(rgba, compress_level=1)


def view_metadata(job: dict) -> np.ndarray:
    """The model's (views, 5) camera rows, rounded to what the text file holds."""
    return np.round(sample_view_metadata(job["views"], seed=job["seed"]), 6)


def metadata_text(rows: np.ndarray) -> str:
    """rendering_metadata.txt: one '%f %f %f %f %f' line per view."""
    return "".join(" ".join(f"{value:f}" for value in row) + "\n" for row in rows)


def write_model(out: Path, job: dict, renderer) -> dict:
    """Make one model's files (marker last); return {relative path: sha256}."""
    paths = model_paths(job["synset"], job["model_id"], job["views"])
    marker = out / paths["marker"]
    marker.unlink(missing_ok=True)  # the model is incomplete until the marker is back
    shape = make_shape(job["category"], job["seed"], job.get("variety", "standard"))
    rows = view_metadata(job)
    # Not fsynced one by one (durable=False): the marker, written last, holds
    # their hashes and a re-run checks every file against it.
    views = [(azimuth, elevation, ratio, fov) for azimuth, elevation, _, ratio, fov in rows]
    for image, rgba in zip(paths["images"], renderer.render_views(shape.mesh, views)):
        write_bytes_atomic(out / image, png_bytes(rgba), durable=False)
    write_text_atomic(out / paths["renderings"], "".join(Path(p).name + "\n" for p in paths["images"]), durable=False)
    write_text_atomic(out / paths["metadata"], metadata_text(rows), durable=False)
    clouds = ground_truth_clouds(shape.mesh, seed=job["seed"], n_dense=N_DENSE, sizes=POINT_CLOUD_SIZES)
    for size, path in paths["points"].items():
        save_npy_atomic(out / path, clouds[size].astype(np.float32), durable=False)
    obj, mtl = mesh_to_obj(shape.mesh)
    write_text_atomic(out / paths["obj"], obj, durable=False)
    write_text_atomic(out / paths["mtl"], mtl, durable=False)
    attributes = {
        "category": job["category"],
        "synset": job["synset"],
        "seed": job["seed"],
        "attributes": _jsonable(shape.attributes),
    }
    write_text_atomic(out / paths["attributes"], json.dumps(attributes, indent=1, sort_keys=True) + "\n", durable=False)
    hashes = {path: sha256_file(out / path) for path in _files_of(paths)}
    write_text_atomic(marker, json.dumps({"model": job, "files": hashes}, indent=1, sort_keys=True) + "\n")
    return hashes


def _files_of(paths: dict) -> list:
    return [
        *paths["images"],
        paths["renderings"],
        paths["metadata"],
        *paths["points"].values(),
        paths["obj"],
        paths["mtl"],
        paths["attributes"],
    ]


def completed_hashes(out: Path, job: dict) -> dict | None:
    """The model's {path: sha256} when its marker exists, matches ``job`` and every file; else None."""
    paths = model_paths(job["synset"], job["model_id"], job["views"])
    try:
        marker = json.loads((out / paths["marker"]).read_text(encoding="utf-8"))
    except (OSError, ValueError):
        return None
    if not isinstance(marker, dict) or marker.get("model") != job:
        return None
    hashes = marker.get("files")
    if not isinstance(hashes, dict) or sorted(hashes) != sorted(_files_of(paths)):
        return None
    for path, digest in hashes.items():
        if not (out / path).is_file() or sha256_file(out / path) != digest:
            return None
    return hashes


def _write_models(out: Path, jobs: list) -> list:
    """Worker task: one Renderer for a chunk of models. Returns [(model_id, hashes)]."""
    with Renderer(size=RENDERING_SIZE) as renderer:
        return [(job["model_id"], write_model(out, job, renderer)) for job in jobs]


# --------------------------------------------------------------------------- #
# The whole dataset
# --------------------------------------------------------------------------- #


def _check_existing(out: Path, settings: dict, force: bool) -> dict | None:
    """Return the existing manifest (same settings), None for a fresh folder; refuse anything else."""
    manifest_path = out / "manifest.json"
    if not manifest_path.exists():
        present = [name for name in DATASET_ENTRIES if (out / name).exists()]
        if present:
            raise ValueError(
                f"out: {out} already holds {', '.join(present)} but no {manifest_path.name}: it was not made by "
                f"{GENERATOR}; refusing to write into it (choose an empty folder)"
            )
        return None
    try:
        manifest = json.loads(manifest_path.read_text(encoding="utf-8"))
        if manifest.get("generator") != GENERATOR:
            raise ValueError(f"generator is {manifest.get('generator')!r}")
        old = manifest["settings"]
    except (OSError, ValueError, KeyError, AttributeError) as error:
        raise ValueError(
            f"{manifest_path}: not a manifest of {GENERATOR} ({error}); refusing to write into {out}"
        ) from None
    differing = [key for key in sorted(set(old) | set(settings)) if old.get(key) != settings.get(key)]
    if not differing and not force:
        return manifest
    if differing and not force:
        key = differing[0]
        raise ValueError(
            f"{manifest_path}: this folder holds a synthetic dataset made with {key}={old.get(key)!r}, "
            f"but {key}={settings.get(key)!r} was asked for"
            + (f" (also differing: {', '.join(differing[1:])})" if differing[1:] else "")
            + "; use another output folder, or force=True (--force) to delete it and generate anew"
        )
    for name in DATASET_ENTRIES:  # only what this generator writes
        path = out / name
        if path.is_dir():
            shutil.rmtree(path)
        elif path.exists():
            path.unlink()
    return None


def _remove_stray_parts(out: Path) -> None:
    """Delete temporary files that a killed run left (fileio names them .<name>.<random>.part)."""
    for name in DATASET_ENTRIES:
        folder = out / name
        if folder.is_dir():
            for part in folder.rglob(".*.part"):
                part.unlink()
    for part in out.glob(".*.part"):
        part.unlink()


def _write_if_changed(path: Path, text: str) -> None:
    """Write atomically unless the file already holds exactly ``text`` (a re-run rewrites nothing)."""
    if path.is_file() and path.read_bytes() == text.encode("utf-8"):
        return
    write_text_atomic(path, text)


def _dump(value) -> str:
    return json.dumps(value, indent=1, sort_keys=True) + "\n"


def make_dataset(
    out,
    preset: str = "tiny",
    categories=None,
    models_per_category=None,
    views: int = 24,
    seed: int = 0,
    workers: int = 2,
    progress: bool = True,
    force: bool = False,
    val_fraction: float = VAL_FRACTION,
) -> Path:
    """Generate (or complete) a synthetic ShapeNet folder at ``out``; return its path.

    preset: "tiny" (10 models per category), "small" (100) or "varied" (200, the richer shape space);
        ``models_per_category`` overrides the count.
    categories: None for all of ``lmnet_lib.synthetic.shapes.CATEGORIES``, or names/synsets.
    views: renderings per model (24 as 3D-R2N2).
    seed: the global seed; every model's seed is derived from it (see ``model_seed``).
    val_fraction: the share of each category's models in the val split (1.0: all).
    workers: processes rendering in parallel, each with its own Renderer (1: in this process).
    progress: a tqdm bar on stderr; False prints nothing at all.
    force: delete the dataset already in ``out`` (only what this generator
        writes) and generate it anew, instead of refusing other settings or
        keeping complete models (e.g. after the generator's code changed).
    """
    out = Path(out)
    workers = check_positive_int(workers, "workers")
    settings = resolve_settings(preset, categories, models_per_category, views, seed, val_fraction)
    out.mkdir(parents=True, exist_ok=True)
    manifest = _check_existing(out, settings, force)
    _remove_stray_parts(out)
    if manifest is None:  # record the settings first, so a resumed run is checked against them
        manifest = {
            "generator": GENERATOR,
            "preset": preset,
            "settings": settings,
            "versions": library_versions(),
            "model_ids": "sha1('lmnet-synthetic:<seed>:<synset>:<index>').hexdigest()[:32]",
            "complete": False,
            "counts": {},
            "files": {},
        }
        write_text_atomic(out / "manifest.json", _dump(manifest))

    jobs = plan_models(settings)
    hashes, todo = {}, []
    for job in jobs:
        done = completed_hashes(out, job)
        if done is None:
            todo.append(job)
        else:
            hashes.update(done)

    with tqdm(
        total=len(jobs), initial=len(jobs) - len(todo), unit="model", desc="synthetic ShapeNet", disable=not progress
    ) as bar:
        if not todo:
            pass  # everything is complete
        elif workers == 1 or len(todo) == 1:
            with Renderer(size=RENDERING_SIZE) as renderer:
                for job in todo:
                    hashes.update(write_model(out, job, renderer))
                    bar.update(1)
        else:
            # Small chunks keep the bar moving; each chunk opens one Renderer (~60 ms).
            size = max(1, min(8, len(todo) // (4 * workers)))
            chunks = [todo[i : i + size] for i in range(0, len(todo), size)]
            context = multiprocessing.get_context("spawn")  # a fresh process: no inherited OpenGL state
            with concurrent.futures.ProcessPoolExecutor(max_workers=workers, mp_context=context) as pool:
                futures = {pool.submit(_write_models, out, chunk): len(chunk) for chunk in chunks}
                try:
                    for future in concurrent.futures.as_completed(futures):
                        for _, model_hashes in future.result():
                            hashes.update(model_hashes)
                        bar.update(futures[future])
                except BaseException:
                    pool.shutdown(wait=True, cancel_futures=True)
                    raise

    splits = dataset_splits(settings)
    for split, content in splits.items():
        _write_if_changed(out / "splits" / f"{split}_models.json", _dump(content))
        hashes[f"splits/{split}_models.json"] = sha256_file(out / "splits" / f"{split}_models.json")
    manifest.update(
        {
            "preset": manifest.get("preset", preset),
            "complete": True,
            "counts": {
                "categories": len(settings["categories"]),
                "models": len(jobs),
                "views_per_model": settings["views"],
                **{f"{split}_models": sum(len(m) for m in content.values()) for split, content in splits.items()},
                "files": len(hashes),
            },
            "files": dict(sorted(hashes.items())),
        }
    )
    _write_if_changed(out / "manifest.json", _dump(manifest))
    return out


def verify_manifest(root) -> list:
    """Check every file of ``root/manifest.json`` against its sha256; return the problems (empty: all good)."""
    root = Path(root)
    manifest = json.loads((root / "manifest.json").read_text(encoding="utf-8"))
    problems = []
    for path, digest in manifest.get("files", {}).items():
        if not (root / path).is_file():
            problems.append(f"{root / path}: missing")
        elif sha256_file(root / path) != digest:
            problems.append(f"{root / path}: sha256 differs from the manifest")
    return problems


def hidden_attribute(attributes: dict):
    """(attribute, values) a chair hides from behind, or None.

    A floor-length back hides the base (tests/test_shapes.py shows the
    back-view pixels are the same for every base); a seat-to-top ("solid")
    back hides open armrests, so "none" and "open" look alike from behind.
    """
    styles = attribute_names("chair")["styles"]
    if attributes["back"] == "to_floor":
        return "base", list(styles["base"])
    if attributes["back"] == "solid" and attributes["arms"] in ("none", "open"):
        return "arms", ["none", "open"]
    return None


def read_attributes(data_root, synset: str, model_id: str):
    """The attributes.json the synthetic writer stores with each model (None on real data)."""
    path = Path(data_root) / "ShapeNetCore" / synset / model_id / "attributes.json"
    if not path.is_file():
        return None
    return json.loads(path.read_text(encoding="utf-8"))


def ground_truth_parts(record: dict, n_points: int) -> np.ndarray:
    """(n_points,) the part each point of a synthetic model's ground-truth cloud was sampled on.

    record: its attributes.json ({"category", "seed", "attributes"}). The
    cloud is sampled again exactly as the writer did (same mesh, same seed)
    and each point takes the part of its face ("leg", "seat", ...); on real
    data there is no such record, so part recall is a synthetic-only metric.
    """
    attributes = {
        key: tuple(value) if isinstance(value, list) else value for key, value in record["attributes"].items()
    }
    mesh, parts = face_parts(record["category"], attributes)
    _, faces = ground_truth_clouds(
        mesh, seed=record["seed"], n_dense=N_DENSE, sizes=POINT_CLOUD_SIZES, return_faces=True
    )
    if n_points not in faces:
        raise ValueError(f"n_points: expected one of the cloud sizes {POINT_CLOUD_SIZES}, got {n_points!r}")
    return parts[faces[n_points]]


def alternative_clouds(record: dict, attribute: str, values: list, n_points: int) -> np.ndarray:
    """(A, n_points, 3) float32 ground truths of the same chair with each value of ``attribute``.

    record: an attributes.json ({"category", "seed", "attributes"}); each
    alternative is sampled like the dataset's clouds (same seed).
    """
    attributes = {
        key: tuple(value) if isinstance(value, list) else value for key, value in record["attributes"].items()
    }
    clouds = []
    for value in values:
        mesh = build_mesh(record["category"], dict(attributes, **{attribute: value}))
        clouds.append(ground_truth_clouds(mesh, seed=record["seed"])[n_points].astype(np.float32))
    return np.stack(clouds)


HIDDEN_PARTS = {"base": "leg", "arms": "arm"}  # the part (``shapes.face_parts``) a hidden attribute changes


def alternative_parts(data_root, model: dict, n_points: int):
    """For each alternative of ``alternatives_of``, the part every point of its cloud was sampled on.

    Returns (A, n_points) part names in the order of the alternatives' "values" ("leg", "seat", ...; the
    alternatives differ in ``HIDDEN_PARTS[attribute]``), or None where ``alternatives_of`` is None. Used to draw
    the hidden part in its own colour.
    """
    record = read_attributes(data_root, model["synset"], model["model_id"])
    found = None if record is None or record.get("category") != "chair" else hidden_attribute(record["attributes"])
    if found is None:
        return None
    attribute, values = found
    return np.stack(
        [
            ground_truth_parts(dict(record, attributes=dict(record["attributes"], **{attribute: value})), n_points)
            for value in values
        ]
    )


def alternatives_of(data_root, model: dict, n_points: int):
    """The hidden-attribute alternatives of one model of a dataset, or None.

    Args:
        data_root: the dataset folder (its attributes.json files).
        model: a model record of ``data.ShapeNetDataset.models`` ("synset", "model_id").
        n_points: the size of each alternative cloud.

    Returns:
        {"attribute", "values", "true" (index of the model's own value), "clouds": (A, n_points, 3) float32};
        None for a model that is not a chair with a hidden attribute (``hidden_attribute``), or without
        attributes.json (real data). ``evaluation.evaluate_diversity`` takes it as its ``alternatives``
        (with ``data_root`` bound).
    """
    record = read_attributes(data_root, model["synset"], model["model_id"])
    if record is None or record.get("category") != "chair":
        return None
    hidden = hidden_attribute(record["attributes"])
    if hidden is None:
        return None
    attribute, values = hidden
    return {
        "attribute": attribute,
        "values": values,
        "true": values.index(record["attributes"][attribute]),
        "clouds": alternative_clouds(record, attribute, values, n_points),
    }
