"""The course cache is safe for two notebooks at once (two kernels, or ``pytest -n 2``)."""

from __future__ import annotations

import subprocess
import sys
import textwrap
import time

import pytest

from lmnet_lib import course, pix3d_records
from lmnet_lib.synthetic import pix3d as synthetic_pix3d

pytestmark = pytest.mark.skipif(course.fcntl is None, reason="no POSIX file locks on this system")


def test_a_second_process_waits_until_the_first_has_made_the_cache_entry(tmp_path):
    entry = tmp_path / "runs" / "ae"
    child = subprocess.Popen(
        [
            sys.executable,
            "-c",
            textwrap.dedent(f"""
        import time
        from pathlib import Path
        from lmnet_lib.course import cache_lock
        entry = Path({str(entry)!r})
        with cache_lock(entry):
            (entry.parent / "started").write_text("")
            time.sleep(1.0)
            (entry.parent / "done").write_text("")
    """),
        ]
    )
    try:
        deadline = time.monotonic() + 60
        while not (entry.parent / "started").exists():
            assert child.poll() is None, "the child process ended before it took the lock"
            assert time.monotonic() < deadline, "the child process never took the lock"
            time.sleep(0.02)
        with course.cache_lock(entry):
            assert (entry.parent / "done").exists(), "the lock was granted while the other process still held it"
    finally:
        assert child.wait(timeout=60) == 0
    assert (tmp_path / "runs" / "ae.lock").is_file()
    assert not entry.exists(), "the lock is a file beside the entry, not the entry itself"


def test_the_lock_is_released_when_the_body_raises(tmp_path):
    entry = tmp_path / "data" / "set"
    with pytest.raises(RuntimeError):
        with course.cache_lock(entry):
            raise RuntimeError("generation failed")
    with course.cache_lock(entry):  # would block forever if the first lock were still held
        pass


def test_ensure_pix3d_of_a_given_size_has_a_folder_of_its_own_and_is_reused(tmp_path):
    settings = course.course_settings("quick", cache=tmp_path)
    root = course.ensure_pix3d(settings, per_category=1)
    assert root == tmp_path / "data" / f"pix3d-synthetic-1-v{synthetic_pix3d.VERSION}"  # not the quick mode's folder
    assert len(pix3d_records.load_records(root, drop_flags=())) == 3  # one record of chair, sofa, table
    stamps = {p: p.stat().st_mtime_ns for p in root.rglob("*") if p.is_file()}
    assert course.ensure_pix3d(settings, per_category=1) == root
    assert {p: p.stat().st_mtime_ns for p in root.rglob("*") if p.is_file()} == stamps


def test_the_cache_folders_follow_the_synthetic_data_version(tmp_path, monkeypatch):
    """A cache made by another version of the generator is left aside: its data and runs get other folders."""
    from lmnet_lib.synthetic import shapenet as synthetic_shapenet

    settings = course.course_settings("quick", cache=tmp_path)
    before = (course.dataset_dir(settings), course.heldout_dir(settings), course.runs_dir(settings))
    assert before[0].name.endswith(f"-v{synthetic_shapenet.FORMAT_VERSION}")
    monkeypatch.setattr(synthetic_shapenet, "FORMAT_VERSION", synthetic_shapenet.FORMAT_VERSION + 1)
    after = (course.dataset_dir(settings), course.heldout_dir(settings), course.runs_dir(settings))
    assert all(a != b for a, b in zip(before, after))
    # Settings of the same version give the same folders: the cache is found again.
    assert course.runs_dir(course.course_settings("quick", cache=tmp_path)) == after[2]
