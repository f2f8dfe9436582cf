"""The ShapeNet renderings + point clouds dataset that 3D-LMNet trains on.

The folder layout is the one of the real data (3D-R2N2 renderings, the
3D-LMNet point clouds and splits); ``data_scripts/make_synthetic_shapenet.py``
writes the same layout from procedural shapes::

    ROOT/ShapeNetRendering/<synset>/<model_id>/rendering/00.png .. 23.png
                                                         renderings.txt
                                                         rendering_metadata.txt
    ROOT/ShapeNet_pointclouds/<synset>/<model_id>/pointcloud_2048.npy
                                                  pointcloud_1024.npy
    ROOT/splits/train_models.json, val_models.json   {synset: ["synset/model_id", ...]}

One dataset item is one (model, view) pair: the image of that view and the
model's point cloud, which is in the object (canonical) frame and therefore
the same for all 24 views. The azimuth of the view (column 0 of
``rendering_metadata.txt``) is what the diversity loss of the probabilistic
variant needs.

Images: 137x137 RGBA PNGs with a transparent background. As in the reference
code we crop ``img[4:-5, 4:-5]`` (137 -> 128); unlike it (it drops alpha, so
the background becomes whatever colour the transparent pixels happen to have)
we composite onto an explicit background colour, then resize to the network's
input size with Pillow's bilinear filter (antialiased when shrinking).

The background is black (``BACKGROUND``) for training and for every test
set. Black because that is what the released pipeline effectively sees (the
transparent pixels of the 3D-R2N2 PNGs are stored as black, and it drops
alpha) and what the Pix3D protocol produces (photo x mask): a network trained
on one background and tested on another is tested on inputs it never saw.

Images are fed in [0, 1]; the released code feeds them in 0-255 (no division
by 255). With He-initialised convolutions the scale only changes the size of
the first activations, and [0, 1] keeps them where the initialisation expects.

Bad data fails loudly: a missing file, a metadata file that is not one row of
5 numbers per rendering, an unreadable image or a point cloud of the wrong
shape raises an error naming the file. Nothing is skipped silently.
"""

from __future__ import annotations

import json
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import numpy as np
import torch
from PIL import Image
from torch.utils.data import Dataset

from lmnet_lib.utils.cli import DataError, DataFileNotFound
from lmnet_lib.utils.fileio import read_json
from lmnet_lib.utils.validation import check_finite, check_positive_int

# The colour transparent pixels become (R, G, B, 0..255): black, see above.
BACKGROUND = (0, 0, 0)

# The 13 ShapeNet categories of the 3D-R2N2 renderings (name -> synset id).
SHAPENET_CATEGORIES = {
    "airplane": "02691156",
    "bench": "02828884",
    "cabinet": "02933112",
    "car": "02958343",
    "chair": "03001627",
    "lamp": "03636649",
    "monitor": "03211117",
    "rifle": "04090263",
    "sofa": "04256520",
    "speaker": "03691459",
    "table": "04379243",
    "telephone": "04401088",
    "vessel": "04530566",
}

RENDERING_SIZE = 137  # the 3D-R2N2 images are 137x137
CROP = (4, 5)  # the reference crops img[4:-5, 4:-5]: 137 -> 128
CROPPED_SIZE = RENDERING_SIZE - sum(CROP)
POINT_CLOUD_SIZES = (2048, 1024)
METADATA_COLUMNS = ("azimuth", "elevation", "in_plane_rotation", "distance_ratio", "fov")

# 3D-R2N2: camera distance = distance ratio x this constant.
DISTANCE_SCALE = 1.75
# The fifth column of every 3D-R2N2 rendering_metadata.txt says 25 ...
R2N2_METADATA_FOV = 25.0
# ... but the images were rendered by Blender with a 35 mm lens on a 32 mm
# sensor (the projection that later work recovered to project points onto the
# images: f = 35 * 137 / 32 pixels), a vertical view angle of 2 atan(16 / 35).
# With 25 degrees, a ShapeNet-sized model would not fit in the image.
VIEW_ANGLE = float(np.degrees(2 * np.arctan(16.0 / 35.0)))  # 49.13 degrees


