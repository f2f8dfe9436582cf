"""Reading real Pix3D: records, selection, preprocessing, frames, ground truth, prepare_pix3d.

Uses the real three-record sample (category bed) in shared/fixtures/pix3d-sample,
read in place.
"""

from __future__ import annotations

import copy
import dataclasses
import json
import zipfile
from pathlib import Path

import numpy as np
import pytest
from PIL import Image

from lmnet_lib import pix3d, pix3d_records
from lmnet_lib.geometry import rotation_matrix
from lmnet_lib.synthetic.shapes import make_shape

REPO = Path(__file__).resolve().parents[1]
SAMPLE = REPO.parent / "shared" / "fixtures" / "pix3d-sample"


def sample_raws() -> list:
    return json.loads((SAMPLE / "pix3d.json").read_text())


def write_json(root: Path, raws: list) -> Path:
    root.mkdir(parents=True, exist_ok=True)
    (root / "pix3d.json").write_text(json.dumps(raws))
    return root


# --------------------------------------------------------------------------- #
# Records and selection
# --------------------------------------------------------------------------- #


def test_load_records_real_sample_bed():
    records = pix3d_records.load_records(SAMPLE, categories=("bed",))
    assert [r.img for r in records] == ["img/bed/0001.png"]
    record = records[0]
    assert record.index == 0 and record.img_size == (395, 244) and record.bbox == (4, 22, 362, 228)
    assert record.rot_mat.shape == (3, 3) and record.trans_mat.shape == (3,)
    assert record.raw["model_raw"] is None and record.raw["img_source"] == "ikea"
    assert records.skipped == [(1, "img/bed/0002.png", "truncated"), (2, "img/bed/0010.png", "slightly_occluded")]


def test_default_categories_report_the_category_reason():
    records = pix3d_records.load_records(SAMPLE)
    assert len(records) == 0
    assert [s.reason for s in records.skipped] == ["category 'bed' not selected"] * 3
    assert pix3d_records.count_reasons(records.skipped) == {"category 'bed' not selected": 3}


def test_drop_flags_can_keep_truncated_and_occluded():
    records = pix3d_records.load_records(SAMPLE, categories="bed", drop_flags=())
    assert len(records) == 3 and records.skipped == []


@pytest.mark.parametrize(
    "field, value, expected",
    [
        ("bbox", None, "missing"),
        ("truncated", 0, "json boolean"),
        ("bbox", [10, 10, 5, 20], "0 <= x0 < x1"),
        ("bbox", [0, 0, 2000, 20], "0 <= x0 < x1"),
        ("bbox", [0.5, 0, 20, 20], "four integers"),
        ("rot_mat", [[1, 0, 0], [0, 1, 0]], "3x3"),
        ("img_size", [395], "two positive integers"),
        ("focal_length", "35", "finite number"),
        ("model_raw", 3, "string or null"),
        ("mask", "../outside.png", "inside the dataset root"),
        ("2d_keypoints", [[[1.0]]], "[x, y]"),
    ],
)
def test_malformed_record_names_index_img_and_field(tmp_path, field, value, expected):
    raws = sample_raws()
    if value is None:
        del raws[1][field]
    else:
        raws[1][field] = value
    root = write_json(tmp_path / "data", raws)
    with pytest.raises(ValueError) as info:
        pix3d_records.load_records(root, categories=("bed",))
    message = str(info.value)
    assert "record 1" in message and "img/bed/0002.png" in message and repr(field) in message
    assert expected in message


def test_not_strict_skips_malformed_records_with_reasons(tmp_path):
    raws = sample_raws()
    raws[0]["occluded"] = "no"
    del raws[2]["rot_mat"]
    raws.append(copy.deepcopy(raws[0]) | {"occluded": False, "img": "img/bed/0001.png"})
    root = write_json(tmp_path / "data", raws)
    records = pix3d_records.load_records(root, categories=("bed",), strict=False)
    assert [r.index for r in records] == [3]
    reasons = {s.index: s.reason for s in records.skipped}
    assert set(reasons) == {0, 1, 2}
    assert reasons[0].startswith("malformed") and "'occluded'" in reasons[0]
    assert reasons[1] == "truncated"
    assert "'rot_mat'" in reasons[2] and "missing" in reasons[2]


