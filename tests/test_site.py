"""The course website (``python -m lmnet_lib.course.site build``), built once per session and checked.

The session fixture ``site_html`` builds the site into a temporary folder
with the Python named by ``LMNET_SITE_PYTHON`` (an environment made from
``site/requirements.txt``: jupyter-book 1). Without it, or without Debian's
``libjs-mathjax``, every test here is skipped with the reason; with
``LMNET_REQUIRE_SITE=1`` (CI sets it) they fail instead. A build that fails
(a Sphinx warning, a broken link) fails the tests.

What is checked: no line of any solution or hidden test of the instructor
notebooks is anywhere in the built site, nor any stored output of a reveal
cell (tagged ``reveal``: "you predicted ..."); each notebook page has its Binder
and Colab buttons (from the one repository URL of ``site/_config.yml``), the
stubbed exercises and the links to its modules on the API page; no page
loads a script, image or style sheet from the network; a broken link fails
the build (a second build, with one added). The ``browser`` test opens
the front page and notebook 04's page in headless Chromium (served from
127.0.0.1) and checks from the DOM that the figures loaded and that MathJax
typeset every equation; its screenshots stay in the test's ``tmp_path``.
"""

from __future__ import annotations

import contextlib
import functools
import html
import http.server
import os
import re
import shutil
import threading
from html.parser import HTMLParser
from pathlib import Path

import nbformat
import pytest

from lmnet_lib.course import exercises

ROOT = Path(__file__).resolve().parents[1]
NOTEBOOKS = exercises.course_notebooks(ROOT / "notebooks")
TEXT_SUFFIXES = {".html", ".js", ".txt", ".json", ".md", ".ipynb", ".css"}
# Lines too common to mean anything: blank, brackets, a bare keyword.
TRIVIAL = re.compile(r"^[\s()\[\]{}:,.]*$|^(return|pass|else:|try:|break|continue)$")
MIN_LINE = 8  # shorter solution lines ("x = 0") prove nothing either way


def _need(condition, reason: str) -> None:
    """Skip (a student's machine) or fail (CI: LMNET_REQUIRE_SITE=1) when what the build needs is missing."""
    if condition:
        return
    if os.environ.get("LMNET_REQUIRE_SITE", "").strip() not in ("", "0"):
        pytest.fail(f"LMNET_REQUIRE_SITE is set but {reason}")
    pytest.skip(reason)


@pytest.fixture(scope="session")
def site_html(tmp_path_factory) -> Path:
    """The built site's HTML folder (index.html, notebooks/NN_name.html, api.html, ...)."""
    from lmnet_lib.course import site
    from lmnet_lib.utils.cli import UsageError

    python = os.environ.get("LMNET_SITE_PYTHON", "").strip()
    _need(python, "LMNET_SITE_PYTHON is not set (the Python of an environment made from site/requirements.txt)")
    mathjax = Path(os.environ.get("LMNET_MATHJAX") or site.MATHJAX)
    _need((mathjax / "MathJax.js").is_file(), f"no MathJax 2 in {mathjax} (Debian: apt-get install libjs-mathjax)")
    try:
        site_python = site.site_python(python)
    except UsageError as error:
        _need(False, str(error))
    return site.build(tmp_path_factory.mktemp("site"), python=site_python)


# --------------------------------------------------------------------------- #
# The build's pieces (no jupyter-book needed)
# --------------------------------------------------------------------------- #


def test_student_pages_keep_the_outputs_and_drop_the_solutions(tmp_path):
    from lmnet_lib.course import site

    for path in NOTEBOOKS:
        instructor = nbformat.read(path, as_version=4)
        student = site.student_page(path, [("geometry", "sampling")], tmp_path / "attachments")
        assert "{py:mod}`lmnet_lib.geometry`: sampling" in student.cells[1].source
        cells = student.cells[:1] + student.cells[2:]
        assert len(cells) == len(instructor.cells)
        for before, after in zip(instructor.cells, cells):
            if exercises.REVEAL_TAG in before.metadata.get("tags", []):
                assert after.outputs == [] and after.source == before.source, f"{path.name}: a reveal kept its output"
            else:
                assert after.get("outputs") == before.get("outputs"), f"{path.name}: stored outputs changed"
            assert exercises.BEGIN_SOLUTION not in after.source and exercises.BEGIN_HIDDEN not in after.source
            if exercises.is_prediction_cell(before):
                assert exercises.PREDICTION_STUB in after.source and "prediction" in after.metadata["tags"]
            elif exercises.is_solution_cell(before):
                assert exercises.STUB in after.source and "exercise" in after.metadata["tags"]
            assert "attachment:" not in after.source
    attached = sum(
        len(cell.get("attachments", {})) for path in NOTEBOOKS for cell in nbformat.read(path, as_version=4).cells
    )
    written = list((tmp_path / "attachments").iterdir()) if attached else []
    assert len(written) == attached, "each cell attachment is written out as a file"


