"""Release and grade the notebook exercises, with or without nbgrader.

The course notebooks are the instructor's version. Their exercise cells use
nbgrader's conventions, so ``nbgrader generate_assignment`` works on them:

- a *solution* cell carries ``metadata.nbgrader.solution = true`` and marks
  the answer between ``### BEGIN SOLUTION`` and ``### END SOLUTION``;
- a *check* cell carries ``metadata.nbgrader.grade = true``, ``points`` and a
  ``grade_id``; tests the student must not see sit between
  ``### BEGIN HIDDEN TESTS`` and ``### END HIDDEN TESTS``.

Without nbgrader, two commands do the same job:

    python -m lmnet_lib.course.exercises release notebooks/ --out DIR
    python -m lmnet_lib.course.exercises grade SUBMISSIONS --report grades.csv [--source notebooks]

``release`` writes student copies: solutions replaced by a stub that raises
``NotImplementedError``, hidden tests removed, outputs cleared. A "predict,
then run" question is a solution cell tagged ``prediction`` (ungraded): its
answer is replaced by ``prediction = None``, for the student to fill in
before running the cell that measures it.

``grade`` grades one submission (the notebooks directly in SUBMISSIONS) or a
class (one folder per student in SUBMISSIONS, the notebooks in it or one
level down, as in nbgrader's ``submitted/STUDENT/ASSIGNMENT/``):

- the instructor's notebooks are read once, before any submission runs;
- each student's folder is copied to a fresh temporary folder and every
  notebook runs there (its kernel's working folder holds neither the
  instructor's notebooks nor their solutions), in a new kernel
  (``--kernel``, default python3, whatever the submission's metadata says);
- only the instructor's check cells count, each once, by ``grade_id``, with
  the instructor's source (hidden tests included) and points: a check cell a
  student added or duplicated counts nothing, a deleted or renamed one is put
  back after the cell it followed in the instructor's notebook;
- a cell running longer than ``--timeout`` seconds is interrupted and fails
  (with what depends on it); grading goes on with the next cell. If the
  kernel does not answer after the interrupt, the rest of that notebook is
  not run and its remaining checks fail;
- each notebook is graded in a process of its own (a new session, started
  fresh), which starts the notebook's kernel: a submission that kills its
  kernel's parent or process group ends only that notebook's grading, which
  then scores 0 with the reason, and grading goes on;
- a kernel that dies scores that notebook 0; a notebook file that cannot be
  read or is not a valid notebook is named and scored 0; a missing notebook
  scores 0; grading goes on with the next notebook and student;
- the report (CSV) has one row per student and exercise: student, notebook,
  exercise (the check's grade_id), passed, points, max_points, message; then
  one summary row per student (notebook and exercise ``(total)``). It is
  rewritten after every student, so it is complete for every notebook
  graded so far even if grading is stopped.

Exit status (both commands): 0 when the command finished, whatever the
scores; 1 for a problem in the course material (no instructor notebooks, no
submissions found, a solution or hidden-test marker left open); 2 for a
usage or input error (a folder that does not exist, a report path that
cannot be written, a bad option value, an unknown kernel). Errors are one
line on stderr naming the file or option.

What grading does not protect against: code that reaches files by absolute
path (or by climbing out of the temporary folder), code that signals other
processes of the same user by their ids (the grader's own included), and code
that patches the checks in its own kernel. For untrusted submissions, run ``grade`` inside a
container or as a separate user; see docs/instructors.md.
"""

from __future__ import annotations

import copy
import csv
import logging
import multiprocessing
import os
import re
import shutil
import subprocess
import sys
import tempfile
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field
from pathlib import Path

import nbformat
from jupyter_client.kernelspec import KernelSpecManager, NoSuchKernel
from nbclient import NotebookClient
from nbclient.exceptions import DeadKernelError

from lmnet_lib.utils.cli import EXIT_OK, ArgumentParser, DataError, UsageError, positive_int, report
from lmnet_lib.utils.fileio import atomic_open

