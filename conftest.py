"""What the whole suite (tests/ and the notebooks) needs from pytest, beside pyproject.toml's options.

``pytest --nbval`` runs on two workers (pytest-xdist, ``-n 2 --dist loadfile``
in pyproject.toml): each test file, and each notebook with all its cells in
order, runs on one worker. Two things make that faster rather than slower:

- Each worker, and every notebook kernel it starts, uses its share of the
  cores: two workers of two torch threads each on 2 cores run a training
  several times slower than one thread each.
- The longest files start first, so that the workers finish together instead
  of one waiting for the other's last notebook; and the two first files do
  not both wait for the course's dataset and autoencoder.
"""

from __future__ import annotations

import os

# The slowest files of the suite, slowest first (measured on 2 cores); the rest follow in their usual order.
SLOWEST_FIRST = (
    # Each worker starts with two files. The first makes the course's dataset and autoencoder (under a lock);
    # the second worker starts with files that need neither, so it never waits for them.
    "notebooks/04_latent_matching.ipynb",
    "tests/test_pretrained.py",
    "notebooks/02_autoencoder.ipynb",
    "notebooks/05_diversity_loss.ipynb",
    "notebooks/06_diverse_reconstructions.ipynb",
    "notebooks/03_evaluation_protocol.ipynb",
    "notebooks/07_pix3d_evaluation.ipynb",
    "tests/test_exercises.py",
    "tests/test_browser_3d.py",
    "tests/test_reproduce.py",
    "tests/test_synthetic.py",
    "tests/test_train.py",
    "tests/test_grader.py",
    "tests/test_evaluation.py",
    "notebooks/01_point_sampling.ipynb",
)


def _cores() -> int:
    return len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else (os.cpu_count() or 1)


def pytest_configure(config):
    workers = os.environ.get("PYTEST_XDIST_WORKER_COUNT")
    if workers is None:  # not a worker of pytest -n: torch keeps its default threads
        return
    threads = str(max(1, _cores() // int(workers)))
    for name in ("OMP_NUM_THREADS", "MKL_NUM_THREADS"):
        os.environ.setdefault(name, threads)  # read by the kernels this worker starts; a value set by hand wins
    import torch

    torch.set_num_threads(int(os.environ["OMP_NUM_THREADS"]))


def pytest_collection_modifyitems(session, config, items):
    if os.environ.get("PYTEST_XDIST_WORKER") is None:
        return
    root = config.rootpath

    def rank(item):
        path = item.path.relative_to(root).as_posix() if item.path.is_relative_to(root) else str(item.path)
        return SLOWEST_FIRST.index(path) if path in SLOWEST_FIRST else len(SLOWEST_FIRST)

    items.sort(key=rank)  # stable: a notebook's cells, and each file's tests, keep their order
