"""Release and grade the notebook exercises, with or without nbgrader.

The course notebooks are the instructor's version. Their exercise cells use
nbgrader's conventions, so ``nbgrader generate_assignment`` works on them:

- a *solution* cell carries ``metadata.nbgrader.solution = true`` and marks
  the answer between ``### BEGIN SOLUTION`` and ``### END SOLUTION``;
- a *check* cell carries ``metadata.nbgrader.grade = true`` and ``points``;
  tests the student must not see sit between ``### BEGIN HIDDEN TESTS`` and
  ``### END HIDDEN TESTS``.

Without nbgrader, two commands do the same job:

    python -m lmnet_lib.exercises release notebooks/ --out DIR
    python -m lmnet_lib.exercises grade DIR --report grades.csv

``release`` writes student copies: solutions replaced by a stub that raises
``NotImplementedError``, hidden tests removed, outputs cleared. ``grade``
restores every check cell from the instructor's notebook (so hidden tests
come back and edited checks do not count), executes each submitted notebook
top to bottom and records, per exercise, pass or fail and the points.
"""

from __future__ import annotations

import argparse
import copy
import csv
import re
import sys
from dataclasses import dataclass
from pathlib import Path

import nbformat

BEGIN_SOLUTION, END_SOLUTION = "### BEGIN SOLUTION", "### END SOLUTION"
BEGIN_HIDDEN, END_HIDDEN = "### BEGIN HIDDEN TESTS", "### END HIDDEN TESTS"
STUB = "raise NotImplementedError(\"Exercise: replace this line with your code\")"
NOTEBOOK_NAME = re.compile(r"^\d\d_[a-z0-9_]+\.ipynb$")


def nbgrader_meta(cell) -> dict:
    """The cell's nbgrader metadata ({} when it has none)."""
    return cell.get("metadata", {}).get("nbgrader", {})


def is_solution_cell(cell) -> bool:
    return bool(nbgrader_meta(cell).get("solution"))


def is_check_cell(cell) -> bool:
    return bool(nbgrader_meta(cell).get("grade"))


def course_notebooks(folder) -> list[Path]:
    """The numbered notebooks ``NN_snake_case.ipynb`` of a folder, in order."""
    folder = Path(folder)
    if not folder.is_dir():
        raise ValueError(f"notebooks folder: expected a directory, got {folder}")
    return sorted(p for p in folder.glob("*.ipynb") if NOTEBOOK_NAME.match(p.name))


def _replace_regions(source: str, begin: str, end: str, replacement, where: str) -> str:
    """Replace every ``begin ... end`` region of ``source``.

    replacement(indent) gives the lines to put instead (a list, maybe empty).
    A begin without its end is an authoring error and raises ValueError.
    """
    out, inside, indent = [], False, ""
    for number, line in enumerate(source.splitlines(), start=1):
        stripped = line.strip()
        if stripped == begin:
            if inside:
                raise ValueError(f"{where}: line {number}: {begin!r} inside another {begin!r}")
            inside, indent = True, line[: len(line) - len(line.lstrip())]
            out.extend(replacement(indent))
        elif stripped == end:
            if not inside:
                raise ValueError(f"{where}: line {number}: {end!r} without {begin!r}")
            inside = False
        elif not inside:
            out.append(line)
    if inside:
        raise ValueError(f"{where}: {begin!r} is never closed by {end!r}")
    return "\n".join(out)


def student_source(source: str, where: str = "cell") -> str:
    """A solution cell's source with each solution replaced by the stub."""
    return _replace_regions(
        source,
        BEGIN_SOLUTION,
        END_SOLUTION,
        lambda indent: [f"{indent}# YOUR CODE HERE", f"{indent}{STUB}"],
        where,
    )


def without_hidden_tests(source: str, where: str = "cell") -> str:
    """A check cell's source with its hidden tests removed."""
    return _replace_regions(source, BEGIN_HIDDEN, END_HIDDEN, lambda indent: [], where)


def release_notebook(notebook) -> nbformat.NotebookNode:
    """The student copy of one instructor notebook (a new object)."""
    student = copy.deepcopy(notebook)
    for index, cell in enumerate(student.cells):
        where = f"cell {index}"
        if cell.cell_type == "code":
            cell.outputs, cell.execution_count = [], None
        if is_solution_cell(cell):
            cell.source = student_source(cell.source, where)
        if is_check_cell(cell):
            cell.source = without_hidden_tests(cell.source, where)
        if BEGIN_SOLUTION in cell.source or BEGIN_HIDDEN in cell.source:
            raise ValueError(
                f"{where}: solution or hidden-test markers in a cell without the matching "
                "nbgrader metadata (solution: true / grade: true)"
            )
    return student


