"""The first code cell of every notebook: in Google Colab, install the course; anywhere else, nothing.

Colab ships its own torch (a CUDA build matched to its GPU); re-pinning it is
the most common complaint in other courses' trackers. So the cell clones the
course and installs the package with ``--no-deps``, then only the few light
libraries Colab lacks (``COLAB_EXTRAS``), and never names torch. Locally,
under nbval and in CI, ``google.colab`` is not imported and the cell does
nothing, printing nothing.

    python -m lmnet_lib.course.colab notebooks/   # (re)write the cell into every notebook

``tests/test_site.py`` checks that every notebook holds ``CELL`` as written
here, and that its repository URL is the one of ``site/_config.yml``.
"""

from __future__ import annotations

import sys
from pathlib import Path

import nbformat

REPOSITORY = "https://github.com/lmnet-course/3d-lmnet-course"  # the same as site/_config.yml's repository.url
COLAB_EXTRAS = ("pyvista>=0.49,<0.50", "trimesh>=4.0", "fpsample>=0.3")  # what environment.txt pins and Colab lacks
MARKER = "# Google Colab only"

CELL = f'''{MARKER}: fetch the course and install it without touching Colab's own torch (elsewhere: nothing).
import sys

if "google.colab" in sys.modules:
    import os
    import subprocess

    if not os.path.isdir("/content/course"):
        subprocess.run(["git", "clone", "--depth", "1", "{REPOSITORY}", "/content/course"], check=True)
    subprocess.run([sys.executable, "-m", "pip", "install", "--quiet", "--no-deps", "-e", "/content/course"], check=True)
    subprocess.run([sys.executable, "-m", "pip", "install", "--quiet", {", ".join(repr(p) for p in COLAB_EXTRAS)}], check=True)
    sys.path.insert(0, "/content/course")  # the editable install is seen by new kernels only
    os.chdir("/content/course/notebooks")'''  # noqa: E501 (the cell's text, kept as the notebooks hold it)


def colab_cell_index(notebook) -> int | None:
    """The index of the notebook's Colab cell, or None."""
    for index, cell in enumerate(notebook.cells):
        if cell.cell_type == "code" and cell.source.startswith(MARKER):
            return index
    return None


def with_colab_cell(notebook) -> nbformat.NotebookNode:
    """The notebook with ``CELL`` as its first code cell (after the title), replacing an older copy."""
    index = colab_cell_index(notebook)
    if index is not None:
        notebook.cells[index].source = CELL
        return notebook
    first_code = next((i for i, cell in enumerate(notebook.cells) if cell.cell_type == "code"), len(notebook.cells))
    notebook.cells.insert(first_code, nbformat.v4.new_code_cell(CELL))
    return notebook


def main(argv=None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    if len(argv) != 1 or not Path(argv[0]).is_dir():
        print("usage: python -m lmnet_lib.course.colab NOTEBOOK_FOLDER", file=sys.stderr)
        return 2
    for path in sorted(Path(argv[0]).glob("[0-9][0-9]_*.ipynb")):
        notebook = nbformat.read(str(path), as_version=4)
        nbformat.write(with_colab_cell(notebook), str(path))
        print(f"{path}: Colab cell at {colab_cell_index(notebook)}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
