"""Headless rendering of meshes the way 3D-R2N2 rendered ShapeNet.

The 3D-R2N2 renderings that 3D-LMNet trains on are 137x137 RGBA images with a
transparent background, 24 views per model. Each view is described by one line
of ``rendering_metadata.txt``: azimuth (degrees), elevation (degrees), in-plane
rotation (always 0), distance ratio and field of view (25). The camera sits at

    C = (distance_ratio * 1.75) * (cos(el) cos(az), sin(el), cos(el) sin(az))

in ShapeNet's Y-up object frame, looks at the origin, with up = +Y. So azimuth
0 puts the camera on the +X side and azimuth 180 on the -X side (where the back
of our chairs and sofas is, see ``lmnet_lib.synthetic.shapes``).

Field of view: the files say 25 degrees, but the images were rendered with a
35 mm lens on a 32 mm sensor (the intrinsics later work, e.g. DISN, uses to
project ShapeNet points onto these images): a vertical view angle of
2 atan(16 / 35) = 49.1 degrees, ``VIEW_ANGLE``, the default of ``render``.
With a 25 degree view angle a model of bounding-box diagonal 1 at distance
1.14-1.66 would be cut off at the image border, which 3D-R2N2 images never are.
So ``render`` uses 49.1 unless told otherwise, and ``sample_view_metadata``
writes the angle actually used (49.13) in the fov column, so that our files
describe our images; only the azimuth column is read for training.

Rendering uses one pyvista ``Plotter`` that is reused for every view:
creating a Plotter (an OpenGL context) costs far more than drawing one view
(``benchmarks/bench_render.py`` measures both).

Headless use. With no display, VTK would try X11 and write a timestamped
warning to stderr (which breaks notebooks compared with nbval). So, on Linux,
when neither ``DISPLAY`` nor ``WAYLAND_DISPLAY`` is set, this module sets
``VTK_DEFAULT_OPENGL_WINDOW=vtkEGLRenderWindow`` (EGL needs no X server; Mesa's
EGL also works without a GPU) when it is imported, before any window is made
(``use_headless_vtk``, which ``lmnet_lib.synthetic.pix3d`` and
``lmnet_lib.course.plotting`` call too). It uses ``os.environ.setdefault``, so a value you set
yourself wins. Where EGL is not available, install OSMesa (Debian/Ubuntu:
``apt-get install libosmesa6``) and set
``VTK_DEFAULT_OPENGL_WINDOW=vtkOSOpenGLRenderWindow`` before starting Python.
With a display, VTK's default window is used (still off-screen).

Lighting: VTK's light kit (pyvista's default), a key, fill, back and head light
that all move with the camera. Every view is therefore lit the same way
relative to the camera, and faces of different orientation get different
brightness, so the parts stay distinguishable from every azimuth. Faces are
flat-shaded with their own colour (``mesh.visual.face_colors``).

Images are anti-aliased (4x MSAA), so silhouette edges have alpha between 0 and
255. Colours are returned with straight (not premultiplied) alpha, as in a PNG;
background pixels are (0, 0, 0, 0).
"""

from __future__ import annotations

import os
import sys

import numpy as np
import pyvista as pv
import trimesh

# The 3D-R2N2 camera (distance, view angle, centre) is a fact of the real data, in ``data``; rendered with here.
from lmnet_lib.data import DISTANCE_SCALE, R2N2_METADATA_FOV, VIEW_ANGLE, camera_position  # noqa: F401
from lmnet_lib.utils.validation import check_finite, check_points, check_positive_int


