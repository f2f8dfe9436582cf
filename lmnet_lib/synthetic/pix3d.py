"""A synthetic Pix3D: photo-like images of procedural furniture, in Pix3D's format.

Real Pix3D (3.6 GB) is not always at hand, so the course makes a small
stand-in that ``lmnet_lib.pix3d`` reads exactly like the real one::

    OUT/pix3d.json                               the records (real format)
    OUT/img/<cat>/0001.png|jpg                   photos, W in [320, 640], not square
    OUT/mask/<cat>/0001.png                      0/255 silhouettes
    OUT/model/<cat>/<name>/model.obj             the model, in Pix3D's model frame
    OUT/model/<cat>/<name>/3d_keypoints.txt      the 8 corners of its bounding box
    OUT/model/<cat>/<name>/voxel.mat             128^3 surface occupancy ("voxel")
    OUT/.pix3d_synthetic.json                    settings + sha256 of every file

Each record: a shape from ``lmnet_lib.synthetic.shapes`` (chairs, sofas, tables, in our
ShapeNet frame: Y up, front +X) is turned into Pix3D's model frame with the
inverse of ``pix3d_records.PIX3D_TO_SHAPENET`` (so ``pix3d.ground_truth`` recovers our
frame), then photographed with a Pix3D camera: a random pose (front-ish
azimuth, elevation 5-35 degrees), focal length 28-45 mm on a 32 mm sensor, a
small in-plane rotation, random lights, over a textured wall and floor
(numpy textures: wood-like stripes, checker, noise).

Camera (the convention ``pix3d_records.project`` uses, checked on real Pix3D):
``rot_mat = Rz(inplane_rotation) @ R_pan @ R_look`` where R_look looks from
``cam_position`` at the model's origin (camera axes x left, y up, z forward),
R_pan turns the camera about its y axis (only for truncated records, to push
the object over the image border); ``trans_mat = -rot_mat @ cam_position``.
(Real Pix3D cameras do not look exactly at the origin, so for real records
``inplane_rotation`` is not exactly recoverable this way; ours is exact.)

Flags. About a third of the records are made to be dropped by the paper's
filter: ``truncated`` (the camera is panned so that the object crosses the
left or right image border; the flag is computed from the mask touching the
border), ``occluded`` (a box drawn in front of 20-45% of the object) and
``slightly_occluded`` (3-15%). Masks are the full silhouette of the model
(the projection of model.obj), occluded part included, so an occluder shows
up inside the masked image: the reason the paper drops those records.

Seeded and idempotent: the same settings give the same files; a re-run over a
complete folder checks the hashes and writes nothing; a folder holding other
settings, or a pix3d.json that is not ours, is refused (``force`` replaces a
set made with other settings). Every file is written
atomically, the marker last.
"""

from __future__ import annotations

import hashlib
import io
import json
import math
from pathlib import Path

import numpy as np
import pyvista as pv
import scipy.io
from PIL import Image

from lmnet_lib.geometry import rotation_matrix, sample_surface
from lmnet_lib.pix3d_records import PAPER_CATEGORIES, PIX3D_TO_SHAPENET, SENSOR_WIDTH_MM, project_points
from lmnet_lib.synthetic.render import use_headless_vtk
from lmnet_lib.synthetic.shapes import make_shape
from lmnet_lib.utils.fileio import obj_text, png_bytes, sha256_file, write_bytes_atomic, write_text_atomic
from lmnet_lib.utils.validation import check_positive_int

MARKER = ".pix3d_synthetic.json"
OBJ_HEADER = "# lmnet_lib.synthetic.pix3d: a procedural model in Pix3D's model frame"  # model.obj's first line
VERSION = 2  # 2: shapes.PALETTE without colours near black (as shapenet.FORMAT_VERSION 2)
WIDTH_RANGE = (320, 640)
ASPECT_RANGE = (0.62, 0.9)  # H / W
FOCAL_RANGE_MM = (28.0, 45.0)
AZIMUTH_RANGE = (-70.0, 70.0)  # degrees from the front (-Z in Pix3D's model frame)
ELEVATION_RANGE = (5.0, 35.0)
INPLANE_RANGE = (-0.1, 0.1)  # radians
FILL_RANGE = (0.55, 0.8)  # object's bounding sphere diameter / shorter image side
VOXEL_SIZE = 128

