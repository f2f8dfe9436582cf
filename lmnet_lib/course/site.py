"""Build the course website: a Jupyter Book 1 site of the course notebooks, offline.

    python -m lmnet_lib.course.site build --out DIR [--python SITE_PYTHON] [--mathjax MATHJAX_DIR]

The site is at ``DIR/_build/html/index.html``. The build

1. stages the book in ``DIR/source`` (``DIR/source`` and ``DIR/_build`` are
   replaced on every build):
   ``site/_config.yml``, ``site/_toc.yml`` and ``site/_static``; the front page,
   the documentation pages of docs/ (``PAGES``); an API page
   (Sphinx autodoc of the paper's modules: the package's top-level modules
   but its command lines); the notebooks in their **student version**
   with their stored outputs (solutions replaced by the stub and hidden tests
   removed, by ``exercises.student_source`` / ``without_hidden_tests``; the
   outputs of the cells tagged ``reveal``, which give an answer away, dropped), each
   with a note linking the modules it teaches (the package docstring's table);
   and a local MathJax 2 (Debian's ``libjs-mathjax``, or ``--mathjax``);
2. runs ``jupyter-book build`` with SITE_PYTHON (``--python``, else
   ``$LMNET_SITE_PYTHON``, else this Python), an environment made from
   ``site/requirements.txt``. Nothing is executed; any Sphinx warning
   (a broken link or reference included: nit-picky mode) fails the build.

The book's Sphinx configuration also loads this module as an extension
(``setup``): a docstring that is not valid reStructuredText (most of the
package's are plain text) is shown as written, in a literal block, the way
``help()`` shows it, instead of failing the build with docutils' warnings.

Exit status: 0 on success; 1 when the course material is wrong or the
build fails (a missing README section or docs page, an open solution marker, a Sphinx
warning); 2 for a usage error (a missing MathJax, a SITE_PYTHON without
jupyter-book, an --out that cannot be written).
"""

from __future__ import annotations

import base64
import os
import re
import shutil
import subprocess
import sys
import time
from pathlib import Path

import nbformat

from lmnet_lib.course.exercises import (
    BEGIN_HIDDEN,
    BEGIN_SOLUTION,
    REVEAL_TAG,
    course_notebooks,
    is_check_cell,
    is_prediction_cell,
    is_solution_cell,
    student_source,
    without_hidden_tests,
)
from lmnet_lib.utils.cli import EXIT_OK, ArgumentParser, DataError, UsageError, check_output_folder, report

ROOT = Path(__file__).resolve().parents[2]
MATHJAX = Path("/usr/share/javascript/mathjax")
# What MathJax 2 loads for TeX input and CommonHTML output (config=TeX-AMS_CHTML).
MATHJAX_PARTS = (
    "MathJax.js",
    "config/TeX-AMS_CHTML.js",
    "extensions",
    "jax/input/TeX",
    "jax/element",
    "jax/output/CommonHTML",
    "fonts/HTML-CSS/TeX/woff",
    "fonts/HTML-CSS/TeX/otf",
    "localization/en",
)
COMMAND_LINES = ("trainer", "reproduce", "studies")  # top-level modules that are commands, not the paper's concepts
PAPER_PACKAGES = ("evaluation",)  # subpackages whose modules are the paper's concepts, one each
# The documentation pages (docs/<name>.md), in the site's order; site/_toc.yml lists the same.
PAGES = (
    "setup",
    "modes",
    "shipped-models",
    "reproduction",
    "instructors",
    "real-data",
    "performance",
    "reference",
)
FRONT_LINKS = (
    "[Set-up](setup.md) · [The three modes](modes.md) · [The trained models](shipped-models.md) · "
    "[For instructors](instructors.md) · [API reference](api.md)"
)
JUPYTER_BOOK = "import sys; from jupyter_book.cli.main import main; sys.exit(main())"


# --------------------------------------------------------------------------- #
# README.md -> pages
# --------------------------------------------------------------------------- #


