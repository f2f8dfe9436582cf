"""Structural tests of the course notebooks (no kernel started; nbval runs them).

- every notebook is valid and named NN_snake_case.ipynb, numbered without gaps;
- the README's syllabus lists each notebook on exactly one line;
- every exercise has a solution cell followed by its check cell;
- stored outputs are what nbval can compare: execution counts set, no stderr,
  no machine-specific paths;
- the released student copy holds no solution text and no hidden tests.
"""

import re
from pathlib import Path

import nbformat
import pytest

from lmnet_lib.course import exercises

ROOT = Path(__file__).resolve().parents[1]
NOTEBOOKS = sorted((ROOT / "notebooks").glob("*.ipynb"))
# Folders that only exist on some machine (temporary, home, CI work dirs) must not show in stored outputs.
MACHINE_PATH = re.compile("|".join(re.escape(f"/{folder}/") for folder in ("tmp", "home", "root", "work")))


def read(path):
    return nbformat.read(path, as_version=4)


def test_there_are_notebooks():
    assert len(NOTEBOOKS) >= 5, f"expected at least 5 notebooks, found {[p.name for p in NOTEBOOKS]}"


def test_names_are_numbered_without_gaps():
    for path in NOTEBOOKS:
        assert re.match(r"^\d\d_[a-z0-9_]+\.ipynb$", path.name), f"{path.name}: not NN_snake_case.ipynb"
    numbers = [int(p.name[:2]) for p in NOTEBOOKS]
    assert numbers == list(range(numbers[0], numbers[0] + len(numbers))), f"gaps in the numbering: {numbers}"
    assert numbers[0] in (0, 1)


@pytest.mark.parametrize("path", NOTEBOOKS, ids=lambda p: p.name)
def test_notebook_is_valid(path):
    nbformat.validate(read(path))


def test_readme_lists_each_notebook_once():
    readme = (ROOT / "README.md").read_text()
    for path in NOTEBOOKS:
        lines = [line for line in readme.splitlines() if path.name in line and line.lstrip().startswith("|")]
        assert len(lines) == 1, f"README.md: expected one syllabus line for {path.name}, found {len(lines)}"


@pytest.mark.parametrize("path", NOTEBOOKS, ids=lambda p: p.name)
def test_every_exercise_has_a_check(path):
    nb = read(path)
    solutions = [
        i for i, c in enumerate(nb.cells) if exercises.is_solution_cell(c) and not exercises.is_prediction_cell(c)
    ]
    checks = [i for i, c in enumerate(nb.cells) if exercises.is_check_cell(c)]
    if path.name.startswith("00_"):
        return  # the introduction has no exercises
    assert len(solutions) >= 2, f"{path.name}: expected at least two exercises, found {len(solutions)}"
    ids = [exercises.nbgrader_meta(nb.cells[i])["grade_id"] for i in solutions + checks]
    assert len(ids) == len(set(ids)), f"{path.name}: duplicate nbgrader grade_id in {ids}"
    for index in solutions:
        later = [c for c in checks if c > index]
        assert later, f"{path.name}: the exercise in cell {index} has no check cell after it"
        cell = nb.cells[index]
        assert exercises.BEGIN_SOLUTION in cell.source and exercises.END_SOLUTION in cell.source
    for index in checks:
        meta = exercises.nbgrader_meta(nb.cells[index])
        assert meta.get("points", 0) > 0, f"{path.name}: check cell {index} gives no points"
        assert "check" in nb.cells[index].source, f"{path.name}: check cell {index} calls no check"


@pytest.mark.parametrize("path", NOTEBOOKS, ids=lambda p: p.name)
def test_stored_outputs_are_comparable(path):
    for index, cell in enumerate(read(path).cells):
        if cell.cell_type != "code":
            continue
        assert cell.execution_count is not None or not cell.outputs, f"{path.name} cell {index}: outputs without count"
        for output in cell.outputs:
            assert output.get("name") != "stderr", f"{path.name} cell {index}: stderr stored: {output.get('text')!r}"
            assert output.get("output_type") != "error", f"{path.name} cell {index}: an error is stored"
            text = str(output.get("text", "")) + str(output.get("data", {}).get("text/plain", ""))
            assert not MACHINE_PATH.search(text), f"{path.name} cell {index}: a machine path"


def test_released_copies_hold_no_solutions(tmp_path):
    released = exercises.release(ROOT / "notebooks", tmp_path / "student")
    assert [p.name for p in released] == [p.name for p in NOTEBOOKS]
    for source_path, student_path in zip(NOTEBOOKS, released):
        source, student = read(source_path), read(student_path)
        student_text = "\n".join(c.source for c in student.cells)
        assert "BEGIN SOLUTION" not in student_text and "HIDDEN TESTS" not in student_text
        # Lines the notebook also shows outside its solutions (teaching code) may stay.
        shown = "\n".join(c.source for c in source.cells if not exercises.is_solution_cell(c))
        for cell in source.cells:
            if exercises.is_solution_cell(cell):
                solution = cell.source.split(exercises.BEGIN_SOLUTION)[1].split(exercises.END_SOLUTION)[0]
                for line in solution.strip().splitlines():
                    if len(line.strip()) > 12 and line.strip() not in shown:
                        assert line.strip() not in student_text, f"{source_path.name}: solution line left: {line!r}"
        assert all(not c.get("outputs") for c in student.cells if c.cell_type == "code")