BEGIN_SOLUTION, END_SOLUTION = "### BEGIN SOLUTION", "### END SOLUTION"
BEGIN_HIDDEN, END_HIDDEN = "### BEGIN HIDDEN TESTS", "### END HIDDEN TESTS"
STUB = 'raise NotImplementedError("Exercise: replace this line with your code")'
NOTEBOOK_NAME = re.compile(r"^\d\d_[a-z0-9_]+\.ipynb$")
TOTAL = "(total)"
TIMEOUT_ENAME = "CellTimeoutError"
PREDICTION_TAG = "prediction"
PREDICTION_STUB = "prediction = None  # YOUR PREDICTION HERE: write it before you run the next cell"
# A numeric prediction is a range (low, high) the student commits to before running; the reveal says where the
# measurement fell (``prediction_verdict``).
# A code cell whose stored output gives an answer away on the course site: the cells after a prediction cell that
# measure the answer and the reveal (it prints the instructor's prediction, "you predicted ..."), or the library's
# code printed after an exercise's check to compare with yours. The site keeps its code and drops its outputs.
REVEAL_TAG = "reveal"
PROBE_SECONDS = 10


def prediction_verdict(prediction, measured: float, fmt="{:g}") -> str:
    """What a reveal cell prints of a "predict, then run" answer.

    Args:
        prediction: None (not written yet), or the range (low, high) the student bet the measurement falls in.
        measured: the measured value. fmt: a format string or a callable for the numbers ("{:.0%}", ...).

    Returns:
        "no prediction written", or "you predicted L to H: the measurement is inside / below / above your range";
        a single number is answered with a request for a range (a point guess says nothing about how sure one was).

    Raises:
        ValueError: a range whose low end is above its high end.
    """
    if prediction is None:
        return "no prediction written"
    show = fmt.format if isinstance(fmt, str) else fmt
    if isinstance(prediction, (int, float)):
        return f"you predicted {show(prediction)}, a single value: write the range (low, high) you would bet on"
    try:
        low, high = prediction
    except (TypeError, ValueError):
        raise ValueError(f"prediction: expected a range (low, high) of two numbers, got {prediction!r}") from None
    if not low <= high:
        raise ValueError(f"prediction: expected a range (low, high) with low <= high, got {prediction!r}")
    where = "inside" if low <= measured <= high else "below" if measured < low else "above"
    return f"you predicted {show(low)} to {show(high)}: the measurement is {where} your range"


def nbgrader_meta(cell) -> dict:
    """The cell's nbgrader metadata ({} when it has none)."""
    meta = cell.get("metadata", {}).get("nbgrader", {})
    return meta if isinstance(meta, dict) else {}


def is_solution_cell(cell) -> bool:
    return bool(nbgrader_meta(cell).get("solution"))


def is_check_cell(cell) -> bool:
    return bool(nbgrader_meta(cell).get("grade"))


def is_prediction_cell(cell) -> bool:
    """A "predict, then run" cell: a solution cell tagged ``prediction``, ungraded. The instructor's copy holds
    the answer; the student's asks for a prediction (``PREDICTION_STUB``) to write before the next cell runs."""
    return is_solution_cell(cell) and PREDICTION_TAG in cell.get("metadata", {}).get("tags", [])


def course_notebooks(folder) -> list[Path]:
    """The numbered notebooks ``NN_snake_case.ipynb`` of a folder, in order."""
    folder = Path(folder)
    if not folder.is_dir():
        raise UsageError(f"notebooks folder: expected a directory, got {folder}")
    return sorted(p for p in folder.glob("*.ipynb") if NOTEBOOK_NAME.match(p.name))


def _replace_regions(source: str, begin: str, end: str, replacement, where: str) -> str:
    """Replace every ``begin ... end`` region of ``source``.

    replacement(indent) gives the lines to put instead (a list, maybe empty).
    A begin without its end is an authoring error and raises DataError.
    """
    out, inside, indent = [], False, ""
    for number, line in enumerate(source.splitlines(), start=1):
        stripped = line.strip()
        if stripped == begin:
            if inside:
                raise DataError(f"{where}: line {number}: {begin!r} inside another {begin!r}")
            inside, indent = True, line[: len(line) - len(line.lstrip())]
            out.extend(replacement(indent))
        elif stripped == end:
            if not inside:
                raise DataError(f"{where}: line {number}: {end!r} without {begin!r}")
            inside = False
        elif not inside:
            out.append(line)
    if inside:
        raise DataError(f"{where}: {begin!r} is never closed by {end!r}")
    return "\n".join(out)


def student_source(source: str, where: str = "cell", prediction: bool = False) -> str:
    """A solution cell's source with each solution replaced by the stub (a prediction cell's: the question's)."""
    if prediction:
        return _replace_regions(
            source, BEGIN_SOLUTION, END_SOLUTION, lambda indent: [f"{indent}{PREDICTION_STUB}"], where
        )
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