def _headings(lines):
    """(index, level, title) of every Markdown heading outside code fences."""
    fenced = False
    for index, line in enumerate(lines):
        if line.lstrip().startswith("```"):
            fenced = not fenced
        match = None if fenced else re.match(r"^(#+) (.*)$", line)
        if match:
            yield index, len(match.group(1)), match.group(2).strip()


def readme_section(text: str, title: str, subsections: bool = True) -> tuple[int, str]:
    """(level, body) of the README section ``title``: up to the next heading of its level or above
    (or up to its first subsection with ``subsections=False``)."""
    lines = text.splitlines()
    found = [(index, level) for index, level, name in _headings(lines) if name == title]
    if not found:
        raise DataError(f"README.md: no section titled {title!r} (the site's pages are cut from it)")
    start, level = found[0]
    end = len(lines)
    for index, other, _ in _headings(lines):
        if index > start and (other <= level or not subsections):
            end = index
            break
    return level, "\n".join(lines[start + 1 : end]).strip()


def link_notebooks(markdown: str) -> str:
    """Each ```NN_name.ipynb``` becomes a link to that notebook's page."""
    return re.sub(r"`(\d\d_[a-z0-9_]+)\.ipynb`", r"[`\1`](notebooks/\1.ipynb)", markdown)


def docs_page(markdown: str) -> str:
    """A page of docs/ as the site shows it: its notebooks linked, links to other docs pages kept (the site has them
    side by side, as docs/ does)."""
    return link_notebooks(markdown.rstrip("\n")) + "\n"


def site_links(markdown: str) -> str:
    """README.md's links into docs/ (``docs/setup.md``) as the site's (``setup.md``): the pages sit at its root."""
    return re.sub(r"\]\(docs/([a-z0-9-]+\.md)", r"](\1", markdown)


def front_page(readme: str) -> str:
    """The front page: the README's opening, the pipeline figure, the syllabus and the set-up commands."""
    lines = readme.splitlines()
    first = next(index for index, level, _ in _headings(lines) if level == 2)
    title = next(name for _, level, name in _headings(lines) if level == 1)
    opening = "\n".join(line for line in lines[:first] if not line.startswith("# ")).strip()
    _, syllabus = readme_section(readme, "Syllabus", subsections=False)
    _, quick_start = readme_section(readme, "Quick start", subsections=False)
    parts = [
        f"# {title}",
        opening,
        "At test time the network is one image encoder and the frozen decoder of a point-cloud autoencoder, "
        "$\\widehat{X}_I = D_P\\big(E_I(I)\\big)$: the paper's Fig. 2, as notebook 00 draws it.",
        "```{figure} _static/pipeline.png\n:alt: The 3D-LMNet pipeline\n:width: 100%\n\nThe two stages of "
        "3D-LMNet: Stage I learns the shape prior $(E_P, D_P)$, Stage II maps images into it.\n```",
        "## Syllabus",
        syllabus,
        "## Set-up",
        quick_start,
        FRONT_LINKS,
    ]
    return site_links(link_notebooks("\n\n".join(parts))) + "\n"


# --------------------------------------------------------------------------- #
# The package -> the API page and each notebook's modules
# --------------------------------------------------------------------------- #


def paper_modules(package_doc: str) -> list[str]:
    """The package's top-level modules but its command lines, and the modules of the paper's subpackages
    (``evaluation.scoring``...), in the order the package docstring names them."""
    names = [
        path.stem
        for path in (ROOT / "lmnet_lib").glob("*.py")
        if path.stem != "__init__" and path.stem not in COMMAND_LINES
    ]
    names += [
        f"{package}.{path.stem}"
        for package in PAPER_PACKAGES
        for path in sorted((ROOT / "lmnet_lib" / package).glob("*.py"))
        if path.stem != "__init__"
    ]
    missing = [name for name in names if f"``{name}``" not in package_doc]
    if missing:
        raise DataError(f"lmnet_lib/__init__.py: the package docstring does not mention {', '.join(missing)}")
    return sorted(names, key=lambda name: package_doc.index(f"``{name}``"))


