"""Frame checks: do a dataset's point clouds sit in the frame its images were taken in?

A cloud rotated relative to its renderings (turned 90 degrees about the up
axis, or lying on a side) does not break any file format: training runs,
the losses go down, and the table comes out wrong. These checks look at a
few models before anything is trained and stop with a ``FrameError`` naming
the dataset folder, the model (or record) and the view.

ShapeNet layout (``check_shapenet_frames``). For a few models, the views
nearest azimuth 0 and 180 degrees: the model's cloud is projected into the
rendering with the camera of ``rendering_metadata.txt`` (the 3D-R2N2 convention, ``data.camera_position``,
which ``lmnet_lib.synthetic.render`` renders with: camera at ``camera_position(az, el, ratio)``,
looking at the origin, up +Y, vertical view angle ``VIEW_ANGLE``), and its
silhouette is compared with the rendering's alpha mask. The same cloud is
also scored rotated 90, 180 and 270 degrees about Y and tipped 90 degrees
about X and Z: the unrotated cloud must fit at least as well as every
rotation (within ``TIE_TOLERANCE``) and well in absolute terms
(``MIN_IOU``).

Pix3D (``check_pix3d_frames``). For a few records: the model projected with
the record's camera (``pix3d_records.project``) must land on the mask; and
after the frame change to ShapeNet (``PIX3D_TO_SHAPENET``) up must stay +Y
(the camera's image-up has a positive Y component) and the camera, which
photographs the object's front, must sit on the front side, azimuth 0 in
the convention above (``FRONT_AZIMUTH``).

Which azimuth is the front. The synthetic chairs and sofas have their back
at -X and face +X (``lmnet_lib.synthetic.shapes``); the camera of azimuth 0
sits on +X, so azimuth 0 sees the front and azimuth 180 the back, which is
3D-LMNet's phi_o = 180 degrees (``lmnet_lib.paper.RELEASED``), the back view.
``tests/test_frames.py`` checks it on the synthetic renderings (the seat's
front edge is nearer the azimuth-0 camera than the top of the backrest).
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
from scipy import ndimage

from lmnet_lib.data import (
    POINT_CLOUD_SIZES,
    R2N2_METADATA_FOV,
    VIEW_ANGLE,
    camera_position,
    load_points,
    load_rendering_metadata,
    load_split,
    point_cloud_path,
    read_renderings_list,
    read_rgba,
    rendering_dir,
)
from lmnet_lib.geometry import rotation_matrix, sample_surface
from lmnet_lib.pix3d import read_mask
from lmnet_lib.pix3d_records import (
    PAPER_CATEGORIES,
    PIX3D_TO_SHAPENET,
    Pix3DRecord,
    load_records,
    project,
    read_json_list,
)
from lmnet_lib.utils.cli import EXIT_OK, DataError, DataFileNotFound, one_line
from lmnet_lib.utils.cli import report as report_error
from lmnet_lib.utils.fileio import read_obj
from lmnet_lib.utils.validation import check_positive_int, check_seed


class FrameError(DataError):
    """The clouds' frame does not match the images' (a ValueError; a data problem, exit status 1).

    ``.report`` holds the report of the check that failed (what
    ``format_frame_report`` prints), or None.
    """

    def __init__(self, message: str, report: dict | None = None):
        super().__init__(message)
        self.report = report


# --------------------------------------------------------------------------- #
# Thresholds (how they were chosen: see each comment)
# --------------------------------------------------------------------------- #

# The views checked: nearest these azimuths (degrees), the front and the back view.
CHECK_AZIMUTHS = (0.0, 180.0)

# The azimuth whose camera sees the object's front (see the module docstring).
FRONT_AZIMUTH = 0.0

# Splat radius (pixels, 137 px images) of the closing that turns projected points
# into a silhouette. The points of a 2048 (1024) cloud of a ShapeNet-sized object
# lie a few pixels apart in the image; a dilation by 3 px joins them, filling the
# holes closes the outline, and the erosion by 3 px takes back the widening. 2 px
# and 4 px gave the same decisions on the synthetic set (identity IoU within 0.01).
SPLAT_RADIUS = 3

# The unrotated cloud's silhouette must overlap the rendering's mask with at least
# this IoU (mean over the views). Measured on the 70 models of the synthetic "tiny"
# preset: min 0.68 (2048 points; 0.66 with 1024), median 0.93. 0.5 leaves room for
# real ShapeNet models' thin parts (legs a pixel or two wide, which the closing
# widens) while a cloud at the wrong scale or offset (half size: IoU <= 0.25) or
# seen through the wrong camera (fov 25 instead of 49: a silhouette 2.3 times as
# wide) stays far below. It is not what tells rotations apart: TIE_TOLERANCE is.
MIN_IOU = 0.5

# No rotated cloud may fit better than the unrotated one by more than this IoU.
# Measured on the same 70 models, the gap (best rotation - unrotated) is
# bimodal: models symmetric under a rotation (tables and benches under 180
# degrees about Y, round lamps under any turn about Y) tie within 0.009, and every
# other rotation fits worse by at least 0.088. 0.04 sits between the two; a
# rotation a model ties with is not held against the frame (the model cannot
# tell), and the report lists the rotations no checked model could rule out.
TIE_TOLERANCE = 0.04

# The candidate rotations of the cloud (axis, degrees), applied as p' = R p.
CANDIDATES = {
    "none": None,
    "Y90": ("y", 90.0),
    "Y180": ("y", 180.0),
    "Y270": ("y", 270.0),
    "X90": ("x", 90.0),
    "X-90": ("x", -90.0),
    "Z90": ("z", 90.0),
    "Z-90": ("z", -90.0),
}

# Pix3D: the share of the model's surface points that land on the mask, among
# those the record's camera puts inside the photo (a truncated photo cuts part of
# the object off). Measured on the three records of the real sample (one
# truncated, one slightly occluded): 0.995, 0.998, 1.000; a model turned 90
# degrees about its up axis gets 0.66-0.70. 0.8 allows for masks drawn by hand
# and models aligned by hand around thin parts.
MIN_ON_MASK = 0.8

# Pix3D: the share of those points that must fall inside the photo at all. The
# sample: 0.993 (the truncated record) and 1.0; the synthetic Pix3D's truncated
# records keep about 0.8. Below a half it is not a truncated photo but a camera
# that does not look at the model.
MIN_INSIDE = 0.5

# Pix3D: after the frame change, the camera's image-up must have at least this Y
# component in the ShapeNet frame. A camera looking down at elevation e with no
# roll has cos(e): 0.3 admits photos taken from up to 72 degrees above. Measured on
# the sample: 0.91-0.96; with the released code's rotation (reference_rotation,
# which lays the object on its side): -0.26 to 0.00.
MIN_UP_Y = 0.3

# Pix3D: a camera more than this many degrees of azimuth from FRONT_AZIMUTH is
# behind the object. Photos of furniture are taken from the front half (the
# sample's: -54 to -4 degrees), but a few are taken from behind, so the check
# fails only when more than half of the checked records' cameras are behind.
FRONT_TOLERANCE = 90.0

# Pix3D: the checked cameras' mean azimuth (the circular mean) must lie within
# this many degrees of FRONT_AZIMUTH. A frame change turned 90 degrees about the
# up axis keeps up +Y and can leave every camera within FRONT_TOLERANCE (a photo
# at azimuth -40 becomes one at +50), so the per-record test alone cannot see it;
# but the photos then centre on a side instead of on the front. 45 degrees is
# half-way between the front and a side: the mean is nearer the front than any
# 90-degree turn of it. Measured on the real sample (3 beds, cameras at -54 to
# -4): -32.4; the model turned 90 degrees about up either way: 57.6 or -122.4.
# Only about 13 degrees separate the right frame from the turned one there, so
# the check reads 6 records by default. A dataset whose photos really are all
# taken from one side passes with --skip-frame-check.
FRONT_MEAN_TOLERANCE = 45.0

# Pix3D: surface points sampled on model.obj for the projection (seeded).
PIX3D_POINTS = 4096


# --------------------------------------------------------------------------- #
# The rendering camera
# --------------------------------------------------------------------------- #


def view_angle(fov: float) -> float:
    """The vertical view angle (degrees) that a metadata line's fov column stands for.

    Args:
        fov: column 5 of ``rendering_metadata.txt``.

    Returns:
        ``VIEW_ANGLE`` (49.13) when the file says 25, as every real 3D-R2N2 file
        does (the images were rendered with a 35 mm lens on a 32 mm sensor, see
        ``lmnet_lib.synthetic.render``); the column itself otherwise (the
        synthetic files write the angle they were rendered with).
    """
    return VIEW_ANGLE if math.isclose(fov, R2N2_METADATA_FOV, abs_tol=1e-6) else float(fov)


def project_to_rendering(points, azimuth: float, elevation: float, distance_ratio: float, fov: float, size: int = 137):
    """Pixel coordinates of object-frame points in a 3D-R2N2 rendering.

    Args:
        points: (N, 3) in the object frame.
        azimuth, elevation: degrees (``data.camera_position``).
        distance_ratio: the metadata's ratio (distance = ratio x 1.75).
        fov: the vertical view angle in degrees (``view_angle`` of the column).
        size: the image side in pixels.

    Returns:
        (uv (N, 2) float64, in_front (N,) bool). u grows to the right, v
        downwards; pixel (row i, column j) covers [j, j + 1) x [i, i + 1).
        Points at or behind the camera have in_front False.

    The camera of ``synthetic.render.Renderer``: at C looking at the origin,
    up +Y (VTK: right = forward x up), perspective with the vertical view angle
    ``fov``; the image centre is at (size / 2, size / 2).
    """
    points = np.asarray(points, dtype=np.float64)
    centre = camera_position(azimuth, elevation, distance_ratio)
    forward = -centre / np.linalg.norm(centre)
    right = np.cross(forward, [0.0, 1.0, 0.0])
    right /= np.linalg.norm(right)
    up = np.cross(right, forward)
    relative = points - centre
    depth = relative @ forward
    in_front = depth > 1e-9
    depth = np.where(in_front, depth, 1.0)  # no division by zero; these points are dropped anyway
    focal = (size / 2) / math.tan(math.radians(fov) / 2)
    u = size / 2 + focal * (relative @ right) / depth
    v = size / 2 - focal * (relative @ up) / depth
    return np.stack([u, v], axis=1), in_front


def _pixels(uv: np.ndarray, valid: np.ndarray, shape) -> tuple:
    """(rows, columns) of the points that land inside an image of ``shape``."""
    height, width = shape
    columns, rows = np.floor(uv[:, 0]).astype(np.int64), np.floor(uv[:, 1]).astype(np.int64)
    inside = valid & (columns >= 0) & (columns < width) & (rows >= 0) & (rows < height)
    return rows[inside], columns[inside]


def share_on_mask(uv: np.ndarray, mask: np.ndarray, valid: np.ndarray | None = None) -> float:
    """The share of projected points that land on the mask.

    Args:
        uv: (N, 2) pixel coordinates.
        mask: (H, W) bool.
        valid: (N,) bool, False for points that cannot be seen (behind the
            camera); None: all.

    Returns:
        float in [0, 1]; points outside the image or not valid count as off.
    """
    valid = np.ones(len(uv), dtype=bool) if valid is None else valid
    rows, columns = _pixels(uv, valid, mask.shape)
    return float(mask[rows, columns].sum() / max(len(uv), 1))


def point_silhouette(uv: np.ndarray, shape, valid: np.ndarray | None = None, radius: int = SPLAT_RADIUS) -> np.ndarray:
    """The silhouette (H, W) bool of projected points: splat, close, fill.

    Args:
        uv: (N, 2) pixel coordinates.
        shape: (H, W) of the image.
        valid: (N,) bool or None, as in ``share_on_mask``.
        radius: the closing's disk radius in pixels (``SPLAT_RADIUS``).
    """
    valid = np.ones(len(uv), dtype=bool) if valid is None else valid
    pad = radius + 1  # so that the erosion does not eat silhouettes that touch the border
    image = np.zeros((shape[0] + 2 * pad, shape[1] + 2 * pad), dtype=bool)
    rows, columns = _pixels(uv, valid, shape)
    image[rows + pad, columns + pad] = True
    y, x = np.mgrid[-radius : radius + 1, -radius : radius + 1]
    disk = x**2 + y**2 <= radius**2
    image = ndimage.binary_dilation(image, disk)
    image = ndimage.binary_fill_holes(image)
    image = ndimage.binary_erosion(image, disk)
    return image[pad:-pad, pad:-pad]


def iou(a: np.ndarray, b: np.ndarray) -> float:
    """Intersection over union of two boolean masks of the same shape (0 when both are empty)."""
    union = np.logical_or(a, b).sum()
    return float(np.logical_and(a, b).sum() / union) if union else 0.0


def candidate_rotation(name: str) -> np.ndarray:
    """The (3, 3) matrix (column vectors) of a key of ``CANDIDATES``."""
    spec = CANDIDATES[name]
    return np.eye(3) if spec is None else rotation_matrix(*spec)


def describe_rotation(name: str) -> str:
    """'90 degrees about Y (up)' for 'Y90'; 'none' for 'none'."""
    spec = CANDIDATES[name]
    if spec is None:
        return "none"
    axis, degrees = spec
    return f"{degrees:g} degrees about {axis.upper()}{' (up)' if axis == 'y' else ''}"


# --------------------------------------------------------------------------- #
# ShapeNet layout
# --------------------------------------------------------------------------- #


def _check_folder(path, name: str) -> Path:
    path = Path(path)
    if not path.exists():
        raise DataFileNotFound(f"{name}: {path} does not exist; expected a dataset folder")
    if not path.is_dir():
        raise DataError(f"{name}: {path} is a file; expected a dataset folder")
    return path


def choose_models(split_models: dict, n_models: int, seed: int) -> list:
    """``n_models`` (synset, model_id) spread over the categories, the same for the same seed.

    Args:
        split_models: {synset: [model ids]} (``data.load_split``).
        n_models: how many (all there are when fewer).
        seed: the seed of the order.

    Returns:
        list of (synset, model_id): the categories take turns (in a seeded
        order), each giving its models in a seeded order.
    """
    rng = np.random.default_rng(seed)
    synsets = sorted(split_models)
    synsets = [synsets[i] for i in rng.permutation(len(synsets))]
    queues = {s: [split_models[s][i] for i in rng.permutation(len(split_models[s]))] for s in synsets}
    chosen, position = [], 0
    while len(chosen) < n_models and any(position < len(q) for q in queues.values()):
        for synset in synsets:
            if position < len(queues[synset]) and len(chosen) < n_models:
                chosen.append((synset, queues[synset][position]))
        position += 1
    return chosen


def _nearest_view(azimuths: np.ndarray, target: float) -> int:
    return int(np.argmin(np.abs((azimuths - target + 180.0) % 360.0 - 180.0)))


def _cloud_path(root: Path, synset: str, model_id: str) -> tuple:
    # The denser cloud when there is one: its silhouette closes with less splatting.
    for size in sorted(POINT_CLOUD_SIZES, reverse=True):
        path = point_cloud_path(root, synset, model_id, size)
        if path.is_file():
            return path, size
    expected = ", ".join(str(point_cloud_path(root, synset, model_id, s)) for s in POINT_CLOUD_SIZES)
    raise DataFileNotFound(f"{expected}: no point cloud found for model {synset}/{model_id}")


def score_model(root, synset: str, model_id: str) -> dict:
    """Scores of one model's cloud, unrotated and under each of ``CANDIDATES``.

    Args:
        root: the dataset folder.
        synset, model_id: the model.

    Returns:
        {"synset", "model_id", "cloud": path, "views": [{"view", "azimuth",
        "image"}, ...], "scores": {candidate: {"iou": mean over the views,
        "on_mask": mean over the views, "per_view": [iou per view]}}, "best":
        the candidate with the highest IoU ("none" included), "best_rotated":
        the rotation with the highest IoU, "margin": IoU unrotated - IoU of
        best_rotated (negative when a rotation fits better)}.
    """
    root = Path(root)
    folder = rendering_dir(root, synset, model_id)
    names = read_renderings_list(folder / "renderings.txt")
    metadata = load_rendering_metadata(folder / "rendering_metadata.txt", n_views=len(names))
    path, size = _cloud_path(root, synset, model_id)
    cloud = load_points(path, size).astype(np.float64)
    views = sorted({_nearest_view(metadata[:, 0], target) for target in CHECK_AZIMUTHS})
    masks = [read_rgba(folder / names[v])[:, :, 3] > 0 for v in views]  # the object: alpha > 0
    scores = {}
    for name in CANDIDATES:
        points = cloud @ candidate_rotation(name).T
        ious, on_mask = [], []
        for view, mask in zip(views, masks):
            azimuth, elevation, _, ratio, fov = metadata[view]
            uv, valid = project_to_rendering(points, azimuth, elevation, ratio, view_angle(fov), size=mask.shape[0])
            ious.append(iou(point_silhouette(uv, mask.shape, valid), mask))
            on_mask.append(share_on_mask(uv, mask, valid))
        scores[name] = {"iou": float(np.mean(ious)), "on_mask": float(np.mean(on_mask)), "per_view": ious}
    rotated = max((n for n in CANDIDATES if n != "none"), key=lambda n: scores[n]["iou"])
    return {
        "synset": synset,
        "model_id": model_id,
        "cloud": str(path),
        "views": [{"view": v, "azimuth": float(metadata[v, 0]), "image": str(folder / names[v])} for v in views],
        "scores": scores,
        "best": max(CANDIDATES, key=lambda n: scores[n]["iou"]),
        "best_rotated": rotated,
        "margin": scores["none"]["iou"] - scores[rotated]["iou"],
    }


def _model_problem(root: Path, model: dict) -> str | None:
    """The one-line error for a model that fails, or None."""
    scores = model["scores"]
    unrotated = scores["none"]
    rotated = model["best_rotated"]
    better = scores[rotated]["iou"] > unrotated["iou"] + TIE_TOLERANCE
    if not better and unrotated["iou"] >= MIN_IOU:
        return None
    # Name the view where the problem shows most.
    if better:
        gaps = np.subtract(scores[rotated]["per_view"], unrotated["per_view"])
        view = model["views"][int(np.argmax(gaps))]
    else:
        view = model["views"][int(np.argmin(unrotated["per_view"]))]
    where = (
        f"{root}: model {model['synset']}/{model['model_id']}, view {view['view']} "
        f"(azimuth {view['azimuth']:.1f}, {view['image']}): expected the clouds' frame to match the renderings"
    )
    views = " and ".join(str(v["view"]) for v in model["views"])
    if better:
        return (
            f"{where}; the cloud rotated by {describe_rotation(rotated)} fits better: silhouette IoU "
            f"{scores[rotated]['iou']:.2f} vs {unrotated['iou']:.2f} unrotated (mean over views {views}; "
            f"tolerance {TIE_TOLERANCE})"
        )
    return (
        f"{where} (silhouette IoU >= {MIN_IOU}); got IoU {unrotated['iou']:.2f} unrotated (mean over views {views}), "
        f"{unrotated['on_mask']:.2f} of the points on the mask, and no rotation fits better "
        f"(best: {describe_rotation(rotated)}, IoU {scores[rotated]['iou']:.2f}): wrong scale, offset or camera?"
    )


def check_shapenet_frames(data_root, split: str = "val", n_models: int = 3, seed: int = 0) -> dict:
    """Check that a ShapeNet-layout dataset's clouds are in its renderings' frame.

    Args:
        data_root: the dataset folder (ShapeNetRendering/, ShapeNet_pointclouds/, splits/).
        split: the split whose models are checked.
        n_models: how many models (spread over the categories; all when the
            split has fewer).
        seed: which models (the same seed, the same models).

    Returns:
        {"kind": "shapenet", "data_root", "split", "models": [``score_model``
        dicts], "undecided": [candidates that no checked model fits worse
        than the unrotated cloud by more than ``TIE_TOLERANCE``: the checked
        models are symmetric under them], "thresholds": {...}, "passed": True}.

    Raises:
        FrameError (a ValueError) naming the folder, the model and the view,
        when a rotation fits better than the unrotated cloud by more than
        ``TIE_TOLERANCE``, or the unrotated cloud's IoU is below ``MIN_IOU``;
        ``.report`` holds the report. DataError / DataFileNotFound for a
        missing folder or file.
    """
    root = _check_folder(data_root, "data_root")
    n_models = check_positive_int(n_models, "n_models")
    seed = check_seed(seed)
    if not isinstance(split, str) or not split:
        raise ValueError(f"split: expected a split name such as 'val', got {split!r}")
    chosen = choose_models(load_split(root, split), n_models, seed)
    models = [score_model(root, synset, model_id) for synset, model_id in chosen]
    undecided = [
        n
        for n in CANDIDATES
        if n != "none" and all(m["scores"]["none"]["iou"] - m["scores"][n]["iou"] <= TIE_TOLERANCE for m in models)
    ]
    report = {
        "kind": "shapenet",
        "data_root": str(root),
        "split": split,
        "models": models,
        "undecided": undecided,
        "thresholds": {"min_iou": MIN_IOU, "tie_tolerance": TIE_TOLERANCE},
    }
    problems = [p for p in (_model_problem(root, m) for m in models) if p]
    report["passed"] = not problems
    if problems:
        more = f" ({len(problems)} of {len(models)} checked models fail)" if len(problems) > 1 else ""
        raise FrameError(problems[0] + more, report)
    return report


# --------------------------------------------------------------------------- #
# Pix3D
# --------------------------------------------------------------------------- #


def _check_rotation(rotation) -> np.ndarray:
    rotation = np.asarray(rotation, dtype=np.float64)
    if rotation.shape != (3, 3) or not np.isfinite(rotation).all():
        raise ValueError(f"rotation: expected a (3, 3) matrix of finite numbers, got shape {rotation.shape}")
    if not np.allclose(rotation @ rotation.T, np.eye(3), atol=1e-6):
        raise ValueError("rotation: expected an orthonormal (3, 3) matrix (a rotation), got one with R R^T != I")
    return rotation


def choose_records(records, n_records: int) -> list:
    """``n_records`` records spread over the categories, the easiest to check first.

    Args:
        records: Pix3DRecord list.
        n_records: how many (all when fewer).

    Returns:
        list of Pix3DRecord: the paper's categories first, then the others
        (sorted); they take turns, each giving its records that are neither
        truncated nor occluded first, then the others, in json order.
    """
    by_category = {}
    for record in records:
        by_category.setdefault(record.category, []).append(record)
    order = [c for c in PAPER_CATEGORIES if c in by_category] + sorted(set(by_category) - set(PAPER_CATEGORIES))
    queues = [
        sorted(by_category[c], key=lambda r: (r.truncated or r.occluded or r.slightly_occluded, r.index)) for c in order
    ]
    chosen, position = [], 0
    while len(chosen) < n_records and any(position < len(q) for q in queues):
        for queue in queues:
            if position < len(queue) and len(chosen) < n_records:
                chosen.append(queue[position])
        position += 1
    return chosen


def _all_records(root: Path) -> list:
    """Every well-formed record of root/pix3d.json, of any category and flag."""
    raws = read_json_list(root / "pix3d.json")
    categories = sorted({r["category"] for r in raws if isinstance(r, dict) and isinstance(r.get("category"), str)})
    return list(load_records(root, categories=categories, strict=False, drop_flags=()))


def camera_angles(centre: np.ndarray) -> tuple:
    """(azimuth, elevation) in degrees of a camera centre in the ShapeNet frame.

    The inverse of ``data.camera_position``: azimuth =
    atan2(z, x) in (-180, 180], elevation = asin(y / |C|).
    """
    azimuth = math.degrees(math.atan2(centre[2], centre[0]))
    elevation = math.degrees(math.asin(np.clip(centre[1] / np.linalg.norm(centre), -1.0, 1.0)))
    return azimuth, elevation


def degrees_off_front(azimuth: float) -> float:
    """How far an azimuth (degrees) lies from ``FRONT_AZIMUTH``, the wrapped difference, in [0, 180]."""
    return abs((azimuth - FRONT_AZIMUTH + 180.0) % 360.0 - 180.0)


def score_record(root, record: Pix3DRecord, rotation=PIX3D_TO_SHAPENET) -> dict:
    """The checks of one Pix3D record.

    Args:
        root: the Pix3D folder.
        record: a Pix3DRecord.
        rotation: (3, 3) Pix3D model frame -> ShapeNet frame, column vectors.

    Returns:
        {"index", "img", "category", "inside": the share of ``PIX3D_POINTS``
        surface points of model.obj that the record's camera puts inside the
        photo, "on_mask": the share of those that land on the mask, "azimuth",
        "elevation": the camera in the ShapeNet frame (degrees), "up_y": the Y
        component of the camera's image-up in the ShapeNet frame, "front":
        the camera within ``FRONT_TOLERANCE`` of ``FRONT_AZIMUTH``}.
    """
    root = Path(root)
    rotation = _check_rotation(rotation)
    name = f"record {record.index} (img {record.img!r})"
    model, mask_path = root / record.model, root / record.mask
    for path in (model, mask_path):
        if not path.is_file():
            raise DataFileNotFound(f"{root}: {name}: {path} does not exist")
    points = sample_surface(read_obj(model), PIX3D_POINTS, seed=0)
    mask = read_mask(mask_path)
    width, height = record.img_size
    if mask.shape != (height, width):
        raise DataError(
            f"{root}: {name}: mask {mask_path} is {mask.shape[1]}x{mask.shape[0]}, expected {width}x{height}"
        )
    uv = project(points, record)
    in_front = (points @ record.rot_mat.T + record.trans_mat)[:, 2] > 0
    rows, columns = _pixels(uv, in_front, mask.shape)
    centre = rotation @ (-record.rot_mat.T @ record.trans_mat)  # the camera centre, model -> ShapeNet frame
    up = rotation @ record.rot_mat[1]  # the camera's y axis (image up), model -> ShapeNet frame
    azimuth, elevation = camera_angles(centre)
    return {
        "index": record.index,
        "img": record.img,
        "category": record.category,
        "inside": len(rows) / len(points),
        "on_mask": float(mask[rows, columns].mean()) if len(rows) else 0.0,
        "azimuth": azimuth,
        "elevation": elevation,
        "up_y": float(up[1]),
        "front": bool(degrees_off_front(azimuth) <= FRONT_TOLERANCE),
    }


def mean_azimuth(azimuths) -> float:
    """The circular mean of azimuths in degrees, in (-180, 180]: the direction of the mean unit vector (-179 and
    179 average to 180, not to 0)."""
    radians = np.radians(np.asarray(azimuths, dtype=np.float64))
    return math.degrees(math.atan2(np.sin(radians).mean(), np.cos(radians).mean()))


def check_pix3d_frames(root, records=None, n_records: int = 6, rotation=PIX3D_TO_SHAPENET) -> dict:
    """Check Pix3D's cameras and the frame change to ShapeNet on a few records.

    Args:
        root: the Pix3D folder (pix3d.json, img/, mask/, model/).
        records: Pix3DRecord list to choose from; None: every well-formed
            record of pix3d.json (any category, truncated and occluded too).
        n_records: how many records are checked (``choose_records``).
        rotation: (3, 3) Pix3D model frame -> ShapeNet frame for column
            vectors; default ``PIX3D_TO_SHAPENET``.

    Returns:
        {"kind": "pix3d", "root", "records": [``score_record`` dicts],
        "rotation": the matrix as nested lists, "thresholds": {...},
        "passed": True}.

    Raises:
        FrameError (a ValueError) naming the record: the projected model
        falls outside the photo (share inside < ``MIN_INSIDE``) or misses
        the mask (share on it < ``MIN_ON_MASK``: the camera fields or the
        model do not belong together), up is not +Y after the frame change
        (``up_y < MIN_UP_Y``: the rotation tips the object over), more than
        half of the checked cameras are behind the object (the rotation turns
        the front away from azimuth ``FRONT_AZIMUTH``), or the cameras' mean
        azimuth is more than ``FRONT_MEAN_TOLERANCE`` from the front (the
        rotation turns the front to a side). ``.report`` holds the report,
        with "mean_azimuth".
    """
    root = _check_folder(root, "root")
    n_records = check_positive_int(n_records, "n_records")
    rotation = _check_rotation(rotation)
    if records is None:
        records = _all_records(root)
    records = list(records)
    if not all(isinstance(r, Pix3DRecord) for r in records):
        raise ValueError("records: expected Pix3DRecord objects (pix3d_records.load_records), or None")
    if not records:
        raise DataError(f"{root}: records: no Pix3D record to check")
    scores = [score_record(root, record, rotation) for record in choose_records(records, n_records)]
    report = {
        "kind": "pix3d",
        "root": str(root),
        "records": scores,
        "rotation": rotation.tolist(),
        "thresholds": {
            "min_on_mask": MIN_ON_MASK,
            "min_inside": MIN_INSIDE,
            "min_up_y": MIN_UP_Y,
            "front_azimuth": FRONT_AZIMUTH,
            "front_tolerance": FRONT_TOLERANCE,
            "front_mean_tolerance": FRONT_MEAN_TOLERANCE,
        },
        "mean_azimuth": mean_azimuth([score["azimuth"] for score in scores]),
    }

    report["passed"] = False  # until every check below has passed

    def name(score):
        return f"{root}: record {score['index']} (img {score['img']!r})"

    for score in scores:
        if score["inside"] < MIN_INSIDE or score["on_mask"] < MIN_ON_MASK:
            raise FrameError(
                f"{name(score)}: expected the model projected with the record's camera to land on the mask "
                f"(share inside the photo >= {MIN_INSIDE}, share of those on the mask >= {MIN_ON_MASK}), got "
                f"{score['inside']:.2f} inside and {score['on_mask']:.2f} on the mask: rot_mat, trans_mat, "
                "focal_length or the model do not match the photo",
                report,
            )
    for score in scores:
        if score["up_y"] < MIN_UP_Y:
            raise FrameError(
                f"{name(score)}: expected up to be +Y after the frame change to ShapeNet (the camera's image-up "
                f"with Y component >= {MIN_UP_Y}), got {score['up_y']:.2f}: the rotation tips the object over "
                f"(camera at azimuth {score['azimuth']:.1f}, elevation {score['elevation']:.1f})",
                report,
            )
    behind = [s for s in scores if not s["front"]]
    if 2 * len(behind) > len(scores):
        first = behind[0]
        raise FrameError(
            f"{name(first)}: expected the camera, which photographs the front, near azimuth {FRONT_AZIMUTH:g} "
            f"(the ShapeNet front, within {FRONT_TOLERANCE:g} degrees) after the frame change, got azimuth "
            f"{first['azimuth']:.1f}; {len(behind)} of {len(scores)} checked cameras are behind the object: the "
            "rotation turns the front away",
            report,
        )
    if degrees_off_front(report["mean_azimuth"]) > FRONT_MEAN_TOLERANCE:
        raise FrameError(
            f"{root}: records {', '.join(str(s['index']) for s in scores)}: expected the cameras, which photograph "
            f"the front, to centre on azimuth {FRONT_AZIMUTH:g} after the frame change (their mean within "
            f"{FRONT_MEAN_TOLERANCE:g} degrees), got a mean azimuth of {report['mean_azimuth']:.1f}: the rotation "
            "turns the front to a side (about 90 degrees about the up axis); if these photos really are all taken "
            "from one side, skip the check (--skip-frame-check)",
            report,
        )
    report["passed"] = True
    return report


# --------------------------------------------------------------------------- #
# Printing
# --------------------------------------------------------------------------- #


def format_frame_report(report: dict) -> str:
    """A few plain lines for a report of ``check_shapenet_frames`` or ``check_pix3d_frames``."""
    lines = []
    if report.get("kind") == "shapenet":
        lines.append(f"frame check: {len(report['models'])} {report['split']} model(s) of {report['data_root']}")
        for model in report["models"]:
            unrotated, rotated = model["scores"]["none"], model["scores"][model["best_rotated"]]
            views = ", ".join(f"{v['view']} (azimuth {v['azimuth']:.0f})" for v in model["views"])
            lines.append(
                f"  {model['synset']}/{model['model_id']}, views {views}: IoU {unrotated['iou']:.2f} unrotated, "
                f"{unrotated['on_mask']:.2f} of the points on the mask; best rotation "
                f"{describe_rotation(model['best_rotated'])}: IoU {rotated['iou']:.2f}"
            )
        if report["undecided"] and report.get("passed"):
            names = ", ".join(describe_rotation(n) for n in report["undecided"])
            lines.append(f"  note: no checked model tells the frame from a rotation by {names} (symmetric models)")
        if report.get("passed"):
            lines.append(
                f"frames OK: the clouds' frame matches the renderings (IoU >= {MIN_IOU}, "
                f"no rotation better by more than {TIE_TOLERANCE})"
            )
        else:
            lines.append("frames WRONG: see the error")
    elif report.get("kind") == "pix3d":
        lines.append(f"frame check: {len(report['records'])} Pix3D record(s) of {report['root']}")
        for score in report["records"]:
            lines.append(
                f"  record {score['index']} ({score['img']}): {score['on_mask']:.2f} of the model on the mask "
                f"({score['inside']:.2f} inside the photo); "
                f"camera in the ShapeNet frame: azimuth {score['azimuth']:.1f}, elevation {score['elevation']:.1f}, "
                f"image-up Y {score['up_y']:.2f}{'' if score['front'] else ' (behind the object)'}"
            )
        if "mean_azimuth" in report:
            lines.append(f"  the cameras' mean azimuth: {report['mean_azimuth']:.1f}")
        if report.get("passed"):
            lines.append(
                f"frames OK: up is +Y and the cameras face the front (azimuth {FRONT_AZIMUTH:g}) in the ShapeNet frame"
            )
        else:
            lines.append("frames WRONG: see the error")
    else:
        raise ValueError(
            f"report: expected a report of check_shapenet_frames or check_pix3d_frames, got {report!r:.80}"
        )
    return "\n".join(lines)


def run_frame_check(check, root) -> int:
    """A frame check as a command line runs it (``data_scripts/prepare_*.py``): print its report, and return the exit
    status, 0 or 1 (a data problem) after the one-line error.

    Args:
        check: ``check_shapenet_frames`` or ``check_pix3d_frames``.
        root: the dataset folder.
    """
    try:
        print(format_frame_report(check(root)))
    except FrameError as error:
        if error.report is not None:
            print(format_frame_report(error.report))
        return report_error(error)
    except (ValueError, OSError) as error:  # a file only the check reads (an image, a mask) is damaged
        return report_error(DataError(one_line(error)))
    return EXIT_OK