REVEALED = "you predicted"  # what a reveal cell prints after the measured value, with the prediction


def test_every_reveal_is_tagged():
    """Each cell whose stored output shows a prediction ("you predicted ...") is tagged ``reveal`` (the site drops
    its output), each prediction cell has its reveal before the next question, and only code cells are tagged."""
    for path in NOTEBOOKS:
        cells = nbformat.read(path, as_version=4).cells
        tagged = [i for i, cell in enumerate(cells) if exercises.REVEAL_TAG in cell.metadata.get("tags", [])]
        assert all(cells[i].cell_type == "code" for i in tagged), f"{path.name}: a reveal tag on a markdown cell"
        for index, cell in enumerate(cells):
            if any(REVEALED in text.lower() for text in _output_texts(cell)):
                assert index in tagged, f"{path.name}: cell {index} prints {REVEALED!r} but is not tagged reveal"
        questions = [i for i, cell in enumerate(cells) if exercises.is_prediction_cell(cell)]
        for question, after in zip(questions, questions[1:] + [len(cells)]):
            assert any(question < i < after for i in tagged), f"{path.name}: cell {question} has no reveal cell"


def test_student_pages_hide_the_predictions(tmp_path):
    """No page shows an instructor's prediction: no output with "you predicted", no line of a prediction's
    solution in any cell; the stored outputs of notebook 05's library-code comparison are dropped too."""
    from lmnet_lib.course import site

    questions = 0
    for path in NOTEBOOKS:
        instructor = nbformat.read(path, as_version=4)
        answers = {
            line
            for cell in instructor.cells
            if exercises.is_prediction_cell(cell)
            for line in _regions(cell.source, exercises.BEGIN_SOLUTION, exercises.END_SOLUTION)
            if line
        }
        questions += len(answers)
        student = site.student_page(path, [("geometry", "sampling")], tmp_path / "attachments")
        for index, cell in enumerate(student.cells):
            outputs = _output_texts(cell)
            assert not any(REVEALED in text.lower() for text in outputs), f"{path.name}: cell {index} shows it"
            shown = {line.strip() for text in [cell.source] + outputs for line in text.splitlines()}
            assert not answers & shown, f"{path.name}: cell {index} shows {sorted(answers & shown)}"
    assert questions >= len(NOTEBOOKS), "every notebook has a prediction to hide"
    library = site.student_page(ROOT / "notebooks" / "05_diversity_loss.ipynb", [], tmp_path / "attachments")
    compared = [cell for cell in library.cells if "inspect.getsource(ProbabilisticImageEncoder.forward)" in cell.source]
    assert len(compared) == 1 and compared[0].outputs == [], "the library's forward is printed on the site"


def test_pages_from_the_readme_and_docs():
    from lmnet_lib.course import site
    from lmnet_lib.utils.cli import DataError

    readme = (ROOT / "README.md").read_text(encoding="utf-8")
    front = site.front_page(readme)
    for path in NOTEBOOKS:
        assert f"[`{path.stem}`](notebooks/{path.name})" in front, f"the syllabus does not link {path.name}"
    assert "pip install -r environment.txt" in front and "## Syllabus" in front
    assert "](docs/" not in front, "the front page links the docs pages where the site has them, beside it"
    with pytest.raises(DataError, match="README.md: no section titled 'No such section'"):
        site.readme_section(readme, "No such section")
    docs = sorted(path.stem for path in (ROOT / "docs").glob("*.md"))
    assert sorted(site.PAGES) == docs, "every docs page is a page of the site, and only those"
    toc = (ROOT / "site" / "_toc.yml").read_text(encoding="utf-8")
    assert all(f"- file: {name}\n" in toc for name in site.PAGES), "site/_toc.yml lists every docs page"
    setup = site.docs_page((ROOT / "docs" / "setup.md").read_text(encoding="utf-8"))
    assert setup.startswith("# Set-up\n") and "\n## Any machine\n" in setup