def test_json_that_is_not_a_list_is_refused(tmp_path):
    (tmp_path / "pix3d.json").write_text('{"img": "x"}')
    with pytest.raises(ValueError, match="expected a json list"):
        pix3d_records.load_records(tmp_path)


# --------------------------------------------------------------------------- #
# Preprocessing
# --------------------------------------------------------------------------- #


def test_preprocess_real_sample_size_padding_and_aspect():
    record = pix3d_records.load_records(SAMPLE, categories=("bed",))[0]
    image = pix3d.preprocess(record, SAMPLE, 128)
    assert image.shape == (128, 128, 3) and image.dtype == np.uint8
    # bbox 358 x 206 (w x h): the width becomes 93, the height round(206 * 93 / 358) = 54.
    h, w = round(206 * 93 / 358), 93
    top, left = (128 - h) // 2, (128 - w) // 2
    assert image[:top].max() == 0 and image[top + h :].max() == 0
    assert image[:, :left].max() == 0 and image[:, left + w :].max() == 0
    lit = image.max(axis=2) > 0
    rows, cols = np.nonzero(lit.any(axis=1))[0], np.nonzero(lit.any(axis=0))[0]
    assert rows.min() <= top + 1 and rows.max() >= top + h - 2  # the mask touches its bbox edges
    assert cols.min() <= left + 1 and cols.max() >= left + w - 2


def make_tiny_dataset(
    root: Path, mode: str, extension: str, size=(60, 30), box=(10, 5, 50, 25)
) -> pix3d_records.Pix3DRecord:
    """One record: a grey/colour image, a rectangular mask, bbox = the rectangle."""
    width, height = size
    rgb = np.zeros((height, width, 3), dtype=np.uint8)
    rgb[:, :, 0], rgb[:, :, 1], rgb[:, :, 2] = 200, 120, 40
    mask = np.zeros((height, width), dtype=np.uint8)
    x0, y0, x1, y1 = box
    mask[y0:y1, x0:x1] = 255
    (root / "img").mkdir(parents=True)
    (root / "mask").mkdir()
    image = Image.fromarray(rgb)
    image = image.convert("P", palette=Image.ADAPTIVE, colors=4) if mode == "P" else image.convert(mode)
    image.save(root / "img" / f"a.{extension}", quality=100) if extension == "jpg" else image.save(
        root / "img" / f"a.{extension}"
    )
    Image.fromarray(mask).save(root / "mask" / "a.png")
    raw = sample_raws()[0] | {
        "img": f"img/a.{extension}",
        "mask": "mask/a.png",
        "img_size": [width, height],
        "bbox": list(box),
    }
    return pix3d_records.parse_record(raw, 0)


@pytest.mark.parametrize(
    "mode, extension", [("RGB", "png"), ("L", "png"), ("RGBA", "png"), ("RGB", "jpg"), ("P", "png")]
)
def test_preprocess_converts_any_input_to_rgb(tmp_path, mode, extension):
    record = make_tiny_dataset(tmp_path, mode, extension)
    image = pix3d.preprocess(record, tmp_path, 64)
    assert image.shape == (64, 64, 3) and image.dtype == np.uint8
    longer = round(64 * 93 / 128)
    h, w = round(20 * longer / 40), longer  # bbox 40 x 20
    top, left = (64 - h) // 2, (64 - w) // 2
    inside = image[top + 1 : top + h - 1, left + 1 : left + w - 1].reshape(-1, 3).astype(int)
    with Image.open(tmp_path / record.img) as stored:  # the colour the file holds, as RGB
        expected = np.asarray(stored.convert("RGB"))[15, 30].astype(int)
    assert np.abs(inside - expected).max() <= 3  # the object, uniformly
    assert image[:top].max() == 0 and image[:, :left].max() == 0  # black padding