def camera_position(azimuth: float, elevation: float, distance_ratio: float) -> np.ndarray:
    """Camera centre C (3,) float64 for a 3D-R2N2 view (angles in degrees).

    C = (distance_ratio * 1.75) * (cos(el) cos(az), sin(el), cos(el) sin(az)).
    """
    az = np.radians(check_finite(azimuth, "azimuth"))
    el = np.radians(check_finite(elevation, "elevation"))
    ratio = check_finite(distance_ratio, "distance_ratio")
    if ratio <= 0:
        raise ValueError(f"distance_ratio: expected a positive number, got {ratio}")
    d = ratio * DISTANCE_SCALE
    return d * np.array([np.cos(el) * np.cos(az), np.sin(el), np.cos(el) * np.sin(az)])


# --------------------------------------------------------------------------- #
# Paths of the layout
# --------------------------------------------------------------------------- #


def rendering_dir(root, synset: str, model_id: str) -> Path:
    """The folder of one model's renderings.

    Args:
        root: the dataset folder.
        synset: the category's synset id.
        model_id: the model's id.

    Returns:
        Path ROOT/ShapeNetRendering/<synset>/<model_id>/rendering
    """
    return Path(root) / "ShapeNetRendering" / synset / model_id / "rendering"


def point_cloud_path(root, synset: str, model_id: str, n_points: int) -> Path:
    """The file of one model's ground-truth cloud.

    Args:
        root: the dataset folder.
        synset: the category's synset id.
        model_id: the model's id.
        n_points: 2048 or 1024, the cloud's size.

    Returns:
        Path ROOT/ShapeNet_pointclouds/<synset>/<model_id>/pointcloud_<n_points>.npy
    """
    return Path(root) / "ShapeNet_pointclouds" / synset / model_id / f"pointcloud_{n_points}.npy"


def split_path(root, split: str) -> Path:
    """The file listing the models of one split.

    Args:
        root: the dataset folder.
        split: the split's name, e.g. "train" or "val".

    Returns:
        Path ROOT/splits/<split>_models.json
    """
    return Path(root) / "splits" / f"{split}_models.json"


# --------------------------------------------------------------------------- #
# Readers for the single files
# --------------------------------------------------------------------------- #


def _read_text(path: Path) -> str:
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"{path}: file not found")
    try:
        return path.read_text(encoding="utf-8")
    except (OSError, UnicodeDecodeError) as error:
        raise ValueError(f"{path}: cannot read the text file ({error})") from None


def _lines(text: str) -> list:
    """Lines without the trailing blank ones (files end with a newline)."""
    lines = [line.strip() for line in text.splitlines()]
    while lines and not lines[-1]:
        lines.pop()
    return lines


def read_renderings_list(path) -> list:
    """The image file names in ``renderings.txt``, one per line.

    Args:
        path: the renderings.txt file.

    Returns:
        list of str, e.g. ['00.png', ...].

    Raises:
        ValueError: an empty file, or a line that is not a file name.
    """
    names = _lines(_read_text(path))
    for number, name in enumerate(names, start=1):
        if not name or "/" in name or "\\" in name:
            raise ValueError(f"{path}: line {number}: expected an image file name, got {name!r}")
    if not names:
        raise ValueError(f"{path}: expected one image file name per line, got an empty file")
    return names


def load_rendering_metadata(path, n_views: int | None = None) -> np.ndarray:
    """Read ``rendering_metadata.txt``.

    Args:
        path: the rendering_metadata.txt file.
        n_views: the number of rows expected (e.g. the length of
            renderings.txt); None accepts any non-zero number.

    Returns:
        (n_views, 5) float64. Columns: azimuth (deg), elevation (deg), in-plane
        rotation, distance ratio, field of view (deg).

    Raises:
        ValueError: a line that is not 5 finite numbers, an empty file, or
            another number of rows than ``n_views``.
    """
    rows = []
    for number, line in enumerate(_lines(_read_text(path)), start=1):
        fields = line.split()
        try:
            values = [float(f) for f in fields]
        except ValueError:
            values = None
        if values is None or len(values) != 5 or not np.isfinite(values).all():
            raise ValueError(f"{path}: line {number}: expected 5 numbers ({', '.join(METADATA_COLUMNS)}), got {line!r}")
        rows.append(values)
    if not rows:
        raise ValueError(f"{path}: expected one line of 5 numbers per view, got an empty file")
    if n_views is not None and len(rows) != n_views:
        raise ValueError(f"{path}: expected {n_views} lines (one per rendering in renderings.txt), got {len(rows)}")
    return np.asarray(rows, dtype=np.float64)


