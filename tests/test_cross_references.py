"""Every cross-reference of the course points to what exists.

The texts read: the package's docstrings and comments (``lmnet_lib/**/*.py``), README.md, ``docs/**/*.md`` (when
the folder exists) and the notebooks' Markdown cells, without fenced code blocks and URLs. The references:

- notebooks: "notebook 04", "notebooks 05 and 06", "notebooks 02-07", ``04_latent_matching.ipynb`` (or the bare
  ``04_latent_matching``): the notebook exists;
- sections: "notebook 04, section 7", "section 7 of notebook 04", "04_latent_matching.ipynb, section 7", and a bare
  "section 7" in a notebook's own Markdown: that notebook has a heading numbered 7 ("## 7. ...");
- dotted names that start with ``lmnet_lib`` or one of its modules (``lmnet_lib.pretrained.load``,
  ``metrics.f_score`` for ``lmnet_lib.metrics.f_score``; in a subpackage's file also its own modules,
  ``shapes.PALETTE`` in ``lmnet_lib/synthetic/``): the module imports and the rest resolves by getattr;
- the stages: notebook 00's stage table gives each stage the notebook of ``lmnet_lib.course.STAGE_NOTEBOOKS``,
  and that notebook is the first to train it.

A failure lists every broken reference, as ``file, line N`` (``notebooks/NN_name.ipynb cell C, line N``).
"""

from __future__ import annotations

import ast
import dataclasses
import importlib
import inspect
import io
import json
import pkgutil
import re
import tokenize
from pathlib import Path

import pytest

from lmnet_lib.config import PAPER_STAGES
from lmnet_lib.course import STAGE_NOTEBOOKS
from lmnet_lib.train import STAGE_TABLE

ROOT = Path(__file__).resolve().parents[1]
NOTEBOOKS = {path.stem: path for path in sorted((ROOT / "notebooks").glob("[0-9][0-9]_*.ipynb"))}
NUMBERS = {stem[:2]: stem for stem in NOTEBOOKS}
FILE_ENDINGS = {
    "py",
    "json",
    "pt",
    "ipynb",
    "md",
    "cfg",
    "txt",
    "toml",
    "npy",
    "npz",
    "png",
    "obj",
    "csv",
    "zip",
    "lock",
}

# "notebook 04", "notebooks 05 and 06", "notebooks 02-07", "notebooks 04, 05 or 06"
NOTEBOOK_NUMBER = re.compile(r"\bnotebooks?\s+(\d{2}(?:\s*(?:,|and|or|to|-|–)\s*\d{2})*)", re.IGNORECASE)
# "04_latent_matching.ipynb", "notebooks/04_latent_matching.ipynb", "`04_latent_matching`"
NOTEBOOK_FILE = re.compile(r"\b(\d{2}_[a-z][a-z0-9_]*)\b")
# A notebook, then its sections: "notebook 04, section 7", "04_latent_matching.ipynb, sections 2 and 3",
# "notebook 04's section 7", "notebook 04 (section 7)"; or "section 7 of notebook 04".
NAMED = r"(?:notebook\s+(?P<number>\d{2})|(?P<stem>\d{2}_[a-z][a-z0-9_]*)(?:\.ipynb)?`*)"
SECTIONS = r"sections?\s+(?P<sections>\d+(?:\s*(?:,|and|or|to|-|–)\s*\d+)*)(?!\.\d|\d)"  # not "section 3.2"
SECTION_AFTER = re.compile(NAMED + r"(?:,|'s|\s+\(|\s+in)?\s+" + SECTIONS, re.IGNORECASE)
SECTION_BEFORE = re.compile(r"\b" + SECTIONS + r"\s+of\s+(?:the\s+)?" + NAMED, re.IGNORECASE)
# A bare "section 7" (in a notebook: its own), not "section 3 of the paper".
SECTION_BARE = re.compile(r"\b" + SECTIONS + r"(?!\s+of\b)", re.IGNORECASE)
# A dotted name, not inside a path, a file name or a longer dotted name: "lmnet_lib.metrics.f_score", "pretrained.load".
DOTTED = re.compile(r"(?<![\w./\\-])([A-Za-z_]\w*(?:\.[A-Za-z_]\w*)+)(?![\w/-])")


