"""Tests for lmnet_lib.course.exercises: release student copies and grade submissions."""

import csv
import sys

import nbformat
import pytest

from lmnet_lib.course import exercises

SOLUTION_1 = '''def area(w, h):
    """Area of a w x h rectangle."""
    ### BEGIN SOLUTION
    return w * h
    ### END SOLUTION'''

CHECK_1 = """assert area(2, 3) == 6, "area(2, 3): expected 6"
### BEGIN HIDDEN TESTS
assert area(0.5, 4) == 2.0, "hidden: area(0.5, 4) should be 2.0"
### END HIDDEN TESTS"""

SOLUTION_2 = """def double(x):
    ### BEGIN SOLUTION
    return 2 * x
    ### END SOLUTION"""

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
    assert "assert area(2, 3) == 6" in text  # visible tests stay
    assert "raise NotImplementedError" in student.cells[2].source
    assert "    raise NotImplementedError" in student.cells[2].source  # indentation kept
    assert all(c.outputs == [] and c.execution_count is None for c in student.cells if c.cell_type == "code")
    nbformat.validate(student)


def test_release_refuses_to_overwrite(course, tmp_path):
    exercises.release(course, tmp_path / "student")
    with pytest.raises(ValueError, match="refusing to overwrite"):
        exercises.release(course, tmp_path / "student")


def test_release_cli_exit_status(course, tmp_path, capsys):
    assert exercises.main(["release", str(tmp_path / "missing"), "--out", str(tmp_path / "s")]) == 2
    assert exercises.main(["release", str(tmp_path), "--out", str(tmp_path / "s")]) == 1  # no NN_name notebooks
    assert exercises.main(["release", str(course), "--out", str(tmp_path / "s")]) == 0
    assert exercises.main(["release", str(course), "--out", str(tmp_path / "s")]) == 2  # would overwrite
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 3 and all(line.startswith("error: ") for line in err)
    assert "refusing to overwrite" in err[-1]


def test_unclosed_marker_is_an_error():
    with pytest.raises(ValueError, match="never closed"):
        exercises.student_source("### BEGIN SOLUTION\nx = 1", "cell 3")
    with pytest.raises(ValueError, match="without"):
        exercises.without_hidden_tests("x = 1\n### END HIDDEN TESTS", "cell 4")


@pytest.mark.slow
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
    assert [(r["student"], r["exercise"], r["passed"], r["points"]) for r in rows] == [
        ("student", "ex1_check", "0", "0.0"),
        ("student", "ex2_check", "1", "1.0"),
        ("student", "(total)", "1", "1.0"),
    ]
    assert rows[-1]["max_points"] == "3.0" and rows[-1]["message"].startswith("1 of 2 exercises passed")


@pytest.mark.slow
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


@pytest.mark.slow
def test_cli_release_and_grade(course, tmp_path, capsys):
    assert exercises.main(["release", str(course), "--out", str(tmp_path / "s")]) == 0
    assert (
        exercises.main(["grade", str(tmp_path / "s"), "--report", str(tmp_path / "r.csv"), "--source", str(course)])
        == 0
    )
    out = capsys.readouterr().out
    assert "s: total 0/3" in out


# ---------------------------------------------------------------- the course's exercises

import importlib  # noqa: E402
import os  # noqa: E402
import re  # noqa: E402
import shutil  # noqa: E402
import subprocess  # noqa: E402
from pathlib import Path  # noqa: E402

from lmnet_lib.course.checks import EXERCISES  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
NOTEBOOKS = ROOT / "notebooks"
STATED = re.compile(r"\*(?:Optional\. )?About (\d+) minutes, (\d+) points?\.\*")


def course_notebook(name):
    return nbformat.read(NOTEBOOKS / name, as_version=4)


def test_every_check_cell_of_the_course_is_a_listed_exercise():
    listed = {(e.notebook, e.check_id) for e in EXERCISES}
    found = set()
    for path in sorted(NOTEBOOKS.glob("0[1-9]_*.ipynb")):
        for cell in nbformat.read(path, as_version=4).cells:
            if exercises.is_check_cell(cell):
                found.add((path.name, exercises.nbgrader_meta(cell)["grade_id"]))
    assert found == listed
    for notebook in {e.notebook for e in EXERCISES}:
        assert notebook in {p.name for p in NOTEBOOKS.glob("*.ipynb")}
    assert {e.notebook[:2] for e in EXERCISES} == {"01", "02", "03", "04", "05", "06", "07"}