def test_preprocess_masks_out_the_background(tmp_path):
    record = make_tiny_dataset(tmp_path, "RGB", "png", box=(10, 5, 50, 25))
    # Mask only the left half of the bbox: the right half must turn black.
    mask = np.zeros((30, 60), dtype=np.uint8)
    mask[5:25, 10:30] = 255
    Image.fromarray(mask).save(tmp_path / "mask" / "a.png")
    image = pix3d.preprocess(record, tmp_path, 128)
    top, left, h, w = (128 - 46) // 2, (128 - 93) // 2, round(20 * 93 / 40), 93
    assert image[top + 5 : top + h - 5, left + 5 : left + w // 2 - 5].min() > 0
    assert image[top : top + h, left + w // 2 + 3 : left + w].max() == 0


def test_preprocess_errors_name_the_record_and_file(tmp_path):
    record = make_tiny_dataset(tmp_path, "RGB", "png")
    outside = dataclasses.replace(record, bbox=(10, 5, 70, 25))
    with pytest.raises(ValueError, match=r"record 0 \(img 'img/a.png'\): bbox \[10, 5, 70, 25\] is not inside"):
        pix3d.preprocess(outside, tmp_path, 128)
    empty_box = dataclasses.replace(record, bbox=(0, 0, 5, 5))
    with pytest.raises(ValueError, match="holds no pixel of the mask"):
        pix3d.preprocess(empty_box, tmp_path, 128)
    Image.fromarray(np.zeros((30, 61), dtype=np.uint8)).save(tmp_path / "mask" / "a.png")
    with pytest.raises(ValueError, match=r"mask .*a.png is 61x30, expected the image's size 60x30"):
        pix3d.preprocess(record, tmp_path, 128)
    Image.fromarray(np.zeros((30, 60), dtype=np.uint8)).save(tmp_path / "mask" / "a.png")
    with pytest.raises(ValueError, match=r"record 0 .*a.png is empty"):
        pix3d.preprocess(record, tmp_path, 128)
    wrong_size = dataclasses.replace(record, img_size=(61, 30))
    with pytest.raises(ValueError, match="but img_size says 61x30"):
        pix3d.preprocess(wrong_size, tmp_path, 128)


# --------------------------------------------------------------------------- #
# Camera and frames
# --------------------------------------------------------------------------- #


def test_camera_convention_on_the_real_sample():
    """Projecting model.obj with rot_mat, trans_mat, focal_length lands on the mask and fills the bbox."""
    for record in pix3d_records.load_records(SAMPLE, categories=("bed",), drop_flags=()):
        vertices, _ = pix3d.read_obj(SAMPLE / record.model)
        uv = pix3d_records.project(vertices, record)
        mask = pix3d.read_mask(SAMPLE / record.mask)
        width, height = record.img_size
        inside = (uv[:, 0] >= 0) & (uv[:, 0] < width) & (uv[:, 1] >= 0) & (uv[:, 1] < height)
        on_mask = mask[uv[inside, 1].astype(int), uv[inside, 0].astype(int)]
        assert on_mask.mean() > 0.9
        x0, y0, x1, y1 = record.bbox
        assert abs(uv[:, 0].min() - x0) < 2 and abs(uv[:, 0].max() - x1) < 2
        assert abs(uv[inside, 1].min() - y0) < 2
        # cam_position is the camera centre in the model frame: -R^T t.
        np.testing.assert_allclose(-record.rot_mat.T @ record.trans_mat, record.cam_position, atol=1e-6)


def test_reference_rotation_is_what_the_released_code_does():
    """released: rotate(rotate(p, x=-90, y=-90), x=-90) with rotate(p, xa, ya) = p @ Rx(xa) @ Ry(ya).T."""
    m = pix3d_records.reference_rotation()
    np.testing.assert_allclose(m, [[0, -1, 0], [-1, 0, 0], [0, 0, -1]], atol=1e-12)
    p = np.array([[1.0, 2.0, 3.0]])
    np.testing.assert_allclose(p @ m, [[-2.0, -1.0, -3.0]], atol=1e-12)  # (x, y, z) -> (-y, -x, -z)
    # Applied to Pix3D's up (+Y), it gives -X: the object would lie on its side.
    np.testing.assert_allclose(np.array([0.0, 1.0, 0.0]) @ m, [-1.0, 0.0, 0.0], atol=1e-12)


def test_pix3d_up_is_y_and_the_rotation_keeps_it_up():
    """Every camera of the sample is above the bed, sees model +Y as image-up, and is on the -Z (front) side."""
    for record in pix3d_records.load_records(SAMPLE, categories=("bed",), drop_flags=()):
        assert record.cam_position[1] > 0.2
        assert record.cam_position[2] < -0.5  # photographed from the foot end: the front is -Z
        camera_up_in_model = record.rot_mat[1]  # the camera's y axis (image up) in model coordinates
        assert camera_up_in_model[1] > 0.9
    np.testing.assert_allclose(pix3d_records.PIX3D_TO_SHAPENET @ [0, 1, 0], [0, 1, 0], atol=1e-12)
    np.testing.assert_allclose(pix3d_records.PIX3D_TO_SHAPENET, rotation_matrix("y", -90), atol=1e-12)
    assert np.isclose(np.linalg.det(pix3d_records.PIX3D_TO_SHAPENET), 1.0)


def test_bed_back_ends_where_our_chair_backs_are():
    """The bed's headboard (its tallest end) is at +Z in Pix3D and goes to -X, where our chairs' backs are."""
    keypoints = np.loadtxt(SAMPLE / "model" / "bed" / "IKEA_MALM_2" / "3d_keypoints.txt")
    top = keypoints[keypoints[:, 1] > 0.1]
    assert len(top) >= 2 and (top[:, 2] > 0.3).all()  # headboard corners at +Z
    cloud = pix3d_records.to_shapenet_frame(top)
    assert (cloud[:, 0] < -0.3).all()  # -> -X
    chair = make_shape("chair", 0).mesh.vertices
    back = chair[chair[:, 1] > chair[:, 1].max() - 0.05]  # the top of the backrest
    assert back[:, 0].mean() < 0  # our chairs: back at -X, face +X


# --------------------------------------------------------------------------- #
# Ground truth
# --------------------------------------------------------------------------- #


def test_ground_truth_is_cached_atomically(tmp_path):
    record = pix3d_records.load_records(SAMPLE, categories=("bed",))[0]
    cache = tmp_path / "cache"
    cloud = pix3d.ground_truth(record, SAMPLE, cache, n_points=256, n_dense=2048)
    assert cloud.shape == (256, 3) and cloud.dtype == np.float32
    path = pix3d.cache_path(cache, record, 256, 2048, 0)
    assert path.is_file() and [p.name for p in path.parent.iterdir()] == [path.name]  # no .part left
    stamp = path.stat().st_mtime_ns
    again = pix3d.ground_truth(record, SAMPLE, cache, n_points=256, n_dense=2048)
    np.testing.assert_array_equal(cloud, again)
    assert path.stat().st_mtime_ns == stamp
    # The cache holds the model frame; the rotation is applied on reading.
    raw = np.load(path)
    np.testing.assert_allclose(cloud, raw @ pix3d_records.PIX3D_TO_SHAPENET.T, atol=1e-6)
    # The bed is lying flat: its smallest extent is along Y in both frames.
    assert np.argmin(np.ptp(cloud, axis=0)) == 1


def test_read_obj_triangulates_polygons(tmp_path):
    path = tmp_path / "quad.obj"
    path.write_text("v 0 0 0\nv 1 0 0\nv 1 1 0\nv 0 1 0\nvt 0 0\nf 1/1 2/1 3/1 4/1\nf -1 -2 -3\n")
    vertices, faces = pix3d.read_obj(path)
    assert vertices.shape == (4, 3)
    np.testing.assert_array_equal(faces, [[0, 1, 2], [0, 2, 3], [3, 2, 1]])
    path.write_text("v 0 0 0\nf 1 2 3\n")
    with pytest.raises(ValueError, match="quad.obj: a face refers to a vertex"):
        pix3d.read_obj(path)


def test_paper_table_means_are_means_over_categories():
    for name, row in pix3d.PAPER_TABLE4.items():
        for metric in (0, 1):
            mean = np.mean([row[c][metric] for c in pix3d_records.PAPER_CATEGORIES])
            assert abs(mean - row["mean"][metric]) <= 0.005 + 1e-9, name


# --------------------------------------------------------------------------- #
# prepare_pix3d
# --------------------------------------------------------------------------- #


def zip_folder(folder: Path, archive: Path, skip=()) -> Path:
    with zipfile.ZipFile(archive, "w") as zf:
        for path in sorted(folder.rglob("*")):
            relative = path.relative_to(folder).as_posix()
            if path.is_file() and relative not in skip:
                zf.write(path, relative)
    return archive


def run_prepare(argv, capsys) -> tuple:
    import importlib.util

    spec = importlib.util.spec_from_file_location("prepare_pix3d", REPO / "data_scripts" / "prepare_pix3d.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    code = module.main(argv)
    return code, capsys.readouterr()


def test_prepare_pix3d_from_a_zip_of_the_sample(tmp_path, capsys):
    archive = zip_folder(SAMPLE, tmp_path / "pix3d.zip")
    from lmnet_lib.utils.fileio import sha256_file

    out = tmp_path / "pix3d"
    code, captured = run_prepare(
        ["--source", str(archive), "--out", str(out), "--sha256", sha256_file(archive)], capsys
    )
    assert code == 0, captured.out
    assert "records: 3" in captured.out and "bed: 3" in captured.out and "layout OK" in captured.out
    assert (out / "img" / "bed" / "0001.png").is_file()
    assert len(pix3d_records.load_records(out, categories=("bed",))) == 1
    # A second run finds the marker and does not extract again.
    code, captured = run_prepare(["--source", str(archive), "--out", str(out)], capsys)
    assert code == 0


def test_prepare_pix3d_reports_missing_files_and_bad_checksums(tmp_path, capsys):
    archive = zip_folder(SAMPLE, tmp_path / "pix3d.zip", skip={"mask/bed/0002.png"})
    code, captured = run_prepare(["--source", str(archive), "--out", str(tmp_path / "out")], capsys)
    assert code == 1
    assert "record 1 (img 'img/bed/0002.png'): field 'mask': file mask/bed/0002.png does not exist" in captured.out
    code, captured = run_prepare(
        ["--source", str(archive), "--out", str(tmp_path / "out2"), "--sha256", "0" * 64], capsys
    )
    assert code == 2 and "SHA-256" in captured.err


def _paired_table(baseline, lm_l1, categories):
    rows = {
        name: [
            {"img": f"img/{c}/{i:04d}.png", "category": c, "chamfer": v, "emd": 2 * v}
            for i, (c, v) in enumerate(zip(categories, values))
        ]
        for name, values in (("Baseline", baseline), ("LM-L1", lm_l1))
    }
    return {"per_record": rows}


def test_compare_models_gives_the_paired_margin_of_the_mean_row_with_its_interval():
    categories = ["chair"] * 4 + ["sofa"] * 2
    baseline = [5.0, 6.0, 7.0, 8.0, 4.0, 4.0]
    better = pix3d.compare_models(_paired_table(baseline, [v - 1.0 for v in baseline], categories))
    # every record is 1.0 (Chamfer) and 2.0 (EMD) better: the margin is that, with no spread at all
    assert better["chamfer"] == {"margin": pytest.approx(1.0), "interval": [1.0, 1.0], "verdict": "holds"}
    assert better["emd"]["margin"] == pytest.approx(2.0) and better["emd"]["verdict"] == "holds"
    # the margin is the mean row's: the mean over categories of each category's mean difference
    mixed = pix3d.compare_models(_paired_table(baseline, [4.0, 6.0, 7.0, 8.0, 6.0, 2.0], categories))
    assert mixed["chamfer"]["margin"] == pytest.approx((1.0 / 4 + 0.0) / 2)
    low, high = mixed["chamfer"]["interval"]
    assert low < 0 < high and mixed["chamfer"]["verdict"] == "within the noise"
    worse = pix3d.compare_models(_paired_table(baseline, [v + 0.5 for v in baseline], categories))
    assert worse["chamfer"]["verdict"] == "fails"


def test_compare_models_refuses_models_scored_on_different_records():
    table = _paired_table([1.0, 2.0], [1.0, 2.0], ["chair", "chair"])
    table["per_record"]["LM-L1"][1]["img"] = "img/chair/0099.png"
    with pytest.raises(ValueError, match="not scored on the same records"):
        pix3d.compare_models(table)
    with pytest.raises(ValueError, match=r"better, worse: \['PSGN'\] not in the table's models"):
        pix3d.compare_models(table, better="PSGN")