def _check_background(background) -> np.ndarray:
    values = np.asarray(background)
    if values.shape != (3,) or not np.issubdtype(values.dtype, np.number) or (values < 0).any() or (values > 255).any():
        raise ValueError(f"background: expected an (R, G, B) colour with values in 0..255, got {background!r}")
    return values.astype(np.float32)


def read_rgba(path) -> np.ndarray:
    """A 3D-R2N2 rendering as RGBA.

    Args:
        path: a 137x137 PNG file.

    Returns:
        (137, 137, 4) uint8 RGBA.

    Raises:
        FileNotFoundError / ValueError: a missing, unreadable or wrongly sized
            image.

    Taught in notebooks/01_point_sampling.ipynb, section 6.
    """
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"{path}: image file not found")
    try:
        with Image.open(path) as image:
            rgba = np.asarray(image.convert("RGBA"))
    except Exception as error:  # Pillow raises several types for broken files
        raise ValueError(f"{path}: cannot read the image ({type(error).__name__}: {error})") from None
    if rgba.shape != (RENDERING_SIZE, RENDERING_SIZE, 4):
        raise ValueError(
            f"{path}: expected a {RENDERING_SIZE}x{RENDERING_SIZE} image, got {rgba.shape[1]}x{rgba.shape[0]}"
        )
    return rgba


def composite(rgba: np.ndarray, background=BACKGROUND) -> np.ndarray:
    """Alpha-composite an RGBA image onto a colour.

    Args:
        rgba: (H, W, 4) uint8 image.
        background: (R, G, B) colour, values in 0..255.

    Returns:
        (H, W, 3) float32 in [0, 255].

    Taught in notebooks/01_point_sampling.ipynb, section 6.
    """
    bg = _check_background(background)
    alpha = rgba[:, :, 3:4].astype(np.float32) / 255.0
    return rgba[:, :, :3].astype(np.float32) * alpha + bg * (1.0 - alpha)


def load_image(path, image_size: int = 128, background=BACKGROUND) -> torch.Tensor:
    """One rendering as the network sees it.

    Args:
        path: a 137x137 RGBA PNG of the 3D-R2N2 renderings.
        image_size: side of the network input (a positive integer).
        background: (R, G, B) colour, values in 0..255.

    Returns:
        (3, image_size, image_size) float32 in [0, 1].

    Supplementary, "Training Dataset Details": the images are cropped to
    128x128. 137x137 RGBA -> crop [4:-5, 4:-5] to 128x128 -> composite onto
    ``background`` -> resize to ``image_size`` (Pillow bilinear, per channel
    in float, so no rounding) -> channels first, divided by 255.
    """
    image_size = check_positive_int(image_size, "image_size")
    rgba = read_rgba(path)
    top, bottom = CROP
    rgb = composite(rgba[top:-bottom, top:-bottom], background)  # (128, 128, 3)
    if image_size != CROPPED_SIZE:
        size = (int(image_size), int(image_size))
        rgb = np.stack(
            [np.asarray(Image.fromarray(rgb[:, :, c], mode="F").resize(size, Image.BILINEAR)) for c in range(3)],
            axis=-1,
        )
    rgb = np.clip(rgb / 255.0, 0.0, 1.0).astype(np.float32)
    return torch.from_numpy(np.ascontiguousarray(rgb.transpose(2, 0, 1)))


