"""Tests of lmnet_lib.synthetic.shapenet and data_scripts/make_synthetic_shapenet.py."""

from __future__ import annotations

import hashlib
import importlib.util
import json
from pathlib import Path

import numpy as np
import pytest
import trimesh
from PIL import Image

from lmnet_lib.data import check_layout, load_rendering_metadata, load_split
from lmnet_lib.geometry import sample_surface
from lmnet_lib.synthetic.render import sample_view_metadata
from lmnet_lib.synthetic.shapenet import make_dataset, model_id, model_seed, verify_manifest
from lmnet_lib.synthetic.shapes import CATEGORIES, make_shape
from lmnet_lib.utils.fileio import sha256_file

REPO = Path(__file__).resolve().parents[1]
CHAIR = CATEGORIES["chair"]


def load_script():
    spec = importlib.util.spec_from_file_location(
        "make_synthetic_shapenet", REPO / "data_scripts" / "make_synthetic_shapenet.py"
    )
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def small(out, **kwargs):
    """One chair category, 2 models, 2 views: the smallest useful dataset."""
    settings = dict(categories="chair", models_per_category=2, views=2, workers=1, progress=False)
    settings.update(kwargs)
    return make_dataset(out, **settings)


def snapshot(root: Path) -> dict:
    """{relative path: (mtime_ns, sha256)} of every file under root."""
    return {
        str(p.relative_to(root)): (p.stat().st_mtime_ns, sha256_file(p)) for p in sorted(root.rglob("*")) if p.is_file()
    }


# --------------------------------------------------------------------------- #
# What is written
# --------------------------------------------------------------------------- #


def test_layout_manifest_and_splits(tiny_dataset):
    report = check_layout(tiny_dataset, n_views=24)
    assert report["problems"] == []
    assert report["counts"] == {
        "rendered_models": 6,
        "rendered_synsets": 3,
        "train_models": 3,
        "val_models": 3,
        "point_cloud_models": 6,
    }
    assert verify_manifest(tiny_dataset) == []
    manifest = json.loads((tiny_dataset / "manifest.json").read_text())
    assert manifest["complete"] is True and manifest["generator"] == "lmnet_lib.synthetic.shapenet"
    assert manifest["settings"]["categories"] == {name: CATEGORIES[name] for name in ("chair", "sofa", "table")}
    assert manifest["settings"]["views"] == 24 and manifest["settings"]["seed"] == 0
    assert set(manifest["versions"]) >= {"lmnet_lib", "numpy", "trimesh", "pyvista", "vtk"}
    on_disk = {str(p.relative_to(tiny_dataset)) for p in tiny_dataset.rglob("*") if p.is_file()}
    listed = set(manifest["files"])
    assert on_disk - listed == {"manifest.json"} | {p for p in on_disk if p.startswith(".markers/")}
    # splits: {synset: ["synset/model_id"]}, 1 train and 1 val model per category, disjoint
    split = json.loads((tiny_dataset / "splits" / "train_models.json").read_text())
    assert all(entry.startswith(f"{synset}/") for synset, entries in split.items() for entry in entries)
    train, val = load_split(tiny_dataset, "train"), load_split(tiny_dataset, "val")
    assert sorted(train) == sorted(val) == sorted(CATEGORIES[n] for n in ("chair", "sofa", "table"))
    ids = {model_id(0, CHAIR, 0), model_id(0, CHAIR, 1)}
    assert set(train[CHAIR] + val[CHAIR]) == ids and not set(train[CHAIR]) & set(val[CHAIR])


