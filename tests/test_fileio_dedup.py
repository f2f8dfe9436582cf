"""The helpers shared by several modules: one of each (OBJ, PNG, headless VTK, sizes, to_numpy)."""

from __future__ import annotations

import inspect
import io
import sys
from pathlib import Path

import numpy as np
import pytest
import torch
from PIL import Image

from lmnet_lib import data, geometry, pix3d
from lmnet_lib.synthetic import pix3d as synthetic_pix3d
from lmnet_lib.synthetic import render, shapenet
from lmnet_lib.utils import fileio

VERTICES = np.array([[0.0, 0.0, 0.0], [1.0, 0.0, 0.0], [1.0, 1.0, 0.0], [0.0, 1.0, -0.25]])
FACES = np.array([[0, 1, 2], [0, 2, 3]])


# --------------------------------------------------------------------------- #
# OBJ
# --------------------------------------------------------------------------- #


def test_obj_text_reads_back_with_read_obj(tmp_path):
    path = tmp_path / "model.obj"
    path.write_text(fileio.obj_text(VERTICES, FACES, header=["# a square"]))
    vertices, faces = fileio.read_obj(path)
    np.testing.assert_array_equal(vertices, VERTICES)
    np.testing.assert_array_equal(faces, FACES)
    assert vertices.dtype == np.float64 and faces.dtype == np.int64


def test_obj_text_writes_6_decimals_1_based_faces_and_materials_in_order():
    text = fileio.obj_text(VERTICES, FACES, header=["# h", "mtllib m.mtl"], materials=[("b", [1]), ("a", [0])])
    assert text.splitlines() == [
        "# h",
        "mtllib m.mtl",
        "v 0.000000 0.000000 0.000000",
        "v 1.000000 0.000000 0.000000",
        "v 1.000000 1.000000 0.000000",
        "v 0.000000 1.000000 -0.250000",
        "usemtl b",
        "f 1 3 4",
        "usemtl a",
        "f 1 2 3",
    ]
    assert text.endswith("\n")


def test_obj_text_refuses_bad_arrays():
    with pytest.raises(ValueError, match="vertices"):
        fileio.obj_text(VERTICES[:, :2], FACES)
    with pytest.raises(ValueError, match="faces"):
        fileio.obj_text(VERTICES, FACES.astype(float))


def test_the_obj_reader_and_writer_exist_once():
    assert pix3d.read_obj is fileio.read_obj  # still importable as lmnet_lib.pix3d.read_obj
    assert synthetic_pix3d.obj_text is fileio.obj_text
    assert shapenet.obj_text is fileio.obj_text


def test_mesh_to_obj_groups_faces_by_colour(tmp_path):
    from lmnet_lib.synthetic.shapes import make_shape

    mesh = make_shape("chair", 0).mesh
    obj, mtl = shapenet.mesh_to_obj(mesh)
    path = tmp_path / "model.obj"
    path.write_text(obj)
    vertices, faces = fileio.read_obj(path)
    np.testing.assert_allclose(vertices, mesh.vertices, atol=5e-7)
    assert sorted(map(tuple, faces)) == sorted(map(tuple, np.asarray(mesh.faces)))
    assert obj.count("usemtl ") == mtl.count("newmtl ") > 1


# --------------------------------------------------------------------------- #
# PNG
# --------------------------------------------------------------------------- #


@pytest.mark.parametrize("shape", [(5, 7), (5, 7, 3), (5, 7, 4)], ids=["grey", "rgb", "rgba"])
def test_png_bytes_decode_back_to_the_same_pixels(shape):
    image = np.random.default_rng(0).integers(0, 256, shape, dtype=np.uint8)
    for level in (1, 6):
        encoded = fileio.png_bytes(image, compress_level=level)
        assert encoded == fileio.png_bytes(image.copy(), compress_level=level)  # deterministic
        np.testing.assert_array_equal(np.asarray(Image.open(io.BytesIO(encoded))), image)


def test_png_bytes_default_level_is_pillows_default():
    image = np.random.default_rng(1).integers(0, 256, (9, 9, 3), dtype=np.uint8)
    buffer = io.BytesIO()
    Image.fromarray(image).save(buffer, format="PNG")
    assert fileio.png_bytes(image) == buffer.getvalue()


