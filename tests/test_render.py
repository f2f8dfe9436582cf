"""Tests for lmnet_lib.synthetic.render: the 3D-R2N2 camera, the view metadata, headless rendering."""

import os
import subprocess
import sys
import textwrap
from pathlib import Path

import numpy as np
import pytest
import trimesh

from lmnet_lib.synthetic import render
from lmnet_lib.synthetic.render import Renderer, camera_position, sample_view_metadata, silhouette
from lmnet_lib.synthetic.shapes import make_shape

REPO = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def renderer():
    with Renderer(size=64) as r:
        yield r


def coloured_box(centre, extents, rgb) -> trimesh.Trimesh:
    box = trimesh.creation.box(extents=extents, transform=trimesh.transformations.translation_matrix(centre))
    box.visual.face_colors = [*rgb, 255]
    return box


def test_camera_position_follows_the_3d_r2n2_formula():
    np.testing.assert_allclose(camera_position(0, 0, 1), [1.75, 0, 0], atol=1e-12)
    np.testing.assert_allclose(camera_position(180, 0, 1), [-1.75, 0, 0], atol=1e-12)
    np.testing.assert_allclose(camera_position(90, 0, 1), [0, 0, 1.75], atol=1e-12)
    np.testing.assert_allclose(camera_position(0, 90, 0.5), [0, 0.875, 0], atol=1e-12)
    az, el, ratio = 37.0, 27.0, 0.8
    a, e = np.radians(az), np.radians(el)
    expected = ratio * 1.75 * np.array([np.cos(e) * np.cos(a), np.sin(e), np.cos(e) * np.sin(a)])
    np.testing.assert_allclose(camera_position(az, el, ratio), expected)
    with pytest.raises(ValueError, match="azimuth"):
        camera_position(float("nan"), 0, 1)
    with pytest.raises(ValueError, match="distance_ratio"):
        camera_position(0, 0, 0)


def test_view_metadata_is_stratified_seeded_and_in_the_3d_r2n2_ranges():
    rows = sample_view_metadata(24, seed=3)
    assert rows.shape == (24, 5) and rows.dtype == np.float64
    sector = np.floor(rows[:, 0] / 15.0)
    np.testing.assert_array_equal(sector, np.arange(24))  # one view per 15 degree sector
    assert ((rows[:, 1] >= 25) & (rows[:, 1] < 30)).all()
    assert (rows[:, 2] == 0).all()
    assert ((rows[:, 3] >= 0.65) & (rows[:, 3] < 0.95)).all()
    assert (rows[:, 4] == render.VIEW_ANGLE).all()
    np.testing.assert_array_equal(rows, sample_view_metadata(24, seed=3))
    assert not np.array_equal(rows, sample_view_metadata(24, seed=4))
    assert sample_view_metadata(5, seed=0).shape == (5, 5)
    with pytest.raises(ValueError, match="n_views"):
        sample_view_metadata(0, seed=0)


def test_view_angle_is_the_35mm_lens_on_a_32mm_sensor():
    assert render.VIEW_ANGLE == pytest.approx(49.134, abs=1e-3)


def test_render_gives_rgba_with_a_transparent_background(renderer):
    box = coloured_box((0, 0, 0), (0.4, 0.4, 0.4), (200, 30, 30))
    rgba = renderer.render(box, azimuth=30, elevation=27, distance_ratio=0.8)
    assert rgba.shape == (64, 64, 4) and rgba.dtype == np.uint8
    corners = rgba[[0, 0, -1, -1], [0, -1, 0, -1]]
    np.testing.assert_array_equal(corners, 0)  # transparent black background
    assert rgba[32, 32, 3] == 255
    inside = rgba[rgba[..., 3] == 255]
    assert (inside[:, 0] > inside[:, 1]).all()  # red, lit and shaded
    assert len(np.unique(inside[:, 0])) >= 2  # faces of different orientation differ in brightness


def test_repeated_renders_are_identical(renderer):
    mesh = make_shape("chair", 0).mesh
    first = renderer.render(mesh, 123.0, 26.0, 0.7)
    renderer.render(make_shape("lamp", 0).mesh, 10.0, 29.0, 0.9)  # something else in between
    again = renderer.render(mesh, 123.0, 26.0, 0.7)
    np.testing.assert_array_equal(first, again)
    assert not np.array_equal(first, renderer.render(mesh, 200.0, 26.0, 0.7))


def test_image_axes_follow_the_camera_model(renderer):
    """Up is +Y; from azimuth 90 (camera on +Z) the +X side is on the right; nearer is bigger."""
    red = coloured_box((0.3, 0, 0), (0.15, 0.15, 0.15), (255, 0, 0))
    blue = coloured_box((0, 0.3, 0), (0.15, 0.15, 0.15), (0, 0, 255))
    rgba = renderer.render(trimesh.util.concatenate([red, blue]), azimuth=90, elevation=0, distance_ratio=0.9)
    rows, cols = np.nonzero(rgba[..., 3] == 255)
    is_red = rgba[rows, cols, 0] > rgba[rows, cols, 2]
    assert cols[is_red].mean() > 32 > cols[~is_red].mean()  # red (+X) right of centre, blue at the centre column
    assert rows[~is_red].mean() < 32  # blue (+Y) in the upper half
    near = silhouette(renderer.render(red, azimuth=0, elevation=0, distance_ratio=0.65)).sum()
    far = silhouette(renderer.render(red, azimuth=180, elevation=0, distance_ratio=0.65)).sum()
    assert near > far