def test_the_modules_from_the_package_docstring():
    import lmnet_lib
    from lmnet_lib.course import site

    taught = site.notebook_modules(lmnet_lib.__doc__)
    assert [module for module, _ in taught["01_point_sampling"]] == ["geometry", "data"]
    assert [module for module, _ in taught["07_pix3d_evaluation"]] == ["pix3d_records", "pix3d"]
    modules = site.paper_modules(lmnet_lib.__doc__)
    assert "config" in modules and "trainer" not in modules and "reproduce" not in modules
    assert {module for entries in taught.values() for module, _ in entries} <= set(modules)


def test_plain_docstrings_become_literal_blocks():
    pytest.importorskip("docutils", reason="docutils is in the site's environment (site/requirements.txt)")
    from lmnet_lib.course import site

    assert site.is_clean_rst("One line with ``code``.\n\n- a list\n- of two")
    assert not site.is_clean_rst("The distance |x - y| is\n    indented oddly.")
    lines = ["The distance |x - y|."]
    site.plain_docstring(None, "function", "f", None, {}, lines)
    assert lines == ["::", "", "    The distance |x - y|.", ""]


def test_what_the_build_needs_is_named(tmp_path):
    from lmnet_lib.course import site
    from lmnet_lib.utils.cli import UsageError

    with pytest.raises(UsageError, match="--python: cannot run"):
        site.site_python(tmp_path / "no-python")
    with pytest.raises(UsageError, match="libjs-mathjax"):
        site.copy_mathjax(tmp_path, tmp_path / "mathjax")
    assert site.main(["build", "--out", str(tmp_path / "out"), "--python", str(tmp_path / "no-python")]) == 2


# --------------------------------------------------------------------------- #
# No solution in the student site
# --------------------------------------------------------------------------- #


class _Text(HTMLParser):
    """The text of an HTML page (tags dropped, entities decoded), scripts and styles included."""

    def __init__(self):
        super().__init__(convert_charrefs=True)
        self.parts = []

    def handle_data(self, data):
        self.parts.append(data)


def page_text(path: Path) -> str:
    """What a file of the built site shows or holds, as text: an HTML page's text (highlighted code comes out
    as its source lines), a notebook's sources and outputs, any other text file as it is."""
    raw = path.read_text(encoding="utf-8", errors="replace")
    if path.suffix == ".html":
        parser = _Text()
        parser.feed(raw)
        return "".join(parser.parts) + "\n" + html.unescape(raw)
    if path.suffix == ".ipynb":
        return raw + "\n" + "\n".join(_notebook_texts(nbformat.reads(raw, as_version=4)))
    # JavaScript / JSON strings (the search index): their escapes undone.
    return raw + "\n" + raw.replace("\\n", "\n").replace('\\"', '"').replace("\\\\", "\\")


def _output_texts(cell) -> list[str]:
    texts = []
    for output in cell.get("outputs", []):
        texts.append(output.get("text", ""))
        texts.extend(str(value) for value in output.get("data", {}).values())
    return texts


def _notebook_texts(notebook) -> list[str]:
    return [text for cell in notebook.cells for text in [cell.source] + _output_texts(cell)]


def _regions(source: str, begin: str, end: str) -> list[str]:
    """The lines between each ``begin`` and ``end`` marker line."""
    lines, inside = [], False
    for line in source.splitlines():
        if line.strip() == begin:
            inside = True
        elif line.strip() == end:
            inside = False
        elif inside:
            lines.append(line.strip())
    return lines


def secret_lines(path: Path) -> set:
    """The solution and hidden-test lines of an instructor notebook worth looking for in the site.

    A line counts unless it is trivial (blank, a bracket, a bare keyword, under MIN_LINE characters) or some
    notebook of the course shows it outside the solutions too (then it is on the site, and rightly).
    """
    notebook = nbformat.read(path, as_version=4)
    secret = set()
    for cell in notebook.cells:
        secret.update(_regions(cell.source, exercises.BEGIN_SOLUTION, exercises.END_SOLUTION))
        secret.update(_regions(cell.source, exercises.BEGIN_HIDDEN, exercises.END_HIDDEN))
    return {line for line in secret if len(line) >= MIN_LINE and not TRIVIAL.match(line)} - public_lines()