# The kind of each record cycles through this list (shifted by 2 per category,
# so that with 4 records per category every kind appears at least twice).
KINDS = ("clean", "truncated", "clean", "occluded", "clean", "slightly_occluded")
OCCLUDED_FRACTION = {"occluded": (0.2, 0.45), "slightly_occluded": (0.03, 0.15)}


def shape_seed(seed: int, category: str, index: int) -> int:
    """The seed of record ``index`` of a category (its shape, camera, textures)."""
    key = f"lmnet-pix3d-synthetic:{seed}:{category}:{index}".encode()
    return int(hashlib.sha256(key).hexdigest()[:8], 16)


def record_kind(category_index: int, index: int) -> str:
    """'clean', 'truncated', 'occluded' or 'slightly_occluded' for one record."""
    return KINDS[(index + 2 * category_index) % len(KINDS)]


# --------------------------------------------------------------------------- #
# Frames and cameras
# --------------------------------------------------------------------------- #


def shapenet_to_pix3d(vertices: np.ndarray) -> np.ndarray:
    """Our frame -> Pix3D's model frame: the inverse (transpose) of PIX3D_TO_SHAPENET. (N, 3)"""
    # p_pix3d = R.T @ p_shapenet for column vectors, i.e. rows @ R.
    return np.asarray(vertices, dtype=np.float64) @ PIX3D_TO_SHAPENET


def look_at(cam_position: np.ndarray, target=(0.0, 0.0, 0.0)) -> np.ndarray:
    """World->camera rotation (3, 3) of a camera at cam_position looking at target.

    Rows are the camera axes in world coordinates: x left, y up, z forward
    (Pix3D's camera), with the world's +Y as the up direction.
    """
    forward = np.asarray(target, dtype=np.float64) - cam_position
    forward /= np.linalg.norm(forward)
    left = np.cross([0.0, 1.0, 0.0], forward)
    left /= np.linalg.norm(left)
    up = np.cross(forward, left)
    return np.stack([left, up, forward])


def camera_for(rng: np.random.Generator, radius: float, width: int, height: int, truncated: bool) -> dict:
    """Draw a Pix3D camera: cam_position, rot_mat, trans_mat, focal_length, inplane_rotation."""
    focal_length = float(rng.uniform(*FOCAL_RANGE_MM))
    f_px = focal_length * width / SENSOR_WIDTH_MM
    azimuth = math.radians(rng.uniform(*AZIMUTH_RANGE))
    elevation = math.radians(rng.uniform(*ELEVATION_RANGE))
    fill = rng.uniform(*FILL_RANGE)
    # The bounding sphere's projected radius ~ f_px * radius / distance = fill * min(W, H) / 2.
    distance = f_px * radius / (fill * min(width, height) / 2)
    direction = np.array(
        [math.cos(elevation) * math.sin(azimuth), math.sin(elevation), -math.cos(elevation) * math.cos(azimuth)]
    )
    cam_position = distance * direction
    rotation = look_at(cam_position)
    if truncated:
        # Pan about the camera's y axis so the origin lands on the left/right border.
        side = 1.0 if rng.random() < 0.5 else -1.0
        pan = math.atan((width / 2) / f_px) * rng.uniform(0.85, 1.0)
        rotation = rotation_matrix("y", side * math.degrees(pan)) @ rotation
    inplane = float(rng.uniform(*INPLANE_RANGE))
    rotation = rotation_matrix("z", math.degrees(inplane)) @ rotation
    return {
        "cam_position": cam_position,
        "rot_mat": rotation,
        "trans_mat": -rotation @ cam_position,
        "focal_length": focal_length,
        "inplane_rotation": inplane,
    }


# --------------------------------------------------------------------------- #
# Procedural textures (numpy)
# --------------------------------------------------------------------------- #


