"""The package's layout: no import cycles, and who may import what.

Every import of ``lmnet_lib`` inside the package is read from the source
(module level and inside functions alike), so the graph is the real one.
"""

import ast
import json
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PACKAGE = ROOT / "lmnet_lib"
NOTEBOOKS = sorted((ROOT / "notebooks").glob("*.ipynb"))
# What the notebooks may import: the paper's modules at the top, the course
# machinery, the shipped models, and the synthetic data only where a notebook
# shows how it is made (None: the whole subpackage).
SYNTHETIC_ALLOWED = {
    "00_introduction.ipynb": {
        "lmnet_lib.synthetic.shapes.CATEGORIES",
        "lmnet_lib.synthetic.shapes.make_shape",
        "lmnet_lib.synthetic.render.Renderer",
    },  # one generated chair, rendered from four sides
    "01_point_sampling.ipynb": None,  # how the dataset is made
    "02_autoencoder.ipynb": {"lmnet_lib.synthetic.shapes.make_shape"},  # a ground truth's own mesh, resampled
    "03_evaluation_protocol.ipynb": {
        "lmnet_lib.synthetic.shapes.make_shape",  # a ground truth's own mesh, resampled
        "lmnet_lib.synthetic.shapenet.ground_truth_parts",  # the part of each point (part recall)
        "lmnet_lib.synthetic.shapenet.read_attributes",
    },
    "05_diversity_loss.ipynb": None,  # one image, several shapes: two chairs built and rendered
    "06_diverse_reconstructions.ipynb": {  # the hidden attributes, and the hidden part of each alternative
        "lmnet_lib.synthetic.shapenet.alternatives_of",
        "lmnet_lib.synthetic.shapenet.alternative_parts",
        "lmnet_lib.synthetic.shapenet.HIDDEN_PARTS",
    },
    "07_pix3d_evaluation.ipynb": {
        "lmnet_lib.synthetic.pix3d.shape_seed",  # the synthetic Pix3D's model frame
        "lmnet_lib.synthetic.shapes.make_shape",
    },
}


def module_name(path: Path) -> str:
    parts = list(path.relative_to(ROOT).with_suffix("").parts)
    if parts[-1] == "__init__":
        parts = parts[:-1]
    return ".".join(parts)


def imported_modules(tree: ast.AST, known: set) -> set:
    """The lmnet_lib modules a parsed file imports (``from lmnet_lib import x`` counts x when it is a module)."""
    found = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            found |= {alias.name for alias in node.names if alias.name.startswith("lmnet_lib")}
        elif isinstance(node, ast.ImportFrom) and node.module and node.module.startswith("lmnet_lib"):
            if node.level:
                raise AssertionError(f"relative import of {node.module}: use absolute imports")
            found.add(node.module)
            found |= {f"{node.module}.{alias.name}" for alias in node.names if f"{node.module}.{alias.name}" in known}
    return found & known


def import_graph() -> dict:
    files = {module_name(path): path for path in PACKAGE.rglob("*.py") if "__pycache__" not in path.parts}
    known = set(files)
    graph = {}
    for name, path in files.items():
        tree = ast.parse(path.read_text(encoding="utf-8"))
        # A package imports its own submodules only through them, not the other way round.
        graph[name] = {target for target in imported_modules(tree, known) if target != name}
    return graph


def find_cycle(graph: dict) -> list | None:
    state, stack = {}, []

    def visit(node):
        state[node] = "open"
        stack.append(node)
        for target in sorted(graph[node]):
            if state.get(target) == "open":
                return stack[stack.index(target) :] + [target]
            if target not in state:
                cycle = visit(target)
                if cycle:
                    return cycle
        state[node] = "done"
        stack.pop()
        return None

    for node in sorted(graph):
        if node not in state:
            cycle = visit(node)
            if cycle:
                return cycle
    return None


def test_the_import_graph_has_no_cycles():
    graph = import_graph()
    assert {
        "lmnet_lib.train",
        "lmnet_lib.trainer",
        "lmnet_lib.evaluation",
        "lmnet_lib.paper",
        "lmnet_lib.course",
        "lmnet_lib.synthetic.shapes",
        "lmnet_lib.utils.cli",
    } <= set(graph)
    cycle = find_cycle(graph)
    assert cycle is None, "import cycle: " + " -> ".join(cycle)


