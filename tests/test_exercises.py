"""Tests for lmnet_lib.exercises: release student copies and grade submissions."""

import csv
import sys

import nbformat
import pytest

from lmnet_lib import exercises

SOLUTION_1 = '''def area(w, h):
    """Area of a w x h rectangle."""
    ### BEGIN SOLUTION
    return w * h
    ### END SOLUTION'''

CHECK_1 = '''assert area(2, 3) == 6, "area(2, 3): expected 6"
### BEGIN HIDDEN TESTS
assert area(0.5, 4) == 2.0, "hidden: area(0.5, 4) should be 2.0"
### END HIDDEN TESTS'''

SOLUTION_2 = '''def double(x):
    ### BEGIN SOLUTION
    return 2 * x
    ### END SOLUTION'''

CHECK_2 = 'assert double(4) == 8, "double(4): expected 8"'


def code(source, **nbgrader):
    cell = nbformat.v4.new_code_cell(source)
    if nbgrader:
        meta = {"schema_version": 3, "locked": False, "solution": False, "grade": False, "task": False}
        meta.update(nbgrader)
        cell.metadata["nbgrader"] = meta
    return cell


def instructor_notebook():
    nb = nbformat.v4.new_notebook()
    nb.cells = [
        nbformat.v4.new_markdown_cell("# Exercises"),
        code("x = 1\nprint(x)"),
        code(SOLUTION_1, solution=True, grade_id="ex1_area"),
        code(CHECK_1, grade=True, locked=True, points=2, grade_id="ex1_check"),
        code(SOLUTION_2, solution=True, grade_id="ex2_double"),
        code(CHECK_2, grade=True, locked=True, points=1, grade_id="ex2_check"),
    ]
    nb.cells[1].outputs = [nbformat.v4.new_output("stream", name="stdout", text="1\n")]
    nb.cells[1].execution_count = 1
    nb.metadata["kernelspec"] = {"name": "python3", "display_name": "Python 3", "language": "python"}
    return nb


@pytest.fixture
def course(tmp_path):
    folder = tmp_path / "notebooks"
    folder.mkdir()
    nbformat.write(instructor_notebook(), folder / "01_toy.ipynb")
    return folder


def test_release_removes_solutions_hidden_tests_and_outputs(course, tmp_path):
    written = exercises.release(course, tmp_path / "student")
    student = nbformat.read(written[0], as_version=4)
    text = "\n".join(cell.source for cell in student.cells)
    assert "return w * h" not in text and "return 2 * x" not in text
    assert "BEGIN SOLUTION" not in text and "HIDDEN" not in text and "area(0.5, 4)" not in text
    assert 'assert area(2, 3) == 6' in text  # visible tests stay
    assert "raise NotImplementedError" in student.cells[2].source
    assert "    raise NotImplementedError" in student.cells[2].source  # indentation kept
    assert all(c.outputs == [] and c.execution_count is None for c in student.cells if c.cell_type == "code")
    nbformat.validate(student)


def test_release_refuses_to_overwrite(course, tmp_path):
    exercises.release(course, tmp_path / "student")
    with pytest.raises(ValueError, match="refusing to overwrite"):
        exercises.release(course, tmp_path / "student")


def test_unclosed_marker_is_an_error():
    with pytest.raises(ValueError, match="never closed"):
        exercises.student_source("### BEGIN SOLUTION\nx = 1", "cell 3")
    with pytest.raises(ValueError, match="without"):
        exercises.without_hidden_tests("x = 1\n### END HIDDEN TESTS", "cell 4")


def test_grading_gives_per_exercise_results(course, tmp_path):
    """Release, solve only exercise 2, tamper with a check: the grades say so."""
    student_dir = tmp_path / "student"
    path = exercises.release(course, student_dir)[0]
    submitted = nbformat.read(path, as_version=4)
    submitted.cells[4].source = "def double(x):\n    return x + x"
    submitted.cells[3].source = "pass  # a student removing the check does not help"
    nbformat.write(submitted, path)

    report = tmp_path / "grades.csv"
    results = exercises.grade(student_dir, course, report, timeout=120)
    by_id = {r.exercise: r for r in results}
    assert not by_id["ex1_check"].passed and by_id["ex1_check"].points == 0
    assert "NotImplementedError" in by_id["ex1_check"].message or "NameError" in by_id["ex1_check"].message
    assert by_id["ex2_check"].passed and by_id["ex2_check"].points == 1
    rows = list(csv.DictReader(report.open()))
    assert [(r["exercise"], r["passed"], r["points"]) for r in rows] == [
        ("ex1_check", "0", "0.0"),
        ("ex2_check", "1", "1.0"),
    ]


def test_hidden_tests_are_restored_when_grading(course, tmp_path):
    """A solution that passes the visible test but not the hidden one fails."""
    student_dir = tmp_path / "student"
    path = exercises.release(course, student_dir)[0]
    submitted = nbformat.read(path, as_version=4)
    submitted.cells[2].source = "def area(w, h):\n    return 6"
    submitted.cells[4].source = "def double(x):\n    return 2 * x"
    nbformat.write(submitted, path)
    results = exercises.grade(student_dir, course, tmp_path / "g.csv", timeout=120)
    ex1 = next(r for r in results if r.exercise == "ex1_check")
    assert not ex1.passed and "hidden: area(0.5, 4) should be 2.0" in ex1.message


def test_cli_release_and_grade(course, tmp_path, capsys):
    assert exercises.main(["release", str(course), "--out", str(tmp_path / "s")]) == 0
    assert exercises.main(["grade", str(tmp_path / "s"), "--report", str(tmp_path / "r.csv"), "--source", str(course)]) == 0
    out = capsys.readouterr().out
    assert "total 0/3" in out