def load_points(path, n_points: int) -> np.ndarray:
    """A ground-truth point cloud file.

    Args:
        path: a .npy file.
        n_points: the number of points expected.

    Returns:
        (n_points, 3) float32.

    Raises:
        FileNotFoundError / ValueError: a missing or unreadable file, another
            shape, or NaN / inf coordinates.
    """
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"{path}: point cloud file not found")
    try:
        points = np.load(path, allow_pickle=False)
    except Exception as error:
        raise ValueError(f"{path}: cannot read the .npy point cloud ({type(error).__name__}: {error})") from None
    if points.shape != (n_points, 3) or not np.issubdtype(points.dtype, np.floating):
        raise ValueError(f"{path}: expected a float array of shape ({n_points}, 3), got {points.dtype} {points.shape}")
    if not np.isfinite(points).all():
        raise ValueError(f"{path}: expected finite coordinates, got NaN or inf")
    return points.astype(np.float32)


def load_split(root, split: str) -> dict:
    """``splits/<split>_models.json`` as {synset: [model ids, sorted]}.

    Args:
        root: the dataset folder.
        split: the split's name, e.g. "train" or "val".

    Returns:
        {synset: [model_id, ...]} with the model ids sorted.

    Raises:
        ``lmnet_lib.utils.cli.DataError`` (a ValueError) /
        ``DataFileNotFound`` (a FileNotFoundError) naming the file.

    The file holds {synset: ["synset/model_id", ...]}; the synset prefix of
    every entry is checked and removed. A split without models, or a synset
    with an empty list, is refused: training would validate on nothing.
    """
    path = split_path(root, split)
    if not path.is_file():
        present = sorted(p.name for p in path.parent.glob("*_models.json")) if path.parent.is_dir() else []
        raise DataFileNotFound(f"{path}: split file not found (split={split!r}; present: {present or 'none'})")
    content = read_json(path, 'a JSON object {synset: ["synset/model_id", ...]}')
    if not isinstance(content, dict):
        raise DataError(
            f'{path}: expected a JSON object {{synset: ["synset/model_id", ...]}}, got {type(content).__name__}'
        )
    if not content:
        raise DataError(f'{path}: holds no models (an empty object); expected {{synset: ["synset/model_id", ...]}}')
    split_models = {}
    for synset, entries in sorted(content.items()):
        if not isinstance(entries, list):
            raise DataError(f'{path}: synset {synset!r}: expected a list of "synset/model_id" strings')
        if not entries:
            raise DataError(f'{path}: synset {synset!r}: lists no models; expected at least one "{synset}/<model_id>"')
        models = []
        for entry in entries:
            prefix, _, model_id = entry.partition("/") if isinstance(entry, str) else ("", "", "")
            if prefix != synset or not model_id or "/" in model_id:
                raise DataError(f'{path}: synset {synset!r}: expected entries "{synset}/<model_id>", got {entry!r}')
            models.append(model_id)
        if len(set(models)) != len(models):
            duplicates = sorted({m for m in models if models.count(m) > 1})
            raise DataError(f"{path}: synset {synset!r}: models listed twice: {duplicates[:5]}")
        split_models[synset] = sorted(models)
    return split_models


def category_names(root) -> dict:
    """The category names of a dataset folder.

    Args:
        root: the dataset folder.

    Returns:
        {name: synset}: the 13 ShapeNet categories plus any a synthetic
        dataset's manifest.json declares.
    """
    names = dict(SHAPENET_CATEGORIES)
    manifest = Path(root) / "manifest.json"
    if manifest.is_file():
        try:
            declared = json.loads(manifest.read_text(encoding="utf-8")).get("settings", {}).get("categories", {})
        except (OSError, ValueError, AttributeError) as error:
            raise ValueError(f"{manifest}: cannot read the categories ({error})") from None
        names.update(declared)
    return names


def resolve_categories(categories, available: dict, names: dict, source: str) -> list:
    """Sorted synsets for ``categories``.

    Args:
        categories: names or synsets (a str or a list); None -> all in
            ``available``.
        available: {synset: ...}, e.g. a split's models.
        names: {name: synset}, as ``category_names`` gives.
        source: where ``available`` comes from, for the error message.

    Returns:
        Sorted list of distinct synsets.

    Raises:
        ValueError: an empty list, or a category with no models in
            ``available``.
    """
    if categories is None:
        return sorted(available)
    if isinstance(categories, str):
        categories = [categories]
    if len(categories) == 0:
        raise ValueError("categories: expected None (all) or at least one name or synset, got an empty list")
    synsets = []
    for category in categories:
        synset = names.get(category, category)
        if synset not in available:
            known = ", ".join(f"{n} ({s})" for n, s in sorted(names.items()) if s in available)
            raise ValueError(
                f"categories: {category!r} has no models in {source}; available: {known or sorted(available)}"
            )
        synsets.append(synset)
    return sorted(set(synsets))