def test_images_metadata_and_point_clouds(tiny_dataset):
    mid = model_id(0, CHAIR, 0)
    folder = tiny_dataset / "ShapeNetRendering" / CHAIR / mid / "rendering"
    names = (folder / "renderings.txt").read_text().split()
    assert names == [f"{v:02d}.png" for v in range(24)]
    with Image.open(folder / "07.png") as image:
        assert image.mode == "RGBA" and image.size == (137, 137)
        rgba = np.asarray(image)
    assert (rgba[0, 0] == 0).all() and rgba[:, :, 3].max() == 255  # transparent background, opaque object
    rows = load_rendering_metadata(folder / "rendering_metadata.txt", n_views=24)
    sector = np.floor(rows[:, 0] / 15.0)
    assert sector.tolist() == list(range(24))  # azimuths cover the circle, one per 15 degrees
    assert ((25 <= rows[:, 1]) & (rows[:, 1] < 30)).all() and (rows[:, 2] == 0).all()
    assert ((0.65 <= rows[:, 3]) & (rows[:, 3] < 0.95)).all()
    # the file holds render.sample_view_metadata for the model's seed, to the 6 decimals of "%f"
    np.testing.assert_array_equal(rows, np.round(sample_view_metadata(24, seed=model_seed(0, CHAIR, 0)), 6))
    first = (folder / "rendering_metadata.txt").read_text().splitlines()[0].split()
    assert len(first) == 5 and all(len(f.split(".")[1]) == 6 for f in first)  # "%f" format
    clouds = tiny_dataset / "ShapeNet_pointclouds" / CHAIR / mid
    dense, sparse = np.load(clouds / "pointcloud_2048.npy"), np.load(clouds / "pointcloud_1024.npy")
    assert dense.shape == (2048, 3) and sparse.shape == (1024, 3) and dense.dtype == sparse.dtype == np.float32
    assert len(np.unique(dense, axis=0)) == 2048
    # the paper's recipe: a subset of 16384 uniform surface points of the shape, 1024 a prefix of 2048 (FPS)
    shape = make_shape("chair", model_seed(0, CHAIR, 0))
    uniform = {tuple(p) for p in sample_surface(shape.mesh, 16384, seed=model_seed(0, CHAIR, 0)).astype(np.float32)}
    assert all(tuple(p) in uniform for p in dense)
    np.testing.assert_array_equal(sparse, dense[:1024])


def test_obj_and_mtl_open_with_their_colours(tiny_dataset):
    mid = model_id(0, CHAIR, 1)
    core = tiny_dataset / "ShapeNetCore" / CHAIR / mid
    loaded = trimesh.load(core / "model.obj", force="mesh")
    shape = make_shape("chair", model_seed(0, CHAIR, 1))
    assert len(loaded.faces) == len(shape.mesh.faces)
    np.testing.assert_allclose(loaded.bounds, shape.mesh.bounds, atol=1e-5)
    colours = {tuple(c) for c in np.asarray(shape.mesh.visual.face_colors)[:, :3]}
    mtl = (core / "model.mtl").read_text()
    assert mtl.count("newmtl") == len(colours)
    for r, g, b in colours:
        assert f"Kd {r / 255:.6f} {g / 255:.6f} {b / 255:.6f}" in mtl
    attributes = json.loads((core / "attributes.json").read_text())
    assert attributes["category"] == "chair" and attributes["seed"] == model_seed(0, CHAIR, 1)


def test_model_ids_and_seeds_are_derived_from_seed_category_index():
    key = f"lmnet-synthetic:0:{CHAIR}:3".encode()
    assert model_id(0, CHAIR, 3) == hashlib.sha1(key).hexdigest()[:32]
    assert model_seed(0, CHAIR, 3) == int(hashlib.sha256(key).hexdigest()[:8], 16)
    assert len({model_id(s, CHAIR, i) for s in range(3) for i in range(5)}) == 15


def test_a_model_is_the_same_whatever_the_dataset_size(tiny_dataset, tmp_path):
    out = make_dataset(
        tmp_path / "one", categories=["chair"], models_per_category=1, views=24, workers=1, progress=False
    )
    mid = model_id(0, CHAIR, 0)
    for relative in (
        f"ShapeNetRendering/{CHAIR}/{mid}/rendering/00.png",
        f"ShapeNetRendering/{CHAIR}/{mid}/rendering/rendering_metadata.txt",
        f"ShapeNet_pointclouds/{CHAIR}/{mid}/pointcloud_2048.npy",
        f"ShapeNetCore/{CHAIR}/{mid}/model.obj",
    ):
        assert sha256_file(out / relative) == sha256_file(tiny_dataset / relative), relative


@pytest.mark.slow
def test_two_worker_processes_write_the_same_files(tmp_path, capfd):
    one = small(tmp_path / "one", models_per_category=3)
    two = small(tmp_path / "two", models_per_category=3, workers=2)
    assert {k: v[1] for k, v in snapshot(one).items()} == {k: v[1] for k, v in snapshot(two).items()}
    captured = capfd.readouterr()  # the worker processes print nothing either
    assert captured.out == "" and captured.err == ""


# --------------------------------------------------------------------------- #
# Re-running, resuming, refusing
# --------------------------------------------------------------------------- #


def test_rerun_rewrites_nothing_and_prints_nothing(tmp_path, capfd):
    out = small(tmp_path / "ds")
    before = snapshot(out)
    assert small(tmp_path / "ds") == out
    assert snapshot(out) == before
    captured = capfd.readouterr()
    assert captured.out == "" and captured.err == ""