def release_notebook(notebook, where: str = "notebook") -> nbformat.NotebookNode:
    """The student copy of one instructor notebook (a new object)."""
    student = copy.deepcopy(notebook)
    for index, cell in enumerate(student.cells):
        cell_where = f"{where}: cell {index}"
        if cell.cell_type == "code":
            cell.outputs, cell.execution_count = [], None
        if is_solution_cell(cell):
            cell.source = student_source(cell.source, cell_where, prediction=is_prediction_cell(cell))
        if is_check_cell(cell):
            cell.source = without_hidden_tests(cell.source, cell_where)
        if BEGIN_SOLUTION in cell.source or BEGIN_HIDDEN in cell.source:
            raise DataError(
                f"{cell_where}: solution or hidden-test markers in a cell without the matching "
                "nbgrader metadata (solution: true / grade: true)"
            )
    return student


SOLUTION_PREAMBLE = """
import math
import numpy as np
import torch
from torch import nn
from lmnet_lib.geometry import normalize_unit_box
from lmnet_lib.metrics import chamfer_distance, icp
"""


def solution_namespace(notebook_path, *grade_ids, namespace: dict | None = None) -> dict:
    """Run the instructor's solution cells ``grade_ids`` of a notebook; return the namespace they defined.

    For tests and instructors: the names the course's notebooks import
    before their exercises (math, np, torch, nn, normalize_unit_box,
    chamfer_distance, icp) are provided; ``namespace`` adds others.
    """
    notebook = _read_instructor(Path(notebook_path))
    cells = {nbgrader_meta(c).get("grade_id"): c for c in notebook.cells if is_solution_cell(c)}
    scope: dict = {"__name__": "__exercise_solution__"}
    exec(compile(SOLUTION_PREAMBLE, "<solution preamble>", "exec"), scope)
    scope.update(namespace or {})
    for grade_id in grade_ids:
        if grade_id not in cells:
            raise DataError(f"{notebook_path}: no solution cell with grade_id {grade_id!r}")
        exec(compile(cells[grade_id].source, f"<{Path(notebook_path).name}: {grade_id}>", "exec"), scope)
    return scope


def release(source_folder, out_folder) -> list[Path]:
    """Write student copies of every course notebook into ``out_folder``.

    Refuses to overwrite an existing notebook in ``out_folder``.
    """
    out_folder = Path(out_folder)
    notebooks = course_notebooks(source_folder)
    if not notebooks:
        raise DataError(f"notebooks folder: no NN_name.ipynb notebooks in {source_folder}")
    targets = [out_folder / path.name for path in notebooks]
    existing = [str(t) for t in targets if t.exists()]
    if existing:
        raise UsageError(f"--out: refusing to overwrite existing notebooks: {', '.join(existing)}")
    copies = [release_notebook(_read_instructor(path), str(path)) for path in notebooks]
    out_folder.mkdir(parents=True, exist_ok=True)
    for student, target in zip(copies, targets):
        nbformat.write(student, target)
    return targets


# --------------------------------------------------------------------------- #
# Grading
# --------------------------------------------------------------------------- #


@dataclass
class ExerciseResult:
    """One exercise of one submitted notebook (or a student's summary row: exercise ``(total)``)."""

    notebook: str
    exercise: str
    passed: bool
    points: float
    max_points: float
    message: str
    student: str = ""


@dataclass
class CheckCell:
    grade_id: str
    cell: nbformat.NotebookNode
    points: float
    anchors: list  # grade_ids of the instructor's nbgrader cells before it, nearest first


@dataclass
class InstructorNotebook:
    name: str
    path: Path
    checks: list = field(default_factory=list)


def _read_instructor(path: Path) -> nbformat.NotebookNode:
    try:
        notebook = nbformat.read(path, as_version=4)
        nbformat.validate(notebook)
    except Exception as error:  # a damaged instructor notebook is a problem in the course material
        raise DataError(f"{path}: not a valid notebook ({type(error).__name__}: {_first_line(error)})") from None
    return notebook


def _first_line(error) -> str:
    text = str(error).strip().splitlines()
    return text[0][:300] if text else type(error).__name__