def notebook_modules(package_doc: str) -> dict[str, list[tuple[str, str]]]:
    """The package docstring's notebook -> module table: {notebook stem: [(module, what it holds), ...]}."""
    lines = package_doc.splitlines()
    rules = [index for index, line in enumerate(lines) if line.startswith("====")]
    if len(rules) < 3:
        raise DataError("lmnet_lib/__init__.py: the package docstring has no notebook -> module table")
    column = re.match(r"=+\s+", lines[rules[0]]).end()
    rows: dict[str, str] = {}
    notebook = None
    for line in lines[rules[1] + 1 : rules[2]]:
        if line[:column].strip():
            notebook = line[:column].strip()
            rows[notebook] = ""
        rows[notebook] += " " + line[column:].strip()
    return {
        name: [(module, " ".join(what.split())) for module, what in re.findall(r"``([\w.]+)``\s*\(([^()]*)\)", text)]
        for name, text in rows.items()
    }


def api_page(modules: list[str], taught: dict[str, list[tuple[str, str]]]) -> str:
    """The API reference: which notebook teaches each module, then each module by autodoc."""
    where = {}
    for notebook, entries in taught.items():
        for module, _ in entries:
            where.setdefault(module, []).append(f"[{notebook[:2]}](notebooks/{notebook}.ipynb)")
    parts = [
        "# API reference",
        "The paper's concepts in `lmnet_lib`, one module each; read them beside the notebook that teaches them.",
    ]
    parts.append(
        "\n".join(
            f"- {{py:mod}}`lmnet_lib.{name}`: notebook {', '.join(where[name])}"
            if name in where
            else f"- {{py:mod}}`lmnet_lib.{name}`"
            for name in modules
        )
    )
    for name in modules:
        parts.append(f"## `lmnet_lib.{name}`\n\n```{{eval-rst}}\n.. automodule:: lmnet_lib.{name}\n```")
    return "\n\n".join(parts) + "\n"


def module_note(entries: list[tuple[str, str]]) -> str:
    """The note at the top of a notebook page: the modules it teaches, linked to the API page."""
    if not entries:
        return ":::{seealso}\nThe package behind the notebooks: the [API reference](../api.md).\n:::"
    items = "\n".join(f"- {{py:mod}}`lmnet_lib.{module}`: {what}" for module, what in entries)
    return f":::{{seealso}}\nRead beside this notebook, in `lmnet_lib` ([API reference](../api.md)):\n\n{items}\n:::"


# --------------------------------------------------------------------------- #
# Notebooks -> student pages
# --------------------------------------------------------------------------- #


def _tag(cell, tag: str) -> None:
    tags = cell.metadata.setdefault("tags", [])
    if tag not in tags:
        tags.append(tag)


def save_attachments(cell, folder: Path, prefix: str) -> None:
    """Write a Markdown cell's attachments to ``folder`` and point its ``attachment:NAME`` links at the files
    (myst-nb does not render attachments)."""
    for name, bundle in (cell.pop("attachments", None) or {}).items():
        data = next(iter(bundle.values()))
        target = folder / f"{prefix}_{name}"
        folder.mkdir(parents=True, exist_ok=True)
        target.write_bytes(base64.b64decode(data))
        cell.source = cell.source.replace(f"attachment:{name}", f"{folder.name}/{target.name}")