def use_headless_vtk() -> None:
    """With no display on Linux, make VTK draw through EGL (no X server needed).

    Sets ``VTK_DEFAULT_OPENGL_WINDOW=vtkEGLRenderWindow`` when neither
    ``DISPLAY`` nor ``WAYLAND_DISPLAY`` is set; a value already set (your
    own) wins. VTK reads it when it makes a window, so call this before the
    first ``pyvista.Plotter``. Importing this module calls it.
    """
    if sys.platform.startswith("linux") and not (os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY")):
        os.environ.setdefault("VTK_DEFAULT_OPENGL_WINDOW", "vtkEGLRenderWindow")


use_headless_vtk()

# 3D-R2N2's sampling ranges for the view metadata.
ELEVATION_RANGE = (25.0, 30.0)
DISTANCE_RATIO_RANGE = (0.65, 0.95)


def _check_fov(fov) -> float:
    fov = check_finite(fov, "fov")
    if not 0.0 < fov < 180.0:
        raise ValueError(f"fov: expected a vertical view angle in (0, 180) degrees, got {fov}")
    return fov


def sample_view_metadata(n_views: int = 24, seed: int = 0) -> np.ndarray:
    """Draw the camera of each view, like one ``rendering_metadata.txt``.

    Returns (n_views, 5) float64 rows: azimuth (deg), elevation (deg), in-plane
    rotation (0.0), distance ratio, field of view (``VIEW_ANGLE`` = 49.13, the
    angle the images are rendered with; the 3D-R2N2 files write 25 for the
    same lens, see the module docstring).

    3D-R2N2 draws azimuth from U[0, 360). We stratify it instead, view i in
    [i * 360 / n, (i + 1) * 360 / n), so that every model covers the whole
    circle and the effect of azimuth (the diversity loss is a function of it)
    can be plotted. Elevation ~ U[25, 30) and ratio ~ U[0.65, 0.95) as in
    3D-R2N2.
    """
    n_views = check_positive_int(n_views, "n_views")
    rng = np.random.default_rng(seed)
    step = 360.0 / n_views
    azimuth = (np.arange(n_views) + rng.uniform(0.0, 1.0, n_views)) * step
    azimuth = np.minimum(azimuth, np.nextafter(360.0, 0.0))  # keep it in [0, 360)
    elevation = rng.uniform(*ELEVATION_RANGE, n_views)
    ratio = rng.uniform(*DISTANCE_RATIO_RANGE, n_views)
    rows = np.zeros((n_views, 5), dtype=np.float64)
    rows[:, 0] = azimuth
    rows[:, 1] = elevation
    rows[:, 3] = ratio
    rows[:, 4] = VIEW_ANGLE
    return rows


def silhouette(rgba: np.ndarray) -> np.ndarray:
    """Boolean mask (H, W) of the object: alpha > 0 in an (H, W, 4) image."""
    rgba = np.asarray(rgba)
    if rgba.ndim != 3 or rgba.shape[2] != 4:
        raise ValueError(f"rgba: expected an (H, W, 4) image, got shape {rgba.shape}")
    return rgba[:, :, 3] > 0


def _face_colors(mesh: trimesh.Trimesh) -> np.ndarray:
    """(F, 4) uint8 colours; a textured mesh (an .obj with a material) gets its texture sampled at the vertices."""
    if hasattr(mesh.visual, "face_colors"):
        return mesh.visual.face_colors
    vertex_colors = mesh.visual.to_color().vertex_colors
    return trimesh.visual.color.vertex_to_face_color(vertex_colors, mesh.faces)


def _to_polydata(mesh: trimesh.Trimesh) -> pv.PolyData:
    """trimesh -> pyvista PolyData with an 'rgb' (F, 3) uint8 cell array."""
    if not isinstance(mesh, trimesh.Trimesh):
        raise ValueError(f"mesh: expected a trimesh.Trimesh, got {type(mesh).__name__}")
    if len(mesh.faces) == 0:
        raise ValueError("mesh: expected at least one face, got an empty mesh")
    vertices = np.asarray(mesh.vertices, dtype=np.float64)
    if not np.isfinite(vertices).all():
        raise ValueError("mesh: expected finite vertex coordinates, got NaN or inf")
    faces = np.asarray(mesh.faces, dtype=np.int64)
    # VTK's flat cell array: [3, i, j, k, 3, i, j, k, ...]
    cells = np.hstack([np.full((len(faces), 1), 3, dtype=np.int64), faces]).ravel()
    poly = pv.PolyData(vertices, cells)
    poly.cell_data["rgb"] = np.asarray(_face_colors(mesh), dtype=np.uint8)[:, :3]
    return poly


def _straight_alpha(rgba: np.ndarray) -> np.ndarray:
    """Undo the blend with the black background on anti-aliased edge pixels."""
    rgba = rgba.copy()
    alpha = rgba[:, :, 3].astype(np.int64)
    edge = (alpha > 0) & (alpha < 255)
    rgb = rgba[:, :, :3].astype(np.int64)
    a = alpha[edge][:, None]
    # round(c * 255 / a), in integers so it is exactly reproducible
    rgb[edge] = np.minimum((rgb[edge] * 255 + a // 2) // a, 255)
    rgba[:, :, :3] = rgb.astype(np.uint8)
    return rgba


class Renderer:
    """One reusable off-screen pyvista Plotter that renders 3D-R2N2 views.

    Example::

        with Renderer(size=137) as renderer:
            rgba = renderer.render(mesh, azimuth=180, elevation=27, distance_ratio=0.8)

    size: image side in pixels (3D-R2N2: 137; the network crops to 128).
    """

    def __init__(self, size: int = 137):
        self.size = check_positive_int(size, "size")
        self._plotter = pv.Plotter(off_screen=True, window_size=(self.size, self.size), lighting="light kit")
        # Black background so that anti-aliased edges are colour x alpha, which
        # _straight_alpha can undo exactly; the background is transparent anyway.
        self._plotter.set_background("black")
        self._plotter.enable_anti_aliasing("msaa", multi_samples=4)
        self._actor = None

    # --- context manager -------------------------------------------------
    def __enter__(self) -> "Renderer":
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def close(self) -> None:
        """Release the OpenGL context. Safe to call twice."""
        if self._plotter is not None:
            self._plotter.close()
            self._plotter = None

    # --- rendering -------------------------------------------------------
    def _plotter_or_raise(self) -> pv.Plotter:
        if self._plotter is None:
            raise ValueError("Renderer: this renderer was closed; create a new one")
        return self._plotter

    def _show(self, add_actor) -> None:
        """Replace the single actor of the scene by the one add_actor() makes."""
        plotter = self._plotter_or_raise()
        if self._actor is not None:
            plotter.remove_actor(self._actor, render=False)
            self._actor = None
        self._actor = add_actor(plotter)

    def _snapshot(self, position: np.ndarray, fov: float) -> np.ndarray:
        """Point the camera from position at the origin, draw, read the pixels."""
        plotter = self._plotter_or_raise()
        camera = plotter.camera
        camera.position = tuple(position)
        camera.focal_point = (0.0, 0.0, 0.0)
        camera.up = (0.0, 1.0, 0.0)
        camera.view_angle = fov
        plotter.renderer.ResetCameraClippingRange()
        plotter.render()  # draw with the new camera before reading pixels
        rgba = plotter.screenshot(transparent_background=True, return_img=True)
        return _straight_alpha(np.ascontiguousarray(rgba, dtype=np.uint8))

    def render(
        self, mesh: trimesh.Trimesh, azimuth: float, elevation: float, distance_ratio: float, fov: float = VIEW_ANGLE
    ) -> np.ndarray:
        """Render one view of a mesh.

        mesh: trimesh.Trimesh in the object frame; per-face colours from
        ``mesh.visual.face_colors``. Angles in degrees, see ``camera_position``.
        Returns (size, size, 4) uint8 RGBA, alpha 0 on the background.
        """
        return self.render_views(mesh, [(azimuth, elevation, distance_ratio, fov)])[0]

    def render_views(self, mesh: trimesh.Trimesh, views) -> list:
        """Render several views of one mesh: the same pixels as ``render`` per view.

        views: (azimuth, elevation, distance_ratio, fov) per view, degrees.
        The mesh is handed to VTK once (a third of the cost of a view), then
        only the camera moves. Returns a list of (size, size, 4) uint8 RGBA.
        """
        cameras = [(camera_position(az, el, ratio), _check_fov(fov)) for az, el, ratio, fov in views]
        poly = _to_polydata(mesh)
        self._show(
            lambda p: p.add_mesh(
                poly,
                scalars="rgb",
                rgb=True,
                show_scalar_bar=False,
                smooth_shading=False,
                reset_camera=False,
                render=False,
            )
        )
        return [self._snapshot(position, fov) for position, fov in cameras]

    def render_points(
        self,
        points: np.ndarray,
        azimuth: float,
        elevation: float,
        distance_ratio: float,
        fov: float = VIEW_ANGLE,
        color=(70, 130, 180),
        point_size: float = 3.0,
    ) -> np.ndarray:
        """Render a point cloud (N, 3) as small shaded spheres, same camera as ``render``.

        For looking at predictions and ground truth from any angle. point_size
        is the sphere diameter in pixels at size 137 (scaled with the image).
        Returns (size, size, 4) uint8 RGBA.
        """
        position, fov = camera_position(azimuth, elevation, distance_ratio), _check_fov(fov)
        check_points(points, "points", batched=False)
        points = np.asarray(points, dtype=np.float64)
        point_size = check_finite(point_size, "point_size")
        if point_size <= 0:
            raise ValueError(f"point_size: expected a positive number, got {point_size}")
        cloud = pv.PolyData(points)
        pixels = point_size * self.size / 137.0
        self._show(
            lambda p: p.add_mesh(
                cloud,
                color=tuple(np.asarray(color) / 255.0),
                point_size=pixels,
                render_points_as_spheres=True,
                reset_camera=False,
                render=False,
            )
        )
        return self._snapshot(position, fov)