def test_straight_alpha_undoes_the_blend_with_black():
    colour = np.array([200, 100, 50])
    rgba = np.zeros((1, 3, 4), dtype=np.uint8)
    for i, alpha in enumerate((64, 128, 255)):
        rgba[0, i, :3] = np.round(colour * alpha / 255)
        rgba[0, i, 3] = alpha
    out = render._straight_alpha(rgba)
    np.testing.assert_allclose(out[0, :, :3], np.tile(colour, (3, 1)), atol=3)
    np.testing.assert_array_equal(out[..., 3], rgba[..., 3])


def test_silhouette_and_bad_inputs(renderer):
    image = np.zeros((4, 4, 4), dtype=np.uint8)
    image[1, 2, 3] = 7
    mask = silhouette(image)
    assert mask.dtype == bool and mask.sum() == 1 and mask[1, 2]
    with pytest.raises(ValueError, match="rgba"):
        silhouette(np.zeros((4, 4, 3)))
    with pytest.raises(ValueError, match="mesh"):
        renderer.render("not a mesh", 0, 25, 0.8)
    with pytest.raises(ValueError, match="fov"):
        renderer.render(coloured_box((0, 0, 0), (0.2, 0.2, 0.2), (9, 9, 9)), 0, 25, 0.8, fov=0)
    with pytest.raises(ValueError, match="size"):
        Renderer(size=0)


def test_render_points_shows_a_cloud(renderer):
    points = np.random.default_rng(0).uniform(-0.3, 0.3, size=(500, 3))
    rgba = renderer.render_points(points, azimuth=45, elevation=27, distance_ratio=0.8)
    assert rgba.shape == (64, 64, 4) and 0.05 < silhouette(rgba).mean() < 0.9
    with pytest.raises(ValueError, match="points"):
        renderer.render_points(np.zeros((5, 2)), 0, 25, 0.8)


def test_closed_renderer_refuses_to_render():
    r = Renderer(size=16)
    r.close()
    r.close()  # twice is fine
    with pytest.raises(ValueError, match="closed"):
        r.render(coloured_box((0, 0, 0), (0.2, 0.2, 0.2), (9, 9, 9)), 0, 25, 0.8)


@pytest.mark.slow
def test_headless_rendering_writes_nothing_to_stderr():
    """A fresh process without a display renders through EGL and prints nothing on stderr."""
    script = textwrap.dedent("""
        import os
        from lmnet_lib.synthetic.render import Renderer
        from lmnet_lib.synthetic.shapes import make_shape
        with Renderer(size=32) as r:
            image = r.render(make_shape("chair", 0).mesh, 180, 27, 0.8)
        print(os.environ.get("VTK_DEFAULT_OPENGL_WINDOW"), int(image[..., 3].max()))
    """)
    env = {k: v for k, v in os.environ.items() if k not in ("DISPLAY", "WAYLAND_DISPLAY", "VTK_DEFAULT_OPENGL_WINDOW")}
    done = subprocess.run(
        [sys.executable, "-c", script], cwd=REPO, env=env, capture_output=True, text=True, timeout=120
    )
    assert done.returncode == 0, done.stderr
    assert done.stderr == ""
    if sys.platform.startswith("linux"):
        assert done.stdout.split() == ["vtkEGLRenderWindow", "255"]


def test_textured_meshes_render_with_their_texture_colour(renderer):
    from PIL import Image

    box = trimesh.creation.box(extents=(0.4, 0.4, 0.4))
    uv = np.random.default_rng(0).uniform(size=(len(box.vertices), 2))
    box.visual = trimesh.visual.TextureVisuals(uv=uv, image=Image.new("RGB", (4, 4), (10, 200, 30)))
    rgba = renderer.render(box, azimuth=30, elevation=27, distance_ratio=0.8)
    inside = rgba[rgba[..., 3] == 255]
    assert len(inside) > 0 and (inside[:, 1] > inside[:, 0]).all() and (inside[:, 1] > inside[:, 2]).all()


def test_every_part_colour_stays_visible_on_the_background_when_shaded(renderer):
    """A box in each part colour, from three views: even its most shaded face keeps a contrast of at least
    1.4:1 with the background the network sees; the old near-black colours fall below it."""
    from lmnet_lib.data import BACKGROUND, composite
    from lmnet_lib.synthetic.shapes import PALETTE, contrast_ratio

    def darkest(rgb) -> float:
        worst = np.inf
        for azimuth, elevation in ((0, 25), (135, 40), (250, 10)):
            rgba = renderer.render(coloured_box((0, 0, 0), (0.6, 0.3, 0.4), rgb), azimuth, elevation, 0.8)
            pixels = composite(rgba, BACKGROUND)[rgba[:, :, 3] == 255]
            assert len(pixels) > 100
            worst = min(worst, min(contrast_ratio(p, BACKGROUND) for p in np.unique(pixels.round(), axis=0)))
        return worst

    ratios = {rgb: round(darkest(rgb), 2) for rgb in PALETTE}
    assert min(ratios.values()) >= 1.4, ratios
    for dark in ((30, 30, 30), (90, 60, 40), (80, 80, 90)):  # black, dark wood, charcoal of format version 1
        assert darkest(dark) < 1.4
