"""What nbval compares must not depend on the machine (CPU kind, BLAS path, bfloat16 support).

- quick mode (what students and CI run) trains in float32 on every CPU;
- ``lmnet_lib.course.stored_outputs`` compares two copies of a notebook by
  nbval's rules (the same cells, fields and sanitizers);
- the stored notebooks mark the cells that print trained numbers, and show
  the shipped models' numbers from the manifest (``pretrained.published``).

The full check runs the notebooks under another arithmetic path: ``.ci/run``
does it after the README's test command (see the README, "Any machine").
"""

import json
from pathlib import Path

import nbformat
import pytest
import torch

from lmnet_lib.config import STAGES
from lmnet_lib.course import course_settings
from lmnet_lib.course.stored_outputs import compare, main
from lmnet_lib.train import training_dtype

ROOT = Path(__file__).resolve().parents[1]


@pytest.mark.parametrize("stage", STAGES)
def test_quick_mode_trains_in_float32_on_every_cpu(stage, tmp_path):
    config = course_settings("quick", cache=tmp_path).train_config(stage)
    assert config.precision == "float32"
    assert training_dtype(config, torch.device("cpu")) is None  # whatever this CPU supports


def _notebook(path, outputs):
    """A notebook of three code cells: compared text, an NBVAL_IGNORE_OUTPUT cell, a figure with its text."""
    nb = nbformat.v4.new_notebook()
    sources = ["print(x)", "# NBVAL_IGNORE_OUTPUT\nprint(trained)", "plt.show()"]
    for count, (source, output) in enumerate(zip(sources, outputs), start=1):
        cell = nbformat.v4.new_code_cell(source, execution_count=count)
        cell.outputs = [nbformat.from_dict(output)]
        nb.cells.append(cell)
    nbformat.write(nb, str(path))


def _stream(text):
    return {"output_type": "stream", "name": "stdout", "text": text}


def _figure(png, size="640x480"):
    return {
        "output_type": "display_data",
        "metadata": {},
        "data": {"image/png": png, "text/plain": f"<Figure size {size} with 1 Axes>"},
    }


def test_compare_finds_what_nbval_compares_and_nothing_else(tmp_path):
    (tmp_path / "a").mkdir()
    (tmp_path / "b").mkdir()
    _notebook(tmp_path / "a" / "01_x.ipynb", [_stream("9.21 at 0x7f00aa11\n"), _stream("10.11\n"), _figure("AAAA")])
    # another CPU: the trained number (ignored cell), the image bytes and a memory address differ
    _notebook(tmp_path / "b" / "01_x.ipynb", [_stream("9.21 at 0x7f00bb22\n"), _stream("9.94\n"), _figure("BBBB")])
    sanitize = tmp_path / "sanitize.cfg"
    sanitize.write_text("[addresses]\nregex: 0x[0-9a-f]{6,16}\nreplace: 0xADDRESS\n")
    assert compare(tmp_path / "a", tmp_path / "b", sanitize) == {"01_x.ipynb": []}
    # a compared number that moved, and a figure with another number of axes, are both found
    _notebook(
        tmp_path / "b" / "01_x.ipynb",
        [_stream("9.20 at 0x7f00bb22\n"), _stream("9.94\n"), _figure("BBBB", size="640x400")],
    )
    found = compare(tmp_path / "a", tmp_path / "b", sanitize)["01_x.ipynb"]
    assert len(found) == 2
    assert found[0].startswith("cell 0 (stream stdout): '9.21 at 0xADDRESS' vs '9.20 at 0xADDRESS'")
    assert found[1].startswith("cell 2 (text/plain)")


def test_compare_command_exit_status_and_messages(tmp_path, capsys):
    (tmp_path / "a").mkdir()
    (tmp_path / "b").mkdir()
    _notebook(tmp_path / "a" / "01_x.ipynb", [_stream("1\n"), _stream("2\n"), _figure("A")])
    _notebook(tmp_path / "b" / "01_x.ipynb", [_stream("1\n"), _stream("3\n"), _figure("B")])
    assert main(["compare", str(tmp_path / "a"), str(tmp_path / "b")]) == 0
    assert "0 compared output(s) differ in 1 notebook(s)" in capsys.readouterr().out
    _notebook(tmp_path / "b" / "01_x.ipynb", [_stream("7\n"), _stream("3\n"), _figure("B")])
    assert main(["compare", str(tmp_path / "a"), str(tmp_path / "b")]) == 1
    assert "01_x.ipynb cell 0 (stream stdout): '1' vs '7'" in capsys.readouterr().out
    assert main(["compare", str(tmp_path / "missing"), str(tmp_path / "b")]) == 2
    assert "no such notebook or folder" in capsys.readouterr().err
    (tmp_path / "b" / "01_x.ipynb").write_text("{not json")
    assert main(["compare", str(tmp_path / "a"), str(tmp_path / "b")]) == 2
    assert "cannot read the notebook" in capsys.readouterr().err


def test_stored_notebooks_equal_themselves_by_nbval_rules():
    result = compare(ROOT / "notebooks", ROOT / "notebooks", ROOT / "notebooks" / "nbval_sanitize.cfg")
    assert len(result) >= 6 and all(problems == [] for problems in result.values())


def test_cells_with_trained_numbers_are_marked_and_assert_instead():
    """Every cell that prints a number of a model trained in this run is left out of nbval's comparison, and checks
    what it shows with an assert (the text's claim, with a margin)."""
    for path in sorted((ROOT / "notebooks").glob("0*.ipynb")):
        for index, cell in enumerate(json.loads(path.read_text())["cells"]):
            source = "".join(cell["source"])
            if cell["cell_type"] != "code" or "NBVAL_IGNORE_OUTPUT" not in source:
                continue
            prints = "print(" in source or "display(" in source
            checks = "assert" in source
            timing = "_seconds" in source or "perf_counter" in source  # a timing: nothing to assert but finishing
            assert checks or timing or not prints, f"{path.name} cell {index}: ignored output without an assert"