# --------------------------------------------------------------------------- #
# The dataset
# --------------------------------------------------------------------------- #


class ShapeNetDataset(Dataset):
    """(image, point cloud) pairs, one item per (model, view), in sorted order.

    Args:
        root: the folder with ShapeNetRendering/, ShapeNet_pointclouds/, splits/.
        split: "train" or "val" (any ``splits/<split>_models.json``).
        categories: None (all in the split), or names ("chair") / synsets ("03001627").
        image_size: side of the network input (128 in the paper, 64 in the course).
        n_points: 2048 or 1024, which ground-truth file to read.
        background: (R, G, B) 0..255 colour the transparent background becomes.
        views: None for all views of each model, or a list of distinct view
            indices (items come in sorted view order).

    Item: dict(image=(3, H, W) float32 in [0, 1], points=(n_points, 3) float32,
    azimuth=float radians, category=str name, synset=str, model_id=str, view=int).

    Sec. 4 (Dataset) and supplementary ("Training Dataset Details") of the
    paper: the 3D-R2N2 renderings of 13 ShapeNet categories, each model from
    24 azimuth angles, cropped to 128x128.

    The file lists and metadata are checked when the dataset is built, the image
    and point cloud contents when an item is loaded.

    Taught in notebooks/01_point_sampling.ipynb, section 6.
    """

    def __init__(
        self,
        root,
        split: str = "train",
        categories=None,
        image_size: int = 128,
        n_points: int = 2048,
        background=BACKGROUND,
        views=None,
    ):
        self.root = Path(root)
        if n_points not in POINT_CLOUD_SIZES:
            raise ValueError(f"n_points: expected one of {POINT_CLOUD_SIZES}, got {n_points!r}")
        image_size = check_positive_int(image_size, "image_size")
        _check_background(background)
        self.split, self.image_size, self.n_points = split, int(image_size), int(n_points)
        self.background = tuple(background)
        if views is not None:
            views = list(views)
            if (
                not views
                or len(set(views)) != len(views)
                or any(isinstance(v, bool) or not isinstance(v, (int, np.integer)) or v < 0 for v in views)
            ):
                raise ValueError(f"views: expected None or a list of distinct view indices >= 0, got {views!r}")
            views = sorted(int(v) for v in views)
        self.views = views
        self.categories = None if categories is None else list(categories)

        split_models = load_split(self.root, split)
        names = category_names(self.root)
        self.synset_to_name = {s: n for n, s in sorted(names.items(), reverse=True)}  # first name wins
        synsets = resolve_categories(categories, split_models, names, str(split_path(self.root, split)))

        # One record per model; one item per (record, view).

        self.models = []
        self.items = []
        for synset in synsets:
            for model_id in split_models[synset]:
                try:
                    record = self._model_record(synset, model_id)
                except FileNotFoundError as error:  # a file of the layout is missing: a data problem
                    raise DataFileNotFound(str(error)) from None
                except ValueError as error:
                    if str(error).startswith("views:"):  # more views asked for than the model has: the caller's
                        raise
                    raise DataError(str(error)) from None
                for view in record["views"]:
                    self.items.append((len(self.models), view))
                self.models.append(record)
        if not self.items:  # never train or validate on nothing (a 0.000 score)
            raise DataError(f"{split_path(self.root, split)}: no {split} models for categories {categories}")

    def _model_record(self, synset: str, model_id: str) -> dict:
        folder = rendering_dir(self.root, synset, model_id)
        if not folder.is_dir():
            raise FileNotFoundError(
                f"{folder}: rendering folder not found for model {synset}/{model_id} of split {self.split!r}"
            )
        names = read_renderings_list(folder / "renderings.txt")
        metadata = load_rendering_metadata(folder / "rendering_metadata.txt", n_views=len(names))
        views = list(range(len(names))) if self.views is None else self.views
        if views[-1] >= len(names):
            raise ValueError(
                f"views: view {views[-1]} requested but {folder / 'renderings.txt'} lists {len(names)} views"
            )
        images = {v: folder / names[v] for v in views}
        for image in images.values():
            if not image.is_file():
                raise FileNotFoundError(f"{image}: image file listed in renderings.txt not found")
        points = point_cloud_path(self.root, synset, model_id, self.n_points)
        if not points.is_file():
            raise FileNotFoundError(f"{points}: point cloud file not found for model {synset}/{model_id}")
        return {
            "synset": synset,
            "model_id": model_id,
            "category": self.synset_to_name.get(synset, synset),
            "views": views,
            "images": images,
            "azimuth": {v: float(np.radians(metadata[v, 0])) for v in views},
            "points": points,
        }

    def __len__(self) -> int:
        return len(self.items)

    def __getitem__(self, index: int) -> dict:
        if not -len(self.items) <= index < len(self.items):
            raise IndexError(f"index: expected 0 <= index < {len(self.items)}, got {index}")
        model, view = self.items[index]
        record = self.models[model]
        return {
            "image": load_image(record["images"][view], self.image_size, self.background),
            "points": torch.from_numpy(load_points(record["points"], self.n_points)),
            "azimuth": record["azimuth"][view],
            "category": record["category"],
            "synset": record["synset"],
            "model_id": record["model_id"],
            "view": view,
        }

    def select(self, categories=None, views=None) -> "ShapeNetDataset":
        """The items of some categories and / or views, as ``InMemoryShapeNet.select`` (read from disk as this one).

        Args:
            categories: None (this dataset's), or category names.
            views: None (this dataset's), or view indices.

        Returns:
            A ``ShapeNetDataset`` (this one when both are None).
        """
        if categories is None and views is None:
            return self
        return ShapeNetDataset(
            self.root,
            self.split,
            categories=self.categories if categories is None else categories,
            image_size=self.image_size,
            n_points=self.n_points,
            background=self.background,
            views=self.views if views is None else views,
        )

    def __repr__(self) -> str:
        return (
            f"ShapeNetDataset(root={str(self.root)!r}, split={self.split!r}, models={len(self.models)}, "
            f"items={len(self.items)}, image_size={self.image_size}, n_points={self.n_points})"
        )


