"""Binder's environment (binder/) is the course's (environment.txt): the two cannot drift.

``binder/requirements.txt`` must list exactly the packages environment.txt
pins, with the same extras and version specifiers; the one difference
allowed is torch's CPU-build spelling (``torch==X+cpu`` from PyTorch's CPU
index instead of ``torch==X``). environment.txt's ``-e .`` is Binder's
``postBuild`` (``pip install --no-deps -e .``).
"""

from __future__ import annotations

import os
from pathlib import Path

from packaging.requirements import Requirement
from packaging.utils import canonicalize_name

ROOT = Path(__file__).resolve().parents[1]
CPU_INDEX = "--extra-index-url https://download.pytorch.org/whl/cpu"


def requirement_lines(path: Path) -> list[str]:
    """The requirement and option lines of a requirements file (comments and blank lines dropped)."""
    lines = []
    for line in path.read_text(encoding="utf-8").splitlines():
        line = line.split(" #", 1)[0].strip()
        if line and not line.startswith("#"):
            lines.append(line)
    return lines


def pins(lines: list[str], path: Path) -> dict[str, Requirement]:
    """{canonical name: requirement} of the package lines; a package named twice is an error."""
    found = {}
    for line in lines:
        if line.startswith("-"):
            continue
        requirement = Requirement(line)
        name = canonicalize_name(requirement.name)
        assert name not in found, f"{path.name}: {requirement.name} is listed twice"
        found[name] = requirement
    return found


def cpu_spelling(requirement: Requirement) -> Requirement:
    """torch's CPU-build pin ``torch==X+cpu`` as environment.txt spells it, ``torch==X``."""
    (spec,) = requirement.specifier
    assert spec.operator == "==" and spec.version.endswith("+cpu"), (
        f"binder/requirements.txt: expected torch==VERSION+cpu, got {requirement}"
    )
    return Requirement(f"{requirement.name}=={spec.version[: -len('+cpu')]}")


def test_binder_lists_what_environment_txt_pins():
    env_path, binder_path = ROOT / "environment.txt", ROOT / "binder" / "requirements.txt"
    env_lines, binder_lines = requirement_lines(env_path), requirement_lines(binder_path)
    assert "-e ." in env_lines
    assert [line for line in binder_lines if line.startswith("-")] == [CPU_INDEX], (
        "binder/requirements.txt: its only option must be PyTorch's CPU index (the package comes from postBuild)"
    )
    assert [line for line in env_lines if line.startswith("-")] == ["-e ."]
    env, binder = pins(env_lines, env_path), pins(binder_lines, binder_path)
    binder["torch"] = cpu_spelling(binder["torch"])
    assert sorted(binder) == sorted(env), (
        f"only in environment.txt: {sorted(set(env) - set(binder))}; "
        f"only in binder/requirements.txt: {sorted(set(binder) - set(env))}"
    )
    for name, requirement in env.items():
        other = binder[name]
        assert (other.extras, other.specifier, other.marker) == (
            requirement.extras,
            requirement.specifier,
            requirement.marker,
        ), f"{name}: environment.txt has {requirement}, binder/requirements.txt {other}"


def test_post_build_installs_the_course_package():
    post_build = ROOT / "binder" / "postBuild"
    text = post_build.read_text(encoding="utf-8")
    assert text.startswith("#!/usr/bin/env bash\n")
    commands = [line.strip() for line in text.splitlines() if line.strip() and not line.lstrip().startswith("#")]
    assert "pip install --no-deps -e ." in commands
    assert os.access(post_build, os.X_OK), "binder/postBuild must be executable (chmod +x; git keeps the mode)"


def test_binder_python_is_the_course_python():
    assert requirement_lines(ROOT / "binder" / "runtime.txt") == ["python-3.11"]


def test_cpu_spelling():
    assert str(cpu_spelling(Requirement("torch==2.13.0+cpu"))) == "torch==2.13.0"