@functools.lru_cache(maxsize=None)
def public_lines() -> frozenset:
    """Every line the instructor notebooks show outside their solutions and hidden tests (sources, outputs)."""
    shown = set()
    for path in NOTEBOOKS:
        for cell in nbformat.read(path, as_version=4).cells:
            public = exercises.without_hidden_tests(exercises.student_source(cell.source))
            for text in [public] + _output_texts(cell):
                shown.update(line.strip() for line in text.splitlines())
    return frozenset(shown)


def site_files(folder: Path) -> list[Path]:
    return sorted(
        p
        for p in folder.rglob("*")
        if p.is_file() and p.suffix in TEXT_SUFFIXES and "mathjax" not in p.relative_to(folder).parts
    )


def test_secret_lines_finds_the_solutions():
    """The grep below looks for something: every exercise notebook has solution and hidden-test lines to find."""
    for path in NOTEBOOKS:
        notebook = nbformat.read(path, as_version=4)
        if any(exercises.is_solution_cell(cell) and not exercises.is_prediction_cell(cell) for cell in notebook.cells):
            wanted = secret_lines(path)
            assert len(wanted) >= 3, f"{path.name}: only {sorted(wanted)} to look for"
    wanted = secret_lines(ROOT / "notebooks" / "04_latent_matching.ipynb")
    assert "parameter.requires_grad_(False)" in wanted


@pytest.mark.slow
def test_no_solution_or_hidden_test_in_the_site(site_html):
    """No solution line and no hidden-test line of any exercise is in any page, notebook copy or search index."""
    texts = {path: page_text(path) for path in site_files(site_html)}
    assert len(texts) > 10 and any(path.name == "04_latent_matching.html" for path in texts)
    leaks = []
    for notebook in NOTEBOOKS:
        wanted = secret_lines(notebook)
        for line in sorted(wanted):
            leaks += [
                f"{notebook.name}: {line!r} in {path.relative_to(site_html)}"
                for path, text in texts.items()
                if line in text
            ]
    assert not leaks, "solution text in the student site:\n" + "\n".join(leaks[:50])
    # The reveals' outputs ("... you predicted 2.5x") are not in the site either; their code, which prints it, is.
    revealed = {
        line.strip()
        for notebook in NOTEBOOKS
        for cell in nbformat.read(notebook, as_version=4).cells
        for text in _output_texts(cell)
        for line in text.splitlines()
        if REVEALED in line.lower()
    }
    assert len(revealed) >= len(NOTEBOOKS)
    shown = [
        f"{line!r} in {path.relative_to(site_html)}"
        for line in sorted(revealed)
        for path, text in texts.items()
        if line in text
    ]
    assert not shown, "a prediction's reveal in the student site:\n" + "\n".join(shown[:50])


@pytest.mark.slow
def test_the_exercises_are_stubs(site_html):
    """Each exercise cell shows the stub, marked as an exercise; its check cell is marked as a check."""
    for path in NOTEBOOKS:
        notebook = nbformat.read(path, as_version=4)
        solutions = sum(
            exercises.is_solution_cell(cell) and not exercises.is_prediction_cell(cell) for cell in notebook.cells
        )
        predictions = sum(exercises.is_prediction_cell(cell) for cell in notebook.cells)
        checks = sum(exercises.is_check_cell(cell) for cell in notebook.cells)
        page = (site_html / "notebooks" / f"{path.stem}.html").read_text(encoding="utf-8")
        assert len(re.findall(r'class="cell tag_exercise[ "]', page)) == solutions, path.name
        assert len(re.findall(r'class="cell tag_exercise-check[ "]', page)) == checks, path.name
        assert page_text(site_html / "notebooks" / f"{path.stem}.html").count("# YOUR CODE HERE") >= solutions
        assert len(re.findall(r'class="cell tag_prediction[ "]', page)) == predictions, path.name
        assert page_text(site_html / "notebooks" / f"{path.stem}.html").count("YOUR PREDICTION HERE") >= predictions


# --------------------------------------------------------------------------- #
# Launch buttons, links, no network
# --------------------------------------------------------------------------- #


def repository_url() -> tuple[str, str]:
    """(the repository URL, its branch) from site/_config.yml."""
    import yaml

    config = yaml.safe_load((ROOT / "site" / "_config.yml").read_text(encoding="utf-8"))
    return config["repository"]["url"].rstrip("/"), config["repository"]["branch"]