def load_instructor(source_folder) -> list[InstructorNotebook]:
    """The instructor's notebooks with their check cells (read once, before any submission runs)."""
    paths = course_notebooks(source_folder)
    notebooks = []
    for path in paths:
        notebook = _read_instructor(path)
        entry = InstructorNotebook(path.name, path)
        seen, before = set(), []
        for index, cell in enumerate(notebook.cells):
            meta = nbgrader_meta(cell)
            grade_id = meta.get("grade_id")
            if is_check_cell(cell):
                if not grade_id:
                    raise DataError(f"{path}: check cell {index} has no nbgrader grade_id")
                if grade_id in seen:
                    raise DataError(f"{path}: the grade_id {grade_id!r} is used by two check cells")
                try:
                    points = float(meta.get("points", 0))
                except (TypeError, ValueError):
                    raise DataError(
                        f"{path}: check cell {grade_id!r} has points {meta.get('points')!r}, expected a number"
                    ) from None
                seen.add(grade_id)
                restored = copy.deepcopy(cell)
                restored.outputs, restored.execution_count = [], None
                entry.checks.append(CheckCell(grade_id, restored, points, list(reversed(before))))
            if grade_id:
                before.append(grade_id)
        notebooks.append(entry)
    if not any(n.checks for n in notebooks):
        raise DataError(f"--source: no instructor notebooks with check cells in {source_folder}")
    return notebooks


def _demote(cell) -> None:
    """A check cell that does not count: keep it as a plain cell (its code still runs)."""
    meta = dict(nbgrader_meta(cell))
    meta["grade"] = False
    meta.pop("points", None)
    cell.metadata["nbgrader"] = meta


def prepare_submission(submitted, instructor: InstructorNotebook) -> tuple:
    """The submission with exactly the instructor's check cells, each once.

    Returns (notebook, restored grade_ids, notes): each instructor check cell
    replaces the first submitted cell with its grade_id (the instructor's
    source, hidden tests, points); further cells with that grade_id and check
    cells the instructor does not have are demoted to plain cells; a check
    cell missing from the submission (deleted, or its grade_id renamed) is
    inserted after the submitted cell that carries the grade_id of the
    nearest nbgrader cell before it in the instructor's notebook (else at
    the end).
    """
    originals = {check.grade_id: check for check in instructor.checks}
    notebook = copy.deepcopy(submitted)
    cells, placed, notes = [], {}, []
    for cell in notebook.cells:
        grade_id = nbgrader_meta(cell).get("grade_id")
        if grade_id in originals and cell.get("cell_type") == "code":
            if grade_id not in placed:
                restored = copy.deepcopy(originals[grade_id].cell)
                placed[grade_id] = restored
                cells.append(restored)
                continue
            _demote(cell)
            notes.append(f"a second cell with grade_id {grade_id!r} was not counted")
        elif is_check_cell(cell):
            _demote(cell)
            notes.append(f"a check cell not in the instructor's notebook ({grade_id or 'no grade_id'}) was not counted")
        cells.append(cell)
    restored_ids = []
    for check in instructor.checks:
        if check.grade_id in placed:
            continue
        position = len(cells)
        for anchor in check.anchors:
            found = [i for i, c in enumerate(cells) if nbgrader_meta(c).get("grade_id") == anchor]
            if found:
                position = found[0] + 1
                break
        restored = copy.deepcopy(check.cell)
        cells.insert(position, restored)
        placed[check.grade_id] = restored
        restored_ids.append(check.grade_id)
    notebook.cells = cells
    return notebook, restored_ids, notes


@dataclass
class RunOutcome:
    replies: dict  # id(cell) -> execute_reply content
    stopped: str = ""  # why the rest of the notebook did not run ("" when it ran to the end)
    dead: bool = False


def _quiet_logger() -> logging.Logger:
    logger = logging.getLogger("lmnet_lib.course.exercises.kernel")
    logger.setLevel(logging.CRITICAL)
    logger.propagate = False
    return logger