def smooth_noise(rng: np.random.Generator, height: int, width: int, cell: int) -> np.ndarray:
    """Value noise in [0, 1], (height, width): a coarse random grid, bilinearly enlarged."""
    grid = rng.random((max(2, height // cell + 2), max(2, width // cell + 2))).astype(np.float32)
    big = Image.fromarray(grid, mode="F").resize((width, height), Image.BILINEAR)
    return np.asarray(big, dtype=np.float64)


def wood_texture(rng, height: int, width: int) -> np.ndarray:
    """Wood-like stripes: rings along one axis, warped by noise. (H, W, 3) float in [0, 1]."""
    light = np.array([0.78, 0.6, 0.4]) * rng.uniform(0.8, 1.1)
    dark = light * rng.uniform(0.45, 0.7)
    y = np.arange(height)[:, None]
    x = np.arange(width)[None, :]
    period = rng.uniform(10, 30)
    warp = 1.5 * smooth_noise(rng, height, width, 60) + 0.002 * (x - width / 2) ** 2 / max(width, 1)
    rings = 0.5 + 0.5 * np.sin(2 * np.pi * (y / period + warp))
    grain = 0.15 * smooth_noise(rng, height, width, 3)
    t = np.clip(rings**3 + grain, 0, 1)[:, :, None]
    return np.clip(light * (1 - t) + dark * t, 0, 1)


def checker_texture(rng, height: int, width: int) -> np.ndarray:
    """Tiles in two colours with a little noise. (H, W, 3) float in [0, 1]."""
    tile = int(rng.integers(16, 56))
    a, b = rng.uniform(0.2, 0.9, 3), rng.uniform(0.2, 0.9, 3)
    y, x = np.mgrid[0:height, 0:width]
    board = (((y // tile) + (x // tile)) % 2).astype(np.float64)[:, :, None]
    noise = 0.06 * (smooth_noise(rng, height, width, 4)[:, :, None] - 0.5)
    return np.clip(a * (1 - board) + b * board + noise, 0, 1)


def noise_texture(rng, height: int, width: int) -> np.ndarray:
    """Blotchy plaster/carpet-like noise in one tint. (H, W, 3) float in [0, 1]."""
    tint = rng.uniform(0.35, 0.95, 3)
    n = 0.6 * smooth_noise(rng, height, width, 24) + 0.4 * smooth_noise(rng, height, width, 3)
    return np.clip(tint * (0.75 + 0.35 * n[:, :, None]), 0, 1)


TEXTURES = {"wood": wood_texture, "checker": checker_texture, "noise": noise_texture}


def background(rng, height: int, width: int, horizon: int) -> np.ndarray:
    """A wall above ``horizon`` and a floor below, each a random texture. (H, W, 3) uint8."""
    names = sorted(TEXTURES)
    wall = TEXTURES[names[int(rng.integers(len(names)))]](rng, height, width)
    floor = TEXTURES[names[int(rng.integers(len(names)))]](rng, height, width)
    rows = np.arange(height)[:, None, None]
    image = np.where(rows < horizon, wall, floor * 0.85)
    # A soft light fall-off from a random point, like a room lamp.
    cy, cx = rng.uniform(0, height), rng.uniform(0, width)
    y, x = np.mgrid[0:height, 0:width]
    falloff = 1.0 - 0.35 * np.sqrt(((y - cy) / height) ** 2 + ((x - cx) / width) ** 2)
    return (np.clip(image * falloff[:, :, None], 0, 1) * 255).astype(np.uint8)


# --------------------------------------------------------------------------- #
# Rendering
# --------------------------------------------------------------------------- #


def render_object(
    vertices: np.ndarray,
    faces: np.ndarray,
    face_colors: np.ndarray,
    camera: dict,
    width: int,
    height: int,
    rng: np.random.Generator,
) -> np.ndarray:
    """Render the model with a Pix3D camera: (height, width, 4) uint8, alpha 0/255.

    No anti-aliasing, so alpha is exactly the silhouette (the mask).
    """
    use_headless_vtk()  # before VTK makes the window
    cells = np.hstack([np.full((len(faces), 1), 3, dtype=np.int64), faces]).ravel()
    poly = pv.PolyData(np.asarray(vertices, dtype=np.float64), cells)
    poly.cell_data["rgb"] = np.asarray(face_colors, dtype=np.uint8)[:, :3]
    plotter = pv.Plotter(off_screen=True, window_size=(width, height), lighting="none")
    try:
        plotter.set_background("black")
        plotter.add_mesh(
            poly,
            scalars="rgb",
            rgb=True,
            show_scalar_bar=False,
            smooth_shading=False,
            ambient=0.25,
            diffuse=0.75,
            specular=0.1,
            reset_camera=False,
            render=False,
        )
        # Random lights: a key light somewhere above, plus a dimmer headlight.
        key_direction = np.array([rng.uniform(-1, 1), rng.uniform(0.5, 1.5), rng.uniform(-1, 1)])
        key = pv.Light(
            position=tuple(3.0 * key_direction),
            focal_point=(0, 0, 0),
            intensity=float(rng.uniform(0.6, 1.0)),
            light_type="scene light",
        )
        key.color = tuple(np.clip(1.0 - rng.uniform(0, 0.15, 3), 0, 1))
        plotter.add_light(key)
        plotter.add_light(pv.Light(light_type="headlight", intensity=float(rng.uniform(0.3, 0.6))))
        rotation, centre = camera["rot_mat"], camera["cam_position"]
        f_px = camera["focal_length"] * width / SENSOR_WIDTH_MM
        vtk_camera = plotter.camera
        vtk_camera.position = tuple(centre)
        vtk_camera.focal_point = tuple(centre + rotation[2])  # camera z (forward) in world coordinates
        vtk_camera.up = tuple(rotation[1])  # camera y (up)
        vtk_camera.view_angle = math.degrees(2 * math.atan((height / 2) / f_px))  # vertical field of view
        plotter.renderer.ResetCameraClippingRange()
        plotter.render()
        rgba = plotter.screenshot(transparent_background=True, return_img=True)
    finally:
        plotter.close()
    return np.ascontiguousarray(rgba, dtype=np.uint8)


def add_occluder(image: np.ndarray, mask: np.ndarray, rng, fraction_range) -> tuple:
    """Draw a box in front of the object covering a fraction of its mask in fraction_range.

    Returns (image with the box, fraction of the mask covered).
    """
    height, width = mask.shape
    ys, xs = np.nonzero(mask)
    x0, x1, y0, y1 = xs.min(), xs.max() + 1, ys.min(), ys.max() + 1
    low, high = fraction_range
    colour = rng.uniform(40, 220, 3)
    from_left = rng.random() < 0.5
    covered, box = 0.0, None
    # Grow a box from a lower corner of the bbox until it covers enough of the mask.
    for step in np.linspace(0.1, 1.0, 19):
        bw, bh = int((x1 - x0) * step) + 1, int((y1 - y0) * min(1.0, 0.4 + step)) + 1
        bx0 = x0 if from_left else x1 - bw
        by0 = y1 - bh
        region = np.zeros_like(mask)
        region[by0:y1, bx0 : bx0 + bw] = True
        covered = float((mask & region).sum() / mask.sum())
        box = (bx0, by0, bx0 + bw, y1)
        if covered >= low:
            break
    if covered > high:
        # One step too far: shrink the width until under the upper limit.
        bx0, by0, bx1, by1 = box
        while covered > high and bx1 - bx0 > 1:
            bx1 -= 1 if from_left else 0
            bx0 += 0 if from_left else 1
            region = np.zeros_like(mask)
            region[by0:by1, bx0:bx1] = True
            covered = float((mask & region).sum() / mask.sum())
        box = (bx0, by0, bx1, by1)
    bx0, by0, bx1, by1 = box
    out = image.copy()
    shade = np.linspace(1.0, 0.75, by1 - by0)[:, None, None]
    out[by0:by1, bx0:bx1] = np.clip(colour * shade, 0, 255).astype(np.uint8)
    top = min(by1, by0 + max(2, (by1 - by0) // 8))
    out[by0:top, bx0:bx1] = np.clip(colour * 1.15, 0, 255).astype(np.uint8)  # the lit top face
    return out, covered


def voxel_bytes(vertices: np.ndarray, faces: np.ndarray, seed: int) -> bytes:
    """A 128^3 uint8 surface-occupancy grid as MATLAB .mat bytes (key "voxel").

    Index order (x, y, z) of the model frame over its bounding box, longest
    side = 128 cells. scipy writes the creation time into the header; we
    write a fixed header so the file is the same on every run.
    """
    points = sample_surface((vertices, faces), 60_000, seed)
    low, high = points.min(0), points.max(0)
    scale = (VOXEL_SIZE - 1) / (high - low).max()
    offset = ((VOXEL_SIZE - 1) - (high - low) * scale) / 2
    index = np.clip(np.round((points - low) * scale + offset).astype(int), 0, VOXEL_SIZE - 1)
    grid = np.zeros((VOXEL_SIZE,) * 3, dtype=np.uint8)
    grid[index[:, 0], index[:, 1], index[:, 2]] = 1
    buffer = io.BytesIO()
    scipy.io.savemat(buffer, {"voxel": grid}, do_compression=True)
    data = bytearray(buffer.getvalue())
    header = b"MATLAB 5.0 MAT-file, written by lmnet_lib.synthetic.pix3d"
    data[:116] = header.ljust(116, b" ")
    return bytes(data)


def _jpg_bytes(array: np.ndarray) -> bytes:
    buffer = io.BytesIO()
    Image.fromarray(array).save(buffer, format="JPEG", quality=92)
    return buffer.getvalue()


# --------------------------------------------------------------------------- #
# One record
# --------------------------------------------------------------------------- #


def make_record(category: str, category_index: int, index: int, seed: int) -> tuple:
    """Make record ``index`` (0-based) of a category: (json record, {relative path: bytes})."""
    record_seed = shape_seed(seed, category, index)
    rng = np.random.default_rng(record_seed)
    kind = record_kind(category_index, index)
    shape = make_shape(category, record_seed)
    vertices = shapenet_to_pix3d(shape.mesh.vertices)
    faces = np.asarray(shape.mesh.faces, dtype=np.int64)
    # Round to the 6 decimals written to model.obj, so we render what the file holds.
    vertices = np.round(vertices, 6)
    width = int(rng.integers(WIDTH_RANGE[0], WIDTH_RANGE[1] + 1))
    height = int(round(width * rng.uniform(*ASPECT_RANGE)))
    radius = float(np.linalg.norm(vertices, axis=1).max())
    camera = camera_for(rng, radius, width, height, truncated=kind == "truncated")
    rgba = render_object(vertices, faces, shape.mesh.visual.face_colors, camera, width, height, rng)
    mask = rgba[:, :, 3] > 0
    if not mask.any():
        raise ValueError(f"{category} record {index}: the object is not in the picture (seed {record_seed})")

    # Horizon (wall/floor line) above the object's lowest visible point, so it stands on the floor.
    ys = np.nonzero(mask.any(axis=1))[0]
    horizon = int(ys.max() - rng.uniform(0.15, 0.45) * (ys.max() - ys.min()))
    photo = background(rng, height, width, horizon)
    photo = np.where(mask[:, :, None], rgba[:, :, :3], photo)
    occluded_fraction = 0.0
    if kind in OCCLUDED_FRACTION:
        photo, occluded_fraction = add_occluder(photo, mask, rng, OCCLUDED_FRACTION[kind])
    photo = np.clip(photo.astype(np.float64) + rng.normal(0, 2.0, photo.shape), 0, 255).astype(np.uint8)

    name = f"{index + 1:04d}"
    model_name = f"SYNTH_{category.upper()}_{index + 1:04d}"
    extension = "png" if index % 2 == 0 else "jpg"
    img, mask_path = f"img/{category}/{name}.{extension}", f"mask/{category}/{name}.png"
    model_dir = f"model/{category}/{model_name}"
    ys, xs = np.nonzero(mask)
    bbox = [int(xs.min()), int(ys.min()), int(xs.max()) + 1, int(ys.max()) + 1]
    touches_border = bool(mask[0].any() or mask[-1].any() or mask[:, 0].any() or mask[:, -1].any())

    low, high = vertices.min(0), vertices.max(0)
    corners = np.array([[x, y, z] for x in (low[0], high[0]) for y in (low[1], high[1]) for z in (low[2], high[2])])
    keypoints = []
    pixels = project_points(corners, camera["rot_mat"], camera["trans_mat"], camera["focal_length"], (width, height))
    for (u, v), corner in zip(pixels, corners):
        in_front = (camera["rot_mat"] @ corner + camera["trans_mat"])[2] > 0
        inside = in_front and 0 <= u < width and 0 <= v < height
        keypoints.append([float(u), float(v)] if inside else [-1.0, -1.0])

    record = {
        "img": img,
        "category": category,
        "img_size": [width, height],
        "2d_keypoints": [keypoints],
        "mask": mask_path,
        "img_source": "synthetic",
        "model": f"{model_dir}/model.obj",
        "model_raw": None,
        "model_source": "synthetic",
        "3d_keypoints": f"{model_dir}/3d_keypoints.txt",
        "voxel": f"{model_dir}/voxel.mat",
        "rot_mat": camera["rot_mat"].tolist(),
        "trans_mat": camera["trans_mat"].tolist(),
        "focal_length": camera["focal_length"],
        "cam_position": camera["cam_position"].tolist(),
        "inplane_rotation": camera["inplane_rotation"],
        "truncated": touches_border,
        "occluded": kind == "occluded",
        "slightly_occluded": kind == "slightly_occluded",
        "bbox": bbox,
    }
    files = {
        img: png_bytes(photo) if extension == "png" else _jpg_bytes(photo),
        mask_path: png_bytes((mask * 255).astype(np.uint8)),
        f"{model_dir}/model.obj": obj_text(vertices, faces, header=[OBJ_HEADER]).encode(),
        f"{model_dir}/3d_keypoints.txt": "".join(f"{x:.6f} {y:.6f} {z:.6f}\n" for x, y, z in corners).encode(),
        f"{model_dir}/voxel.mat": voxel_bytes(vertices, faces, record_seed),
    }
    return record, files, {"kind": kind, "occluded_fraction": occluded_fraction, "seed": record_seed}


# --------------------------------------------------------------------------- #
# The whole set
# --------------------------------------------------------------------------- #


def _settings(per_category: int, seed: int, categories) -> dict:
    return {"version": VERSION, "per_category": per_category, "seed": seed, "categories": list(categories)}


def _remove_previous(out: Path) -> None:
    """Delete the files a previous run recorded in its marker (only those), then the marker."""
    saved = json.loads((out / MARKER).read_text(encoding="utf-8"))
    for path in saved["sha256"]:
        (out / path).unlink(missing_ok=True)
    (out / MARKER).unlink()


def _complete(out: Path, settings: dict, force: bool = False) -> bool:
    """True when OUT holds a finished set with these settings and unchanged files."""
    marker = out / MARKER
    if not marker.exists():
        if (out / "pix3d.json").exists():
            raise ValueError(
                f"out: {out} holds a pix3d.json that this generator did not finish (no {MARKER}); use an empty folder"
            )
        return False
    saved = json.loads(marker.read_text(encoding="utf-8"))
    if saved.get("settings") != settings and force:
        _remove_previous(out)
        return False
    if saved.get("settings") != settings:
        raise ValueError(
            f"out: {out} holds a synthetic Pix3D made with {saved.get('settings')}, "
            f"not {settings}; use another folder or force=True (--force)"
        )
    return all((out / path).exists() and sha256_file(out / path) == digest for path, digest in saved["sha256"].items())


def make_synthetic_pix3d(
    out, per_category: int = 4, seed: int = 0, categories=PAPER_CATEGORIES, progress: bool = False, force: bool = False
) -> Path:
    """Write the synthetic Pix3D into ``out``; return the folder.

    per_category: records (and models) per category. seed: the global seed.
    categories: any of lmnet_lib.synthetic.shapes' categories (default chair, sofa, table).
    A complete folder with the same settings is left as it is; one made with
    other settings is refused, unless ``force``, which first deletes the
    files that earlier run recorded (and nothing else).
    """
    per_category = check_positive_int(per_category, "per_category")
    seed = check_positive_int(seed, "seed", minimum=0)
    categories = [categories] if isinstance(categories, str) else list(categories)
    out = Path(out)
    settings = _settings(per_category, seed, categories)
    if _complete(out, settings, force):
        return out
    records, digests, notes = [], {}, []
    for category_index, category in enumerate(categories):
        for index in range(per_category):
            record, files, note = make_record(category, category_index, index, seed)
            for path, data in files.items():
                write_bytes_atomic(out / path, data)
                digests[path] = hashlib.sha256(data).hexdigest()
            records.append(record)
            notes.append({"img": record["img"], **note})
            if progress:
                print(f"{record['img']}: {note['kind']}", flush=True)
    pix3d_json = json.dumps(records, indent=2) + "\n"
    write_text_atomic(out / "pix3d.json", pix3d_json)
    digests["pix3d.json"] = hashlib.sha256(pix3d_json.encode()).hexdigest()
    write_text_atomic(
        out / MARKER, json.dumps({"settings": settings, "records": notes, "sha256": digests}, indent=2) + "\n"
    )
    return out
