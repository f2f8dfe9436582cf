"""Shared pytest fixtures.

``tiny_dataset``: a very small synthetic ShapeNet folder (chair, sofa, table;
2 models each, 24 views; one train and one val model per category), generated
once per test session by ``lmnet_lib.synthetic.make_dataset`` in one process.
Treat it as read-only: a test that changes files makes its own dataset.
"""

from __future__ import annotations

import pytest

TINY_CATEGORIES = ("chair", "sofa", "table")
TINY_MODELS_PER_CATEGORY = 2
TINY_VIEWS = 24


@pytest.fixture(scope="session")
def tiny_dataset(tmp_path_factory):
    """Path of the session's tiny synthetic dataset (ShapeNetRendering/, ShapeNet_pointclouds/, splits/, ...)."""
    from lmnet_lib.synthetic.shapenet import make_dataset

    out = tmp_path_factory.mktemp("tiny_dataset")
    return make_dataset(
        out,
        categories=list(TINY_CATEGORIES),
        models_per_category=TINY_MODELS_PER_CATEGORY,
        views=TINY_VIEWS,
        seed=0,
        workers=1,
        progress=False,
    )


@pytest.fixture(scope="session")
def quick_reproduction(tiny_dataset, tmp_path_factory):
    """A finished ``python -m lmnet_lib.reproduce --quick`` on the tiny dataset: its --out folder."""
    from lmnet_lib.reproduce import main

    out = tmp_path_factory.mktemp("quick_reproduction")
    assert (
        main(
            [
                "--data",
                str(tiny_dataset),
                "--out",
                str(out),
                "--quick",
                "--device",
                "cpu",
                "--no-progress",
                "--workers",
                "1",
            ]
        )
        == 0
    )
    return out


@pytest.fixture(scope="session")
def synthetic_pix3d(tmp_path_factory):
    """A synthetic Pix3D folder: 4 records per category of chair, sofa, table (one usable each, the others
    truncated or occluded), made once per test session. Read-only."""
    from lmnet_lib.synthetic.pix3d import make_synthetic_pix3d

    return make_synthetic_pix3d(tmp_path_factory.mktemp("synthetic_pix3d"), per_category=4, seed=0)