class InMemoryShapeNet:
    """A ``ShapeNetDataset`` decoded once and held in memory, for fast epochs.

    Args (built by ``InMemoryShapeNet.load(dataset)``):
        images: (n_items, 3, H, W) uint8.
        points: (n_models, N, 3) float32.
        item_model: (n_items,) index of each item's model.
        azimuth: (n_items,) radians.
        models, items: as in the dataset.
        source: a description of the dataset, for error messages.

    ``categories`` is the list of n_models names. ``batch(indices)`` gives what
    a DataLoader over the dataset would, in one step: {"image": (B, 3, H, W)
    float in [0, 1], "points": (B, N, 3), "azimuth": (B,), "category": [B],
    "model_index": (B,)}.

    Decoding a PNG (crop, composite, resize) is the slow part of reading a
    batch, and a course run reads each image many times, so we decode every
    item once and keep it as uint8 (3, H, W), and each model's cloud once. The
    items, their order and their values are those of the dataset (images
    rounded to 0..255 levels).

    Taught in notebooks/02_autoencoder.ipynb, section 5.
    """

    def __init__(self, images, points, item_model, azimuth, models, items, source: str):
        self.images, self.points = images, points
        self.item_model, self.azimuth = item_model, azimuth
        self.models, self.items, self.source = models, items, source
        self.categories = [record["category"] for record in models]

    @classmethod
    def load(cls, dataset: "ShapeNetDataset", workers: int = 2) -> "InMemoryShapeNet":
        """Decode every item of ``dataset`` (threads: Pillow releases the GIL).

        Args:
            dataset: a ``ShapeNetDataset``.
            workers: decoding threads.

        Returns:
            An ``InMemoryShapeNet`` with the same items.

        Taught in notebooks/02_autoencoder.ipynb, section 5.
        """

        def image(index):
            model, view = dataset.items[index]
            record = dataset.models[model]
            rgb = load_image(record["images"][view], dataset.image_size, dataset.background)
            return torch.round(rgb * 255).to(torch.uint8)

        n = len(dataset.items)
        images = torch.empty((n, 3, dataset.image_size, dataset.image_size), dtype=torch.uint8)
        with ThreadPoolExecutor(max(1, workers)) as pool:
            for index, decoded in enumerate(pool.map(image, range(n), chunksize=64)):
                images[index] = decoded
        points = (
            torch.stack([torch.from_numpy(load_points(r["points"], dataset.n_points)) for r in dataset.models])
            if dataset.models
            else torch.empty((0, dataset.n_points, 3))
        )
        item_model = torch.tensor([model for model, _ in dataset.items], dtype=torch.long)
        azimuth = torch.tensor([dataset.models[m]["azimuth"][v] for m, v in dataset.items], dtype=torch.float32)
        return cls(images, points, item_model, azimuth, dataset.models, list(dataset.items), repr(dataset))

    def __len__(self) -> int:
        return len(self.items)

    def select(self, categories=None, views=None) -> "InMemoryShapeNet":
        """The items of some categories (names) and / or views, without decoding again.

        Args:
            categories: None (all), or category names.
            views: None (all), or view indices.

        Returns:
            An ``InMemoryShapeNet`` (this one when both are None); ValueError when
            no item is left.

        Taught in notebooks/06_diverse_reconstructions.ipynb, section 3.
        """
        if categories is None and views is None:
            return self
        keep = [
            i
            for i, (model, view) in enumerate(self.items)
            if (categories is None or self.models[model]["category"] in categories) and (views is None or view in views)
        ]
        if not keep:
            raise ValueError(f"select: no items of categories {categories} and views {views} in {self.source}")
        index = torch.tensor(keep, dtype=torch.long)
        return InMemoryShapeNet(
            self.images[index],
            self.points,
            self.item_model[index],
            self.azimuth[index],
            self.models,
            [self.items[i] for i in keep],
            self.source,
        )

    def batch(self, indices) -> dict:
        index = torch.as_tensor(list(indices), dtype=torch.long)
        models = self.item_model[index]
        return {
            "image": self.images[index].float() / 255.0,
            "points": self.points[models],
            "azimuth": self.azimuth[index],
            "category": [self.categories[m] for m in models.tolist()],
            "model_index": models,
        }

    def __getitem__(self, index: int) -> dict:
        model, view = self.items[index]
        item = {key: value[0] for key, value in self.batch([index]).items()}
        item["azimuth"] = float(item["azimuth"])
        item.update(
            model_index=model, view=view, synset=self.models[model]["synset"], model_id=self.models[model]["model_id"]
        )
        return item