def test_find_cycle_finds_one():
    assert find_cycle({"a": {"b"}, "b": {"c"}, "c": {"a"}}) == ["a", "b", "c", "a"]
    assert find_cycle({"a": {"b"}, "b": set()}) is None


# The floors of the package, bottom up: a module imports only from the floors
# below its own (or, on its own floor, from its own subpackage). The paper's
# modules make a staircase from the metrics up to the evaluation; the
# synthetic data stands on the files and geometry alone; the machinery that
# trains, reproduces, ships and teaches sits on top.
FLOORS = (
    ("lmnet_lib", "lmnet_lib.paper", "lmnet_lib.utils*"),  # the version, the paper's numbers, utilities
    ("lmnet_lib.config", "lmnet_lib.geometry"),  # settings, sampling and rotations
    ("lmnet_lib.data", "lmnet_lib.pix3d_records"),  # the two datasets' files, Pix3D's camera
    ("lmnet_lib.synthetic*",),  # the offline data, made from the floor below
    ("lmnet_lib.metrics", "lmnet_lib.models"),
    ("lmnet_lib.losses", "lmnet_lib.conventions"),
    ("lmnet_lib.train",),
    ("lmnet_lib.evaluation*",),  # scoring, statistics, findings, experiments: they may import each other
    ("lmnet_lib.pix3d",),  # Table 4 on the photos, with the evaluation's intervals
    ("lmnet_lib.frames",),  # the datasets' frames against their images, checked before a run
    ("lmnet_lib.trainer",),
    ("lmnet_lib.evaluate",),  # the evaluation command for a folder of runs (the reproduction's too)
    ("lmnet_lib.reproduce", "lmnet_lib.pretrained", "lmnet_lib.pretrained.docs", "lmnet_lib.course*"),
    ("lmnet_lib.studies", "lmnet_lib.variant_study"),  # the converged models' studies (commands)
    ("lmnet_lib.pretrained.__main__",),  # the command that trains and ships
)
PAPER_MODULES = (
    "lmnet_lib.config",
    "lmnet_lib.geometry",
    "lmnet_lib.data",
    "lmnet_lib.pix3d_records",
    "lmnet_lib.metrics",
    "lmnet_lib.models",
    "lmnet_lib.losses",
    "lmnet_lib.conventions",
    "lmnet_lib.train",
    "lmnet_lib.evaluation",
    "lmnet_lib.evaluation.scoring",
    "lmnet_lib.evaluation.statistics",
    "lmnet_lib.evaluation.findings",
    "lmnet_lib.evaluation.experiments",
    "lmnet_lib.pix3d",
    "lmnet_lib.paper",
)
PAPER_PACKAGES = ("evaluation",)  # top-level subpackages whose modules are the paper's concepts, one each


def floor_of(module: str) -> int:
    """The floor of a module (the most specific pattern of ``FLOORS`` that names it)."""
    matches = []
    for floor, patterns in enumerate(FLOORS):
        for pattern in patterns:
            if pattern.endswith("*") and (module == pattern[:-1] or module.startswith(pattern[:-1] + ".")):
                matches.append((len(pattern) - 1, floor))
            elif module == pattern:
                matches.append((len(pattern) + 1, floor))  # an exact name beats a prefix
    if not matches:
        raise AssertionError(f"{module} is on no floor: add it to FLOORS")
    return max(matches)[1]


def same_package(a: str, b: str) -> bool:
    """Whether two modules are parts of one subpackage (``course.site`` and ``course.exercises``; the top-level
    modules are not one subpackage)."""
    parent_a, parent_b = a.rsplit(".", 1)[0], b.rsplit(".", 1)[0]
    return (parent_a == parent_b != "lmnet_lib") or a.startswith(b + ".") or b.startswith(a + ".")


