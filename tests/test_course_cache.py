"""The course cache is safe for two notebooks at once (two kernels, or ``pytest -n 2``)."""

from __future__ import annotations

import subprocess
import sys
import textwrap
import time

import pytest
import torch

from lmnet_lib import course, pix3d_records
from lmnet_lib.synthetic import pix3d as synthetic_pix3d

pytestmark = pytest.mark.skipif(course.fcntl is None, reason="no POSIX file locks on this system")


@pytest.mark.slow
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


@pytest.mark.slow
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


# ------------------------------------------------------------ one run per request (ensure_stage)


@pytest.fixture(scope="module")
def quick_cache(tmp_path_factory):
    """A course cache in quick mode holding the tiny dataset and the default autoencoder (about 30 s, made once)."""
    from conftest import shared_folder

    def make(folder):
        course.ensure_stage("ae", course.course_settings("quick", cache=folder))

    return shared_folder(tmp_path_factory, "quick_course_cache", make)


@pytest.fixture
def trainings(monkeypatch):
    """The stages ``course.ensure_stage`` really trains in this test, in order (the real trainer runs)."""
    calls = []
    real = course.train_stage

    def counted(stage, *args, **kwargs):
        calls.append(stage)
        return real(stage, *args, **kwargs)

    monkeypatch.setattr(course, "train_stage", counted)
    return calls


def recorded_train_config(settings, stage, **changes) -> dict:
    """The TrainConfig the run's best.pt was trained with."""
    from lmnet_lib.train import load_checkpoint

    history = course.ensure_stage(stage, settings, **changes)
    return load_checkpoint(course.stage_dir(stage, settings, **changes) / history["run"] / "best.pt")["train_config"]


@pytest.mark.slow
def test_an_override_and_the_default_make_two_runs_with_their_own_configs(quick_cache, trainings):
    settings = course.course_settings("quick", cache=quick_cache)
    default_lambda = settings.train_config("plm").lambda_div
    assert default_lambda != 1.0
    varied = course.ensure_stage("plm", settings, lambda_div=1.0)
    default = course.ensure_stage("plm", settings)
    assert trainings == ["plm", "plm"], "the default call returned the lambda = 1.0 run instead of training its own"
    assert course.stage_dir("plm", settings, lambda_div=1.0) != course.stage_dir("plm", settings)
    assert recorded_train_config(settings, "plm", lambda_div=1.0)["lambda_div"] == 1.0
    assert recorded_train_config(settings, "plm")["lambda_div"] == default_lambda
    assert varied["train_loss"] != default["train_loss"]
    assert course.load_stage_model("plm", settings).training is False
    assert trainings == ["plm", "plm"], "reading the runs back trained nothing"


@pytest.mark.slow
def test_the_same_request_twice_trains_once(quick_cache, trainings):
    settings = course.course_settings("quick", cache=quick_cache)
    first = course.ensure_stage("plm", settings, epochs=1, seed=5)
    again = course.ensure_stage("plm", settings, epochs=1, seed=5)
    assert trainings == ["plm"]
    assert again == first


@pytest.mark.slow
@pytest.mark.parametrize("change", [{"lr": 1e-4}, {"seed": 7}, {"epochs": 2}, {"eta": 0.5}])
def test_any_other_override_gets_a_run_of_its_own(quick_cache, trainings, change):
    settings = course.course_settings("quick", cache=quick_cache)
    base = {"epochs": 1}
    course.ensure_stage("plm", settings, **base)
    trainings.clear()
    course.ensure_stage("plm", settings, **{**base, **change})
    assert trainings == ["plm"]
    assert course.stage_dir("plm", settings, **base) != course.stage_dir("plm", settings, **{**base, **change})
    recorded = recorded_train_config(settings, "plm", **{**base, **change})
    assert all(recorded[key] == value for key, value in {**base, **change}.items())


@pytest.mark.slow
def test_an_image_stage_is_keyed_by_its_autoencoder_run_and_decodes_through_it(quick_cache):
    from lmnet_lib.train import load_checkpoint

    settings = course.course_settings("quick", cache=quick_cache)
    key = course.run_key("plm", settings, epochs=1)
    assert key["autoencoder"] == course.stage_dir("ae", settings).name
    assert course.run_key("ae", settings).keys() == {"stage", "model", "train"}
    history = course.ensure_stage("plm", settings, epochs=1)
    plm = load_checkpoint(course.stage_dir("plm", settings, epochs=1) / history["run"] / "best.pt")["model"]
    ae = load_checkpoint(course.stage_dir("ae", settings) / "ae" / "best.pt")["model"]
    decoder = [name for name in ae if name.startswith("decoder.")]
    assert decoder and all(torch.equal(plm[name], ae[name]) for name in decoder)


@pytest.mark.slow
def test_a_cached_run_whose_recorded_key_differs_from_the_request_is_refused(quick_cache, trainings):
    import json

    settings = course.course_settings("quick", cache=quick_cache)
    course.ensure_stage("plm", settings, epochs=1, seed=11)
    key_file = course.stage_dir("plm", settings, epochs=1, seed=11) / "key.json"
    key = json.loads(key_file.read_text())
    key["train"]["seed"] = 12
    key_file.write_text(json.dumps(key))
    with pytest.raises(ValueError, match="other settings than requested"):
        course.ensure_stage("plm", settings, epochs=1, seed=11)
    assert trainings == ["plm"], "the run was neither returned nor trained over"


@pytest.mark.slow
def test_a_run_cached_before_runs_were_keyed_is_left_aside(quick_cache, trainings):
    """The old layout, ``<runs_dir>/<run name>/``, is never read: the request gets a run of its own."""
    import json
    import shutil

    settings = course.course_settings("quick", cache=quick_cache)
    made = course.ensure_stage("plm", settings, epochs=1, seed=21)
    old = course.runs_dir(settings) / "plm"
    shutil.copytree(course.stage_dir("plm", settings, epochs=1, seed=21) / "plm", old, dirs_exist_ok=True)
    stale = {**made, "best_val_chamfer": -1.0}
    (old / "history.json").write_text(json.dumps(stale))
    trainings.clear()
    fresh = course.ensure_stage("plm", settings, epochs=1, seed=22)
    assert trainings == ["plm"] and fresh["best_val_chamfer"] != -1.0


def test_the_three_modes_are_what_their_names_promise(tmp_path):
    """quick: the tiny set and short runs; full: the course's 10-minute schedule; converged: the shipped models'.
    Only the name chooses a mode, and each keeps runs of its own."""
    from lmnet_lib.config import STAGES, converged_train_config, course_train_config

    assert course.MODES == ("quick", "full", "converged")
    quick, full, converged = (course.course_settings(mode, cache=tmp_path) for mode in course.MODES)
    assert (quick.preset, full.preset, converged.preset) == ("tiny", "small", "small")
    for stage in STAGES:
        assert full.train_config(stage) == course_train_config(stage)
        assert converged.train_config(stage) == converged_train_config(stage)
    assert converged.train_config("ae").epochs == 400 and full.train_config("ae").epochs == 20
    assert len({course.runs_dir(s) for s in (quick, full, converged)}) == 3
    assert course.describe(converged).startswith("mode=converged, dataset preset=small")
    with pytest.raises(ValueError, match="^mode: expected one of"):
        course.course_settings("gpu", cache=tmp_path)