def stratified_items(dataset, max_items: int | None) -> list:
    """At most ``max_items`` item indices spread over every category and model.

    Args:
        dataset: a ``ShapeNetDataset`` (or anything with its ``items`` and
            ``models``).
        max_items: the most indices, or None for all.

    Returns:
        Sorted list of item indices; all of them when ``max_items`` is None or
        at least the number of items.

    The items of a split come sorted by category, model and view, so the
    first ``max_items`` would all be of the first category. Here the
    categories take turns, each going through its models in order, and each
    model contributes the view ``(7 * model) % n_views`` first (then the
    next ones when every model of its category has given one), so every
    category, then every model, is covered before any gets a second item.
    """
    n = len(dataset.items)
    if max_items is None or max_items >= n:
        return list(range(n))
    per_model = {}
    for index, (model, _) in enumerate(dataset.items):
        per_model.setdefault(model, []).append(index)
    for model, indices in per_model.items():  # rotate: the first pick per model is a different view
        start = (7 * model) % len(indices)
        per_model[model] = indices[start:] + indices[:start]
    per_category = {}
    for model in sorted(per_model):
        per_category.setdefault(dataset.models[model]["category"], []).append(model)
    queues = {
        c: [
            per_model[m][k]
            for k in range(max(len(per_model[m]) for m in models))
            for m in models
            if k < len(per_model[m])
        ]
        for c, models in per_category.items()
    }
    chosen, position = [], 0
    while len(chosen) < max_items:
        for queue in queues.values():
            if position < len(queue) and len(chosen) < max_items:
                chosen.append(queue[position])
        position += 1
    return sorted(chosen)