PREDICTING = (
    "00_introduction.ipynb",
    "01_point_sampling.ipynb",
    "02_autoencoder.ipynb",
    "03_evaluation_protocol.ipynb",
    "04_latent_matching.ipynb",
    "05_diversity_loss.ipynb",
    "06_diverse_reconstructions.ipynb",
    "07_pix3d_evaluation.ipynb",
)


@pytest.mark.parametrize("name", PREDICTING)
def test_predict_then_run_questions_hide_their_answer_and_are_revealed_after_the_run(name, tmp_path):
    """A prediction cell holds the answer for the instructor; the student copy asks for it; a later cell prints
    the prediction beside what was measured."""
    nb = read(ROOT / "notebooks" / name)
    predictions = [i for i, c in enumerate(nb.cells) if exercises.is_prediction_cell(c)]
    assert 1 <= len(predictions) <= 2, f"{name}: expected one or two predict-then-run questions"
    for index in predictions:
        assert "Predict, then run" in nb.cells[index - 1].source, f"{name} cell {index}: no question before it"
        later = [c.source for c in nb.cells[index + 1 : index + 6] if c.cell_type == "code"]
        assert any("prediction" in source and "measured" in source for source in later), f"{name} cell {index}"
        assert not exercises.is_check_cell(nb.cells[index]) and nb.cells[index].outputs == []
        released = exercises.release_notebook(nb).cells[index].source
        assert exercises.PREDICTION_STUB in released and exercises.BEGIN_SOLUTION not in released
        assert "prediction = None" in released and "NotImplementedError" not in released


@pytest.mark.parametrize("path", NOTEBOOKS, ids=lambda p: p.name)
def test_each_notebook_states_its_time_in_its_first_cell(path):
    """The first cell ends with ``pacing.time_statement``: reading (words / 200 a minute) + the exercises' stated
    minutes + the quick-mode run time on 2 cores, recomputed here from the notebook as it is now."""
    from lmnet_lib.course import pacing

    first = read(path).cells[0]
    assert first.cell_type == "markdown"
    assert first.source.rstrip().endswith(pacing.time_statement(path)), (
        f"{path.name}: the first cell should end with {pacing.time_statement(path)!r}"
    )


def test_notebook_minutes_add_reading_exercises_and_running(tmp_path):
    import json

    from lmnet_lib.course import pacing

    path = tmp_path / "04_latent_matching.ipynb"
    cells = [
        {"cell_type": "markdown", "metadata": {}, "source": ["word " * 401]},
        {"cell_type": "code", "metadata": {}, "source": ["x = 1 " * 999], "outputs": [], "execution_count": None},
    ]
    path.write_text(json.dumps({"cells": cells, "metadata": {}, "nbformat": 4, "nbformat_minor": 5}))
    minutes = pacing.notebook_minutes(path)
    assert minutes["reading"] == 3, "401 words at 200 a minute, rounded up; code is not read"
    assert minutes["exercises"] == 50 and minutes["running"] == -(-pacing.RUN_SECONDS[path.name] // 60)
    assert minutes["total"] % 5 == 0 and minutes["total"] >= 3 + 50 + minutes["running"]
    with pytest.raises(ValueError, match="has no run time in lmnet_lib.course.pacing.RUN_SECONDS"):
        pacing.notebook_minutes(tmp_path / "09_new.ipynb")


# The reconstructions that carry a claim, drawn large enough to see legs and stems: (notebook, cell id, panels in
# each of its PNGs). Each panel must be at least 300 px wide in the stored PNG.
READABLE_FIGURES = (
    ("02_autoencoder.ipynb", "67beb142", 4),
    ("02_autoencoder.ipynb", "0fc84792", 5),
    ("04_latent_matching.ipynb", "2f064cc2", 5),
    ("05_diversity_loss.ipynb", "ae83fede", 2),
    ("06_diverse_reconstructions.ipynb", "figure4-02", None),  # its own layout: checked by height below
    ("07_pix3d_evaluation.ipynb", "b9de6707", 4),
    ("07_pix3d_evaluation.ipynb", "93e120dd", None),  # the inputs, then a row of clouds per record
)
SHOW_3D_NOTEBOOKS = ("02_autoencoder.ipynb", "04_latent_matching.ipynb", "06_diverse_reconstructions.ipynb")


def _png_sizes(cell) -> list:
    import base64
    import struct

    sizes = []
    for output in cell.get("outputs", []):
        data = output.get("data", {}).get("image/png")
        if data:
            header = base64.b64decode(data[:64])
            sizes.append(struct.unpack(">II", header[16:24]))  # the IHDR chunk: width, height
    return sizes


@pytest.mark.parametrize("name, cell_id, panels", READABLE_FIGURES)
def test_reconstructions_that_carry_a_claim_are_at_least_300_px_a_panel(name, cell_id, panels):
    cell = next(c for c in read(ROOT / "notebooks" / name).cells if c.get("id") == cell_id)
    sizes = _png_sizes(cell)
    assert sizes, f"{name} {cell_id}: no stored PNG"
    for width, height in sizes:
        if panels is None:
            assert height >= 300, f"{name} {cell_id}: a {width}x{height} figure"
        else:
            assert width / panels >= 300 and height >= 200, f"{name} {cell_id}: {width}x{height} for {panels} panels"


@pytest.mark.parametrize("name", SHOW_3D_NOTEBOOKS)
def test_the_rotatable_view_is_used(name):
    code = "\n".join(c.source for c in read(ROOT / "notebooks" / name).cells if c.cell_type == "code")
    assert "show_3d(" in code, f"{name}: no show_3d view (static under nbval, rotatable in JupyterLab)"
