"""Compare two copies of the course notebooks the way ``pytest --nbval`` compares outputs.

    python -m lmnet_lib.course.stored_outputs compare notebooks/ RUN/
    python -m lmnet_lib.course.stored_outputs run notebooks/ --out RUN/ [--env NAME=VALUE ...]

``run`` executes copies of the notebooks (in order, in one fresh cache
folder, each in a new kernel that inherits the environment, plus ``--env``)
and writes them to ``--out``; ``compare`` lists every output that nbval would
compare and that differs between the two copies: the same cells (nbval's
``NBVAL_IGNORE_OUTPUT`` and ``NBVAL_SKIP`` cells left out), the same fields
(stream text, every data type except images and widget ids, no metadata or
execution counts) and the sanitizers of ``notebooks/nbval_sanitize.cfg``.

It answers "does anything nbval checks depend on the machine?": run the
notebooks under another arithmetic path (docs/setup.md's variables, e.g.
``ATEN_CPU_CAPABILITY=default``) and compare the result with the stored
notebooks. Exit status: 0 no difference, 1 differences (listed on stdout),
2 a usage error (a path that does not exist, a notebook that does not load).
"""

from __future__ import annotations

import configparser
import os
import re
import shutil
import sys
import tempfile
from pathlib import Path

import nbformat

from lmnet_lib.utils.cli import EXIT_DATA, EXIT_OK, ArgumentParser, UsageError, report

# What nbval never compares (nbval.plugin.IPyNbFile.skip_compare, without nbdime).
SKIPPED_KEYS = (
    "metadata",
    "traceback",
    "prompt_number",
    "output_type",
    "name",
    "execution_count",
    "application/vnd.jupyter.widget-view+json",
    "image/png",
    "image/jpeg",
)
IGNORE_MARKERS = ("NBVAL_IGNORE_OUTPUT", "NBVAL_SKIP")
IGNORE_TAGS = ("nbval-ignore-output", "nbval-skip")


def read_sanitizers(path) -> list:
    """[(compiled regex, replacement)] of an nbval sanitize file (``[section]`` with ``regex:`` and ``replace:``)."""
    parser = configparser.ConfigParser()
    if not parser.read(path):
        raise UsageError(f"sanitizers: cannot read {path}")
    return [(re.compile(parser.get(section, "regex")), parser.get(section, "replace")) for section in parser.sections()]


def is_compared(cell) -> bool:
    """Whether nbval compares this cell's outputs (a code cell without an ignore / skip marker or tag)."""
    if cell.cell_type != "code":
        return False
    tags = cell.get("metadata", {}).get("tags", [])
    return not any(marker in cell.source for marker in IGNORE_MARKERS) and not any(tag in tags for tag in IGNORE_TAGS)


def compared_outputs(cell, sanitizers=()) -> list:
    """The cell's outputs as nbval compares them: [(field, sanitised text)] in order."""
    fields = []
    for output in cell.get("outputs", []):
        if output.get("output_type") == "stream":
            fields.append((f"stream {output.get('name')}", output.get("text", "")))
        for key, value in output.get("data", {}).items():
            if key not in SKIPPED_KEYS:
                fields.append((key, value if isinstance(value, str) else "".join(value)))
        for key in ("ename", "evalue"):
            if key in output:
                fields.append((key, str(output[key])))
    cleaned = []
    for field, text in fields:
        for pattern, replacement in sanitizers:
            text = pattern.sub(replacement, text)
        cleaned.append((field, text))
    # nbval joins consecutive stream outputs of the same name; compare the joined text too
    joined = []
    for field, text in cleaned:
        if joined and field.startswith("stream") and joined[-1][0] == field:
            joined[-1] = (field, joined[-1][1] + text)
        else:
            joined.append((field, text))
    return joined


def _first_difference(a: str, b: str) -> str:
    for line_a, line_b in zip(a.splitlines(), b.splitlines()):
        if line_a != line_b:
            return f"{line_a!r} vs {line_b!r}"
    return f"{len(a.splitlines())} vs {len(b.splitlines())} lines"


def compare_notebooks(stored_path, other_path, sanitizers=()) -> list:
    """Differences between the compared outputs of two copies of one notebook: ["cell N: ...", ...]."""
    stored, other = (nbformat.read(str(p), as_version=4) for p in (stored_path, other_path))
    stored_code = [c for c in stored.cells if c.cell_type == "code"]
    other_code = [c for c in other.cells if c.cell_type == "code"]
    if [c.source for c in stored_code] != [c.source for c in other_code]:
        return ["the code cells differ (not two runs of the same notebook)"]
    problems = []
    for index, (a, b) in enumerate(zip(stored_code, other_code)):
        if not is_compared(a):
            continue
        out_a, out_b = compared_outputs(a, sanitizers), compared_outputs(b, sanitizers)
        if out_a == out_b:
            continue
        if [f for f, _ in out_a] != [f for f, _ in out_b]:
            problems.append(f"cell {index}: other outputs ({[f for f, _ in out_a]} vs {[f for f, _ in out_b]})")
            continue
        for (field, text_a), (_, text_b) in zip(out_a, out_b):
            if text_a != text_b:
                problems.append(f"cell {index} ({field}): {_first_difference(text_a, text_b)}")
    return problems


