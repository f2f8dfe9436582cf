"""Tests of lmnet_lib.utils.download: fetch (resume, checksums, http) and safe_extract."""

from __future__ import annotations

import hashlib
import http.server
import io
import tarfile
import threading
import zipfile
from pathlib import Path

import pytest

from lmnet_lib.utils.download import fetch, safe_extract


def sha(data: bytes) -> str:
    return hashlib.sha256(data).hexdigest()


@pytest.fixture
def payload(tmp_path) -> tuple:
    data = bytes(range(256)) * 4000 + b"tail"  # ~1 MB, several read chunks
    source = tmp_path / "src" / "archive.bin"
    source.parent.mkdir()
    source.write_bytes(data)
    return source, data


# --------------------------------------------------------------------------- #
# fetch from a local path
# --------------------------------------------------------------------------- #


def test_fetch_local_copies_and_verifies(payload, tmp_path):
    source, data = payload
    dest = fetch(source, tmp_path / "out" / "a.bin", sha256=sha(data), progress=False)
    assert dest == tmp_path / "out" / "a.bin"
    assert dest.read_bytes() == data
    assert not (tmp_path / "out" / "a.bin.part").exists()


def test_fetch_into_a_folder_uses_the_source_name(payload, tmp_path):
    source, data = payload
    (tmp_path / "out").mkdir()
    dest = fetch(str(source), tmp_path / "out", progress=False)
    assert dest.name == "archive.bin" and dest.read_bytes() == data


def test_fetch_resumes_from_a_part_file(payload, tmp_path):
    source, data = payload
    dest = tmp_path / "a.bin"
    # A .part that differs from the source in its first bytes: if fetch resumes
    # (appends the rest) rather than copying again, those bytes survive.
    prefix = b"X" * 1000
    dest.with_name("a.bin.part").write_bytes(prefix)
    fetch(source, dest, progress=False)
    assert dest.read_bytes() == prefix + data[1000:]


def test_fetch_resume_with_checksum_gives_the_right_file(payload, tmp_path):
    source, data = payload
    dest = tmp_path / "a.bin"
    dest.with_name("a.bin.part").write_bytes(data[:123457])  # an honest interrupted copy
    fetch(source, dest, sha256=sha(data), progress=False)
    assert dest.read_bytes() == data


def test_fetch_checksum_mismatch_names_file_and_digests(payload, tmp_path):
    source, data = payload
    dest = tmp_path / "a.bin"
    dest.with_name("a.bin.part").write_bytes(b"garbage")  # a corrupt partial download
    wrong = sha(b"something else")
    with pytest.raises(ValueError) as error:
        fetch(source, dest, sha256=wrong, progress=False)
    message = str(error.value)
    assert str(dest) in message and wrong in message
    assert sha(b"garbage" + data[7:]) in message  # the actual digest
    assert not dest.exists() and not dest.with_name("a.bin.part").exists()
    # the next call starts afresh and succeeds
    assert fetch(source, dest, sha256=sha(data), progress=False).read_bytes() == data


def test_fetch_existing_file_is_kept_and_verified(payload, tmp_path):
    source, data = payload
    dest = tmp_path / "a.bin"
    dest.write_bytes(b"already here")
    assert fetch(source, dest, progress=False).read_bytes() == b"already here"
    with pytest.raises(ValueError, match="SHA-256 mismatch"):
        fetch(source, dest, sha256=sha(data), progress=False)
    assert dest.read_bytes() == b"already here"  # never overwritten silently


def test_fetch_rejects_bad_arguments(payload, tmp_path):
    source, _ = payload
    with pytest.raises(ValueError, match="sha256: expected 64 hex digits"):
        fetch(source, tmp_path / "a.bin", sha256="abc", progress=False)
    with pytest.raises(FileNotFoundError, match="missing.bin"):
        fetch(tmp_path / "missing.bin", tmp_path / "a.bin", progress=False)


