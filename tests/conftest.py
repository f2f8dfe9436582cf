"""Shared pytest fixtures.

``tiny_dataset``: a very small synthetic ShapeNet folder (chair, sofa, table;
2 models each, 24 views; one train and one val model per category), generated
once per test session by ``lmnet_lib.synthetic.make_dataset`` in one process.
Treat it as read-only: a test that changes files makes its own dataset.

The session fixtures that take tens of seconds (the tiny dataset, the quick
reproduction, the synthetic Pix3D folder) are made once per ``pytest`` run and
shared by its xdist workers (``shared_folder``): the first worker to ask makes
them under a lock, the other waits and reads the same files.
"""

from __future__ import annotations

import os
import shutil
from pathlib import Path

import pytest

from lmnet_lib.course import cache_lock


def shared_folder(tmp_path_factory, name: str, make) -> Path:
    """``make(folder)`` once per pytest run, in a folder all its xdist workers share; the folder.

    Each worker has its own base temporary folder under one run folder; the
    first worker makes ``name`` there (under ``cache_lock``), marks it done,
    and every later request, from any worker, returns it as it is.
    """
    base = tmp_path_factory.getbasetemp()
    root = base.parent if os.environ.get("PYTEST_XDIST_WORKER") else base
    folder = root / f"shared-{name}"
    done = root / f"shared-{name}.done"
    with cache_lock(folder):
        if not done.exists():
            shutil.rmtree(folder, ignore_errors=True)  # a half-made folder of an interrupted worker
            folder.mkdir(parents=True)
            make(folder)
            done.touch()
    return folder


TINY_CATEGORIES = ("chair", "sofa", "table")
TINY_MODELS_PER_CATEGORY = 2
TINY_VIEWS = 24


@pytest.fixture(scope="session")
def tiny_dataset(tmp_path_factory):
    """Path of the session's tiny synthetic dataset (ShapeNetRendering/, ShapeNet_pointclouds/, splits/, ...)."""
    from lmnet_lib.synthetic.shapenet import make_dataset

    def make(out):
        make_dataset(
            out,
            categories=list(TINY_CATEGORIES),
            models_per_category=TINY_MODELS_PER_CATEGORY,
            views=TINY_VIEWS,
            seed=0,
            workers=1,
            progress=False,
        )

    return shared_folder(tmp_path_factory, "tiny_dataset", make)


@pytest.fixture(scope="session")
def quick_reproduction(tiny_dataset, tmp_path_factory):
    """A finished ``python -m lmnet_lib.reproduce --quick`` on the tiny dataset: its --out folder. Read-only."""
    from lmnet_lib.reproduce import main

    def make(out):
        argv = ["--data", str(tiny_dataset), "--out", str(out), "--quick", "--device", "cpu", "--no-progress"]
        assert main(argv + ["--workers", "1"]) == 0

    return shared_folder(tmp_path_factory, "quick_reproduction", make)


@pytest.fixture(scope="session")
def synthetic_pix3d(tmp_path_factory):
    """A synthetic Pix3D folder: 4 records per category of chair, sofa, table (one usable each, the others
    truncated or occluded), made once per test session. Read-only."""
    from lmnet_lib.synthetic.pix3d import make_synthetic_pix3d

    return shared_folder(
        tmp_path_factory, "synthetic_pix3d", lambda out: make_synthetic_pix3d(out, per_category=4, seed=0)
    )