@pytest.mark.parametrize("exercise", EXERCISES, ids=lambda e: e.check_id)
def test_each_exercise_states_its_time_and_points(exercise):
    nb = course_notebook(exercise.notebook)
    ids = [exercises.nbgrader_meta(c).get("grade_id") for c in nb.cells]
    solution, check = ids.index(exercise.solution_id), ids.index(exercise.check_id)
    assert check == solution + 1, "the check cell follows its solution cell"
    assert exercises.nbgrader_meta(nb.cells[check])["points"] == exercise.points
    intro = next(c for c in reversed(nb.cells[:solution]) if c.cell_type == "markdown")
    assert intro.source.startswith(f"### Exercise {exercise.number}"), intro.source[:80]
    stated = STATED.search(intro.source)
    assert stated, f"{exercise.check_id}: the introduction does not say '*About N minutes, P points.*'"
    assert (int(stated.group(1)), int(stated.group(2))) == (exercise.minutes, exercise.points)
    module, function = exercise.check.split(".")
    assert callable(getattr(importlib.import_module(f"lmnet_lib.course.checks.{module}"), function))
    assert f"{function}(" in nb.cells[check].source
    assert "BEGIN HIDDEN TESTS" in nb.cells[check].source, "each check has hidden tests with hard-coded values"


@pytest.mark.parametrize("exercise", EXERCISES, ids=lambda e: e.check_id)
def test_each_exercise_has_tests_for_a_library_call_and_the_notebooks_solution(exercise):
    module, function = exercise.check.split(".")
    tests = (ROOT / "tests" / f"test_exercise_checks_{module}.py").read_text()
    assert f"{function}(" in tests
    assert "may not be called here" in tests and "test_the_notebooks_solutions_pass" in tests


@pytest.mark.slow
def test_nbgrader_generate_assignment_accepts_the_notebooks(tmp_path):
    pytest.importorskip("nbgrader")
    course = tmp_path / "course"
    (course / "source" / "ps1").mkdir(parents=True)
    for path in sorted(NOTEBOOKS.glob("0[1-7]_*.ipynb")):
        shutil.copy(path, course / "source" / "ps1" / path.name)
    bin_dir = str(Path(sys.executable).parent)  # nbgrader runs `alembic` from the PATH
    env = {**os.environ, "PATH": bin_dir + os.pathsep + os.environ.get("PATH", "")}
    done = subprocess.run(
        [
            sys.executable,
            "-m",
            "nbgrader",
            "generate_assignment",
            "ps1",
            "--force",
            f"--CourseDirectory.root={course}",
            f"--CourseDirectory.db_url=sqlite:///{course}/gb.db",
        ],
        cwd=course,
        env=env,
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert done.returncode == 0, done.stdout[-2000:] + done.stderr[-2000:]
    released = sorted(p.name for p in (course / "release" / "ps1").glob("*.ipynb"))
    assert released == sorted(p.name for p in NOTEBOOKS.glob("0[1-7]_*.ipynb"))
    for path in (course / "release" / "ps1").glob("*.ipynb"):
        text = path.read_text()
        assert "BEGIN SOLUTION" not in text and "BEGIN HIDDEN TESTS" not in text, path.name


def test_the_instructors_page_lists_each_exercise_with_its_time_and_points():
    page = (ROOT / "docs" / "instructors.md").read_text()
    for e in EXERCISES:
        rows = [line for line in page.splitlines() if line.startswith(f"| {e.notebook[:2]} | {e.number} ")]
        assert len(rows) == 1, f"docs/instructors.md: expected one row for {e.check_id}"
        assert rows[0].rstrip().endswith(f"| {e.minutes} | {e.points} |"), rows[0]
    assert f"({sum(e.minutes for e in EXERCISES)} minutes) and {sum(e.points for e in EXERCISES)} points" in page