@dataclasses.dataclass
class Text:
    """One text to read: where it is, its prose, the notebook it is in (for a bare "section 3") and the package
    its names are relative to."""

    place: str
    text: str
    notebook: str | None = None
    package: str = "lmnet_lib"

    def where(self, offset: int) -> str:
        return f"{self.place}, line {self.text.count(chr(10), 0, offset) + 1}"


def markdown_prose(markdown: str) -> str:
    """The Markdown without its fenced code blocks and URLs (blanked, so the line numbers stay)."""
    lines, fenced = [], False
    for line in markdown.split("\n"):
        if line.lstrip().startswith(("```", "~~~")):
            fenced, line = not fenced, ""
        lines.append("" if fenced else re.sub(r"https?://\S+", "", line))
    return "\n".join(lines)


def python_prose(source: str) -> str:
    """The docstrings and comments of a Python file on their lines, the code blanked, the URLs left out."""
    source_lines = source.split("\n")
    lines = [""] * len(source_lines)
    for node in ast.walk(ast.parse(source)):
        if isinstance(node, (ast.Module, ast.ClassDef, ast.FunctionDef, ast.AsyncFunctionDef)) and node.body:
            first = node.body[0]
            if (
                isinstance(first, ast.Expr)
                and isinstance(first.value, ast.Constant)
                and isinstance(first.value.value, str)
            ):
                for number in range(first.lineno, first.end_lineno + 1):
                    lines[number - 1] = source_lines[number - 1]
    for token in tokenize.generate_tokens(io.StringIO(source).readline):
        if token.type == tokenize.COMMENT:
            lines[token.start[0] - 1] = token.string
    return re.sub(r"https?://\S+", "", "\n".join(lines))


def texts() -> list[Text]:
    found = []
    for path in sorted((ROOT / "lmnet_lib").rglob("*.py")):
        package = ".".join(path.relative_to(ROOT).parent.parts)
        found.append(Text(str(path.relative_to(ROOT)), python_prose(path.read_text()), package=package))
    for path in [ROOT / "README.md", *sorted((ROOT / "docs").rglob("*.md"))]:  # docs/ may be absent or empty
        found.append(Text(str(path.relative_to(ROOT)), markdown_prose(path.read_text())))
    for stem, path in NOTEBOOKS.items():
        for index, cell in enumerate(json.loads(path.read_text())["cells"]):
            if cell["cell_type"] == "markdown":
                prose = markdown_prose("".join(cell["source"]))
                found.append(Text(f"notebooks/{path.name} cell {index}", prose, notebook=stem))
    return found


def headings(stem: str) -> set[int]:
    """The numbers of a notebook's numbered Markdown headings ("## 3. Metrics that see thin parts" is 3)."""
    numbers = set()
    for cell in json.loads(NOTEBOOKS[stem].read_text())["cells"]:
        if cell["cell_type"] == "markdown":
            numbers |= {int(n) for n in re.findall(r"^#+\s+(\d+)\.\s", "".join(cell["source"]), re.MULTILINE)}
    return numbers


def modules_of(package: str) -> set[str]:
    return {module.name for module in pkgutil.iter_modules(importlib.import_module(package).__path__)}


