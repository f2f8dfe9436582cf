"""Frame checks (lmnet_lib.frames): clouds against renderings, Pix3D cameras against the ShapeNet frame.

The ShapeNet side uses the session's tiny synthetic dataset (conftest.py; a
test that rewrites files works on its own copy); the Pix3D side the real
three-record sample in shared/fixtures/pix3d-sample, read in place.
"""

from __future__ import annotations

import importlib.util
import math
import shutil
from pathlib import Path

import numpy as np
import pytest

from lmnet_lib import frames, pix3d_records
from lmnet_lib.data import load_rendering_metadata, load_split, point_cloud_path, rendering_dir
from lmnet_lib.geometry import rotation_matrix
from lmnet_lib.paper import RELEASED
from lmnet_lib.synthetic.render import VIEW_ANGLE, camera_position

REPO = Path(__file__).resolve().parents[1]
SAMPLE = REPO.parent / "shared" / "fixtures" / "pix3d-sample"


def copy_dataset(source: Path, out: Path) -> Path:
    """The parts of a dataset folder the checks read, copied (the session's dataset stays untouched)."""
    for part in ("ShapeNetRendering", "ShapeNet_pointclouds", "splits"):
        shutil.copytree(source / part, out / part)
    return out


def rotate_clouds(root: Path, axis: str, degrees: float) -> None:
    """Rewrite every point cloud of the folder rotated by ``degrees`` about ``axis``."""
    rotation = rotation_matrix(axis, degrees)
    for path in (root / "ShapeNet_pointclouds").rglob("*.npy"):
        np.save(path, (np.load(path) @ rotation.T).astype(np.float32))