def run_notebook(
    notebook, cwd, timeout: int, kernel_name: str = "python3", probe_seconds: int | None = None
) -> RunOutcome:
    """Execute every code cell of ``notebook`` in a new kernel started in ``cwd``.

    Errors do not stop the run. A cell running longer than ``timeout``
    seconds is interrupted and recorded as failed; if the kernel then does
    not answer a probe within a few seconds, the run stops there. A dead
    kernel stops the run (``dead``). Never raises for what the notebook does.
    probe_seconds: how long the probe waits (default ``PROBE_SECONDS``).
    """
    probe_seconds = PROBE_SECONDS if probe_seconds is None else probe_seconds
    replies: dict = {}

    def record(cell, cell_index, execute_reply, **_):
        replies[id(cell)] = dict(execute_reply.get("content", {}))

    client = NotebookClient(
        notebook,
        timeout=timeout,
        kernel_name=kernel_name,
        allow_errors=True,
        interrupt_on_timeout=True,
        error_on_timeout={
            "ename": TIMEOUT_ENAME,
            "evalue": f"the cell ran longer than {timeout} s (the grader's per-cell limit) and was interrupted",
            "traceback": [],
        },
        resources={"metadata": {"path": str(cwd)}},
        on_cell_executed=record,
        log=_quiet_logger(),
        startup_timeout=120,
        iopub_timeout=2,
    )
    outcome = RunOutcome(replies)
    client.reset_execution_trackers()
    try:
        # The kernel's own stdout/stderr (not the cells' outputs) would go to the grader's terminal.
        with client.setup_kernel(stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL):
            for index, cell in list(enumerate(notebook.cells)):
                if cell.get("cell_type") != "code":
                    continue
                try:
                    client.execute_cell(cell, index, execution_count=client.code_cells_executed + 1)
                except DeadKernelError:
                    outcome.dead, outcome.stopped = True, f"the kernel died while running cell {index}"
                    break
                if replies.get(id(cell), {}).get("ename") == TIMEOUT_ENAME:
                    # Does the kernel answer after the interrupt? (nbclient stores a cell at its index, so
                    # the probe gets its own slot at the end, removed afterwards.)
                    probe = nbformat.v4.new_code_cell("pass")
                    notebook.cells.append(probe)
                    client.timeout = probe_seconds
                    try:
                        client.execute_cell(probe, len(notebook.cells) - 1)
                    except DeadKernelError:
                        outcome.dead, outcome.stopped = True, f"the kernel died after cell {index} timed out"
                        break
                    finally:
                        client.timeout = timeout
                        if notebook.cells and notebook.cells[-1] is probe:
                            notebook.cells.pop()
                    if replies.get(id(probe), {}).get("status") != "ok":
                        outcome.stopped = (
                            f"cell {index} timed out and the kernel did not answer after the "
                            "interrupt, so the rest of the notebook was not run"
                        )
                        break
    except DeadKernelError:
        outcome.dead, outcome.stopped = True, outcome.stopped or "the kernel died"
    except Exception as error:  # the kernel could not start, or nbclient failed: this notebook cannot be graded
        outcome.stopped = (
            outcome.stopped or f"the notebook could not be run ({type(error).__name__}: {_first_line(error)})"
        )
        outcome.dead = outcome.dead or not replies
    return outcome


def _check_message(reply: dict | None, outcome: RunOutcome) -> str:
    """'' when the check cell ran without error, else why it failed."""
    if reply is None:
        return f"not run: {outcome.stopped}" if outcome.stopped else "not run"
    if reply.get("status") == "ok":
        return ""
    name, value = reply.get("ename", "Error"), reply.get("evalue", "")
    if name == TIMEOUT_ENAME:
        return f"timed out: {value}"
    return f"{name}: {value}" if value else str(name)


def zero_results(instructor: InstructorNotebook, message: str, student: str = "") -> list:
    """Every check of one notebook failed with 0 points and the same message."""
    return [
        ExerciseResult(instructor.name, c.grade_id, False, 0.0, c.points, message, student) for c in instructor.checks
    ]


def grade_notebook(
    path: Path,
    instructor: InstructorNotebook,
    cwd: Path,
    timeout: int,
    kernel_name: str,
    student: str = "",
    probe_seconds: int | None = None,
) -> tuple:
    """Grade one submitted notebook. Returns (results, notes); never raises for the submission's content."""

    def zero(message):
        return zero_results(instructor, message, student)

    try:
        submitted = nbformat.read(path, as_version=4)
        nbformat.validate(submitted)
    except Exception as error:
        return zero(f"{path.name} is not a valid notebook ({type(error).__name__}: {_first_line(error)}): scored 0"), []
    notebook, restored, notes = prepare_submission(submitted, instructor)
    outcome = run_notebook(notebook, cwd, timeout, kernel_name, probe_seconds)
    if outcome.dead:
        return zero(f"{outcome.stopped}: the notebook scores 0"), notes
    checks = {check.grade_id: check for check in instructor.checks}
    by_id = {
        nbgrader_meta(cell).get("grade_id"): cell
        for cell in notebook.cells
        if is_check_cell(cell) and nbgrader_meta(cell).get("grade_id") in checks
    }
    results = []
    for check in instructor.checks:
        message = _check_message(outcome.replies.get(id(by_id[check.grade_id])), outcome)
        passed = not message
        if check.grade_id in restored:
            message = ("ok; " if passed else message + "; ") + "check cell restored from the instructor's copy"
        results.append(
            ExerciseResult(
                instructor.name,
                check.grade_id,
                passed,
                check.points if passed else 0.0,
                check.points,
                message or "ok",
                student,
            )
        )
    return results, notes


