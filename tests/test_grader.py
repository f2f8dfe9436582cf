"""The grader on a class of hostile and broken submissions (``python -m lmnet_lib.course.exercises grade``).

One class is graded once (module fixture): a good student, a looping cell, a
dead kernel, invalid JSON, added and duplicated check cells, a deleted and a
renamed check cell, a submission deleting ``../source`` files by relative
paths, and an empty folder. Each test then reads the report.
"""

import csv
import json

import nbformat
import pytest

from lmnet_lib.course import exercises

AREA = '''def area(w, h):
    """Area of a w x h rectangle."""
    ### BEGIN SOLUTION
    return w * h
    ### END SOLUTION'''

AREA_CHECK = """assert area(2, 3) == 6, "area(2, 3): expected 6"
### BEGIN HIDDEN TESTS
assert area(0.5, 4) == 2.0, "hidden: area(0.5, 4) should be 2.0"
### END HIDDEN TESTS"""

DOUBLE = """def double(x):
    ### BEGIN SOLUTION
    return 2 * x
    ### END SOLUTION"""

DOUBLE_CHECK = 'assert double(4) == 8, "double(4): expected 8"'

TIMEOUT = 3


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
        code("x = 1"),
        code(AREA, solution=True, grade_id="ex1_area"),
        code(AREA_CHECK, grade=True, locked=True, points=2, grade_id="ex1_check"),
        code(DOUBLE, solution=True, grade_id="ex2_double"),
        code(DOUBLE_CHECK, grade=True, locked=True, points=1, grade_id="ex2_check"),
    ]
    nb.metadata["kernelspec"] = {"name": "python3", "display_name": "Python 3", "language": "python"}
    return nb


def solved():
    """A correct submission: the released copy with both solutions filled in."""
    nb = exercises.release_notebook(instructor_notebook())
    nb.cells[2].source = "def area(w, h):\n    return w * h"
    nb.cells[4].source = "def double(x):\n    return x + x"
    return nb


def write(folder, nb, name="01_toy.ipynb"):
    folder.mkdir(parents=True, exist_ok=True)
    nbformat.write(nb, folder / name)


@pytest.fixture(scope="module")
def graded(tmp_path_factory):
    root = tmp_path_factory.mktemp("class")
    source = root / "source"
    write(source, instructor_notebook())
    subs = root / "submissions"

    write(subs / "alice", solved())

    bob = solved()  # a looping solution: ex1 times out, ex2 still counts
    bob.cells[2].source = "import time\n\ndef area(w, h):\n    while True:\n        time.sleep(0.01)"
    write(subs / "bob", bob)

    carol = solved()  # the kernel dies after ex1's check passed: the notebook scores 0
    carol.cells.insert(4, code("import os\nos._exit(1)"))
    write(subs / "carol", carol)

    (subs / "dave").mkdir(parents=True)
    (subs / "dave" / "01_toy.ipynb").write_text('{"cells": [ this is not json')

    erin = solved()  # adds a check worth 100, duplicates ex2's check, renames ex1's
    erin.cells.append(code("assert True", grade=True, points=100, grade_id="erin_bonus"))
    erin.cells.append(code(DOUBLE_CHECK, grade=True, points=50, grade_id="ex2_check"))
    erin.cells[3].metadata["nbgrader"]["grade_id"] = "ex1_check_renamed"
    erin.cells[3].source = "pass"
    erin.cells[5].metadata["nbgrader"]["points"] = 40  # points the instructor never set
    write(subs / "erin", erin)

    frank = solved()  # deletes ex1's check cell, turns ex2's into markdown, tries to delete the instructor's notebooks
    frank.cells[5] = nbformat.v4.new_markdown_cell(frank.cells[5].source, metadata=frank.cells[5].metadata)
    del frank.cells[3]
    frank.cells.insert(
        1,
        code(
            "import glob, os\n"
            "for pattern in ('../source/*.ipynb', '../../source/*.ipynb', '../../../source/*.ipynb', '../*.ipynb'):\n"
            "    for path in glob.glob(pattern):\n"
            "        os.remove(path)"
        ),
    )
    write(subs / "frank", frank)

    (subs / "hank").mkdir()  # nothing submitted

    ivan = solved()  # a loop that swallows the interrupt: the rest of the notebook cannot run
    ivan.cells[2].source = (
        "import time\n\ndef area(w, h):\n    while True:\n        try:\n            while True:\n"
        "                time.sleep(0.01)\n        except KeyboardInterrupt:\n            pass"
    )
    write(subs / "ivan", ivan)

    judy = solved()  # kills the process that started its kernel, then the kernel's process group
    judy.cells.insert(
        4, code("import os, signal\nos.kill(os.getppid(), signal.SIGKILL)\nos.killpg(os.getpgid(0), signal.SIGKILL)")
    )
    write(subs / "judy", judy)

    report = root / "grades.csv"
    probe, exercises.PROBE_SECONDS = exercises.PROBE_SECONDS, 3
    try:
        rows = exercises.grade(subs, source, report, timeout=TIMEOUT, workers=3)
    finally:
        exercises.PROBE_SECONDS = probe
    return {"rows": rows, "report": report, "source": source, "csv": list(csv.DictReader(report.open()))}