# --------------------------------------------------------------------------- #
# Checking a whole folder (used by data_scripts/prepare_shapenet.py)
# --------------------------------------------------------------------------- #


def check_layout(root, splits=("train", "val"), n_views: int = 24, point_sizes=POINT_CLOUD_SIZES) -> dict:
    """Check a dataset folder.

    Args:
        root: the dataset folder.
        splits: the splits to check.
        n_views: the renderings expected per model.
        point_sizes: the cloud sizes expected per model.

    Returns:
        {"counts": {...}, "problems": [str, ...]}; each problem names the file.

    - every ShapeNetRendering/<synset>/<model>/rendering has renderings.txt
      listing ``n_views`` images that exist, and a metadata line of 5 numbers
      for each;
    - every model of every split has renderings and point clouds of shape
      (size, 3) for each size in ``point_sizes`` (only the .npy header is read);
    - no split is empty, and every synset of the train split has models in
      the others (validation would leave it out silently).
    The contents of images are not decoded.
    """
    root = Path(root)
    problems, counts, loaded = [], {}, {}
    renderings = root / "ShapeNetRendering"
    rendered = set()
    if not renderings.is_dir():
        problems.append(f"{renderings}: folder not found")
    else:
        for model_dir in sorted(p for p in renderings.glob("*/*") if p.is_dir()):
            rendered.add((model_dir.parent.name, model_dir.name))
            folder = model_dir / "rendering"
            try:
                names = read_renderings_list(folder / "renderings.txt")
                if len(names) != n_views:
                    raise ValueError(f"{folder / 'renderings.txt'}: expected {n_views} image names, got {len(names)}")
                load_rendering_metadata(folder / "rendering_metadata.txt", n_views=len(names))
                missing = [name for name in names if not (folder / name).is_file()]
                if missing:
                    raise FileNotFoundError(
                        f"{folder / missing[0]}: image not found ({len(missing)} missing in {folder})"
                    )
            except (ValueError, OSError) as error:
                problems.append(str(error))
    counts["rendered_models"] = len(rendered)
    counts["rendered_synsets"] = len({s for s, _ in rendered})
    for split in splits:
        try:
            split_models = load_split(root, split)
        except (ValueError, OSError) as error:
            problems.append(str(error))
            continue
        loaded[split] = split_models
        counts[f"{split}_models"] = sum(len(m) for m in split_models.values())
        for synset, models in split_models.items():
            for model_id in models:
                if (synset, model_id) not in rendered:
                    problems.append(f"{rendering_dir(root, synset, model_id)}: renderings not found for {split} model")
                for size in point_sizes:
                    path = point_cloud_path(root, synset, model_id, size)
                    try:
                        shape = np.load(path, mmap_mode="r", allow_pickle=False).shape if path.is_file() else None
                    except Exception as error:
                        problems.append(f"{path}: cannot read the .npy point cloud ({error})")
                        continue
                    if shape is None:
                        problems.append(f"{path}: point cloud not found for {split} model")
                    elif shape != (size, 3):
                        problems.append(f"{path}: expected shape ({size}, 3), got {shape}")
    for split, split_models in loaded.items():
        missing = sorted(set(loaded.get("train", {})) - set(split_models))
        if split != "train" and missing:
            problems.append(
                f"{split_path(root, split)}: no {split} models for synset(s) {', '.join(missing)}, "
                f"which {split_path(root, 'train').name} has"
            )
    pointclouds = root / "ShapeNet_pointclouds"
    counts["point_cloud_models"] = sum(1 for p in pointclouds.glob("*/*") if p.is_dir()) if pointclouds.is_dir() else 0
    return {"counts": counts, "problems": problems}