def test_the_repository_url_is_in_one_place():
    url, _ = repository_url()
    files = [p for p in (ROOT / "site").rglob("*") if p.is_file()] + [ROOT / "lmnet_lib" / "course" / "site.py"]
    holding = [str(p.relative_to(ROOT)) for p in files if url.split("://", 1)[1] in p.read_text(errors="replace")]
    assert holding == ["site/_config.yml"], holding


@pytest.mark.slow
def test_every_notebook_page_has_binder_and_colab_buttons(site_html):
    url, branch = repository_url()
    org_repo = url.split("github.com/", 1)[1]
    for path in NOTEBOOKS:
        page = html.unescape((site_html / "notebooks" / f"{path.stem}.html").read_text(encoding="utf-8"))
        binder = f"https://mybinder.org/v2/gh/{org_repo}/{branch}?urlpath=lab/tree/notebooks/{path.name}"
        colab = f"https://colab.research.google.com/github/{org_repo}/blob/{branch}/notebooks/{path.name}"
        assert binder in page, f"{path.name}: no Binder button to {binder}"
        assert colab in page, f"{path.name}: no Colab button to {colab}"


@pytest.mark.slow
def test_every_notebook_page_links_its_modules(site_html):
    import lmnet_lib
    from lmnet_lib.course import site

    taught = site.notebook_modules(lmnet_lib.__doc__)
    assert set(taught) == {path.stem for path in NOTEBOOKS[1:]}
    api = (site_html / "api.html").read_text(encoding="utf-8")
    for name in site.paper_modules(lmnet_lib.__doc__):
        assert f'id="module-lmnet_lib.{name}"' in api, f"api.html does not document lmnet_lib.{name}"
    for stem, entries in taught.items():
        page = (site_html / "notebooks" / f"{stem}.html").read_text(encoding="utf-8")
        for module, _ in entries:
            assert f'href="../api.html#module-lmnet_lib.{module}"' in page, f"{stem}: no link to lmnet_lib.{module}"


@pytest.mark.slow
def test_a_broken_link_fails_the_build(site_html, tmp_path, monkeypatch):
    """Sphinx warnings are errors: a link to a page that does not exist fails the build (a second build)."""
    from lmnet_lib.course import site
    from lmnet_lib.utils.cli import DataError

    monkeypatch.setattr(site, "FRONT_LINKS", site.FRONT_LINKS + " · [gone](no_such_page.md)")
    with pytest.raises(DataError, match="jupyter-book build of .* failed"):
        site.build(tmp_path / "broken", python=os.environ["LMNET_SITE_PYTHON"])


@pytest.mark.slow
def test_no_page_loads_anything_from_the_network(site_html):
    """Scripts, images and style sheets are all local; MathJax is the site's own copy."""
    remote = re.compile(
        r'<(?:script|img)\b[^>]*\bsrc="(?:https?:)?//[^"]*"'
        r'|<link\b[^>]*\brel="(?:stylesheet|preload)"[^>]*\bhref="(?:https?:)?//[^"]*"'
    )
    pages = sorted(site_html.rglob("*.html"))
    assert len(pages) >= 10
    for page in pages:
        found = remote.findall(page.read_text(encoding="utf-8"))
        assert not found, f"{page.relative_to(site_html)} loads {found}"
    front = (site_html / "index.html").read_text(encoding="utf-8")
    assert 'src="_static/mathjax/MathJax.js?config=TeX-AMS_CHTML"' in front
    assert (site_html / "_static" / "mathjax" / "MathJax.js").is_file()


# --------------------------------------------------------------------------- #
# In a browser: figures and equations
# --------------------------------------------------------------------------- #


@contextlib.contextmanager
def serve(folder: Path):
    """http://127.0.0.1:PORT serving ``folder`` on a free port, in a thread; yields (base URL, missing paths)."""
    missing: list = []

    class Handler(http.server.SimpleHTTPRequestHandler):
        def log_message(self, *args):
            pass

        def send_error(self, code, *args, **kwargs):
            if code == 404 and self.path != "/favicon.ico":  # Chromium asks for one on its own
                missing.append(self.path)
            super().send_error(code, *args, **kwargs)

    server = http.server.ThreadingHTTPServer(("127.0.0.1", 0), functools.partial(Handler, directory=str(folder)))
    thread = threading.Thread(target=server.serve_forever, daemon=True)
    thread.start()
    try:
        yield f"http://127.0.0.1:{server.server_address[1]}", missing
    finally:
        server.shutdown()
        server.server_close()
        thread.join(timeout=10)