def test_every_module_has_a_floor_and_every_import_goes_down():
    graph = import_graph()
    back_arrows = [
        f"{name} (floor {floor_of(name)}) imports {target} (floor {floor_of(target)})"
        for name, targets in sorted(graph.items())
        for target in sorted(targets)
        if floor_of(target) > floor_of(name) or (floor_of(target) == floor_of(name) and not same_package(name, target))
    ]
    assert not back_arrows, "imports that run back up the floors:\n" + "\n".join(back_arrows)


def test_the_floor_rule_catches_a_back_arrow():
    assert floor_of("lmnet_lib.synthetic.pix3d") < floor_of("lmnet_lib.pix3d") < floor_of("lmnet_lib.trainer")
    assert (
        floor_of("lmnet_lib.pretrained.__main__")
        > floor_of("lmnet_lib.pretrained")
        == floor_of("lmnet_lib.course.checks")
    )
    assert not same_package("lmnet_lib.evaluation", "lmnet_lib.pix3d") and same_package(
        "lmnet_lib.course.site", "lmnet_lib.course.exercises"
    )
    assert same_package("lmnet_lib.evaluation.findings", "lmnet_lib.evaluation.scoring")
    assert floor_of("lmnet_lib.train") < floor_of("lmnet_lib.evaluation.scoring") < floor_of("lmnet_lib.pix3d")
    with pytest.raises(AssertionError, match="on no floor"):
        floor_of("lmnet_lib.nowhere")


def test_no_paper_module_imports_the_trainer():
    graph = import_graph()
    for name in PAPER_MODULES:
        assert "lmnet_lib.trainer" not in graph[name], f"{name} imports lmnet_lib.trainer"


def test_the_synthetic_data_imports_nothing_above_geometry_and_the_records():
    allowed = (
        "lmnet_lib",
        "lmnet_lib.paper",
        "lmnet_lib.config",
        "lmnet_lib.geometry",
        "lmnet_lib.data",
        "lmnet_lib.pix3d_records",
    )
    graph = import_graph()
    for name, targets in graph.items():
        if name.startswith("lmnet_lib.synthetic"):
            above = {
                t for t in targets if t not in allowed and not t.startswith(("lmnet_lib.utils", "lmnet_lib.synthetic"))
            }
            assert not above, f"{name} imports {sorted(above)}"


def test_the_paper_modules_do_not_import_the_machinery():
    """geometry, metrics, ... read no course, grading or synthetic-data code."""
    graph = import_graph()
    paper_modules = [
        name
        for name in graph
        if name.count(".") == 1 or name.startswith(tuple(f"lmnet_lib.{package}." for package in PAPER_PACKAGES))
        if name.split(".")[1]
        not in ("course", "synthetic", "utils", "pretrained", "reproduce", "evaluate", "studies", "variant_study")
    ]
    assert "lmnet_lib.evaluation.scoring" in paper_modules and "lmnet_lib.course.site" not in paper_modules
    for name in paper_modules:
        course = {
            target
            for target in graph[name]
            if target.startswith(
                ("lmnet_lib.course", "lmnet_lib.pretrained", "lmnet_lib.reproduce", "lmnet_lib.synthetic")
            )
        }
        assert not course, f"{name} imports {sorted(course)}"


def test_nothing_imports_reproduce_but_its_command_line():
    """reproduce is a command, not a library; only another command (``python -m lmnet_lib.pretrained train``, which
    runs the converged reproduction and then builds the shipped models from it) may call it."""
    graph = import_graph()
    importers = sorted(name for name, targets in graph.items() if "lmnet_lib.reproduce" in targets)
    assert importers in ([], ["lmnet_lib.pretrained.__main__"]), importers


def notebook_imports(path: Path) -> set:
    notebook = json.loads(path.read_text(encoding="utf-8"))
    modules = set()
    for cell in notebook["cells"]:
        if cell["cell_type"] != "code":
            continue
        source = "".join(cell["source"])
        lines = [line for line in source.splitlines() if not line.lstrip().startswith(("%", "!"))]
        try:
            tree = ast.parse("\n".join(lines))
        except SyntaxError:  # an exercise's placeholder; its imports are checked where it parses
            continue
        for node in ast.walk(tree):
            if isinstance(node, ast.ImportFrom) and node.module and node.module.startswith("lmnet_lib"):
                modules.add(node.module)
                modules |= {f"{node.module}.{alias.name}" for alias in node.names}
            elif isinstance(node, ast.Import):
                modules |= {alias.name for alias in node.names if alias.name.startswith("lmnet_lib")}
    return modules