def test_fetch_progress_false_prints_nothing(payload, tmp_path, capfd):
    source, _ = payload
    fetch(source, tmp_path / "a.bin", progress=False)
    captured = capfd.readouterr()
    assert captured.out == "" and captured.err == ""


# --------------------------------------------------------------------------- #
# fetch over http (a server on 127.0.0.1 in a thread)
# --------------------------------------------------------------------------- #


def serve(data: bytes, ranges: bool):
    """Start an http server for /file.bin; ranges: honour Range headers (206)."""
    requests = []

    class Handler(http.server.BaseHTTPRequestHandler):
        def do_GET(self):
            requests.append(self.headers.get("Range"))
            if self.path != "/file.bin":
                self.send_error(404)
                return
            start = 0
            header = self.headers.get("Range")
            if ranges and header:
                start = int(header.removeprefix("bytes=").split("-")[0])
                if start >= len(data):
                    self.send_error(416)
                    return
                self.send_response(206)
                self.send_header("Content-Range", f"bytes {start}-{len(data) - 1}/{len(data)}")
            else:
                self.send_response(200)
            self.send_header("Content-Length", str(len(data) - start))
            self.end_headers()
            self.wfile.write(data[start:])

        def log_message(self, *args):  # keep stderr clean
            pass

    server = http.server.ThreadingHTTPServer(("127.0.0.1", 0), Handler)
    thread = threading.Thread(target=server.serve_forever, kwargs={"poll_interval": 0.05}, daemon=True)
    thread.start()
    return server, f"http://127.0.0.1:{server.server_address[1]}/file.bin", requests


@pytest.mark.parametrize("ranges", [True, False])
def test_fetch_http_resumes_or_restarts(payload, tmp_path, ranges):
    _, data = payload
    server, url, requests = serve(data, ranges)
    try:
        dest = tmp_path / "file.bin"
        dest.with_name("file.bin.part").write_bytes(data[:5000])
        fetch(url, dest, sha256=sha(data), progress=False)
        assert dest.read_bytes() == data
        assert requests == ["bytes=5000-"]  # it asked to continue
    finally:
        server.shutdown()
        server.server_close()


def test_fetch_http_error_is_raised(payload, tmp_path):
    _, data = payload
    server, url, _ = serve(data, True)
    try:
        with pytest.raises(OSError, match="404"):
            fetch(url.replace("file.bin", "nothing.bin"), tmp_path / "x.bin", progress=False)
        assert not (tmp_path / "x.bin").exists()
    finally:
        server.shutdown()
        server.server_close()


# --------------------------------------------------------------------------- #
# safe_extract
# --------------------------------------------------------------------------- #


def make_tar(path: Path, members: list) -> Path:
    """members: (name, kind, content or link target); kind file/dir/symlink/hardlink."""
    with tarfile.open(path, "w:gz") as tf:
        for name, kind, value in members:
            info = tarfile.TarInfo(name)
            if kind == "file":
                info.size = len(value)
                tf.addfile(info, io.BytesIO(value))
                continue
            info.type = {"dir": tarfile.DIRTYPE, "symlink": tarfile.SYMTYPE, "hardlink": tarfile.LNKTYPE}[kind]
            info.linkname = value or ""
            tf.addfile(info)
    return path


def make_zip(path: Path, members: list) -> Path:
    with zipfile.ZipFile(path, "w") as zf:
        for name, kind, value in members:
            if kind == "symlink":
                info = zipfile.ZipInfo(name)
                info.external_attr = 0o120777 << 16
                zf.writestr(info, value)
            else:
                zf.writestr(name, value or b"")
    return path


@pytest.fixture(params=["data_filter", "fallback"])
def tar_extraction(request, monkeypatch):
    """Each tar test twice: with tarfile's data filter, and as on a Python without it (before 3.10.12 / 3.11.4).

    Where a test is parametrized on it (indirect), None means a zip: nothing to change.
    """
    if request.param == "fallback":
        monkeypatch.delattr(tarfile, "data_filter")  # safe_extract looks for it on every call
    return request.param