def load_script(name: str):
    spec = importlib.util.spec_from_file_location(name, REPO / "data_scripts" / f"{name}.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def sample_records():
    return pix3d_records.load_records(SAMPLE, categories=("bed",), drop_flags=())


# --------------------------------------------------------------------------- #
# ShapeNet layout
# --------------------------------------------------------------------------- #


def test_the_projection_lands_on_the_synthetic_silhouettes(tiny_dataset):
    report = frames.check_shapenet_frames(tiny_dataset)
    assert len(report["models"]) == 3 and len({m["synset"] for m in report["models"]}) == 3  # one per category
    for model in report["models"]:
        azimuths = np.array([v["azimuth"] for v in model["views"]])
        for target in (0.0, 180.0):  # one view per 15 degree sector: the nearest is within 15 degrees
            assert np.abs((azimuths - target + 180) % 360 - 180).min() < 15
        assert model["scores"]["none"]["on_mask"] > 0.98  # every point of the cloud falls on the rendering


def test_the_synthetic_set_passes_with_a_clear_margin(tiny_dataset):
    report = frames.check_shapenet_frames(tiny_dataset)
    assert report["passed"] and report["undecided"] == []
    for model in report["models"]:
        unrotated = model["scores"]["none"]["iou"]
        assert unrotated >= frames.MIN_IOU
        assert model["margin"] >= -frames.TIE_TOLERANCE  # no rotation fits better (a symmetric table ties)
    for name in frames.CANDIDATES:
        if name != "none":  # every wrong frame is ruled out by some model by twice the tolerance
            best = max(m["scores"]["none"]["iou"] - m["scores"][name]["iou"] for m in report["models"])
            assert best > 2 * frames.TIE_TOLERANCE, name
    text = frames.format_frame_report(report)
    assert "frames OK" in text and all(m["model_id"] in text for m in report["models"])


def test_the_same_choice_for_the_same_seed(tiny_dataset):
    first = frames.check_shapenet_frames(tiny_dataset, split="train", n_models=2, seed=3)
    again = frames.check_shapenet_frames(tiny_dataset, split="train", n_models=2, seed=3)
    assert [m["model_id"] for m in first["models"]] == [m["model_id"] for m in again["models"]]
    assert len({m["synset"] for m in first["models"]}) == 2


@pytest.mark.parametrize(
    "axis, degrees, fix",
    [("y", 90.0, "degrees about Y (up) fits better"), ("x", 90.0, "-90 degrees about X fits better")],
)
def test_rotated_clouds_fail_naming_the_folder_model_and_view(tiny_dataset, tmp_path, axis, degrees, fix):
    root = copy_dataset(tiny_dataset, tmp_path / "data")
    rotate_clouds(root, axis, degrees)
    with pytest.raises(frames.FrameError) as info:
        frames.check_shapenet_frames(root)
    message = str(info.value)
    model = info.value.report["models"][0]
    assert message.startswith(f"{root}: model {model['synset']}/{model['model_id']}, view ")
    assert "expected the clouds' frame to match the renderings" in message and fix in message
    assert isinstance(info.value, ValueError) and not info.value.report["passed"]
    assert "frames WRONG" in frames.format_frame_report(info.value.report)


def test_a_cloud_at_the_wrong_scale_fails_the_absolute_threshold(tiny_dataset, tmp_path):
    root = copy_dataset(tiny_dataset, tmp_path / "data")
    for path in (root / "ShapeNet_pointclouds").rglob("*.npy"):
        np.save(path, np.load(path) * 0.5)
    with pytest.raises(frames.FrameError, match=r"silhouette IoU >= 0.5\); got IoU 0\.[0-4]"):
        frames.check_shapenet_frames(root)


def test_a_metadata_fov_of_25_means_the_r2n2_lens(tiny_dataset, tmp_path):
    """Real 3D-R2N2 files say 25 for images rendered at 49.13 degrees; the check reads them as such."""
    assert frames.view_angle(25.0) == VIEW_ANGLE and frames.view_angle(VIEW_ANGLE) == VIEW_ANGLE
    root = copy_dataset(tiny_dataset, tmp_path / "data")
    for path in (root / "ShapeNetRendering").rglob("rendering_metadata.txt"):
        rows = [line.split() for line in path.read_text().splitlines()]
        path.write_text("".join(" ".join(row[:4] + ["25.000000"]) + "\n" for row in rows))
    assert frames.check_shapenet_frames(root)["passed"]


def test_the_synthetic_chairs_face_azimuth_0_and_phi_o_is_their_back(tiny_dataset):
    """Azimuth 0 sees the front: the seat's front edge is nearer that camera than the top of the backrest."""
    report = frames.check_shapenet_frames(tiny_dataset)
    chair = next(m for m in report["models"] if m["synset"] == "03001627")
    assert chair["best"] == "none"  # the cloud is in the frame of these renderings
    folder = rendering_dir(tiny_dataset, chair["synset"], chair["model_id"])
    metadata = load_rendering_metadata(folder / "rendering_metadata.txt")
    cloud = np.load(point_cloud_path(tiny_dataset, chair["synset"], chair["model_id"], 2048)).astype(np.float64)
    backrest = cloud[cloud[:, 1] > cloud[:, 1].max() - 0.05]
    behind_the_nearest = {}  # how much farther the backrest is than the nearest point, per view
    for view in chair["views"]:
        centre = camera_position(*metadata[view["view"], [0, 1, 3]])
        side = "back" if abs(view["azimuth"] - 180) < 30 else "front"
        behind_the_nearest[side] = (
            np.linalg.norm(backrest - centre, axis=1).mean() - np.linalg.norm(cloud - centre, axis=1).min()
        )
    # From the front (azimuth 0) the backrest is behind the seat; from azimuth 180 it is the nearest part.
    assert behind_the_nearest["front"] > behind_the_nearest["back"] + 0.1
    assert frames.FRONT_AZIMUTH == 0.0 and math.isclose(math.degrees(RELEASED["phi_o"]), 180.0)


# --------------------------------------------------------------------------- #
# Pix3D
# --------------------------------------------------------------------------- #


def test_the_real_pix3d_sample_passes_and_the_cameras_face_the_front():
    report = frames.check_pix3d_frames(SAMPLE, records=sample_records())
    assert report["passed"] and [s["index"] for s in report["records"]] == [0, 1, 2]
    for score in report["records"]:
        assert score["inside"] > 0.95 and score["on_mask"] > 0.95
        assert score["up_y"] > 0.9 and 5 < score["elevation"] < 30
        assert abs(score["azimuth"] - frames.FRONT_AZIMUTH) < 60 and score["front"]
    assert report["mean_azimuth"] == pytest.approx(-32.4, abs=0.05)  # within FRONT_MEAN_TOLERANCE of the front
    text = frames.format_frame_report(report)
    assert "frames OK" in text and "record 0 (img/bed/0001.png)" in text and "azimuth -38.6" in text
    assert "the cameras' mean azimuth: -32.4" in text


def test_records_none_reads_every_record_of_pix3d_json():
    report = frames.check_pix3d_frames(SAMPLE, n_records=1)
    assert [s["img"] for s in report["records"]] == ["img/bed/0001.png"]  # the clean record first


def test_the_released_rotation_lays_the_object_on_its_side_and_fails():
    with pytest.raises(frames.FrameError) as info:
        frames.check_pix3d_frames(SAMPLE, records=sample_records(), rotation=pix3d_records.reference_rotation())
    message = str(info.value)
    assert message.startswith(f"{SAMPLE}: record 0 (img 'img/bed/0001.png'): expected up to be +Y")
    assert "tips the object over" in message


def test_a_frame_change_that_turns_the_front_away_fails():
    turned = rotation_matrix("y", 90.0)  # keeps +Y up but sends Pix3D's front (-Z) to -X, the back
    with pytest.raises(frames.FrameError, match=r"record \d \(img .*\): expected the camera, .* near azimuth 0"):
        frames.check_pix3d_frames(SAMPLE, records=sample_records(), rotation=turned)


def test_a_frame_change_that_turns_the_front_to_a_side_fails():
    # The model turned 90 degrees about its up axis before the frame change keeps up +Y and every camera within
    # FRONT_TOLERANCE of the front (the sample's -54 to -4 become 36 to 86): only the cameras' mean azimuth shows it.
    turned = frames.PIX3D_TO_SHAPENET @ rotation_matrix("y", 90.0).T
    scores = [frames.score_record(SAMPLE, record, turned) for record in sample_records()]
    assert all(score["front"] and score["up_y"] > 0.9 for score in scores)
    with pytest.raises(frames.FrameError) as info:
        frames.check_pix3d_frames(SAMPLE, records=sample_records(), rotation=turned)
    message = str(info.value)
    assert message.startswith(f"{SAMPLE}: records 0, 1, 2: expected the cameras, which photograph the front, to centre")
    assert "mean azimuth of 57.6" in message and "--skip-frame-check" in message
    assert "the cameras' mean azimuth: 57.6" in frames.format_frame_report(info.value.report)


def test_the_mean_azimuth_is_circular():
    assert frames.mean_azimuth([-179.0, 179.0]) == pytest.approx(180.0)
    assert frames.mean_azimuth([-30.0, 10.0, 50.0]) == pytest.approx(10.0)


# --------------------------------------------------------------------------- #
# The preparation scripts
# --------------------------------------------------------------------------- #


def test_prepare_shapenet_prints_the_frame_report_and_stops_on_a_wrong_frame(tiny_dataset, tmp_path, capsys):
    prepare = load_script("prepare_shapenet")
    root = copy_dataset(tiny_dataset, tmp_path / "data")
    assert prepare.main(["--out", str(root), "--no-progress"]) == 0
    printed = capsys.readouterr().out
    assert "layout OK" in printed and "frame check: 3 val model(s)" in printed and "frames OK" in printed
    rotate_clouds(root, "y", 90.0)
    assert prepare.main(["--out", str(root), "--no-progress"]) == 1
    captured = capsys.readouterr()
    errors = captured.err.strip().splitlines()
    assert len(errors) == 1 and errors[0].startswith(f"error: {root}: model ") and "fits better" in errors[0]
    assert "frames WRONG" in captured.out
    assert prepare.main(["--out", str(root), "--no-progress", "--skip-frame-check"]) == 0
    assert "frame check skipped" in capsys.readouterr().out


def test_prepare_pix3d_prints_the_frame_report(tmp_path, capsys):
    root = tmp_path / "pix3d"
    shutil.copytree(SAMPLE, root)  # the script checks that --out is writable: not in the shared sample
    assert load_script("prepare_pix3d").main(["--out", str(root)]) == 0
    printed = capsys.readouterr().out
    assert "layout OK" in printed and "frame check: 3 Pix3D record(s)" in printed and "frames OK" in printed


# --------------------------------------------------------------------------- #
# Bad inputs
# --------------------------------------------------------------------------- #


def test_bad_inputs_name_the_argument(tiny_dataset, tmp_path):
    with pytest.raises(FileNotFoundError, match=r"data_root: .*missing does not exist"):
        frames.check_shapenet_frames(tmp_path / "missing")
    with pytest.raises(ValueError, match=r"n_models: expected an integer >= 1, got 0"):
        frames.check_shapenet_frames(tiny_dataset, n_models=0)
    with pytest.raises(FileNotFoundError, match=r"split file not found \(split='test'"):
        frames.check_shapenet_frames(tiny_dataset, split="test")
    with pytest.raises(FileNotFoundError, match=r"root: .*missing does not exist"):
        frames.check_pix3d_frames(tmp_path / "missing")
    with pytest.raises(ValueError, match=r"n_records: expected an integer >= 1, got 0"):
        frames.check_pix3d_frames(SAMPLE, n_records=0)
    with pytest.raises(ValueError, match=r"records: no Pix3D record to check"):
        frames.check_pix3d_frames(SAMPLE, records=[])
    with pytest.raises(ValueError, match=r"rotation: expected a \(3, 3\) matrix"):
        frames.check_pix3d_frames(SAMPLE, rotation=np.eye(2))
    with pytest.raises(ValueError, match=r"rotation: expected an orthonormal"):
        frames.check_pix3d_frames(SAMPLE, rotation=2 * np.eye(3))


def test_a_missing_point_cloud_is_named(tiny_dataset, tmp_path):
    root = copy_dataset(tiny_dataset, tmp_path / "data")
    synset, models = sorted(load_split(root, "val").items())[0]
    for size in (2048, 1024):
        point_cloud_path(root, synset, models[0], size).unlink()
    with pytest.raises(FileNotFoundError, match=rf"pointcloud_1024.npy: no point cloud found for model {synset}/"):
        frames.check_shapenet_frames(root)