def test_resume_repairs_an_interrupted_model(tmp_path):
    out = small(tmp_path / "ds")
    before = snapshot(out)
    broken, intact = model_id(0, CHAIR, 0), model_id(0, CHAIR, 1)
    # an interrupted model: no marker yet, one image missing, a temporary file left behind
    (out / ".markers" / CHAIR / f"{broken}.json").unlink()
    image = out / "ShapeNetRendering" / CHAIR / broken / "rendering" / "01.png"
    image.unlink()
    stray = image.with_name(".01.png.x1y2z3.part")
    stray.write_bytes(b"half a png")
    # a complete-looking model whose file was damaged afterwards: its hash no longer matches
    damaged = out / "ShapeNet_pointclouds" / CHAIR / intact / "pointcloud_1024.npy"
    damaged.write_bytes(b"damaged")
    small(tmp_path / "ds")
    after = snapshot(out)
    assert not stray.exists()
    assert {k: v[1] for k, v in after.items()} == {k: v[1] for k, v in before.items()}  # same content as before
    assert after["manifest.json"][0] == before["manifest.json"][0]  # unchanged settings and hashes: not rewritten
    assert verify_manifest(out) == []


def test_different_settings_are_refused_unless_forced(tmp_path):
    out = small(tmp_path / "ds")
    before = snapshot(out)
    with pytest.raises(ValueError, match=r"manifest.json: .* made with views=2, but views=3 was asked for"):
        small(tmp_path / "ds", views=3)
    with pytest.raises(ValueError, match=r"models_per_category=2, but models_per_category=5"):
        small(tmp_path / "ds", models_per_category=5)
    assert snapshot(out) == before
    small(tmp_path / "ds", views=3, force=True)
    manifest = json.loads((out / "manifest.json").read_text())
    assert manifest["settings"]["views"] == 3 and verify_manifest(out) == []
    assert check_layout(out, n_views=3)["problems"] == []


def test_a_held_out_set_puts_every_model_in_val(tmp_path):
    out = small(tmp_path / "held", models_per_category=3, val_fraction=1.0)
    splits = load_split(out, "val"), json.loads((out / "splits" / "train_models.json").read_text())
    assert sum(len(ids) for ids in splits[0].values()) == 3 and splits[1] == {}
    assert json.loads((out / "manifest.json").read_text())["settings"]["val_fraction"] == 1.0
    # The default fraction is not recorded: folders made before the setting existed still match.
    default = small(tmp_path / "default")
    assert "val_fraction" not in json.loads((default / "manifest.json").read_text())["settings"]
    with pytest.raises(ValueError, match=r"made with val_fraction=None, but val_fraction=1.0 was asked for"):
        small(tmp_path / "default", val_fraction=1.0)
    for bad in (0, 1.5, True, "all"):
        with pytest.raises(ValueError, match="val_fraction: expected a number in"):
            small(tmp_path / "bad", val_fraction=bad)


def test_the_varied_preset_draws_from_the_varied_space_and_says_so(tmp_path):
    out = small(tmp_path / "varied", preset="varied")
    manifest = json.loads((out / "manifest.json").read_text())
    assert manifest["preset"] == "varied" and manifest["settings"]["variety"] == "varied"
    for synset, ids in load_split(out, "train").items():
        for entry in ids:
            record = json.loads((out / "ShapeNetCore" / synset / entry / "attributes.json").read_text())
            expected = make_shape("chair", record["seed"], "varied").attributes
            assert record["attributes"]["twist"] == pytest.approx(expected["twist"]), "the varied space's warps"
    # The standard presets record no variety: folders made before the varied preset still match.
    assert "variety" not in json.loads((small(tmp_path / "standard") / "manifest.json").read_text())["settings"]
    with pytest.raises(ValueError, match=r"made with variety='varied', but variety=None was asked for"):
        small(tmp_path / "varied")  # the same folder asked for with the standard space is refused


def test_a_foreign_folder_is_refused(tmp_path):
    (tmp_path / "real" / "ShapeNetRendering").mkdir(parents=True)
    with pytest.raises(ValueError, match="ShapeNetRendering but no manifest.json"):
        small(tmp_path / "real", force=True)


