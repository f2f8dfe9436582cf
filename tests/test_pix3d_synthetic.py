"""The synthetic Pix3D: real format, consistent cameras, known frames, the evaluation table."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
import torch

from lmnet_lib import pix3d, pix3d_records
from lmnet_lib.geometry import farthest_point_sample, sample_surface
from lmnet_lib.metrics import chamfer_distance
from lmnet_lib.synthetic import pix3d as synthetic
from lmnet_lib.synthetic.shapes import make_shape

REPO = Path(__file__).resolve().parents[1]
SAMPLE = REPO.parent / "shared" / "fixtures" / "pix3d-sample"

pytestmark = pytest.mark.slow  # every test reads the session's synthetic Pix3D (made in seconds)


@pytest.fixture(scope="module")
def dataset(synthetic_pix3d) -> Path:
    """4 records per category of chair, sofa, table (12 photos; conftest's session folder)."""
    return synthetic_pix3d


def all_records(root):
    return pix3d_records.load_records(root, drop_flags=())


def type_tree(value):
    """The json types of a value, lists described by the set of their items' types."""
    if isinstance(value, list):
        return ("list", tuple(sorted({repr(type_tree(v)) for v in value})))
    return type(value).__name__


def test_json_has_exactly_the_real_keys_and_types(dataset):
    real = json.loads((SAMPLE / "pix3d.json").read_text())[0]
    ours = json.loads((dataset / "pix3d.json").read_text())
    assert len(ours) == 12
    for record in ours:
        assert list(record) == list(real)
        for key in real:
            if key in ("focal_length", "inplane_rotation"):
                assert type(record[key]) is float
            else:
                assert type_tree(record[key]) == type_tree(real[key]), key


def test_selection_keeps_clean_records_and_reports_the_others(dataset):
    records = pix3d_records.load_records(dataset)
    reasons = pix3d_records.count_reasons(records.skipped)
    assert reasons == {"truncated": 2, "occluded": 2, "slightly_occluded": 2}
    assert sorted({r.category for r in records}) == ["chair", "sofa", "table"]
    assert len(records) == 6


def test_cameras_project_the_model_onto_the_mask(dataset):
    for record in all_records(dataset):
        vertices, _ = pix3d.read_obj(dataset / record.model)
        uv = pix3d_records.project(vertices, record)
        mask = pix3d.read_mask(dataset / record.mask)
        width, height = record.img_size
        assert mask.shape == (height, width) and 320 <= width <= 640 and width != height
        inside = (uv[:, 0] >= 0) & (uv[:, 0] < width) & (uv[:, 1] >= 0) & (uv[:, 1] < height)
        # Vertices are on the silhouette's boundary: allow one pixel.
        grown = mask.copy()
        grown[1:] |= mask[:-1]
        grown[:-1] |= mask[1:]
        grown[:, 1:] |= mask[:, :-1]
        grown[:, :-1] |= mask[:, 1:]
        assert grown[uv[inside, 1].astype(int), uv[inside, 0].astype(int)].mean() > 0.98, record.img
        if not record.truncated:
            assert inside.all()
            x0, y0, x1, y1 = record.bbox
            assert (
                np.abs(
                    np.array([uv[:, 0].min(), uv[:, 1].min(), uv[:, 0].max(), uv[:, 1].max()]) - [x0, y0, x1, y1]
                ).max()
                < 2.5
            ), record.img
        # A proper rotation, and cam_position is the camera centre -R^T t.
        np.testing.assert_allclose(record.rot_mat @ record.rot_mat.T, np.eye(3), atol=1e-9)
        np.testing.assert_allclose(-record.rot_mat.T @ record.trans_mat, record.cam_position, atol=1e-9)


def test_truncated_records_cross_the_border_and_occluders_cover_the_object(dataset):
    marker = json.loads((dataset / synthetic.MARKER).read_text())
    kinds = {note["img"]: note for note in marker["records"]}
    for record in all_records(dataset):
        note = kinds[record.img]
        mask = pix3d.read_mask(dataset / record.mask)
        border = mask[0].any() or mask[-1].any() or mask[:, 0].any() or mask[:, -1].any()
        assert record.truncated == border == (note["kind"] == "truncated"), record.img
        if note["kind"] == "truncated":
            vertices, _ = pix3d.read_obj(dataset / record.model)
            uv = pix3d_records.project(vertices, record)
            assert ((uv[:, 0] < 0) | (uv[:, 0] >= record.img_size[0])).any()  # part of the object is outside
        low, high = synthetic.OCCLUDED_FRACTION.get(note["kind"], (0.0, 0.0))
        assert low <= note["occluded_fraction"] <= high
        assert record.occluded == (note["kind"] == "occluded")
        assert record.slightly_occluded == (note["kind"] == "slightly_occluded")


def test_ground_truth_recovers_our_shapenet_frame(dataset, tmp_path):
    """model.obj is our mesh in Pix3D's frame; ground_truth rotates it back (and the reference matrix would not)."""
    for category_index, category in enumerate(pix3d_records.PAPER_CATEGORIES):
        record = [r for r in all_records(dataset) if r.category == category][0]
        gt = pix3d.ground_truth(record, dataset, tmp_path / "cache", n_points=512, n_dense=4096)
        mesh = make_shape(category, synthetic.shape_seed(0, category, 0)).mesh
        dense = sample_surface(mesh, 4096, 1)
        ours = dense[farthest_point_sample(dense, 512, 1)]
        close = float(
            chamfer_distance(torch.tensor(gt, dtype=torch.float64), torch.tensor(ours), squared=False, reduction="mean")
        )
        raw = np.load(pix3d.cache_path(tmp_path / "cache", record, 512, 4096, 0))
        wrong = raw @ pix3d_records.reference_rotation()  # the released matrix, on row vectors
        far = float(
            chamfer_distance(
                torch.tensor(wrong, dtype=torch.float64), torch.tensor(ours), squared=False, reduction="mean"
            )
        )
        assert far > 3 * close, (category, close, far)
        # Exactly: the same seeded surface sample, taken in either frame, differs only by the rotation.
        in_pix3d = sample_surface(pix3d.read_obj(dataset / record.model), 1000, 3)
        np.testing.assert_allclose(pix3d_records.to_shapenet_frame(in_pix3d), sample_surface(mesh, 1000, 3), atol=2e-6)
        # The model files really are in Pix3D's frame: our front (+X) is at -Z there.
        vertices, _ = pix3d.read_obj(dataset / record.model)
        np.testing.assert_allclose(vertices, synthetic.shapenet_to_pix3d(mesh.vertices), atol=1e-6)


def test_keypoints_are_the_projected_corners(dataset):
    record = all_records(dataset)[0]
    corners = np.loadtxt(dataset / record.raw["3d_keypoints"])
    assert corners.shape == (8, 3)
    np.testing.assert_allclose(record.raw["2d_keypoints"][0], pix3d_records.project(corners, record), atol=1e-9)


def test_same_seed_same_files_and_reruns_write_nothing(dataset, tmp_path):
    other = synthetic.make_synthetic_pix3d(tmp_path / "one", per_category=1, seed=0, categories=["chair"])
    for name in (
        "img/chair/0001.png",
        "mask/chair/0001.png",
        "model/chair/SYNTH_CHAIR_0001/model.obj",
        "model/chair/SYNTH_CHAIR_0001/voxel.mat",
    ):
        assert (other / name).read_bytes() == (dataset / name).read_bytes(), name
    stamps = {p: p.stat().st_mtime_ns for p in dataset.rglob("*") if p.is_file()}
    synthetic.make_synthetic_pix3d(dataset, per_category=4, seed=0)
    assert {p: p.stat().st_mtime_ns for p in dataset.rglob("*") if p.is_file()} == stamps
    with pytest.raises(ValueError, match="made with"):
        synthetic.make_synthetic_pix3d(dataset, per_category=5, seed=0)
    synthetic.make_synthetic_pix3d(other, per_category=2, seed=0, categories=["chair"], force=True)
    assert len(pix3d_records.load_records(other, drop_flags=())) == 2
    foreign = tmp_path / "foreign"
    foreign.mkdir()
    (foreign / "pix3d.json").write_text("[]")
    with pytest.raises(ValueError, match="did not finish"):
        synthetic.make_synthetic_pix3d(foreign, per_category=1)


def test_cli_on_a_complete_folder(dataset, capsys):
    import importlib.util

    spec = importlib.util.spec_from_file_location(
        "make_synthetic_pix3d", REPO / "data_scripts" / "make_synthetic_pix3d.py"
    )
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    assert module.main(["--out", str(dataset), "--per-category", "4", "--seed", "0"]) == 0
    assert "synthetic Pix3D ready" in capsys.readouterr().out
    assert module.main(["--out", str(dataset), "--per-category", "3"]) == 2


def test_preprocess_every_synthetic_record(dataset):
    for record in pix3d_records.load_records(dataset):
        image = pix3d.preprocess(record, dataset, 128)
        assert image.shape == (128, 128, 3)
        assert image[:10].max() == 0 or image[:, :10].max() == 0  # black padding on the short side


def test_evaluation_table_good_model_beats_bad_model(dataset, tmp_path):
    records = pix3d_records.load_records(dataset)
    # "good": knows the true shape (sampled afresh from our ShapeNet-frame mesh); "bad": a ball.
    truth = []
    for record in records:
        index = int(Path(record.img).stem) - 1
        mesh = make_shape(record.category, synthetic.shape_seed(0, record.category, index)).mesh
        truth.append(sample_surface(mesh, 2048, 7).astype(np.float32))
    queue = list(truth)

    def good(images):
        assert images.shape[1:] == (3, 128, 128) and images.dtype == torch.float32
        return torch.from_numpy(np.stack([queue.pop(0) for _ in range(len(images))]))

    def bad(images):
        ball = torch.randn(len(images), 2048, 3, generator=torch.Generator().manual_seed(0))
        return ball / ball.norm(dim=2, keepdim=True)

    table = pix3d.evaluate_pix3d(
        records, dataset, {"good": good, "bad": bad}, size=128, cache_dir=tmp_path / "cache", batch_size=4, n_points=256
    )
    assert not queue
    for category in ("chair", "sofa", "table", "mean"):
        g, b = table["models"]["good"][category], table["models"]["bad"][category]
        assert g["chamfer"] < b["chamfer"] and g["emd"] < b["emd"], category
    assert [row["n"] for c, row in table["models"]["good"].items() if c != "mean"] == [2, 2, 2]
    chamfers = [table["models"]["good"][c]["chamfer"] for c in ("chair", "sofa", "table")]
    assert table["models"]["good"]["mean"]["chamfer"] == pytest.approx(np.mean(chamfers))
    assert {s[2] for s in table["skipped"]} == {"truncated", "occluded", "slightly_occluded"}
    markdown = pix3d.format_table_markdown(table)
    assert "| good (ours; chair 2, sofa 2, table 2) |" in markdown and "| 3D-LMNet (paper) | 7.35 | 9.14 |" in markdown
    json_path, md_path = pix3d.save_table(table, tmp_path / "out")
    assert json.loads(json_path.read_text())["models"]["bad"]["mean"]["n"] == 6
    assert md_path.read_text() == markdown


def test_unusable_records_are_reported_not_dropped(dataset, tmp_path):
    records = pix3d_records.load_records(dataset)
    broken = tmp_path / "broken"
    import shutil

    shutil.copytree(dataset, broken)
    (broken / records[0].mask).write_bytes((broken / records[1].mask).read_bytes())  # wrong size mask
    table = pix3d.evaluate_pix3d(
        records, broken, {"ball": lambda x: torch.randn(len(x), 1024, 3)}, cache_dir=tmp_path / "cache", n_points=256
    )
    unusable = [s for s in table["skipped"] if s[2].startswith("unusable")]
    assert len(unusable) == 1 and unusable[0][1] == records[0].img and "expected the image's size" in unusable[0][2]
    assert table["models"]["ball"]["mean"]["n"] == len(records) - 1


def test_cli_evaluates_a_checkpoint_of_lmnet_lib_train(dataset, tmp_path, capsys):
    """An (untrained) course-size baseline saved like lmnet_lib.trainer saves it, evaluated by the CLI."""
    from lmnet_lib.config import course_config
    from lmnet_lib.train import StageModel
    from lmnet_lib.trainer import save_checkpoint

    torch.manual_seed(0)
    config = course_config()
    model = StageModel("baseline", config)
    path = tmp_path / "best.pt"
    save_checkpoint(path, {"stage": "baseline", "model_config": config.to_dict(), "model": model.state_dict()})
    fn = pix3d.predict_fn_from_checkpoint(path)
    assert fn.image_size == config.image_size
    code = pix3d.main(
        [
            "--root",
            str(dataset),
            "--model",
            f"Baseline={path}",
            "--cache",
            str(tmp_path / "cache"),
            "--out",
            str(tmp_path / "out"),
            "--points",
            "256",
            "--emd",
            "auction",
        ]
    )
    assert code == 0
    table = json.loads((tmp_path / "out" / "pix3d_table.json").read_text())
    assert table["protocol"]["size"] == config.image_size
    assert table["models"]["Baseline"]["mean"]["n"] == 6
    assert "| Baseline (ours; chair 2, sofa 2, table 2) |" in capsys.readouterr().out