def find_students(submissions) -> list[tuple]:
    """[(student, folder)]: one submission (notebooks directly in the folder) or one folder per student."""
    root = Path(submissions)
    if not root.exists():
        raise UsageError(f"submissions: {root} does not exist")
    if not root.is_dir():
        raise UsageError(f"submissions: {root} is a file, expected a folder of notebooks or of student folders")
    if any(p.is_file() for p in root.glob("*.ipynb")):
        return [(root.resolve().name, root)]
    students = sorted(p for p in root.iterdir() if p.is_dir() and not p.name.startswith("."))
    if not students:
        raise DataError(f"submissions: {root} holds no notebooks and no student folders")
    return [(p.name, p) for p in students]


def student_notebooks(folder: Path) -> list[Path]:
    """The notebooks of one student: in the folder, or one level down (nbgrader's STUDENT/ASSIGNMENT/)."""
    found = sorted(p for p in folder.glob("*.ipynb") if p.is_file())
    for sub in sorted(p for p in folder.iterdir() if p.is_dir() and not p.name.startswith(".")):
        found.extend(sorted(p for p in sub.glob("*.ipynb") if p.is_file()))
    return found


def _grade_in_own_process(connection, path, instructor, cwd, timeout, kernel_name, student, probe_seconds) -> None:
    """The body of ``grade_notebook_isolated``'s process: grade, send (results, notes) back, or the error."""
    if hasattr(os, "setsid"):
        os.setsid()  # a session and process group of its own: signals to the kernel's group stop here
    try:
        connection.send(("graded", grade_notebook(path, instructor, cwd, timeout, kernel_name, student, probe_seconds)))
    except Exception as error:  # a grader bug: reported for this notebook, the others still graded
        connection.send(("error", f"{type(error).__name__}: {_first_line(error)}"))
    finally:
        connection.close()


def grading_limit(path: Path, timeout: int, probe_seconds: int) -> float:
    """Seconds one notebook's grading may take in all: the kernel's start, then each code cell of the
    submission at its timeout and probe, twice over (an unreadable file: as if it had ten cells)."""
    try:
        cells = sum(cell.get("cell_type") == "code" for cell in nbformat.read(path, as_version=4).cells)
    except Exception:  # grade_notebook names the problem; the limit only needs a number
        cells = 10
    return 180.0 + 2.0 * (cells + 10) * (timeout + probe_seconds)


def grading_context():
    """Where each notebook's grading process comes from: a fresh process either way, never a fork of the grader.

    With "forkserver" (Linux, macOS) a server process is started once, imports this module once, and forks a
    process per notebook from that clean state: a notebook's process starts in milliseconds instead of the seconds
    a "spawn" spends importing the package again (the fallback elsewhere).
    """
    if "forkserver" not in multiprocessing.get_all_start_methods():
        return multiprocessing.get_context("spawn")
    context = multiprocessing.get_context("forkserver")
    context.set_forkserver_preload([__name__])  # read when the server starts; later calls change nothing
    return context