def test_bad_arguments_are_refused(tmp_path):
    with pytest.raises(ValueError, match="preset"):
        make_dataset(tmp_path / "x", preset="huge", progress=False)
    with pytest.raises(ValueError, match="categories: unknown category 'spaceship'"):
        make_dataset(tmp_path / "x", categories="chair,spaceship", progress=False)
    with pytest.raises(ValueError, match="views"):
        make_dataset(tmp_path / "x", views=0, progress=False)
    with pytest.raises(ValueError, match="seed"):
        make_dataset(tmp_path / "x", seed=-1, progress=False)


def test_cli_wraps_the_library(tmp_path, capsys):
    script = load_script()
    out = tmp_path / "cli"
    argv = [
        "--out",
        str(out),
        "--categories",
        CHAIR,
        "--models-per-category",
        "1",
        "--views",
        "2",
        "--workers",
        "1",
        "--no-progress",
    ]
    assert script.main(argv) == 0
    assert "synthetic ShapeNet ready" in capsys.readouterr().out
    assert check_layout(out, splits=("train",), n_views=2)["problems"] == []
    assert script.main(argv[:-3] + ["--seed", "4", "--no-progress"]) == 2
    assert "seed=0, but seed=4" in capsys.readouterr().err


def test_force_with_the_same_settings_regenerates(tmp_path):
    out = small(tmp_path / "ds")
    before = snapshot(out)
    small(tmp_path / "ds", force=True)
    after = snapshot(out)
    assert {k: v[1] for k, v in after.items()} == {k: v[1] for k, v in before.items()}
    assert all(after[k][0] != before[k][0] for k in before if not k.startswith(".markers"))  # all written anew


@pytest.mark.slow
def test_a_killed_run_is_resumed(tmp_path):
    import subprocess
    import sys
    import time

    out = tmp_path / "killed"
    command = [
        sys.executable,
        str(REPO / "data_scripts" / "make_synthetic_shapenet.py"),
        "--out",
        str(out),
        "--categories",
        "chair",
        "--models-per-category",
        "4",
        "--views",
        "6",
        "--workers",
        "1",
        "--no-progress",
    ]
    process = subprocess.Popen(command, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    try:
        deadline = time.monotonic() + 60
        while not list((out / ".markers").rglob("*.json")) and time.monotonic() < deadline:
            time.sleep(0.02)
    finally:
        process.kill()  # SIGKILL in the middle of the run
        process.wait()
    markers = list((out / ".markers").rglob("*.json"))
    assert 1 <= len(markers) < 4, "the run was not interrupted in the middle"
    small(out, models_per_category=4, views=6)
    assert verify_manifest(out) == [] and check_layout(out, n_views=6)["problems"] == []
    assert not list(out.rglob("*.part"))


def test_ground_truth_parts_label_every_point_of_the_stored_clouds(tiny_dataset):
    """The part of each ground-truth point (part recall): the writer's cloud, sampled again, with each face's part."""
    from lmnet_lib.geometry import ground_truth_clouds
    from lmnet_lib.synthetic.shapenet import N_DENSE, POINT_CLOUD_SIZES, ground_truth_parts, read_attributes
    from lmnet_lib.synthetic.shapes import face_parts

    seen = {}
    for synset, entries in load_split(tiny_dataset, "val").items():
        model = entries[0].split("/")[-1]
        record = read_attributes(tiny_dataset, synset, model)
        attributes = {k: tuple(v) if isinstance(v, list) else v for k, v in record["attributes"].items()}
        mesh, names = face_parts(record["category"], attributes)
        assert len(names) == len(mesh.faces)
        # the same geometry as the dataset's mesh, so the same cloud as the stored file
        clouds = ground_truth_clouds(mesh, seed=record["seed"], n_dense=N_DENSE, sizes=POINT_CLOUD_SIZES)
        stored = np.load(tiny_dataset / "ShapeNet_pointclouds" / synset / model / "pointcloud_1024.npy")
        assert np.array_equal(clouds[1024], stored)
        parts = ground_truth_parts(record, 1024)
        assert parts.shape == (1024,)
        seen[record["category"]] = set(parts.tolist())
        # a point lies on a face of its part (float32 storage: within 1e-6)
        for point, part in zip(stored[:32].astype(np.float64), parts[:32]):
            triangles = mesh.triangles[names == part]
            nearest = trimesh.triangles.closest_point(triangles, np.repeat(point[None], len(triangles), axis=0))
            assert np.linalg.norm(nearest - point, axis=1).min() < 1e-6
    assert {"seat", "leg"} <= seen["chair"] and seen["table"] == {"top", "leg"}
    with pytest.raises(ValueError, match="n_points"):
        ground_truth_parts(record, 500)
