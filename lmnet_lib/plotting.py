"""Figures for the notebooks: point clouds from several angles, image grids.

Point clouds are in ShapeNet's frame (Y up). matplotlib's 3-D axes put Z up,
so we plot (x, -z, y), a proper rotation (a plain swap to (x, z, y) would
mirror the picture): the object stands upright on the page. The viewing
azimuth passed here follows the course's camera convention (the 3D-R2N2
renderings', ``lmnet_lib.render.camera_position``: the camera at azimuth phi
sits at (cos phi, ., sin phi) in x-z), so a cloud
drawn at azimuth 180 is seen from the same side as the 180-degree rendering.

``show_3d`` gives a view a student can rotate with the mouse in JupyterLab
(pyvista's trame backend, from the ``trame-pyvista[jupyter]`` package that
``environment.txt`` installs). It draws the static matplotlib figure instead
wherever nobody could rotate it: when the backend is not installed, when the
kernel was not started by a Jupyter server (nbval, nbclient, nbconvert and
``python`` itself start their own: those are what ``pytest --nbval`` and CI
run), or when ``LMNET_STATIC_3D=1`` is set (CI sets it). So the notebooks'
stored outputs are the static figure's, on every machine.
"""

from __future__ import annotations

import contextlib
import importlib.util
import os
import sys

import numpy as np

import matplotlib.pyplot as plt

from lmnet_lib.validation import check_points

DEFAULT_VIEWS = ((25.0, 30.0), (25.0, 150.0))  # (elevation, azimuth) in degrees


def _to_numpy(points) -> np.ndarray:
    if hasattr(points, "detach"):
        points = points.detach().cpu().numpy()
    return np.asarray(points, dtype=np.float64)


def _draw_cloud(ax, points: np.ndarray, elevation: float, azimuth: float, size: float, color) -> None:
    """Scatter one cloud on a 3-D axis, Y up, seen from (elevation, azimuth)."""
    x, y, z = points[:, 0], points[:, 1], points[:, 2]
    ax.scatter(x, -z, y, s=size, c=color if color is not None else y, cmap="viridis", depthshade=False, linewidths=0)
    # The course camera at azimuth phi sits at (cos phi, sin phi) in our (x, z),
    # that is (cos phi, -sin phi) in the plot's (x, y): matplotlib's azim = -phi.
    ax.view_init(elev=elevation, azim=-azimuth)
    limit = 0.55
    ax.set_xlim(-limit, limit)
    ax.set_ylim(-limit, limit)
    ax.set_zlim(-limit, limit)
    ax.set_box_aspect((1, 1, 1))
    ax.set_axis_off()


def plot_clouds(clouds, titles=None, views=DEFAULT_VIEWS, size: float = 1.5, colors=None, panel: float = 2.2):
    """A grid of point clouds: one column per cloud, one row per view.

    clouds: a list of (N, 3) arrays or tensors (or one (B, N, 3) array).
    titles: one per cloud. views: (elevation, azimuth) pairs in degrees.
    Returns the matplotlib Figure.
    """
    clouds = [_to_numpy(c) for c in clouds]
    for i, cloud in enumerate(clouds):
        check_points(cloud, f"clouds[{i}]", batched=False)
    if titles is not None and len(titles) != len(clouds):
        raise ValueError(f"titles: expected {len(clouds)} titles, got {len(titles)}")
    fig = plt.figure(figsize=(panel * len(clouds), panel * len(views)))
    for row, (elevation, azimuth) in enumerate(views):
        for col, cloud in enumerate(clouds):
            ax = fig.add_subplot(len(views), len(clouds), row * len(clouds) + col + 1, projection="3d")
            color = None if colors is None else colors[col]
            _draw_cloud(ax, cloud, elevation, azimuth, size, color)
            if row == 0 and titles is not None:
                ax.set_title(titles[col], fontsize=9)
    fig.subplots_adjust(left=0, right=1, bottom=0, top=0.92, wspace=0, hspace=0)
    return fig


def show_images(images, titles=None, columns: int | None = None, panel: float = 1.8):
    """A grid of images (H, W, 3|4) uint8/float arrays or (3, H, W) tensors."""
    arrays = []
    for image in images:
        image = _to_numpy(image) if hasattr(image, "detach") else np.asarray(image)
        if image.ndim == 3 and image.shape[0] in (3, 4) and image.shape[-1] not in (3, 4):
            image = np.transpose(image, (1, 2, 0))
        arrays.append(image)
    columns = columns or len(arrays)
    rows = int(np.ceil(len(arrays) / columns))
    fig, axes = plt.subplots(rows, columns, figsize=(panel * columns, panel * rows), squeeze=False)
    for ax in axes.ravel():
        ax.set_axis_off()
    for i, image in enumerate(arrays):
        ax = axes.ravel()[i]
        ax.imshow(image)
        if titles is not None:
            ax.set_title(titles[i], fontsize=8)
    fig.tight_layout()
    return fig