@pytest.mark.parametrize("path", NOTEBOOKS, ids=[path.name for path in NOTEBOOKS])
def test_a_notebook_imports_the_paper_modules_and_the_course(path):
    modules = notebook_imports(path)
    assert modules, f"{path.name} imports nothing of lmnet_lib"
    assert not any(name.startswith("lmnet_lib.reproduce") for name in modules), f"{path.name} imports reproduce"
    allowed = SYNTHETIC_ALLOWED.get(path.name, set())
    if allowed is not None:
        modules_of = {name.rsplit(".", 1)[0] for name in allowed}
        synthetic = sorted(
            name
            for name in modules
            if name.startswith("lmnet_lib.synthetic") and name not in allowed and name not in modules_of
        )
        assert not synthetic, f"{path.name} imports {synthetic}, which it does not use to show how the data is made"
    utils = sorted(name for name in modules if name.startswith("lmnet_lib.utils"))
    assert not utils, f"{path.name} imports {utils}"


def test_every_command_in_the_readme_and_the_docs_exists():
    """The commands of the README and the docs pages name modules and scripts of this layout (each with a ``main``)."""
    import importlib
    import re

    pages = [ROOT / "README.md", *sorted((ROOT / "docs").glob("*.md"))]
    readme = "\n".join(page.read_text(encoding="utf-8") for page in pages)
    modules = set(re.findall(r"-m (lmnet_lib[\w.]*)", readme))
    scripts = set(re.findall(r"python (data_scripts/\w+\.py)", readme))
    assert {"lmnet_lib.trainer", "lmnet_lib.reproduce", "lmnet_lib.course.exercises"} <= modules
    for name in sorted(modules):
        module = importlib.import_module(name)
        if (ROOT / name.replace(".", "/") / "__main__.py").is_file():
            module = importlib.import_module(name + ".__main__")
        assert callable(getattr(module, "main", None)), f"README.md or docs/: python -m {name} has no main()"
    for script in sorted(scripts):
        assert (ROOT / script).is_file(), f"README.md or docs/: {script} does not exist"
    for path in re.findall(r"`(lmnet_lib/[\w/]+\.py)`", readme):
        assert (ROOT / path).is_file(), f"README.md or docs/: {path} does not exist"


def test_the_package_docstring_maps_every_notebook_and_paper_module():
    import lmnet_lib

    doc = lmnet_lib.__doc__
    for path in NOTEBOOKS[1:]:
        assert path.stem in doc, f"lmnet_lib's docstring has no row for {path.stem}"
    top = sorted(path.stem for path in PACKAGE.glob("*.py") if path.stem not in ("__init__",))
    for name in top:
        assert f"``{name}``" in doc, f"lmnet_lib's docstring does not mention {name}"
    for sub in ("synthetic", "course", "utils", "pretrained"):
        assert f"``{sub}``" in doc
    for package in PAPER_PACKAGES:
        for path in sorted((PACKAGE / package).glob("*.py")):
            if path.stem != "__init__":
                name = f"{package}.{path.stem}"
                assert f"``{name}``" in doc, f"lmnet_lib's docstring does not mention {name}"


def test_the_suites_slowest_first_list_names_existing_files():
    # conftest.py schedules these first on the pytest-xdist workers; a renamed file would silently drop out.
    import importlib.util

    root = Path(__file__).resolve().parents[1]
    spec = importlib.util.spec_from_file_location("suite_conftest", root / "conftest.py")
    conftest = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(conftest)
    missing = [path for path in conftest.SLOWEST_FIRST if not (root / path).is_file()]
    assert not missing, f"conftest.SLOWEST_FIRST names files that do not exist: {missing}"