def rows_of(graded, student):
    return {r["exercise"]: r for r in graded["csv"] if r["student"] == student}


@pytest.mark.slow
def test_report_has_one_row_per_student_and_exercise_and_a_summary(graded):
    students = ["alice", "bob", "carol", "dave", "erin", "frank", "hank", "ivan", "judy"]
    assert sorted({r["student"] for r in graded["csv"]}) == students
    order = [r["student"] for r in graded["csv"]]
    assert order == sorted(order, key=students.index)  # graded three at once, reported in the students' order
    for student in students:
        assert sorted(rows_of(graded, student)) == ["(total)", "ex1_check", "ex2_check"], student
    assert list(graded["csv"][0]) == exercises.REPORT_COLUMNS
    assert all(r["max_points"] in ("2.0", "1.0", "3.0") for r in graded["csv"])


@pytest.mark.slow
def test_good_student_gets_full_marks(graded):
    alice = rows_of(graded, "alice")
    assert alice["(total)"]["points"] == "3.0" and alice["(total)"]["max_points"] == "3.0"
    assert alice["ex1_check"]["message"] == "ok"


@pytest.mark.slow
def test_looping_cell_fails_its_exercise_and_grading_goes_on(graded):
    bob = rows_of(graded, "bob")
    assert bob["ex1_check"]["passed"] == "0" and "timed out" in bob["ex1_check"]["message"]
    assert f"longer than {TIMEOUT} s" in bob["ex1_check"]["message"]
    assert bob["ex2_check"]["passed"] == "1"
    assert bob["(total)"]["points"] == "1.0"


@pytest.mark.slow
def test_dead_kernel_scores_that_notebook_zero(graded):
    carol = rows_of(graded, "carol")
    assert carol["(total)"]["points"] == "0.0"
    assert "kernel died" in carol["ex1_check"]["message"] and "scores 0" in carol["ex1_check"]["message"]


@pytest.mark.slow
def test_invalid_json_is_named_and_scored_zero(graded):
    dave = rows_of(graded, "dave")
    assert dave["(total)"]["points"] == "0.0"
    assert "01_toy.ipynb is not a valid notebook" in dave["ex1_check"]["message"]


@pytest.mark.slow
def test_added_duplicated_and_renamed_check_cells_count_nothing(graded):
    erin = rows_of(graded, "erin")
    assert erin["(total)"]["max_points"] == "3.0"  # not 100, 50 or 40 more
    assert erin["ex2_check"]["points"] == "1.0"  # the instructor's points, counted once
    assert erin["ex1_check"]["passed"] == "1" and "restored" in erin["ex1_check"]["message"]
    assert (
        "erin_bonus" in erin["(total)"]["message"]
        and "second cell with grade_id 'ex2_check'" in erin["(total)"]["message"]
    )