def resolves(name: str) -> bool:
    """Whether ``name`` (``lmnet_lib.x.y``) is a module, or an object in one reached by getattr.

    Also an instance attribute a class sets (``ShapeNetDataset.models``), and ``config.latent_dim`` as a field of a
    ``ModelConfig`` or ``TrainConfig``: the docstrings and notebooks call those ``config``.
    """
    if name.startswith("lmnet_lib.config.") and name.count(".") == 2:
        field = name.split(".")[-1]
        if any(resolves(f"lmnet_lib.config.{config}.{field}") for config in ("ModelConfig", "TrainConfig")):
            return True
    parts = name.split(".")
    for split in range(len(parts), 1, -1):  # the longest prefix that imports, then getattr
        module_name = ".".join(parts[:split])
        try:
            obj = importlib.import_module(module_name)
        except ModuleNotFoundError as error:
            if error.name and error.name.startswith("lmnet_lib") and module_name.startswith(error.name):
                continue  # not a module: an attribute of a shorter one
            raise
        for attribute in parts[split:]:
            if hasattr(obj, attribute):
                obj = getattr(obj, attribute)
            elif dataclasses.is_dataclass(obj) and attribute in obj.__dataclass_fields__:
                obj = obj.__dataclass_fields__[attribute]
            elif inspect.isclass(obj) and f"self.{attribute}" in inspect.getsource(obj):
                obj = None
            else:
                return False
        return True
    return False


def broken_notebooks(texts: list[Text]) -> tuple[list[str], int]:
    """The references to a notebook that does not exist, and how many references were read."""
    broken, found = [], 0
    for text in texts:
        for match in NOTEBOOK_NUMBER.finditer(text.text):
            for number in re.findall(r"\d{2}", match.group(1)):
                found += 1
                if number not in NUMBERS:
                    broken.append(f"{text.where(match.start())}: {match.group(0)!r}: there is no notebook {number}")
        for match in NOTEBOOK_FILE.finditer(text.text):
            if any(match.group(1).startswith(f"{stem}_") for stem in NOTEBOOKS):
                continue  # a name made from a notebook's (the check ``04_latent_matching_ex1_check``)
            found += 1
            if match.group(1) not in NOTEBOOKS:
                broken.append(f"{text.where(match.start())}: {match.group(0)!r}: no notebooks/{match.group(1)}.ipynb")
    return broken, found


def broken_sections(texts: list[Text]) -> tuple[list[str], int]:
    """The references to a section that a notebook does not have, and how many were read."""
    broken, found = [], 0
    for text in texts:
        references = []  # (match, the notebook it names)
        for pattern in (SECTION_AFTER, SECTION_BEFORE):
            for match in pattern.finditer(text.text):
                references.append((match, NUMBERS.get(match["number"]) if match["number"] else match["stem"]))
        if text.notebook is not None:  # a bare "section 3" in a notebook is its own; elsewhere it names none
            named = [match.span() for match, _ in references]
            for match in SECTION_BARE.finditer(text.text):
                if not any(start <= match.start() < end for start, end in named):
                    references.append((match, text.notebook))
        for match, stem in references:
            if stem not in NOTEBOOKS:
                continue  # broken_notebooks reports it
            for section in [int(number) for number in re.findall(r"\d+", match["sections"])]:
                found += 1
                if section not in headings(stem):
                    broken.append(f"{text.where(match.start())}: {match.group(0)!r}: {stem} has no section {section}")
    return broken, found


def broken_names(texts: list[Text]) -> tuple[list[str], int]:
    """The dotted names of lmnet_lib that do not resolve, and how many were read."""
    broken, found = [], 0
    top = {"lmnet_lib"} | modules_of("lmnet_lib")
    for text in texts:
        own = modules_of(text.package)
        for match in DOTTED.finditer(text.text):
            name = match.group(1)
            first = name.split(".")[0]
            if first not in top | own or name.split(".")[-1] in FILE_ENDINGS:
                continue  # not ours (torch.cdist, np.float32), or a file (data.py, pix3d.json)
            found += 1
            absolute = name if first == "lmnet_lib" else f"lmnet_lib.{name}"
            if not (first in top and resolves(absolute)) and not (first in own and resolves(f"{text.package}.{name}")):
                broken.append(f"{text.where(match.start())}: {name}")
    return broken, found


def report(broken: list[str], found: int, kind: str) -> None:
    assert found > 0, f"no {kind} found at all: the parsing is broken"
    assert not broken, f"{len(broken)} broken {kind} (of {found}):\n" + "\n".join(broken)


def test_notebook_references():
    report(*broken_notebooks(texts()), "notebook references")


