"""Tests of lmnet_lib.data: the ShapeNet renderings + point clouds loader."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
import torch
from PIL import Image

from lmnet_lib.data import (
    ShapeNetDataset,
    check_layout,
    composite,
    load_image,
    load_rendering_metadata,
    load_split,
)

SYNSET = "03001627"  # chair
MODEL = "1a2b3c"


def write_model(
    root: Path,
    synset: str = SYNSET,
    model: str = MODEL,
    n_views: int = 3,
    rgba=None,
    points=None,
    split: str | None = "train",
) -> Path:
    """A hand-made model in the real layout (no renderer needed); returns its rendering folder."""
    folder = root / "ShapeNetRendering" / synset / model / "rendering"
    folder.mkdir(parents=True, exist_ok=True)
    if rgba is None:
        rgba = np.zeros((137, 137, 4), dtype=np.uint8)
    for v in range(n_views):
        Image.fromarray(rgba, mode="RGBA").save(folder / f"{v:02d}.png")
    (folder / "renderings.txt").write_text("".join(f"{v:02d}.png\n" for v in range(n_views)))
    rows = [f"{30.0 * v + 10:f} 27.000000 0.000000 0.800000 25.000000\n" for v in range(n_views)]
    (folder / "rendering_metadata.txt").write_text("".join(rows))
    clouds = root / "ShapeNet_pointclouds" / synset / model
    clouds.mkdir(parents=True, exist_ok=True)
    for n in (2048, 1024):
        np.save(clouds / f"pointcloud_{n}.npy", np.full((n, 3), 0.25, np.float32) if points is None else points)
    if split is not None:
        path = root / "splits" / f"{split}_models.json"
        path.parent.mkdir(exist_ok=True)
        content = json.loads(path.read_text()) if path.exists() else {}
        content.setdefault(synset, []).append(f"{synset}/{model}")
        path.write_text(json.dumps(content))
    return folder


# --------------------------------------------------------------------------- #
# On the session's tiny synthetic dataset
# --------------------------------------------------------------------------- #


def test_items_of_the_tiny_dataset(tiny_dataset):
    train = ShapeNetDataset(tiny_dataset, "train", image_size=64)
    assert len(train.models) == 3 and len(train) == 3 * 24
    item = train[0]
    assert set(item) == {"image", "points", "azimuth", "category", "synset", "model_id", "view"}
    assert item["image"].shape == (3, 64, 64) and item["image"].dtype == torch.float32
    assert 0.0 <= item["image"].min() and item["image"].max() <= 1.0
    assert item["image"].max() > 0.1  # the object is visible on the black background
    assert item["points"].shape == (2048, 3) and item["points"].dtype == torch.float32
    assert item["category"] == "chair" and item["synset"] == SYNSET and item["view"] == 0
    assert len(item["model_id"]) == 32
    # azimuth: column 0 of the metadata, in radians
    folder = tiny_dataset / "ShapeNetRendering" / SYNSET / item["model_id"] / "rendering"
    rows = load_rendering_metadata(folder / "rendering_metadata.txt", n_views=24)
    azimuths = [train[i]["azimuth"] for i in range(24)]
    np.testing.assert_allclose(azimuths, np.radians(rows[:, 0]))
    # the same cloud for every view of a model
    assert torch.equal(train[0]["points"], train[23]["points"])


def test_order_is_sorted_and_deterministic(tiny_dataset):
    a = ShapeNetDataset(tiny_dataset, "val")
    b = ShapeNetDataset(tiny_dataset, "val")
    keys = [(m, v) for m, v in a.items]
    assert keys == b.items
    labels = [(a.models[m]["synset"], a.models[m]["model_id"], v) for m, v in a.items]
    assert labels == sorted(labels)
    assert len(a) == 3 * 24


def test_categories_views_and_point_count(tiny_dataset):
    by_name = ShapeNetDataset(tiny_dataset, "train", categories=["sofa", "table"], views=[5, 0])
    by_synset = ShapeNetDataset(tiny_dataset, "train", categories=("04256520", "04379243"), views=[0, 5])
    assert by_name.items == by_synset.items and len(by_name) == 4
    assert [by_name[i]["view"] for i in range(len(by_name))] == [0, 5, 0, 5]
    assert {by_name[i]["category"] for i in range(len(by_name))} == {"sofa", "table"}
    small = ShapeNetDataset(tiny_dataset, "train", categories="chair", n_points=1024, views=[3])
    assert small[0]["points"].shape == (1024, 3)
    # train and val do not share models
    train = {m["model_id"] for m in ShapeNetDataset(tiny_dataset, "train").models}
    val = {m["model_id"] for m in ShapeNetDataset(tiny_dataset, "val").models}
    assert train and val and not train & val


def test_dataloader_batches(tiny_dataset):
    dataset = ShapeNetDataset(tiny_dataset, "train", image_size=64, views=[0, 1])
    batch = next(iter(torch.utils.data.DataLoader(dataset, batch_size=4, shuffle=False)))
    assert batch["image"].shape == (4, 3, 64, 64)
    assert batch["points"].shape == (4, 2048, 3)
    assert batch["azimuth"].dtype == torch.float64 and batch["view"].tolist() == [0, 1, 0, 1]
    assert len(batch["model_id"]) == 4


# --------------------------------------------------------------------------- #
# Image preprocessing
# --------------------------------------------------------------------------- #


def test_crop_and_composite_exactly(tmp_path):
    rgba = np.zeros((137, 137, 4), dtype=np.uint8)
    rgba[:, :, :3] = (10, 20, 30)  # colour of transparent pixels: must not show
    rgba[3, :] = (0, 255, 0, 255)  # row 3 is cropped away
    rgba[4, 4] = (255, 0, 0, 255)  # first pixel of the crop
    rgba[10, 10] = (200, 100, 0, 51)  # 20% opaque
    path = tmp_path / "00.png"
    Image.fromarray(rgba, mode="RGBA").save(path)
    image = load_image(path, image_size=128, background=(0, 0, 255)).numpy()
    assert image.shape == (3, 128, 128)
    np.testing.assert_allclose(image[:, 0, 0], [1, 0, 0])
    np.testing.assert_allclose(image[:, 6, 6], [0.2 * 200 / 255, 0.2 * 100 / 255, 0.8], atol=1e-6)
    np.testing.assert_allclose(image[:, 50, 50], [0, 0, 1])  # background colour, not (10, 20, 30)
    assert not ((image[0] == 0) & (image[1] == 1) & (image[2] == 0)).any()  # no green row


def test_resize_is_deterministic_and_keeps_flat_regions(tmp_path):
    rgba = np.zeros((137, 137, 4), dtype=np.uint8)
    rgba[4:-5, 4:70] = (255, 255, 255, 255)  # left half of the crop white
    path = tmp_path / "00.png"
    Image.fromarray(rgba, mode="RGBA").save(path)
    a = load_image(path, image_size=64, background=(0, 0, 0))
    b = load_image(path, image_size=64, background=(0, 0, 0))
    assert a.shape == (3, 64, 64) and torch.equal(a, b)
    assert torch.allclose(a[:, :, :30], torch.ones(3, 64, 30)) and torch.allclose(a[:, :, 36:], torch.zeros(3, 64, 28))
    assert abs(a.mean().item() - (66 / 128)) < 0.01  # area roughly preserved


def test_composite_rejects_bad_background():
    with pytest.raises(ValueError, match="background"):
        composite(np.zeros((2, 2, 4), np.uint8), background=(0, 0, 300))
    with pytest.raises(ValueError, match="background"):
        composite(np.zeros((2, 2, 4), np.uint8), background=(0, 0))


# --------------------------------------------------------------------------- #
# Errors name the file
# --------------------------------------------------------------------------- #


def test_hand_made_layout_loads(tmp_path):
    write_model(tmp_path)
    dataset = ShapeNetDataset(tmp_path, "train")
    assert len(dataset) == 3
    assert dataset[2]["azimuth"] == pytest.approx(np.radians(70.0))
    assert dataset[0]["category"] == "chair"
    assert check_layout(tmp_path, splits=("train",), n_views=3)["problems"] == []


def test_missing_image_is_named_at_construction(tmp_path):
    folder = write_model(tmp_path)
    (folder / "01.png").unlink()
    with pytest.raises(FileNotFoundError, match=str(folder / "01.png")):
        ShapeNetDataset(tmp_path, "train")
    # with only view 0 requested the model is usable
    assert len(ShapeNetDataset(tmp_path, "train", views=[0])) == 1


def test_metadata_rows_are_checked(tmp_path):
    folder = write_model(tmp_path)
    metadata = folder / "rendering_metadata.txt"
    lines = metadata.read_text().splitlines()
    metadata.write_text("\n".join(lines[:2]) + "\n")
    with pytest.raises(ValueError, match=f"{metadata}: expected 3 lines"):
        ShapeNetDataset(tmp_path, "train")
    metadata.write_text("\n".join(lines[:2] + ["10.0 27.0 0.0 0.8"]) + "\n")
    with pytest.raises(ValueError, match=f"{metadata}: line 3: expected 5 numbers"):
        ShapeNetDataset(tmp_path, "train")
    metadata.write_text("\n".join(lines[:2] + ["10.0 27.0 zero 0.8 25"]) + "\n")
    with pytest.raises(ValueError, match="line 3"):
        load_rendering_metadata(metadata)
    metadata.unlink()
    with pytest.raises(FileNotFoundError, match=str(metadata)):
        ShapeNetDataset(tmp_path, "train")


def test_unreadable_and_wrong_size_images_are_named_on_load(tmp_path):
    folder = write_model(tmp_path)
    (folder / "01.png").write_bytes(b"not a png at all")
    Image.fromarray(np.zeros((128, 128, 4), np.uint8), mode="RGBA").save(folder / "02.png")
    dataset = ShapeNetDataset(tmp_path, "train")  # existence is checked, contents on load
    dataset[0]
    with pytest.raises(ValueError, match=f"{folder / '01.png'}: cannot read the image"):
        dataset[1]
    with pytest.raises(ValueError, match=f"{folder / '02.png'}: expected a 137x137 image, got 128x128"):
        dataset[2]


def test_point_cloud_errors_name_the_file(tmp_path):
    write_model(tmp_path, points=np.zeros((100, 3), np.float32))
    dataset = ShapeNetDataset(tmp_path, "train")
    path = tmp_path / "ShapeNet_pointclouds" / SYNSET / MODEL / "pointcloud_2048.npy"
    with pytest.raises(ValueError, match=rf"{path}: expected a float array of shape \(2048, 3\)"):
        dataset[0]
    path.unlink()
    with pytest.raises(FileNotFoundError, match=str(path)):
        ShapeNetDataset(tmp_path, "train")
    with pytest.raises(ValueError, match="n_points"):
        ShapeNetDataset(tmp_path, "train", n_points=500)


def test_split_errors(tmp_path):
    write_model(tmp_path)
    with pytest.raises(FileNotFoundError, match="val_models.json.*present: \\['train_models.json'\\]"):
        ShapeNetDataset(tmp_path, "val")
    assert load_split(tmp_path, "train") == {SYNSET: [MODEL]}
    split = tmp_path / "splits" / "train_models.json"
    split.write_text(json.dumps({SYNSET: [MODEL]}))  # entry without the synset prefix
    with pytest.raises(ValueError, match=f"{split}: synset '{SYNSET}': expected entries"):
        ShapeNetDataset(tmp_path, "train")
    split.write_text(json.dumps({SYNSET: [f"{SYNSET}/{MODEL}", f"{SYNSET}/{MODEL}"]}))
    with pytest.raises(ValueError, match="listed twice"):
        load_split(tmp_path, "train")
    split.write_text(json.dumps({SYNSET: [f"{SYNSET}/{MODEL}", f"{SYNSET}/absent"]}))
    with pytest.raises(FileNotFoundError, match="absent"):
        ShapeNetDataset(tmp_path, "train")  # never skipped silently


def test_category_and_view_arguments_are_checked(tmp_path):
    write_model(tmp_path)
    with pytest.raises(ValueError, match="categories: 'sofa' has no models"):
        ShapeNetDataset(tmp_path, "train", categories=["sofa"])
    with pytest.raises(ValueError, match="categories: expected None"):
        ShapeNetDataset(tmp_path, "train", categories=[])
    with pytest.raises(ValueError, match="categories: .spaceship."):
        ShapeNetDataset(tmp_path, "train", categories="spaceship")
    with pytest.raises(ValueError, match="views: view 7 requested .*lists 3 views"):
        ShapeNetDataset(tmp_path, "train", views=[0, 7])
    with pytest.raises(ValueError, match="views: expected None or a list of distinct"):
        ShapeNetDataset(tmp_path, "train", views=[1, 1])
    with pytest.raises(ValueError, match="views"):
        ShapeNetDataset(tmp_path, "train", views=[0.5])
    with pytest.raises(ValueError, match="image_size"):
        ShapeNetDataset(tmp_path, "train", image_size=0)


def test_check_layout_reports_problems_by_file(tmp_path):
    folder = write_model(tmp_path, n_views=24)
    write_model(tmp_path, model="other", n_views=24, split="val")
    (folder / "05.png").unlink()
    cloud = tmp_path / "ShapeNet_pointclouds" / SYNSET / "other" / "pointcloud_1024.npy"
    np.save(cloud, np.zeros((10, 3), np.float32))
    report = check_layout(tmp_path)
    assert report["counts"]["rendered_models"] == 2 and report["counts"]["train_models"] == 1
    problems = "\n".join(report["problems"])
    assert len(report["problems"]) == 2
    assert str(folder / "05.png") in problems
    assert f"{cloud}: expected shape (1024, 3), got (10, 3)" in problems


def test_training_and_test_images_share_one_black_background():
    """ShapeNet training images and the Pix3D protocol (photo x mask, black
    padding) see the same background, so a model is never tested on a
    background it did not see."""
    from lmnet_lib.config import TrainConfig, course_train_config
    from lmnet_lib.data import BACKGROUND

    assert BACKGROUND == (0, 0, 0)
    assert TrainConfig().background == BACKGROUND
    for stage in ("ae", "baseline", "lm-l1", "plm"):
        assert course_train_config(stage).background == BACKGROUND


def test_in_memory_dataset_gives_the_datasets_items(tiny_dataset):
    """Decoded once and held as uint8: the same items, in the same order, the
    images within half a grey level, the clouds and azimuths exactly."""
    from lmnet_lib.data import InMemoryShapeNet, ShapeNetDataset

    dataset = ShapeNetDataset(tiny_dataset, "val", image_size=32, n_points=1024)
    memory = InMemoryShapeNet.load(dataset, workers=2)
    assert len(memory) == len(dataset) and memory.items == dataset.items
    batch = memory.batch([0, 30, 71])
    for row, index in enumerate([0, 30, 71]):
        item = dataset[index]
        assert (batch["image"][row] - item["image"]).abs().max() <= 0.5 / 255 + 1e-6
        assert torch.equal(batch["points"][row], item["points"])
        assert float(batch["azimuth"][row]) == pytest.approx(item["azimuth"], abs=1e-6)
        assert batch["category"][row] == item["category"]
    chairs = memory.select(["chair"], views=[0, 5])
    assert [memory.models[m]["category"] for m, _ in chairs.items] == ["chair", "chair"]
    assert [view for _, view in chairs.items] == [0, 5]
    with pytest.raises(ValueError, match="no items of categories"):
        memory.select(["airplane"])
