"""Figures for the notebooks: point clouds from several angles, image grids.

Point clouds are in ShapeNet's frame (Y up). matplotlib's 3-D axes put Z up,
so we plot (x, -z, y), a proper rotation (a plain swap to (x, z, y) would
mirror the picture): the object stands upright on the page. The viewing
azimuth passed here follows the course's camera convention (the 3D-R2N2
renderings', ``lmnet_lib.synthetic.render.camera_position``: the camera at azimuth phi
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

import matplotlib.pyplot as plt
import numpy as np
from matplotlib.patches import FancyArrowPatch, FancyBboxPatch

from lmnet_lib.utils.validation import check_points, to_numpy

DEFAULT_VIEWS = ((25.0, 30.0), (25.0, 150.0))  # (elevation, azimuth) in degrees


def _draw_cloud(ax, points: np.ndarray, elevation: float, azimuth: float, size: float, color) -> None:
    """Scatter one cloud on a 3-D axis, Y up, seen from (elevation, azimuth)."""
    x, y, z = points[:, 0], points[:, 1], points[:, 2]
    shade = {"c": y, "cmap": "viridis"} if color is None else {"c": color}  # height, or the colours given
    ax.scatter(x, -z, y, s=size, depthshade=False, linewidths=0, **shade)
    # The course camera at azimuth phi sits at (cos phi, sin phi) in our (x, z),
    # that is (cos phi, -sin phi) in the plot's (x, y): matplotlib's azim = -phi.
    ax.view_init(elev=elevation, azim=-azimuth)
    limit = 0.55
    ax.set_xlim(-limit, limit)
    ax.set_ylim(-limit, limit)
    ax.set_zlim(-limit, limit)
    ax.set_box_aspect((1, 1, 1))
    ax.set_axis_off()


HEIGHT_NOTE = "point colour: height (ShapeNet's up axis Y), dark = low, yellow = high"


def plot_clouds(
    clouds,
    titles=None,
    views=DEFAULT_VIEWS,
    size: float = 1.5,
    colors=None,
    panel: float = 2.2,
    color_note: str | None = None,
):
    """A grid of point clouds: one column per cloud, one row per view.

    clouds: a list of (N, 3) arrays or tensors (or one (B, N, 3) array).
    titles: one per cloud. views: (elevation, azimuth) pairs in degrees;
    each row is labelled with its view. colors: one matplotlib colour per
    cloud, or None to colour each point by its height. color_note: what the
    colours mean, written under the grid (default: the height note, or
    nothing with ``colors``). Returns the matplotlib Figure.
    """
    clouds = [to_numpy(c, dtype=np.float64) for c in clouds]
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
            if col == 0:
                ax.text2D(
                    0.0,
                    0.02,
                    f"view: elev {elevation:.0f}\N{DEGREE SIGN}, azim {azimuth:.0f}\N{DEGREE SIGN}",
                    transform=ax.transAxes,
                    fontsize=7,
                    color="0.35",
                )
    note = color_note if color_note is not None else (HEIGHT_NOTE if colors is None else "")
    if note:
        fig.text(0.5, 0.005, note, ha="center", va="bottom", fontsize=7, color="0.35")
    fig.subplots_adjust(left=0, right=1, bottom=0.04 if note else 0, top=0.92, wspace=0, hspace=0)
    return fig


def show_images(images, titles=None, columns: int | None = None, panel: float = 1.8):
    """A grid of images (H, W, 3|4) uint8/float arrays or (3, H, W) tensors."""
    arrays = []
    for image in images:
        image = to_numpy(image, dtype=np.float64) if hasattr(image, "detach") else np.asarray(image)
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
    points = to_numpy(points, dtype=np.float64)
    check_points(points, "points", batched=False)
    if interactive is None:
        interactive = interactive_3d_default()
    if interactive:
        if not interactive_backend_available():
            missing = [name for name in _INTERACTIVE_MODULES if importlib.util.find_spec(name) is None]
            raise ImportError(
                f"show_3d(interactive=True): the rotatable view needs "
                f'`pip install "trame-pyvista[jupyter]"` (missing: {", ".join(missing)})'
            )
        from lmnet_lib.synthetic.render import use_headless_vtk

        # Headless EGL before VTK makes a window, or VTK writes an X warning to stderr.
        use_headless_vtk()
        import pyvista as pv

        plotter = pv.Plotter(notebook=True)
        plotter.add_points(
            points, render_points_as_spheres=True, point_size=6, scalars=points[:, 1], show_scalar_bar=False
        )
        plotter.add_text(HEIGHT_NOTE.replace("dark = low, yellow = high", "dark low, yellow high"), font_size=7)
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


def pipeline_figure():
    """The paper's Fig. 2 as a diagram: the two training stages, the baseline and inference.

    Stage I trains the point-cloud autoencoder E_P, D_P on Chamfer (Eq. 1);
    Stage II freezes it and trains the image encoder E_I so that E_I(image)
    matches z_P = E_P(X_P) (L1 / L2 latent loss, or Chamfer through D_P);
    the baseline trains E_I with a decoder of its own, end to end on Chamfer;
    at inference an image goes through E_I and D_P only. Returns the Figure.
    """
    fig, ax = plt.subplots(figsize=(11, 6.5))
    ax.set_xlim(0, 11)
    ax.set_ylim(0, 6.5)
    ax.set_axis_off()

    def box(x, y, text, colour, width=1.5, height=0.56):
        ax.add_patch(
            FancyBboxPatch(
                (x - width / 2, y - height / 2),
                width,
                height,
                boxstyle="round,pad=0.04",
                facecolor=colour,
                edgecolor="0.3",
            )
        )
        ax.text(x, y, text, ha="center", va="center", fontsize=9)

    def arrow(x0, y0, x1, y1, style="-|>", colour="0.2"):
        ax.add_patch(FancyArrowPatch((x0, y0), (x1, y1), arrowstyle=style, mutation_scale=12, color=colour, lw=1.2))

    def chain(y, boxes):
        """Boxes (x, text, colour, width) left to right on one line, each joined to the next by an arrow."""
        for x, text, colour, width in boxes:
            box(x, y, text, colour, width)
        for (x0, _, _, w0), (x1, _, _, w1) in zip(boxes, boxes[1:]):
            arrow(x0 + w0 / 2 + 0.05, y, x1 - w1 / 2 - 0.05, y)

    trained, frozen, data, loss = "#cfe3f7", "#e4e4e4", "#fdf1d0", "#b03030"
    titles = {
        5.75: "Stage I: point-cloud autoencoder",
        4.25: "Stage II: latent matching (3D-LMNet)",
        1.9: "Baseline: the same image encoder, trained end to end",
        0.75: "Inference (3D-LMNet)",
    }
    for y, label in titles.items():
        ax.text(0.05, y + 0.38, label, fontsize=10, fontweight="bold", va="bottom")
    chain(
        5.75,
        [
            (1.0, "GT cloud $X_P$", data, 1.5),
            (3.2, "$E_P$ (PointNet)", trained, 1.5),
            (5.4, "$z_P$", data, 0.8),
            (7.6, "$D_P$ (MLP)", trained, 1.5),
            (9.8, "$\\hat X_P$", data, 0.9),
        ],
    )
    ax.text(9.8, 5.75 - 0.5, "loss: Chamfer($\\hat X_P$, $X_P$)", ha="center", fontsize=8)
    # Stage II: the target z_P = E_P(X_P) from the frozen encoder, and z_I = E_I(I) trained to land on it.
    chain(4.25, [(1.0, "GT cloud $X_P$", data, 1.5), (3.2, "$E_P$ (frozen)", frozen, 1.5), (5.4, "$z_P$", data, 0.8)])
    chain(3.3, [(1.0, "image $I$", data, 1.5), (3.2, "$E_I$ (CNN)", trained, 1.5), (5.4, "$z_I$", data, 0.8)])
    arrow(5.4, 4.25 - 0.3, 5.4, 3.3 + 0.3, style="<|-|>", colour=loss)
    ax.text(
        5.65, 3.78, "loss: $\\|z_I - z_P\\|_1$ or $\\|z_I - z_P\\|_2^2$", ha="left", va="center", fontsize=8, color=loss
    )
    chain(3.3, [(5.4, "$z_I$", data, 0.8), (7.6, "$D_P$ (frozen)", frozen, 1.5), (9.8, "$\\hat X_P$", data, 0.9)])
    ax.text(
        8.7,
        3.3 - 0.5,
        "LM-Chamfer instead: Chamfer($D_P(z_I)$, $X_P$)",
        ha="center",
        fontsize=8,
        color=loss,
    )
    ax.text(
        9.8,
        4.25,
        "Variant II: $z_I = \\mu + \\epsilon\\sigma$,\n$\\sigma$ pulled towards a\nview-dependent target",
        ha="center",
        va="center",
        fontsize=8,
    )
    arrow(7.6, 5.75 - 0.3, 7.6, 3.3 + 0.3, colour="0.55")  # the trained D_P, frozen for Stage II
    chain(
        1.9,
        [
            (1.0, "image $I$", data, 1.5),
            (3.2, "$E_I$ (CNN)", trained, 1.5),
            (5.4, "$z$", data, 0.8),
            (7.6, "decoder (its own)", trained, 1.5),
            (9.8, "$\\hat X_P$", data, 0.9),
        ],
    )
    ax.text(9.8, 1.9 - 0.5, "loss: Chamfer($\\hat X_P$, $X_P$)", ha="center", fontsize=8)
    chain(
        0.75,
        [
            (1.0, "image $I$", data, 1.5),
            (3.2, "$E_I$", trained, 1.5),
            (5.4, "$z_I$", data, 0.8),
            (7.6, "$D_P$", frozen, 1.5),
            (9.8, "point cloud", data, 1.3),
        ],
    )
    ax.text(
        10.95, 0.05, "blue: trained in that stage, grey: frozen, yellow: data", ha="right", fontsize=8, color="0.35"
    )
    return fig