# The modules pyvista 0.49's rotatable notebook view needs: trame-pyvista holds
# the backend (with trame and trame-vtk alone pyvista warns on stderr and falls
# back to a static image), anywidget displays it (without it trame-pyvista
# prints a FutureWarning).
_INTERACTIVE_MODULES = ("trame_pyvista", "trame", "trame_vtk", "anywidget")
STATIC_ENV = "LMNET_STATIC_3D"


def interactive_backend_available() -> bool:
    """True when pyvista can draw a rotatable view in JupyterLab (``trame-pyvista[jupyter]`` installed)."""
    return all(importlib.util.find_spec(name) is not None for name in _INTERACTIVE_MODULES)


def in_jupyter_server_kernel() -> bool:
    """True in a kernel that a Jupyter server (JupyterLab, Notebook 7) started for an open notebook.

    The server sets ``JPY_SESSION_NAME`` in the environment of the kernels it
    starts for a session; nbval, nbclient and nbconvert start their kernels
    without it, and have no front end that could show a rotatable view.
    """
    return "ipykernel" in sys.modules and bool(os.environ.get("JPY_SESSION_NAME"))


def static_3d_forced() -> bool:
    """True when ``LMNET_STATIC_3D`` asks for the static figure (any value but empty, ``0``, ``false``, ``no``)."""
    return os.environ.get(STATIC_ENV, "").strip().lower() not in ("", "0", "false", "no")


def interactive_3d_default() -> bool:
    """What ``show_3d(interactive=None)`` picks: the rotatable view only where a student can use it."""
    return not static_3d_forced() and in_jupyter_server_kernel() and interactive_backend_available()


@contextlib.contextmanager
def _without_vtk_wasm():
    """Keep trame-pyvista's Jupyter server from enabling trame-vtklocal (VTK.wasm).

    When trame-vtklocal is importable (trame-pyvista 0.3 requires it), the
    server pyvista starts for the first notebook view enables it, and that
    downloads the VTK.wasm bundle from gitlab.kitware.com: tens of MB, and
    offline a "Task exception was never retrieved" traceback on the cell's
    stderr. The "trame" view ``show_3d`` uses (vtk.js in the browser or images
    rendered by the kernel) never loads it, so the import is made to fail,
    which trame-pyvista treats as "not installed", while the server starts.
    Where trame-vtklocal is already imported nothing is changed.
    """
    name = "trame.widgets.vtklocal"
    if name in sys.modules:
        yield
        return
    sys.modules[name] = None  # `import` of a None entry raises ImportError
    try:
        yield
    finally:
        if name in sys.modules and sys.modules[name] is None:
            del sys.modules[name]


def show_3d(points, title: str = "", interactive: bool | None = None):
    """A point cloud to rotate with the mouse where the backend allows.

    interactive: None (the default) picks the rotatable trame view in a
    JupyterLab kernel when ``trame-pyvista[jupyter]`` is installed and
    ``LMNET_STATIC_3D`` is not set, and the static figure everywhere else
    (nbval, CI, scripts); False always draws the static two-view matplotlib
    figure; True always asks for the trame view.

    Returns the matplotlib Figure for the static figure; the trame view is
    displayed in the cell's output and None is returned.
    """
    points = _to_numpy(points)
    check_points(points, "points", batched=False)
    if interactive is None:
        interactive = interactive_3d_default()
    if interactive:
        if not interactive_backend_available():
            missing = [name for name in _INTERACTIVE_MODULES if importlib.util.find_spec(name) is None]
            raise ImportError(f"show_3d(interactive=True): the rotatable view needs "
                              f"`pip install \"trame-pyvista[jupyter]\"` (missing: {', '.join(missing)})")
        if sys.platform.startswith("linux") and not (os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY")):
            # As lmnet_lib.render: headless EGL before VTK makes a window, or VTK
            # writes an X warning to stderr; the user's own value wins.
            os.environ.setdefault("VTK_DEFAULT_OPENGL_WINDOW", "vtkEGLRenderWindow")
        import pyvista as pv

        plotter = pv.Plotter(notebook=True)
        plotter.add_points(points, render_points_as_spheres=True, point_size=6, scalars=points[:, 1], show_scalar_bar=False)
        # Start from the static figure's first view (DEFAULT_VIEWS[0]), Y up.
        elevation, azimuth = np.radians(DEFAULT_VIEWS[0])
        direction = (np.cos(elevation) * np.cos(azimuth), np.sin(elevation), np.cos(elevation) * np.sin(azimuth))
        center = (points.min(axis=0) + points.max(axis=0)) / 2
        plotter.camera_position = [tuple(center + 3.0 * np.asarray(direction)), tuple(center), (0.0, 1.0, 0.0)]
        plotter.reset_camera()
        plotter.camera.zoom(0.85)  # room for the toolbar trame draws over the top of the view
        with _without_vtk_wasm():
            plotter.show(jupyter_backend="trame")
        return None
    return plot_clouds([points], titles=[title] if title else None)
