"""The Colab cell (``lmnet_lib.course.colab``): in every notebook, a no-op here, and in Colab an install
that leaves torch alone."""

import re
import subprocess
import sys
import types
from pathlib import Path

import nbformat
import pytest

from lmnet_lib.course import colab

ROOT = Path(__file__).resolve().parents[1]
NOTEBOOKS = sorted((ROOT / "notebooks").glob("[0-9][0-9]_*.ipynb"))


@pytest.mark.parametrize("path", NOTEBOOKS, ids=lambda p: p.name)
def test_every_notebook_starts_its_code_with_the_colab_cell(path):
    notebook = nbformat.read(str(path), as_version=4)
    first_code = next(i for i, cell in enumerate(notebook.cells) if cell.cell_type == "code")
    assert colab.colab_cell_index(notebook) == first_code, (
        f"{path.name}: run python -m lmnet_lib.course.colab notebooks"
    )
    assert notebook.cells[first_code].source == colab.CELL
    assert notebook.cells[first_code].outputs == []  # it prints nothing outside Colab, so nbval compares nothing


def test_the_repository_is_the_one_of_the_site_config():
    config = (ROOT / "site" / "_config.yml").read_text(encoding="utf-8")
    assert re.search(r"^repository:\s*\n\s+url:\s*(\S+)", config, re.M).group(1) == colab.REPOSITORY


def test_the_extras_are_pinned_as_environment_txt_pins_them_and_torch_is_not_among_them():
    pins = {
        re.split(r"[<>=\[]", line)[0]: line.strip()
        for line in (ROOT / "environment.txt").read_text().splitlines()
        if line.strip() and not line.startswith(("#", "-"))
    }
    for extra in colab.COLAB_EXTRAS:
        assert pins[re.split(r"[<>=\[]", extra)[0]] == extra
    assert not any("torch" in extra for extra in colab.COLAB_EXTRAS)


def _run_cell(monkeypatch, in_colab: bool) -> list:
    calls = []
    monkeypatch.setattr(subprocess, "run", lambda args, **kwargs: calls.append(list(args)))
    monkeypatch.setattr("os.chdir", lambda path: calls.append(["chdir", path]))
    monkeypatch.setattr("os.path.isdir", lambda path: False)
    if in_colab:
        monkeypatch.setitem(sys.modules, "google.colab", types.ModuleType("google.colab"))
    path_before = list(sys.path)
    exec(compile(colab.CELL, "colab cell", "exec"), {})
    monkeypatch.setattr(sys, "path", path_before)
    return calls


def test_outside_colab_the_cell_does_nothing(monkeypatch, capsys):
    assert "google.colab" not in sys.modules
    assert _run_cell(monkeypatch, in_colab=False) == []
    assert capsys.readouterr() == ("", "")


def test_in_colab_the_cell_installs_the_course_without_its_dependencies_and_never_torch(monkeypatch):
    calls = _run_cell(monkeypatch, in_colab=True)
    assert calls[0] == ["git", "clone", "--depth", "1", colab.REPOSITORY, "/content/course"]
    assert calls[1] == [sys.executable, "-m", "pip", "install", "--quiet", "--no-deps", "-e", "/content/course"]
    assert calls[2] == [sys.executable, "-m", "pip", "install", "--quiet", *colab.COLAB_EXTRAS]
    assert calls[3] == ["chdir", "/content/course/notebooks"]
    assert not any("torch" in arg for call in calls for arg in call)


def test_writing_the_cell_twice_keeps_one(tmp_path):
    notebook = nbformat.v4.new_notebook(
        cells=[nbformat.v4.new_markdown_cell("# title"), nbformat.v4.new_code_cell("x = 1")]
    )
    once = colab.with_colab_cell(notebook)
    twice = colab.with_colab_cell(once)
    assert [cell.source for cell in twice.cells] == ["# title", colab.CELL, "x = 1"]