def grade_notebook_isolated(
    path: Path,
    instructor: InstructorNotebook,
    cwd: Path,
    timeout: int,
    kernel_name: str,
    student: str = "",
    probe_seconds: int | None = None,
) -> tuple:
    """``grade_notebook`` in a process of its own, which starts the kernel; returns (results, notes).

    The kernel's parent is that process, not the grader: a submission that kills
    its parent (or its process group) ends this notebook's grading only, and the
    notebook scores 0 with the reason. So does a grading that outlives
    ``grading_limit``. The process is started fresh (``grading_context``), so
    nothing of the grader's state is shared with it.
    """
    probe_seconds = PROBE_SECONDS if probe_seconds is None else probe_seconds
    context = grading_context()
    receiver, sender = context.Pipe(duplex=False)
    process = context.Process(
        target=_grade_in_own_process,
        daemon=True,
        args=(sender, path, instructor, cwd, timeout, kernel_name, student, probe_seconds),
    )
    process.start()
    sender.close()  # the child holds the only sending end: its death ends the wait below
    limit = grading_limit(path, timeout, probe_seconds)
    try:
        if not receiver.poll(limit):
            process.kill()
            return zero_results(
                instructor, f"grading took longer than {limit:.0f} s and was stopped: the notebook scores 0", student
            ), []
        kind, payload = receiver.recv()
    except (EOFError, OSError):
        kind, payload = "killed", None
    finally:
        receiver.close()
        process.join(timeout=30)
        if process.is_alive():
            process.kill()
            process.join()
    if kind == "graded":
        return payload
    if kind == "error":
        return zero_results(instructor, f"could not be graded ({payload})", student), []
    return zero_results(
        instructor,
        f"the process grading it was killed (exit code {process.exitcode}) while the "
        "notebook ran, by its own code or from outside: the notebook scores 0",
        student,
    ), []


def grade_student(student: str, folder: Path, instructor: list, timeout: int, kernel_name: str) -> tuple:
    """Grade every instructor notebook for one student, in a temporary copy of their folder, each in a process
    of its own (``grade_notebook_isolated``)."""
    results, notes = [], []
    notebooks = student_notebooks(folder)
    by_name: dict = {}
    for path in notebooks:
        if path.name in by_name:
            notes.append(f"{path.relative_to(folder)} ignored: {by_name[path.name].relative_to(folder)} was graded")
        else:
            by_name[path.name] = path
    known = {n.name for n in instructor}
    notes.extend(f"{name} ignored: no instructor notebook of that name" for name in sorted(set(by_name) - known))
    scratch = Path(tempfile.mkdtemp(prefix="lmnet-grade-"))
    try:
        work = scratch / "work"
        try:
            shutil.copytree(folder, work, symlinks=True, ignore=shutil.ignore_patterns(".ipynb_checkpoints"))
        except (OSError, shutil.Error) as error:
            work.mkdir(exist_ok=True)
            notes.append(f"the folder could not be copied completely ({_first_line(error)})")
        for entry in instructor:
            if not entry.checks:
                continue
            path = by_name.get(entry.name)
            if path is None:
                results.extend(
                    ExerciseResult(entry.name, c.grade_id, False, 0.0, c.points, "notebook not submitted", student)
                    for c in entry.checks
                )
                continue
            cwd = work / path.parent.relative_to(folder)
            cwd.mkdir(parents=True, exist_ok=True)
            try:
                graded, more = grade_notebook_isolated(path, entry, cwd, timeout, kernel_name, student, PROBE_SECONDS)
            except Exception as error:  # a grader bug must not lose the other notebooks
                graded, more = (
                    [
                        ExerciseResult(
                            entry.name,
                            c.grade_id,
                            False,
                            0.0,
                            c.points,
                            f"could not be graded ({type(error).__name__}: {_first_line(error)})",
                            student,
                        )
                        for c in entry.checks
                    ],
                    [],
                )
            results.extend(graded)
            notes.extend(f"{entry.name}: {note}" for note in more)
    finally:
        shutil.rmtree(scratch, ignore_errors=True)
    return results, notes


def summary(student: str, results: list, notes: list) -> ExerciseResult:
    passed = sum(r.passed for r in results)
    message = f"{passed} of {len(results)} exercises passed"
    if notes:
        message += "; " + "; ".join(notes)
    return ExerciseResult(
        TOTAL, TOTAL, passed, sum(r.points for r in results), sum(r.max_points for r in results), message, student
    )


def check_kernel(kernel_name: str) -> None:

    try:
        KernelSpecManager().get_kernel_spec(kernel_name)
    except NoSuchKernel:
        raise UsageError(f"--kernel: no Jupyter kernel named {kernel_name!r} (see `jupyter kernelspec list`)") from None


def check_report_path(report) -> Path:
    report = Path(report)
    if report.is_dir():
        raise UsageError(f"--report: {report} is a folder, expected a CSV file name")
    try:
        report.parent.mkdir(parents=True, exist_ok=True)
        with tempfile.TemporaryFile(dir=report.parent):
            pass
    except OSError as error:
        raise UsageError(
            f"--report: cannot write in {report.parent} ({error.strerror or type(error).__name__})"
        ) from None
    return report