def test_png_bytes_refuses_what_is_not_a_uint8_image():
    with pytest.raises(ValueError, match="image"):
        fileio.png_bytes(np.zeros((4, 4, 3)))
    with pytest.raises(ValueError, match="image"):
        fileio.png_bytes(np.zeros((4, 4, 2), dtype=np.uint8))
    with pytest.raises(ValueError, match="rgba"):
        shapenet.png_bytes(np.zeros((4, 4, 3), dtype=np.uint8))


def test_the_renderings_use_the_shared_encoder_at_level_1():
    rgba = np.random.default_rng(2).integers(0, 256, (6, 6, 4), dtype=np.uint8)
    assert shapenet.png_bytes(rgba) == fileio.png_bytes(rgba, compress_level=1)
    assert synthetic_pix3d.png_bytes is fileio.png_bytes


# --------------------------------------------------------------------------- #
# Headless VTK
# --------------------------------------------------------------------------- #

KEY = "VTK_DEFAULT_OPENGL_WINDOW"


def test_use_headless_vtk_picks_egl_without_a_display(monkeypatch):
    monkeypatch.setattr(sys, "platform", "linux")
    monkeypatch.delenv("DISPLAY", raising=False)
    monkeypatch.delenv("WAYLAND_DISPLAY", raising=False)
    monkeypatch.delenv(KEY, raising=False)
    render.use_headless_vtk()
    assert render.os.environ[KEY] == "vtkEGLRenderWindow"


def test_use_headless_vtk_leaves_a_preset_value_alone(monkeypatch):
    monkeypatch.setattr(sys, "platform", "linux")
    monkeypatch.delenv("DISPLAY", raising=False)
    monkeypatch.delenv("WAYLAND_DISPLAY", raising=False)
    monkeypatch.setenv(KEY, "vtkOSOpenGLRenderWindow")
    render.use_headless_vtk()
    assert render.os.environ[KEY] == "vtkOSOpenGLRenderWindow"


def test_use_headless_vtk_does_nothing_with_a_display(monkeypatch):
    monkeypatch.setattr(sys, "platform", "linux")
    monkeypatch.setenv("DISPLAY", ":0")
    monkeypatch.delenv(KEY, raising=False)
    render.use_headless_vtk()
    assert KEY not in render.os.environ


def test_the_vtk_switch_exists_once():
    assert synthetic_pix3d.use_headless_vtk is render.use_headless_vtk
    package = Path(render.__file__).parents[1]
    setters = [
        path.name for path in package.rglob("*.py") if 'setdefault("VTK_DEFAULT_OPENGL_WINDOW"' in path.read_text()
    ]
    assert setters == ["render.py"]


# --------------------------------------------------------------------------- #
# Sizes and to_numpy
# --------------------------------------------------------------------------- #


def test_the_cloud_sizes_and_the_dense_sample_are_defined_once():
    assert shapenet.POINT_CLOUD_SIZES is data.POINT_CLOUD_SIZES
    assert shapenet.N_DENSE is geometry.N_DENSE == 16384
    for function in (geometry.ground_truth_clouds, pix3d.model_cloud, pix3d.ground_truth):
        assert inspect.signature(function).parameters["n_dense"].default == geometry.N_DENSE


def test_plotting_takes_tensors_that_require_grad():
    import matplotlib.pyplot as plt

    from lmnet_lib.course import plotting

    assert not hasattr(plotting, "_to_numpy")
    cloud = torch.rand(50, 3, requires_grad=True) - 0.5
    figure = plotting.plot_clouds([cloud, cloud.detach().numpy()])
    plt.close(figure)
    figure = plotting.show_images([torch.rand(3, 4, 4)])
    plt.close(figure)


def test_read_json_names_the_file_and_what_it_should_hold(tmp_path):
    from lmnet_lib.utils.cli import DataError
    from lmnet_lib.utils.fileio import read_json

    good = tmp_path / "good.json"
    good.write_text('{"a": [1, 2]}', encoding="utf-8")
    assert read_json(good, "an object") == {"a": [1, 2]}
    cases = {
        b'{"a": [1, 2]': "not valid JSON",
        '["caf\xe9"]'.encode("latin-1"): "not UTF-8 text (byte 0xe9 at offset 5)",
        b"[" * 100_000 + b"]" * 100_000: "nested too deeply to parse",
    }
    for index, (content, reason) in enumerate(cases.items()):
        path = tmp_path / f"bad{index}.json"
        path.write_bytes(content)
        with pytest.raises(DataError) as raised:
            read_json(path, "an object of lists")
        message = str(raised.value)
        assert message.startswith(f"{path}: {reason}") and message.endswith("expected an object of lists"), message