@pytest.fixture
def browser(tmp_path):
    """A headless Chromium driven through the system chromedriver (skipped, or failed in CI, without them)."""
    import importlib.util

    chromium = next(
        (shutil.which(n) for n in ("chromium", "chromium-browser", "google-chrome") if shutil.which(n)), None
    )
    driver_path = shutil.which("chromedriver")
    _need(chromium is not None, "no Chromium found (Debian: apt-get install chromium chromium-driver)")
    _need(driver_path is not None, "no chromedriver found (Debian: apt-get install chromium-driver)")
    _need(importlib.util.find_spec("selenium") is not None, "selenium is not installed")
    from selenium import webdriver
    from selenium.webdriver.chrome.service import Service

    options = webdriver.ChromeOptions()
    options.binary_location = chromium
    for flag in (
        "--headless=new",
        "--no-sandbox",
        "--disable-dev-shm-usage",
        "--no-first-run",
        "--window-size=1280,1000",
        "--force-device-scale-factor=1",
        f"--user-data-dir={tmp_path / 'chromium-profile'}",
    ):
        options.add_argument(flag)
    driver = webdriver.Chrome(
        service=Service(executable_path=driver_path, log_output=str(tmp_path / "chromedriver.log")), options=options
    )
    try:
        driver.set_page_load_timeout(60)
        yield driver
    finally:
        driver.quit()


MATHJAX_DONE_JS = """
const done = arguments[arguments.length - 1];
if (!window.MathJax || !MathJax.Hub) { done('no MathJax'); return; }
MathJax.Hub.Queue(() => done('typeset'));
"""
PAGE_STATE_JS = """
const article = document.querySelector('article') || document.body;
const images = [...article.querySelectorAll('img')];
const maths = [...article.querySelectorAll('.math')];
const prose = article.cloneNode(true);
prose.querySelectorAll('pre, code, script, style, .MathJax_CHTML, .MJX_Assistive_MathML, .MathJax_Preview')
     .forEach((e) => e.remove());
return {
  images: images.length,
  loaded: images.filter((i) => i.complete && i.naturalWidth > 0).length,
  broken: images.filter((i) => i.complete && i.naturalWidth === 0).map((i) => i.src),
  maths: maths.length,
  typeset: maths.filter((m) => m.querySelector('.MathJax_CHTML')).length,
  errors: article.querySelectorAll('.mjx-merror, .MathJax_Error').length
          + (document.body.innerText.includes('Math Processing Error') ? 1 : 0),
  prose: prose.textContent,
};
"""
# Math left as source in the visible text: $...$, \( \) \[ \], or a TeX command.
RAW_MATH = re.compile(r"\$[^$\s][^$]*\$|\\[()\[\]]|\\(?:frac|mathbb|mathcal|lVert|widehat|sum|min)\b")


@pytest.mark.slow
@pytest.mark.browser
@pytest.mark.parametrize("page", ["index.html", "notebooks/04_latent_matching.html"])
def test_figures_and_equations_render_in_a_browser(site_html, browser, tmp_path, page):
    """The page's figures load and MathJax (the site's own copy) typesets every equation; nothing is missing."""
    with serve(site_html) as (base, missing):
        browser.set_script_timeout(60)
        browser.get(f"{base}/{page}")
        assert browser.execute_async_script(MATHJAX_DONE_JS) == "typeset", f"{page}: MathJax did not load"
        state = browser.execute_script(PAGE_STATE_JS)
        browser.save_screenshot(str(tmp_path / (Path(page).stem + ".png")))
    assert not missing, f"{page}: the server had no {missing}"
    assert state["loaded"] >= 1 and not state["broken"], (
        f"{page}: figures {state['loaded']} loaded, broken {state['broken']}"
    )
    assert state["maths"] >= 1, f"{page}: no equation on the page"
    assert state["typeset"] == state["maths"], f"{page}: {state['maths'] - state['typeset']} equations not typeset"
    assert state["errors"] == 0, f"{page}: MathJax reported {state['errors']} errors"
    raw = sorted(set(RAW_MATH.findall(state["prose"])))
    assert not raw, f"{page}: math left as source in the text: {raw[:10]}"


