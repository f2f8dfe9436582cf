"""How long each notebook takes a student: reading, exercises and running, stated in its first cell.

    reading   the words of its Markdown cells at ``WORDS_PER_MINUTE`` (every whitespace-separated token, formulas
              included: an upper bound for prose, about right for a page with equations)
    exercises the minutes its exercises state (``checks.EXERCISES``; the optional ones are left out)
    running   its run time in quick mode on 2 cores from an empty course cache (``RUN_SECONDS``)

``time_statement(path)`` is the line each notebook's first cell ends with; ``tests/test_notebooks.py`` checks
that the cell says exactly that, so the statement moves with the notebook.
"""

from __future__ import annotations

import json
import math
import re
from pathlib import Path

from lmnet_lib.course.checks import EXERCISES

WORDS_PER_MINUTE = 200
# Seconds of each notebook under ``pytest --nbval -n 0 notebooks --durations=0`` in quick mode on a 2-core AMD EPYC
# (AVX2, float32 training), from an empty course cache, nothing else running, the notebooks in order (summed per
# notebook; 2026-12-24, 399 s in all): the time a student's first run of it takes on a laptop of that kind. Each
# notebook makes what it needs, so the first one to need a dataset or a run pays for it (00 the tiny set, 02 the
# quick autoencoder, 04 the quick image stages, 05 the quick Variant II and I).
RUN_SECONDS = {
    "00_introduction.ipynb": 8,
    "01_point_sampling.ipynb": 27,
    "02_autoencoder.ipynb": 73,
    "03_evaluation_protocol.ipynb": 20,
    "04_latent_matching.ipynb": 136,
    "05_diversity_loss.ipynb": 42,
    "06_diverse_reconstructions.ipynb": 62,
    "07_pix3d_evaluation.ipynb": 31,
}


def markdown_words(notebook: dict) -> int:
    """The whitespace-separated tokens of a notebook's Markdown cells (its JSON as a dict)."""
    return sum(
        len(re.findall(r"\S+", "".join(cell["source"])))
        for cell in notebook["cells"]
        if cell["cell_type"] == "markdown"
    )


def notebook_minutes(path) -> dict:
    """{"reading", "exercises", "running", "total"} in whole minutes for the notebook at ``path``.

    Raises:
        ValueError: a notebook with no run time in ``RUN_SECONDS`` (a new notebook must be measured first).
    """
    path = Path(path)
    if path.name not in RUN_SECONDS:
        raise ValueError(f"path: {path.name} has no run time in lmnet_lib.course.pacing.RUN_SECONDS; measure it first")
    notebook = json.loads(path.read_text(encoding="utf-8"))
    reading = math.ceil(markdown_words(notebook) / WORDS_PER_MINUTE)
    exercises = sum(e.minutes for e in EXERCISES if e.notebook == path.name and not e.optional)
    running = math.ceil(RUN_SECONDS[path.name] / 60)
    total = reading + exercises + running
    return {"reading": reading, "exercises": exercises, "running": running, "total": 5 * math.ceil(total / 5)}


def time_statement(path) -> str:
    """The line a notebook's first cell ends with, from ``notebook_minutes``."""
    m = notebook_minutes(path)
    parts = [f"{m['reading']} of reading"]
    if m["exercises"]:
        parts.append(f"{m['exercises']} of exercises")
    parts.append(f"{m['running']} of running in quick mode on 2 cores")
    return f"*Time: about {m['total']} minutes ({', '.join(parts)}; `lmnet_lib.course.pacing`).*"