def test_section_references():
    report(*broken_sections(texts()), "section references")


def test_dotted_names():
    report(*broken_names(texts()), "dotted names")


def test_the_checks_find_broken_references_and_skip_code_and_urls():
    markdown = markdown_prose(
        "See notebook 09, notebooks 02-11, `09_missing.ipynb`, notebook 04, section 12, section 3.2 of the paper\n"
        "and section 42; `lmnet_lib.metrics.no_such`, ``metrics.nope``, torch.cdist, data.py.\n"
        "```\nnotebook 99, lmnet_lib.nope\n```\nhttps://example.org/lmnet_lib.nope\n"
    )
    text = Text("example.md", markdown, notebook="03_evaluation_protocol")
    assert [line.split(": ")[1] for line in broken_notebooks([text])[0]] == [
        "'notebook 09'",
        "'notebooks 02-11'",
        "'09_missing'",
    ]
    assert [line.split(": ")[1] for line in broken_sections([text])[0]] == ["'notebook 04, section 12'", "'section 42'"]
    assert broken_names([text])[0] == [
        "example.md, line 2: lmnet_lib.metrics.no_such",
        "example.md, line 2: metrics.nope",
    ]


def stage_table(stem: str = "00_introduction") -> dict[str, str]:
    """Notebook 00's table of the stages: {stage: what its "notebook" column says}."""
    for cell in json.loads(NOTEBOOKS[stem].read_text())["cells"]:
        rows = [line for line in "".join(cell["source"]).split("\n") if line.startswith("|")]
        if cell["cell_type"] != "markdown" or not rows:
            continue
        header = [column.strip().lower() for column in rows[0].strip("|").split("|")]
        if "stage" not in header or "notebook" not in header:
            continue
        table = {}
        for row in rows[2:]:  # after the header and its |---| line
            columns = [column.strip() for column in row.strip("|").split("|")]
            for stage in re.findall(r"`([\w-]+)`", columns[header.index("stage")]):
                table[stage] = columns[header.index("notebook")]
        return table
    pytest.fail(f"{stem}: no Markdown table with a 'stage' and a 'notebook' column")


def test_stage_notebooks_names_every_stage_and_existing_notebooks():
    assert set(STAGE_NOTEBOOKS) == set(STAGE_TABLE), "STAGE_NOTEBOOKS names other stages than train.STAGE_TABLE"
    assert set(STAGE_NOTEBOOKS.values()) <= set(NOTEBOOKS), "STAGE_NOTEBOOKS names a notebook that does not exist"


def test_notebook_00_stage_table_agrees_with_stage_notebooks():
    table = stage_table()
    where = "notebooks/00_introduction.ipynb, the stage table"
    broken = [
        f"{where}: {stage!r} is taught in notebook {table.get(stage)}, STAGE_NOTEBOOKS says {notebook}"
        for stage, notebook in STAGE_NOTEBOOKS.items()
        if table.get(stage) != notebook[:2]
    ]
    broken += [f"{where}: {stage!r} is not a stage" for stage in table if stage not in STAGE_NOTEBOOKS]
    assert not broken, "\n".join(broken)


def test_each_stage_is_first_trained_in_its_notebook():
    """A stage's notebook is the first whose code calls ``ensure_stage`` and names the stage; the stage beyond the
    paper (``config.STAGES`` minus ``config.PAPER_STAGES``) is shipped trained: the first that loads it."""
    first = {}
    for stem, path in NOTEBOOKS.items():
        cells = json.loads(path.read_text())["cells"]
        code = "\n".join("".join(cell["source"]) for cell in cells if cell["cell_type"] == "code")
        for stage in STAGE_TABLE:
            if stage in PAPER_STAGES and "ensure_stage(" in code and f'"{stage}"' in code:
                first.setdefault(stage, stem)
            elif stage not in PAPER_STAGES and f'pretrained.load("{stage}")' in code:
                first.setdefault(stage, stem)
    assert first == STAGE_NOTEBOOKS