# maker, suffix, tar_extraction (indirect): every archive test on a zip and on both ways to unpack a tar.
FORMATS = [
    pytest.param(make_tar, "tar.gz", "data_filter", id="tar"),
    pytest.param(make_tar, "tar.gz", "fallback", id="tar-fallback"),
    pytest.param(make_zip, "zip", None, id="zip"),
]
WITH_FORMATS = pytest.mark.parametrize("maker,suffix,tar_extraction", FORMATS, indirect=["tar_extraction"])

GOOD = [("data/", "dir", None), ("data/a.txt", "file", b"hello"), ("data/sub/b.txt", "file", b"world")]


@WITH_FORMATS
def test_safe_extract_good_archive(tmp_path, maker, suffix, tar_extraction):
    archive = maker(tmp_path / f"good.{suffix}", GOOD + [("data/link", "symlink", "a.txt")])
    target = tmp_path / "target"
    paths = safe_extract(archive, target)
    assert paths == [target / "data", target / "data/a.txt", target / "data/sub/b.txt", target / "data/link"]
    assert (target / "data/sub/b.txt").read_bytes() == b"world"
    assert (target / "data/link").is_symlink() and (target / "data/link").read_bytes() == b"hello"


def test_safe_extract_tar_hardlink_inside(tmp_path, tar_extraction):
    archive = make_tar(tmp_path / "h.tar.gz", GOOD + [("data/copy.txt", "hardlink", "data/a.txt")])
    safe_extract(archive, tmp_path / "t")
    assert (tmp_path / "t/data/copy.txt").read_bytes() == b"hello"


BAD = {
    "absolute path": ([("/etc/evil.txt", "file", b"x")], "absolute path"),
    # tarfile's data filter names where the member would land, the module's own check the '..'
    "dotdot": ([("data/../../evil.txt", "file", b"x")], "'..' component|would be written outside the target"),
    "symlink out": ([("data/link", "symlink", "../../outside")], "outside the target"),
    "symlink absolute": ([("data/link", "symlink", "/etc/passwd")], "absolute path"),
    # 'data/s' -> '..' is the target itself; 'data/x' -> 's/../..' looks like the
    # target when read as text, but through the link it is the target's parent
    "symlink chain": ([("data/s", "symlink", ".."), ("data/x", "symlink", "s/../..")], "through the symlink"),
    "through a symlink": ([("data/s", "symlink", "sub"), ("data/s/evil.txt", "file", b"x")], "through the symlink"),
}


@pytest.mark.parametrize("case", sorted(BAD))
@WITH_FORMATS
def test_safe_extract_refuses_before_writing(tmp_path, case, maker, suffix, tar_extraction):
    bad_members, expected = BAD[case]
    archive = maker(tmp_path / f"bad.{suffix}", GOOD + bad_members)  # good members first
    target = tmp_path / "target"
    with pytest.raises(ValueError, match=expected) as error:
        safe_extract(archive, target)
    assert repr(bad_members[-1][0]) in str(error.value) or repr(bad_members[0][0]) in str(error.value)
    assert not target.exists()  # nothing at all was written
    assert not (tmp_path / "evil.txt").exists()


