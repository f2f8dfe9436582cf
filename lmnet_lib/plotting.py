"""Figures for the notebooks: point clouds from several angles, image grids.

Point clouds are in ShapeNet's frame (Y up). matplotlib's 3-D axes put Z up,
so we plot (x, -z, y), a proper rotation (a plain swap to (x, z, y) would
mirror the picture): the object stands upright on the page. The viewing
azimuth passed here follows the course's camera convention (FACTS.md section
4: the camera at azimuth phi sits at (cos phi, ., sin phi) in x-z), so a cloud
drawn at azimuth 180 is seen from the same side as the 180-degree rendering.

``show_3d`` gives a view a student can rotate with the mouse in JupyterLab
when pyvista's trame backend is installed (``pip install trame trame-vtk
trame-vuetify ipywidgets``); otherwise, and always in CI, it draws the static
matplotlib figure.
"""

from __future__ import annotations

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


def interactive_backend_available() -> bool:
    """True when pyvista can draw a rotatable view in JupyterLab (trame installed)."""
    try:
        import trame  # noqa: F401
        import trame_vtk  # noqa: F401
    except ImportError:
        return False
    return True


def show_3d(points, title: str = "", interactive: bool | None = None):
    """A point cloud to rotate with the mouse where the backend allows.

    interactive: None picks the trame backend when it is installed; False
    always draws the static two-view matplotlib figure (what CI sees).
    """
    points = _to_numpy(points)
    check_points(points, "points", batched=False)
    if interactive is None:
        interactive = interactive_backend_available()
    if interactive:
        import pyvista as pv

        plotter = pv.Plotter(notebook=True)
        plotter.add_points(points, render_points_as_spheres=True, point_size=6, scalars=points[:, 1], show_scalar_bar=False)
        plotter.camera_position = "xy"
        plotter.camera.up = (0, 1, 0)
        return plotter.show(jupyter_backend="trame")
    return plot_clouds([points], titles=[title] if title else None)