def release(source_folder, out_folder) -> list[Path]:
    """Write student copies of every course notebook into ``out_folder``.

    Refuses to overwrite an existing notebook in ``out_folder``.
    """
    out_folder = Path(out_folder)
    notebooks = course_notebooks(source_folder)
    if not notebooks:
        raise ValueError(f"notebooks folder: no NN_name.ipynb notebooks in {source_folder}")
    targets = [out_folder / path.name for path in notebooks]
    existing = [str(t) for t in targets if t.exists()]
    if existing:
        raise ValueError(f"--out: refusing to overwrite existing notebooks: {', '.join(existing)}")
    out_folder.mkdir(parents=True, exist_ok=True)
    for path, target in zip(notebooks, targets):
        nbformat.write(release_notebook(nbformat.read(path, as_version=4)), target)
    return targets


@dataclass
class ExerciseResult:
    """One exercise of one submitted notebook."""

    notebook: str
    exercise: str
    passed: bool
    points: float
    max_points: float
    message: str


def restore_checks(submitted, instructor, where: str) -> nbformat.NotebookNode:
    """Put the instructor's check cells (hidden tests included) back in place.

    Check cells are matched by their nbgrader ``grade_id``; a check missing
    from the submission is an error that names it.
    """
    originals = {nbgrader_meta(c)["grade_id"]: c for c in instructor.cells if is_check_cell(c)}
    seen = set()
    for cell in submitted.cells:
        grade_id = nbgrader_meta(cell).get("grade_id")
        if grade_id in originals:
            cell.source = originals[grade_id].source
            cell.metadata["nbgrader"] = dict(originals[grade_id].metadata["nbgrader"])
            seen.add(grade_id)
    missing = sorted(set(originals) - seen)
    if missing:
        raise ValueError(f"{where}: check cells missing from the submission: {', '.join(missing)}")
    return submitted


def _error_message(outputs) -> str:
    for output in outputs:
        if output.get("output_type") == "error":
            return f"{output.get('ename')}: {output.get('evalue')}"
    return ""


def execute_and_grade(notebook, name: str, cwd, timeout: int = 600) -> list[ExerciseResult]:
    """Run every cell (going on after errors) and grade the check cells."""
    from nbclient import NotebookClient

    client = NotebookClient(notebook, timeout=timeout, allow_errors=True, resources={"metadata": {"path": str(cwd)}})
    client.execute()
    results = []
    for cell in notebook.cells:
        if not is_check_cell(cell):
            continue
        meta = nbgrader_meta(cell)
        message = _error_message(cell.get("outputs", []))
        max_points = float(meta.get("points", 0))
        passed = not message
        results.append(
            ExerciseResult(name, meta["grade_id"], passed, max_points if passed else 0.0, max_points, message or "ok")
        )
    return results


def grade(submissions, source_folder, report, timeout: int = 600) -> list[ExerciseResult]:
    """Grade every course notebook in ``submissions`` and write a CSV report.

    source_folder: the instructor notebooks the check cells are restored from.
    The report has one row per exercise: notebook, exercise, passed, points,
    max_points, message.
    """
    submitted_paths = course_notebooks(submissions)
    if not submitted_paths:
        raise ValueError(f"submissions: no NN_name.ipynb notebooks in {submissions}")
    results = []
    for path in submitted_paths:
        source_path = Path(source_folder) / path.name
        if not source_path.exists():
            raise ValueError(f"{path}: no instructor notebook {source_path} to grade it against")
        submitted = nbformat.read(path, as_version=4)
        instructor = nbformat.read(source_path, as_version=4)
        restore_checks(submitted, instructor, str(path))
        results.extend(execute_and_grade(submitted, path.name, Path(source_folder).resolve(), timeout))
    write_report(results, report)
    return results


def write_report(results, report) -> None:
    from lmnet_lib.fileio import atomic_open

    with atomic_open(report, "w") as handle:
        writer = csv.writer(handle)
        writer.writerow(["notebook", "exercise", "passed", "points", "max_points", "message"])
        for r in results:
            writer.writerow([r.notebook, r.exercise, int(r.passed), r.points, r.max_points, r.message])


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(prog="python -m lmnet_lib.exercises", description=__doc__.split("\n\n")[0])
    commands = parser.add_subparsers(dest="command", required=True)
    rel = commands.add_parser("release", help="write student copies of the notebooks")
    rel.add_argument("notebooks", help="folder of instructor notebooks (e.g. notebooks/)")
    rel.add_argument("--out", required=True, help="folder for the student copies (must not hold them yet)")
    gra = commands.add_parser("grade", help="execute submitted notebooks and grade the exercises")
    gra.add_argument("submissions", help="folder of submitted notebooks")
    gra.add_argument("--report", required=True, help="CSV file to write")
    gra.add_argument("--source", default="notebooks", help="instructor notebooks (default: notebooks)")
    gra.add_argument("--timeout", type=int, default=600, help="seconds per cell (default 600)")
    args = parser.parse_args(argv)
    if args.command == "release":
        for path in release(args.notebooks, args.out):
            print(f"wrote {path}")
        return 0
    results = grade(args.submissions, args.source, args.report, args.timeout)
    for r in results:
        print(f"{r.notebook:40s} {r.exercise:28s} {'PASS' if r.passed else 'FAIL'} {r.points:g}/{r.max_points:g}")
    total, possible = sum(r.points for r in results), sum(r.max_points for r in results)
    print(f"total {total:g}/{possible:g} -> {args.report}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