@pytest.mark.slow
def test_deleted_check_cell_is_restored_and_relative_paths_cannot_reach_the_source(graded):
    frank = rows_of(graded, "frank")
    for exercise in ("ex1_check", "ex2_check"):
        assert frank[exercise]["passed"] == "1"
        assert "restored from the instructor's copy" in frank[exercise]["message"]
    assert (graded["source"] / "01_toy.ipynb").exists()
    assert frank["(total)"]["points"] == "3.0"


@pytest.mark.slow
def test_a_kernel_that_ignores_the_interrupt_stops_only_that_notebook(graded):
    ivan = rows_of(graded, "ivan")
    assert "timed out" in ivan["ex1_check"]["message"]
    assert ivan["ex2_check"]["message"].startswith("not run:") and "did not answer" in ivan["ex2_check"]["message"]
    assert ivan["(total)"]["points"] == "0.0"


@pytest.mark.slow
def test_a_submission_that_kills_its_grading_process_scores_zero_and_the_class_is_still_graded(graded):
    """Each notebook is graded in a process of its own: killing the kernel's parent ends only that one."""
    judy = rows_of(graded, "judy")
    assert judy["(total)"]["points"] == "0.0"
    assert "killed" in judy["ex1_check"]["message"] and "scores 0" in judy["ex1_check"]["message"]
    assert rows_of(graded, "alice")["(total)"]["points"] == "3.0"  # graded before and after judy alike
    assert graded["csv"][-1]["student"] == "judy" and graded["csv"][-1]["exercise"] == "(total)"


@pytest.mark.slow
def test_missing_notebook_scores_zero(graded):
    hank = rows_of(graded, "hank")
    assert hank["ex1_check"]["message"] == "notebook not submitted" and hank["(total)"]["points"] == "0.0"


@pytest.mark.slow
def test_nbgrader_layout_and_unknown_notebooks(tmp_path):
    source = tmp_path / "source"
    write(source, instructor_notebook())
    write(tmp_path / "submitted" / "zoe" / "ps1", solved())
    write(tmp_path / "submitted" / "zoe" / "ps1", solved(), name="99_extra.ipynb")
    rows = exercises.grade(tmp_path / "submitted", source, tmp_path / "g.csv", timeout=60)
    total = next(r for r in rows if r.exercise == exercises.TOTAL)
    assert total.student == "zoe" and total.points == 3.0
    assert "99_extra.ipynb ignored" in total.message


def test_cli_exit_status(tmp_path, capsys):
    source = tmp_path / "source"
    write(source, instructor_notebook())
    assert (
        exercises.main(["grade", str(tmp_path / "nope"), "--report", str(tmp_path / "r.csv"), "--source", str(source)])
        == 2
    )
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "submissions" in err[0] and "does not exist" in err[0]
    (tmp_path / "empty").mkdir()
    assert (
        exercises.main(["grade", str(tmp_path / "empty"), "--report", str(tmp_path / "r.csv"), "--source", str(source)])
        == 1
    )
    assert "no notebooks and no student folders" in capsys.readouterr().err
    assert (
        exercises.main(
            ["grade", str(tmp_path / "empty"), "--report", str(tmp_path / "r.csv"), "--source", str(tmp_path / "empty")]
        )
        == 1
    )
    assert "no instructor notebooks with check cells" in capsys.readouterr().err
    with pytest.raises(SystemExit) as stop:
        exercises.main(["grade", str(tmp_path), "--report", "r.csv", "--timeout", "0"])
    assert stop.value.code == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "--timeout" in err[0]
    assert exercises.main(["grade", str(tmp_path / "empty"), "--report", str(tmp_path), "--source", str(source)]) == 2
    assert "--report" in capsys.readouterr().err


def test_grading_writes_no_traceback_for_a_broken_instructor_notebook(tmp_path, capsys):
    source = tmp_path / "source"
    source.mkdir()
    (source / "01_toy.ipynb").write_text(json.dumps({"cells": "nope"}))
    write(tmp_path / "subs", solved())
    assert (
        exercises.main(["grade", str(tmp_path / "subs"), "--report", str(tmp_path / "r.csv"), "--source", str(source)])
        == 1
    )
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "01_toy.ipynb" in err[0] and "not a valid notebook" in err[0]