def student_page(path: Path, entries: list[tuple[str, str]], attachments: Path) -> nbformat.NotebookNode:
    """The student version of one instructor notebook, its stored outputs kept, with the module note.

    The outputs of the code cells tagged ``reveal`` (``exercises.REVEAL_TAG``) are dropped, their code kept: made
    with the instructor's answers, they would show a prediction's answer ("you predicted ...") or the library's
    solution of an exercise before the student writes theirs.

    Cell attachments are written to ``attachments`` (a folder beside the staged notebook).
    """
    notebook = nbformat.read(path, as_version=4)
    for index, cell in enumerate(notebook.cells):
        where = f"{path}: cell {index}"
        if cell.cell_type == "markdown":
            save_attachments(cell, attachments, f"{path.stem}_{index}")
        if is_solution_cell(cell):
            prediction = is_prediction_cell(cell)  # a predict-then-run question, not an exercise
            cell.source = student_source(cell.source, where, prediction=prediction)
            _tag(cell, "prediction" if prediction else "exercise")
        if is_check_cell(cell):
            cell.source = without_hidden_tests(cell.source, where)
            _tag(cell, "exercise-check")
        if cell.cell_type == "code" and REVEAL_TAG in cell.metadata.get("tags", []):
            cell.outputs, cell.execution_count = [], None
        if BEGIN_SOLUTION in cell.source or BEGIN_HIDDEN in cell.source:
            raise DataError(
                f"{where}: solution or hidden-test markers in a cell without the matching nbgrader "
                "metadata (solution: true / grade: true)"
            )
    notebook.cells.insert(1, nbformat.v4.new_markdown_cell(module_note(entries)))
    return notebook


def first_png(path: Path) -> bytes:
    """The first PNG figure stored in a notebook's outputs."""
    for cell in nbformat.read(path, as_version=4).cells:
        for output in cell.get("outputs", []):
            data = output.get("data", {})
            if "image/png" in data:
                return base64.b64decode(data["image/png"])
    raise DataError(f"{path}: no stored figure (the front page shows its first one, the pipeline)")


# --------------------------------------------------------------------------- #
# Staging and building
# --------------------------------------------------------------------------- #


def copy_mathjax(mathjax: Path, target: Path) -> None:
    """The parts of a MathJax 2 installation the site loads, copied into ``target``."""
    if not (mathjax / "MathJax.js").is_file():
        raise UsageError(f"--mathjax: no MathJax.js in {mathjax} (Debian: apt-get install libjs-mathjax)")
    for part in MATHJAX_PARTS:
        source = mathjax / part
        if not source.exists():
            raise UsageError(f"--mathjax: {source} is missing (MathJax 2.7 expected, as Debian's libjs-mathjax)")
        (target / part).parent.mkdir(parents=True, exist_ok=True)
        if source.is_dir():
            shutil.copytree(source, target / part)
        else:
            shutil.copy2(source, target / part)


def stage(source: Path, mathjax: Path) -> Path:
    """Write the book to build into ``source`` (emptied first): config, pages, student notebooks, MathJax."""
    import lmnet_lib

    site = ROOT / "site"
    for needed in (
        site / "_config.yml",
        site / "_toc.yml",
        ROOT / "README.md",
        *(ROOT / "docs" / f"{name}.md" for name in PAGES),
    ):
        if not needed.is_file():
            raise UsageError(f"{needed} is missing: build the site from a checkout of the course repository")
    if source.exists():
        shutil.rmtree(source)
    shutil.copytree(site / "_static", source / "_static")
    for name in ("_config.yml", "_toc.yml"):
        shutil.copy2(site / name, source / name)
    copy_mathjax(mathjax, source / "_extra" / "_static" / "mathjax")  # html_extra_path: -> html/_static/mathjax

    readme = (ROOT / "README.md").read_text(encoding="utf-8")
    (source / "index.md").write_text(front_page(readme), encoding="utf-8")
    for name in PAGES:
        page = (ROOT / "docs" / f"{name}.md").read_text(encoding="utf-8")
        (source / f"{name}.md").write_text(docs_page(page), encoding="utf-8")
    taught = notebook_modules(lmnet_lib.__doc__)
    (source / "api.md").write_text(api_page(paper_modules(lmnet_lib.__doc__), taught), encoding="utf-8")

    notebooks = course_notebooks(ROOT / "notebooks")
    if not notebooks:
        raise DataError(f"{ROOT / 'notebooks'}: no NN_name.ipynb notebooks")
    (source / "notebooks").mkdir()
    for path in notebooks:
        page = student_page(path, taught.get(path.stem, []), source / "notebooks" / "attachments")
        nbformat.write(page, source / "notebooks" / path.name)
    (source / "_static" / "pipeline.png").write_bytes(first_png(notebooks[0]))
    return source