def test_safe_extract_refuses_tar_hardlink_outside_and_devices(tmp_path, tar_extraction):
    archive = make_tar(tmp_path / "h.tar.gz", GOOD + [("data/h", "hardlink", "../../etc/passwd")])
    with pytest.raises(ValueError, match="'data/h'"):
        safe_extract(archive, tmp_path / "t")
    # A hard link to a symlink member is that symlink in another folder: '../x' from data/sub is
    # data/x, from the top it is beside the target. tarfile's data filter lets it through.
    links = [("data/sub/", "dir", None), ("data/sub/s", "symlink", "../x"), ("h", "hardlink", "data/sub/s")]
    with pytest.raises(ValueError, match="'h' is a hard link to the symlink member 'data/sub/s'"):
        safe_extract(make_tar(tmp_path / "s.tar.gz", GOOD + links), tmp_path / "t")
    device = tmp_path / "dev.tar"
    with tarfile.open(device, "w") as tf:
        info = tarfile.TarInfo("data/null")
        info.type = tarfile.CHRTYPE
        tf.addfile(info)
    with pytest.raises(ValueError, match="device or fifo"):
        safe_extract(device, tmp_path / "t")
    assert not (tmp_path / "t").exists()


def test_safe_extract_rejects_other_files(tmp_path):
    other = tmp_path / "notes.txt"
    other.write_text("not an archive")
    with pytest.raises(ValueError, match="neither a zip nor a tar"):
        safe_extract(other, tmp_path / "t")
    with pytest.raises(FileNotFoundError):
        safe_extract(tmp_path / "missing.zip", tmp_path / "t")


# --------------------------------------------------------------------------- #
# data_scripts/prepare_shapenet.py on small archives in the real layout
# --------------------------------------------------------------------------- #

REPO = Path(__file__).resolve().parents[1]


