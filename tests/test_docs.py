"""The documentation's numbers have one source: every measured table in docs/ is generated, and up to date."""

from __future__ import annotations

import re
from pathlib import Path

import pytest

from lmnet_lib.pretrained import docs
from lmnet_lib.pretrained.__main__ import main

ROOT = Path(__file__).resolve().parents[1]
PAGES = sorted((ROOT / "docs").glob("*.md"))
README_MAX_LINES = 160


def test_the_docs_folder_is_the_one_the_generator_rewrites():
    assert docs.DOCS == ROOT / "docs" and PAGES


@pytest.mark.parametrize("page", PAGES, ids=lambda page: page.name)
def test_every_generated_table_is_what_its_source_gives(page):
    text = page.read_text(encoding="utf-8")
    for match in docs.BLOCK.finditer(text):
        assert match["name"] in docs.TABLES, f"{page.name}: unknown generated table {match['name']!r}"
        assert match["body"] == docs.render(match["name"]) + "\n", (
            f"{page.name}: the table {match['name']!r} differs from its source; run {docs.COMMAND}"
        )
    assert text.count("<!-- generated:") == text.count("<!-- end generated -->"), f"{page.name}: unclosed marker"


def _outside_generated(text: str) -> str:
    return docs.BLOCK.sub("", text)


@pytest.mark.parametrize("page", [*PAGES, ROOT / "README.md"], ids=lambda page: page.name)
def test_no_table_of_measured_numbers_is_typed_by_hand(page):
    """A table row with a decimal number outside the generated blocks is a hand-copied measurement."""
    typed = [
        line
        for line in _outside_generated(page.read_text(encoding="utf-8")).splitlines()
        if line.startswith("|") and re.search(r"(?<![\w.])\d+\.\d+(?![\w.])", line)
    ]
    assert not typed, f"{page.name}: tables with measured numbers outside a generated block:\n" + "\n".join(typed)


def test_the_readme_is_read_in_five_minutes():
    lines = (ROOT / "README.md").read_text(encoding="utf-8").splitlines()
    assert len(lines) <= README_MAX_LINES
    for link in re.findall(r"\]\((docs/[^)#]+)", "\n".join(lines)):
        assert (ROOT / link).is_file(), f"README.md links {link}, which does not exist"


def test_the_command_checks_prints_and_rewrites(tmp_path, capsys):
    page = tmp_path / "page.md"
    marker = "<!-- generated: python -m lmnet_lib.pretrained docs latent-study -->\n"
    page.write_text(f"# A page\n\n{marker}| stale |\n<!-- end generated -->\n", encoding="utf-8")
    assert main(["docs", "--check", "--docs", str(tmp_path)]) == 1
    assert "page.md: the table 'latent-study' differs from its source" in capsys.readouterr().out
    assert main(["docs", "--docs", str(tmp_path)]) == 0
    assert (
        page.read_text(encoding="utf-8")
        == f"# A page\n\n{marker}{docs.render('latent-study')}\n<!-- end generated -->\n"
    )
    assert main(["docs", "--check", "--docs", str(tmp_path)]) == 0
    capsys.readouterr()
    assert main(["docs", "shipped-heldout"]) == 0
    assert capsys.readouterr().out == docs.render("shipped-heldout") + "\n"
    assert main(["docs", "no-such-table"]) == 2
    assert "name: expected one of" in capsys.readouterr().err


def test_an_unknown_table_in_a_page_is_named(tmp_path):
    from lmnet_lib.utils.cli import DataError

    text = "<!-- generated: python -m lmnet_lib.pretrained docs nothing-here -->\n| x |\n<!-- end generated -->\n"
    with pytest.raises(DataError, match="p.md: no generated table named 'nothing-here'"):
        docs.regenerate(text, "p.md")