def site_python(python=None) -> str:
    """The Python to run jupyter-book with: ``python``, else $LMNET_SITE_PYTHON, else this one; checked."""
    python = str(python or os.environ.get("LMNET_SITE_PYTHON") or sys.executable)
    try:
        done = subprocess.run([python, "-c", "import jupyter_book"], capture_output=True, timeout=120)
    except OSError as error:
        raise UsageError(f"--python: cannot run {python} ({error.strerror or error})") from None
    if done.returncode != 0:
        raise UsageError(
            f"--python: {python} cannot import jupyter_book "
            "(make its environment with pip install -r site/requirements.txt)"
        )
    return python


def build(out, python=None, mathjax=None) -> Path:
    """Stage and build the site into ``out``; return the folder of its HTML (``out/_build/html``)."""
    out = check_output_folder(out, "--out").resolve()
    python = site_python(python)
    shutil.rmtree(out / "_build", ignore_errors=True)  # no page of an earlier build stays behind
    source = stage(out / "source", Path(mathjax or os.environ.get("LMNET_MATHJAX") or MATHJAX))
    env = dict(os.environ)
    # autodoc documents this checkout's lmnet_lib, whatever the site environment has installed.
    env["PYTHONPATH"] = os.pathsep.join(filter(None, [str(ROOT), env.get("PYTHONPATH")]))
    command = [
        python,
        "-c",
        JUPYTER_BOOK,
        "build",
        str(source),
        "--path-output",
        str(out),
        "--builder",
        "html",
        "--all",
        "--warningiserror",
        "--nitpick",
        "--keep-going",
    ]
    done = subprocess.run(command, env=env, cwd=out)
    html = out / "_build" / "html"
    if done.returncode != 0 or not (html / "index.html").is_file():
        raise DataError(f"jupyter-book build of {source} failed (exit status {done.returncode}; warnings above)")
    return html


def is_clean_rst(text: str) -> bool:
    """Whether docutils parses ``text`` without a warning or error."""
    import io

    from docutils.core import publish_doctree

    messages = io.StringIO()
    publish_doctree(text, settings_overrides={"report_level": 2, "halt_level": 5, "warning_stream": messages})
    return not messages.getvalue()


def plain_docstring(app, what, name, obj, options, lines) -> None:
    """autodoc-process-docstring: a docstring that is not clean reStructuredText becomes a literal block."""
    if lines and not is_clean_rst("\n".join(lines)):
        lines[:] = ["::", ""] + [f"    {line}" for line in lines] + [""]


def setup(app):
    """The Sphinx extension the book loads (site/_config.yml): plain docstrings shown as written."""
    app.connect("autodoc-process-docstring", plain_docstring)
    return {"parallel_read_safe": True}


def build_parser() -> ArgumentParser:
    parser = ArgumentParser(prog="python -m lmnet_lib.course.site", description=__doc__.split("\n\n")[0])
    commands = parser.add_subparsers(dest="command", required=True, parser_class=ArgumentParser)
    sub = commands.add_parser("build", help="build the website into DIR/_build/html")
    sub.add_argument("--out", required=True, help="folder for the staged book (DIR/source) and the site")
    sub.add_argument("--python", help="Python with jupyter-book (default: $LMNET_SITE_PYTHON, else this one)")
    sub.add_argument("--mathjax", help=f"a MathJax 2.7 folder (default: $LMNET_MATHJAX, else {MATHJAX})")
    return parser


def main(argv=None) -> int:
    args = build_parser().parse_args(argv)
    started = time.perf_counter()
    try:
        html = build(args.out, args.python, args.mathjax)
    except (UsageError, DataError) as error:
        return report(error)
    print(f"built {html / 'index.html'} in {time.perf_counter() - started:.0f} s")
    return EXIT_OK


if __name__ == "__main__":
    sys.exit(main())