def _notebooks(path: Path) -> list:
    if path.is_file():
        return [path]
    if not path.is_dir():
        raise UsageError(f"{path}: no such notebook or folder")
    return sorted(path.glob("[0-9][0-9]_*.ipynb"))


def compare(stored, other, sanitize=None) -> dict:
    """{notebook name: [differences]} for every notebook of ``stored`` (a file or a folder)
    and its copy in ``other``."""
    stored, other = Path(stored), Path(other)
    sanitizers = read_sanitizers(sanitize) if sanitize else []
    result = {}
    for path in _notebooks(stored):
        copy = other if other.is_file() else other / path.name
        if not copy.is_file():
            result[path.name] = [f"no copy in {other}"]
            continue
        try:
            result[path.name] = compare_notebooks(path, copy, sanitizers)
        except (OSError, ValueError) as error:  # nbformat raises ValueError subclasses for a damaged file
            raise UsageError(f"{copy}: cannot read the notebook ({error})") from None
    return result


def run(notebooks, out, env=None, timeout: int = 1800) -> list:
    """Execute copies of the notebooks into ``out``, in order, in one fresh cache; returns the written paths."""
    from nbclient import NotebookClient

    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    written = []
    saved = dict(os.environ)
    cache = tempfile.mkdtemp(prefix="lmnet_cache_")
    try:
        os.environ.update({"LMNET_CACHE": cache, "LMNET_STATIC_3D": "1", **(env or {})})  # the kernels inherit them
        for path in _notebooks(Path(notebooks)):
            notebook = nbformat.read(str(path), as_version=4)
            NotebookClient(
                notebook, timeout=timeout, kernel_name="python3", resources={"metadata": {"path": str(path.parent)}}
            ).execute()
            target = out / path.name
            nbformat.write(notebook, str(target))
            written.append(target)
    finally:
        os.environ.clear()
        os.environ.update(saved)
        shutil.rmtree(cache, ignore_errors=True)
    return written


def main(argv=None) -> int:
    parser = ArgumentParser(prog="python -m lmnet_lib.course.stored_outputs", description=__doc__.split("\n\n")[0])
    sub = parser.add_subparsers(dest="command", required=True)
    compare_parser = sub.add_parser("compare", help="list the compared outputs that differ between two copies")
    compare_parser.add_argument("stored", help="a notebook or a folder of notebooks (e.g. notebooks/)")
    compare_parser.add_argument("other", help="the other copy: a notebook or a folder with the same names")
    compare_parser.add_argument(
        "--sanitize",
        default=None,
        help="nbval sanitize file (default: notebooks/nbval_sanitize.cfg "
        "next to the stored notebooks, when there is one)",
    )
    run_parser = sub.add_parser("run", help="execute copies of the notebooks (in a fresh cache) into --out")
    run_parser.add_argument("notebooks", help="a notebook or a folder of notebooks")
    run_parser.add_argument("--out", required=True, help="where the executed copies go")
    run_parser.add_argument(
        "--env",
        action="append",
        default=[],
        metavar="NAME=VALUE",
        help="an environment variable for the kernels (repeatable)",
    )
    args = parser.parse_args(argv)
    try:
        if args.command == "run":
            env = {}
            for item in args.env:
                name, sep, value = item.partition("=")
                if not sep or not name:
                    raise UsageError(f"--env: expected NAME=VALUE, got {item!r}")
                env[name] = value
            for path in run(args.notebooks, args.out, env):
                print(f"wrote {path}")
            return EXIT_OK
        stored = Path(args.stored)
        sanitize = args.sanitize
        default = (stored if stored.is_dir() else stored.parent) / "nbval_sanitize.cfg"
        if sanitize is None and default.is_file():
            sanitize = default
        result = compare(stored, args.other, sanitize)
    except (ValueError, OSError) as error:
        return report(error)
    differences = 0
    for name, problems in result.items():
        for problem in problems:
            print(f"{name} {problem}")
        differences += len(problems)
    print(f"{differences} compared output(s) differ in {len(result)} notebook(s)")
    return EXIT_DATA if differences else EXIT_OK


if __name__ == "__main__":
    sys.exit(main())