def grade(
    submissions,
    source_folder,
    report,
    timeout: int = 600,
    kernel_name: str = "python3",
    progress=None,
    workers: int = 1,
) -> list[ExerciseResult]:
    """Grade one submission or a class; write the CSV report; return every row (summary rows included).

    submissions: a folder holding notebooks (one submission, the student is
    the folder's name) or one folder per student. source_folder: the
    instructor notebooks the check cells come from. progress: called with
    each student's rows as they are graded (the CLI prints them). workers:
    students graded at once (each notebook still in a process and kernel of
    its own); the report keeps the students' order whatever finishes first.
    """
    if isinstance(timeout, bool) or not isinstance(timeout, int) or timeout < 1:
        raise UsageError(f"--timeout: expected a positive number of seconds, got {timeout!r}")
    if isinstance(workers, bool) or not isinstance(workers, int) or workers < 1:
        raise UsageError(f"--workers: expected a positive number of students graded at once, got {workers!r}")
    report = check_report_path(report)
    instructor = load_instructor(source_folder)
    students = find_students(submissions)
    check_kernel(kernel_name)
    rows = []
    with ThreadPoolExecutor(max_workers=workers) as pool:  # threads only wait: the grading runs in processes
        graded = pool.map(lambda entry: grade_student(entry[0], entry[1], instructor, timeout, kernel_name), students)
        for (student, _), (results, notes) in zip(students, graded):
            rows.extend(results)
            rows.append(summary(student, results, notes))
            write_report(rows, report)
            if progress is not None:
                progress(results + [rows[-1]])
    return rows


REPORT_COLUMNS = ["student", "notebook", "exercise", "passed", "points", "max_points", "message"]


def write_report(results, report) -> None:
    with atomic_open(report, "w") as handle:
        writer = csv.writer(handle)
        writer.writerow(REPORT_COLUMNS)
        for r in results:
            writer.writerow([r.student, r.notebook, r.exercise, int(r.passed), r.points, r.max_points, r.message])


def build_parser() -> ArgumentParser:
    parser = ArgumentParser(prog="python -m lmnet_lib.course.exercises", description=__doc__.split("\n\n")[0])
    commands = parser.add_subparsers(dest="command", required=True, parser_class=ArgumentParser)
    rel = commands.add_parser("release", help="write student copies of the notebooks")
    rel.add_argument("notebooks", help="folder of instructor notebooks (e.g. notebooks/)")
    rel.add_argument("--out", required=True, help="folder for the student copies (must not hold them yet)")
    gra = commands.add_parser("grade", help="execute submitted notebooks and grade the exercises")
    gra.add_argument("submissions", help="a folder of submitted notebooks, or of one folder per student")
    gra.add_argument("--report", required=True, help="CSV file to write")
    gra.add_argument("--source", default="notebooks", help="instructor notebooks (default: notebooks)")
    gra.add_argument("--timeout", type=positive_int, default=600, help="seconds per cell (default 600)")
    gra.add_argument("--kernel", default="python3", help="Jupyter kernel to run the submissions (default python3)")
    gra.add_argument("--workers", type=positive_int, default=1, help="students graded at once (default 1)")
    return parser


def _print_rows(rows) -> None:
    for r in rows:
        if r.exercise == TOTAL:
            print(f"{r.student}: total {r.points:g}/{r.max_points:g} ({r.message})")
        else:
            print(
                f"{r.student:16s} {r.notebook:28s} {r.exercise:34s} {'PASS' if r.passed else 'FAIL'} "
                f"{r.points:g}/{r.max_points:g}"
            )


def main(argv=None) -> int:
    args = build_parser().parse_args(argv)
    try:
        if args.command == "release":
            for path in release(args.notebooks, args.out):
                print(f"wrote {path}")
            return EXIT_OK
        rows = grade(args.submissions, args.source, args.report, args.timeout, args.kernel, _print_rows, args.workers)
    except (UsageError, DataError) as error:
        return report(error)
    except OSError as error:
        return report(UsageError(f"{getattr(error, 'filename', '') or ''}: {error.strerror or error}"))
    totals = [r for r in rows if r.exercise == TOTAL]
    print(f"graded {len(totals)} student(s) -> {args.report}")
    return EXIT_OK


if __name__ == "__main__":
    sys.exit(main())