def load_prepare():
    import importlib.util

    spec = importlib.util.spec_from_file_location("prepare_shapenet", REPO / "data_scripts" / "prepare_shapenet.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


@pytest.fixture
def real_archives(tiny_dataset, tmp_path):
    """ShapeNetRendering.tgz, a point cloud zip and the two split files, made from the tiny dataset."""
    archives = tmp_path / "archives"
    archives.mkdir()
    with tarfile.open(archives / "ShapeNetRendering.tgz", "w:gz") as tf:
        tf.add(tiny_dataset / "ShapeNetRendering", arcname="ShapeNetRendering")
    with zipfile.ZipFile(archives / "ShapeNet_pointclouds.zip", "w") as zf:
        for path in sorted((tiny_dataset / "ShapeNet_pointclouds").rglob("*.npy")):
            zf.write(path, path.relative_to(tiny_dataset).as_posix())
    for split in ("train", "val"):
        (archives / f"{split}_models.json").write_bytes((tiny_dataset / "splits" / f"{split}_models.json").read_bytes())
    return archives


def prepare_argv(archives: Path, out: Path, *extra) -> list:
    return [
        "--out",
        str(out),
        "--renderings",
        str(archives / "ShapeNetRendering.tgz"),
        "--pointclouds",
        str(archives / "ShapeNet_pointclouds.zip"),
        "--splits",
        str(archives / "train_models.json"),
        "--splits",
        str(archives / "val_models.json"),
        "--no-progress",
        *extra,
    ]


def test_prepare_extracts_checks_and_is_idempotent(real_archives, tmp_path, capsys, tar_extraction):
    prepare = load_prepare()
    out = tmp_path / "data"
    digest = sha((real_archives / "ShapeNetRendering.tgz").read_bytes())
    assert prepare.main(prepare_argv(real_archives, out, "--sha256-renderings", digest)) == 0
    printed = capsys.readouterr().out
    assert "rendered_models: 6" in printed and "train_models: 3" in printed and "layout OK" in printed
    from lmnet_lib.data import ShapeNetDataset

    assert len(ShapeNetDataset(out, "val", views=[0])) == 3
    image = next((out / "ShapeNetRendering").rglob("00.png"))
    mtime = image.stat().st_mtime_ns
    assert prepare.main(prepare_argv(real_archives, out)) == 0  # second run: nothing extracted again
    assert image.stat().st_mtime_ns == mtime
    assert prepare.main(["--out", str(out), "--no-progress"]) == 0  # check only


def test_prepare_reports_layout_problems_with_file_names(real_archives, tmp_path, capsys):
    prepare = load_prepare()
    out = tmp_path / "data"
    assert prepare.main(prepare_argv(real_archives, out)) == 0
    capsys.readouterr()
    image = sorted((out / "ShapeNetRendering").rglob("13.png"))[0]
    image.unlink()
    cloud = sorted((out / "ShapeNet_pointclouds").rglob("pointcloud_2048.npy"))[0]
    np_save_wrong_shape(cloud)
    assert prepare.main(["--out", str(out), "--no-progress"]) == 1
    printed = capsys.readouterr().out
    assert "2 problem(s)" in printed and str(image) in printed and f"{cloud}: expected shape (2048, 3)" in printed


def np_save_wrong_shape(path: Path) -> None:
    import numpy as np

    np.save(path, np.zeros((5, 3), np.float32))


def test_prepare_refuses_bad_checksums_and_malicious_archives(real_archives, tmp_path, capsys, tar_extraction):
    prepare = load_prepare()
    out = tmp_path / "data"
    assert prepare.main(prepare_argv(real_archives, out, "--sha256-pointclouds", "0" * 64)) == 2
    err = capsys.readouterr().err
    assert "ShapeNet_pointclouds.zip: SHA-256 mismatch" in err and "0" * 64 in err
    evil = make_tar(
        tmp_path / "evil.tgz", [("ShapeNetRendering/a.txt", "file", b"x"), ("../escaped.txt", "file", b"x")]
    )
    assert prepare.main(["--out", str(out), "--renderings", str(evil), "--no-progress"]) == 2
    assert "'../escaped.txt'" in capsys.readouterr().err
    assert not (tmp_path / "escaped.txt").exists() and not (out / "ShapeNetRendering" / "a.txt").exists()


def test_prepare_downloads_over_http(real_archives, tmp_path, capsys):
    prepare = load_prepare()
    data = (real_archives / "ShapeNetRendering.tgz").read_bytes()
    server, url, _ = serve(data, ranges=True)
    try:
        out = tmp_path / "data"
        argv = prepare_argv(real_archives, out)
        argv[argv.index("--renderings") + 1] = url
        assert prepare.main(argv + ["--sha256-renderings", sha(data)]) == 0
        assert (out / "downloads" / "file.bin").read_bytes() == data
        assert "layout OK" in capsys.readouterr().out
    finally:
        server.shutdown()
        server.server_close()


def test_safe_extract_twice_replaces_links_and_files(tmp_path):
    archive = make_zip(tmp_path / "good.zip", GOOD + [("data/link", "symlink", "a.txt")])
    safe_extract(archive, tmp_path / "t")
    safe_extract(archive, tmp_path / "t")  # an existing link is replaced, not followed
    assert (tmp_path / "t/data/link").is_symlink() and (tmp_path / "t/data/a.txt").read_bytes() == b"hello"


def test_obtain_uses_a_local_file_in_place_and_names_a_missing_one(tmp_path):
    from lmnet_lib.utils.download import obtain

    archive = tmp_path / "data.zip"
    archive.write_bytes(b"not really a zip")
    digest = hashlib.sha256(b"not really a zip").hexdigest()
    assert obtain(str(archive), tmp_path / "out", sha256=digest) == archive
    assert not (tmp_path / "out").exists()  # nothing copied
    with pytest.raises(FileNotFoundError, match="missing.zip: file not found"):
        obtain(str(tmp_path / "missing.zip"), tmp_path / "out")
    with pytest.raises(ValueError):
        obtain(str(archive), tmp_path / "out", sha256="0" * 64)


def test_print_problems_shows_the_first_ones_and_counts_the_rest(capsys):
    from lmnet_lib.utils.cli import print_problems

    print_problems([f"problem {i}" for i in range(5)], limit=3)
    assert capsys.readouterr().out.splitlines() == [
        "5 problem(s):",
        "  problem 0",
        "  problem 1",
        "  problem 2",
        "  ... and 2 more",
    ]