def test_the_cells_between_a_prediction_and_its_verdict_are_tagged_and_predictions_are_ranges():
    """A question's measurement may not show on the site before the student has predicted: every code cell from a
    prediction cell to the one that prints ``prediction_verdict`` is tagged ``reveal``; and the instructor's
    numeric predictions are ranges (low, high), not the measured value to two digits (00's is a set of networks)."""
    import ast

    for path in NOTEBOOKS:
        cells = nbformat.read(path, as_version=4).cells
        for index, cell in enumerate(cells):
            if not exercises.is_prediction_cell(cell):
                continue
            verdict = next(
                i
                for i in range(index + 1, len(cells))
                if "prediction_verdict" in cells[i].source or REVEALED in "".join(_output_texts(cells[i])).lower()
            )
            between = [i for i in range(index + 1, verdict + 1) if cells[i].cell_type == "code"]
            untagged = [i for i in between if exercises.REVEAL_TAG not in cells[i].metadata.get("tags", [])]
            assert not untagged, f"{path.name}: cells {untagged} measure the answer of cell {index} but are not tagged"
            answer = "\n".join(_regions(cell.source, exercises.BEGIN_SOLUTION, exercises.END_SOLUTION))
            value = ast.literal_eval(answer.split("prediction =", 1)[1].strip())
            ranges = list(value.values()) if isinstance(value, dict) else [value]
            if isinstance(value, set):
                continue  # a choice of networks, not a number
            for entry in ranges:
                assert isinstance(entry, tuple) and len(entry) == 2 and entry[0] < entry[1], (path.name, value)


def test_prediction_verdict_says_where_the_measurement_fell():
    from lmnet_lib.course.exercises import prediction_verdict

    assert prediction_verdict(None, 2.5) == "no prediction written"
    assert (
        prediction_verdict((1.5, 5.0), 2.5, "{:g}x") == "you predicted 1.5x to 5x: the measurement is inside your range"
    )
    assert prediction_verdict((3, 4), 2.5).endswith("below your range")
    assert (
        prediction_verdict([0.06, 0.1], 0.2, "{:.0%}") == "you predicted 6% to 10%: the measurement is above your range"
    )
    assert "a single value: write the range (low, high)" in prediction_verdict(2.5, 2.5)
    with pytest.raises(ValueError, match=r"prediction: expected a range \(low, high\) with low <= high"):
        prediction_verdict((5, 1), 2.5)
    with pytest.raises(ValueError, match="prediction: expected a range"):
        prediction_verdict("two", 2.5)


def _figure_cells(path):
    return [
        cell
        for cell in nbformat.read(path, as_version=4).cells
        if cell.cell_type == "code" and any("image/png" in output.get("data", {}) for output in cell.get("outputs", []))
    ]


def test_every_figure_has_alt_text_that_says_what_it_shows():
    """Each code cell with a stored figure carries myst-nb's image option ``alt`` (cell metadata ``mystnb.image.alt``,
    which the site puts on every image of the cell): a sentence, not a placeholder."""
    for path in NOTEBOOKS:
        for cell in _figure_cells(path):
            alt = cell.metadata.get("mystnb", {}).get("image", {}).get("alt", "")
            assert 8 <= len(alt.split()) <= 60, f"{path.name} cell {cell.get('id')}: alt text {alt!r}"
            assert "\n" not in alt and '"' not in alt


class _Images(HTMLParser):
    def __init__(self):
        super().__init__()
        self.alts = []

    def handle_starttag(self, tag, attrs):
        if tag == "img":
            self.alts.append(dict(attrs).get("alt") or "")


def test_the_site_figures_have_their_alt_text(site_html):
    """On the built pages every figure of a notebook's outputs has the alt text of its cell."""
    for path in NOTEBOOKS:
        wanted = [cell.metadata["mystnb"]["image"]["alt"] for cell in _figure_cells(path) if not _is_reveal(cell)]
        parser = _Images()
        parser.feed((site_html / "notebooks" / f"{path.stem}.html").read_text(encoding="utf-8"))
        found = set(parser.alts)
        missing = [alt for alt in wanted if alt not in found]
        assert not missing, f"{path.name}: figures without their alt text on the site: {missing[:3]}"


def _is_reveal(cell) -> bool:
    return exercises.REVEAL_TAG in cell.metadata.get("tags", [])
