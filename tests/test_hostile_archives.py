"""Hostile archives and downloads (issue 14): nothing escapes the target, nothing is silent.

Each test builds its small archive by hand (some patched byte by byte) and
checks the one-line error and the exit status of the preparation scripts:
1 for a layout problem, 2 for a source that cannot be used.
"""

from __future__ import annotations

import hashlib
import http.server
import importlib.util
import io
import json
import os
import tarfile
import threading
import zipfile
from pathlib import Path

import pytest
from test_download import tar_extraction  # noqa: F401 (a fixture: each tar test with and without the data filter)

from lmnet_lib.utils import download
from lmnet_lib.utils.download import IncompleteDownload, extract_once, fetch, safe_extract

REPO = Path(__file__).resolve().parents[1]


def load_script(name: str):
    spec = importlib.util.spec_from_file_location(name, REPO / "data_scripts" / f"{name}.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def run_script(name: str, argv: list, capsys) -> tuple:
    """(exit status, stdout, stderr) of data_scripts/<name>.py main(argv)."""
    try:
        code = load_script(name).main(argv)
    except SystemExit as exit_:  # argparse
        code = exit_.code
    captured = capsys.readouterr()
    return code, captured.out, captured.err


def one_error_line(err: str) -> str:
    lines = [line for line in err.splitlines() if line.strip()]
    assert len(lines) == 1, err
    assert lines[0].startswith("error: "), err
    assert "Traceback" not in err
    return lines[0]


def zip_with(path: Path, members: dict, symlinks: dict = (), compression=zipfile.ZIP_STORED) -> Path:
    """members: {name: bytes or None (a folder)}; symlinks: {name: link target}."""
    with zipfile.ZipFile(path, "w", compression) as zf:
        for name, data in members.items():
            if data is None:
                zf.writestr(zipfile.ZipInfo(name.rstrip("/") + "/"), b"")
            else:
                zf.writestr(name, data)
        for name, link in dict(symlinks).items():
            info = zipfile.ZipInfo(name)
            info.external_attr = 0o120777 << 16
            zf.writestr(info, link)
    return path


def tar_with(path: Path, members: dict, symlinks: dict = ()) -> Path:
    """zip_with for a tar: members {name: bytes or None (a folder)}; symlinks {name: link target}."""
    with tarfile.open(path, "w") as tf:
        for name, data in members.items():
            info = tarfile.TarInfo(name.rstrip("/"))
            if data is None:
                info.type = tarfile.DIRTYPE
            else:
                info.size = len(data)
            tf.addfile(info, None if data is None else io.BytesIO(data))
        for name, link in dict(symlinks).items():
            info = tarfile.TarInfo(name)
            info.type, info.linkname = tarfile.SYMTYPE, link
            tf.addfile(info)
    return path


# writer, suffix, tar_extraction (indirect): a test on a zip and on both ways to unpack a tar.
WITH_FORMATS = pytest.mark.parametrize(
    "writer,suffix,tar_extraction",
    [
        pytest.param(zip_with, "zip", None, id="zip"),
        pytest.param(tar_with, "tar", "data_filter", id="tar"),
        pytest.param(tar_with, "tar", "fallback", id="tar-fallback"),
    ],
    indirect=["tar_extraction"],
)


def patch(path: Path, old: bytes, new: bytes, count: int) -> None:
    """Replace ``old`` by ``new`` (same length) exactly ``count`` times in the file."""
    data = path.read_bytes()
    assert data.count(old) == count and len(old) == len(new)
    path.write_bytes(data.replace(old, new))


def files_under(folder: Path) -> list:
    return sorted(p.relative_to(folder).as_posix() for p in folder.rglob("*") if not p.is_dir())


# --------------------------------------------------------------------------- #
# Item 1: links chained over several archives
# --------------------------------------------------------------------------- #


@WITH_FORMATS
@pytest.mark.usefixtures("tar_extraction")
def test_links_chained_over_three_archives_do_not_escape(tmp_path, capsys, writer, suffix):
    out = tmp_path / "box" / "out"
    out.parent.mkdir()
    first = writer(tmp_path / f"renderings.{suffix}", {"deep/": None}, symlinks={"deep/s": ".."})
    second = writer(tmp_path / f"pointclouds.{suffix}", {}, symlinks={"t": "deep/s/.."})
    third = writer(tmp_path / f"splits.{suffix}", {"t/": None, "t/evil/": None, "t/evil/x.txt": b"x"})
    code, _, err = run_script(
        "prepare_shapenet",
        [
            "--out",
            str(out),
            "--renderings",
            str(first),
            "--pointclouds",
            str(second),
            "--splits",
            str(third),
            "--no-progress",
        ],
        capsys,
    )
    assert code == 2
    line = one_error_line(err)
    assert f"pointclouds: {second}" in line and "member 't'" in line and "outside" in line
    assert sorted(p.name for p in out.parent.iterdir()) == ["out"]  # nothing beside the target
    assert not (out / "t").exists() and not (out / "t").is_symlink()


@WITH_FORMATS
@pytest.mark.usefixtures("tar_extraction")
def test_a_link_already_on_disk_is_never_followed_out(tmp_path, writer, suffix):
    outside = tmp_path / "outside"
    outside.mkdir()
    out = tmp_path / "out"
    out.mkdir()
    (out / "t").symlink_to(outside)  # left behind by some earlier tool
    # Folder entries, files and links under t/ are all refused, before anything is written.
    for members, links, expected in (
        ({"t/evil/": None}, {}, "'t/evil' would be written outside"),
        ({"t/x.txt": b"x"}, {}, "'t/x.txt' would be written outside"),
        ({}, {"t/l": "."}, "'t/l' would be written outside"),
        ({"ok.txt": b"fine"}, {"u": "t/.."}, "'u' links to 't/..'.* outside"),
    ):
        archive = writer(tmp_path / f"a.{suffix}", {"first.txt": b"1", **members}, symlinks=links)
        with pytest.raises(ValueError, match=expected) as error:
            safe_extract(archive, out)
        assert f"a.{suffix}" in str(error.value)
        assert list(outside.iterdir()) == [] and not (out / "first.txt").exists()


@pytest.mark.skipif(not hasattr(tarfile, "data_filter"), reason="tarfile without the data filter")
def test_the_data_filter_checks_each_member_again_as_it_writes(tmp_path, monkeypatch):
    out = tmp_path / "out"
    out.mkdir()
    check_size = download._check_size

    def plant_a_link(*args):  # after the members were checked, before they are written
        (out / "t").symlink_to(tmp_path)
        check_size(*args)

    monkeypatch.setattr(download, "_check_size", plant_a_link)
    archive = tar_with(tmp_path / "a.tar", {"t/evil/": None})
    with pytest.raises(ValueError, match=r"a\.tar: member 't/evil' would be written outside the target"):
        safe_extract(archive, out)
    assert not (tmp_path / "evil").exists()


def test_links_inside_the_target_still_work_across_archives(tmp_path):
    out = tmp_path / "out"
    safe_extract(zip_with(tmp_path / "a.zip", {"real/": None}, symlinks={"alias": "real"}), out)
    safe_extract(zip_with(tmp_path / "b.zip", {"alias/x.txt": b"x"}), out)  # through an inside link: fine
    assert (out / "real" / "x.txt").read_bytes() == b"x"


# --------------------------------------------------------------------------- #
# Item 2: a download the server cuts short
# --------------------------------------------------------------------------- #


def serve(data: bytes, cut_at: list):
    """An http server for /file.bin honouring Range; it sends only up to cut_at[0] bytes, then closes."""
    requests = []

    class Handler(http.server.BaseHTTPRequestHandler):
        def do_GET(self):
            header = self.headers.get("Range")
            requests.append(header)
            start = int(header.removeprefix("bytes=").split("-")[0]) if header else 0
            self.send_response(206 if header else 200)
            if header:
                self.send_header("Content-Range", f"bytes {start}-{len(data) - 1}/{len(data)}")
            self.send_header("Content-Length", str(len(data) - start))
            self.end_headers()
            stop = cut_at[0] if cut_at[0] is not None else len(data)
            self.wfile.write(data[start:stop])  # then the connection closes cleanly (HTTP/1.0)

        def log_message(self, *args):
            pass

    server = http.server.ThreadingHTTPServer(("127.0.0.1", 0), Handler)
    threading.Thread(target=server.serve_forever, kwargs={"poll_interval": 0.05}, daemon=True).start()
    return server, f"http://127.0.0.1:{server.server_address[1]}/file.bin", requests


def test_a_download_cut_short_is_kept_as_part_and_resumed(tmp_path):
    data = os.urandom(300_000)
    cut = [100_000]
    server, url, requests = serve(data, cut)
    try:
        dest = tmp_path / "file.bin"
        with pytest.raises(IncompleteDownload, match="sent 100000 of 300000 bytes") as error:
            fetch(url, dest, progress=False)
        assert str(dest) + ".part" in str(error.value)
        assert not dest.exists() and dest.with_name("file.bin.part").stat().st_size == 100_000
        cut[0] = None  # the server is fine again: the next call continues the .part
        fetch(url, dest, sha256=hashlib.sha256(data).hexdigest(), progress=False)
        assert dest.read_bytes() == data and requests[-1] == "bytes=100000-"
    finally:
        server.shutdown()
        server.server_close()


def test_a_download_with_the_wrong_checksum_is_moved_aside(tmp_path):
    data = os.urandom(5000)
    server, url, _ = serve(data, [None])
    try:
        dest = tmp_path / "file.bin"
        with pytest.raises(ValueError, match="SHA-256 mismatch.*moved aside to .*file.bin.sha256-mismatch"):
            fetch(url, dest, sha256="0" * 64, progress=False)
        assert not dest.exists() and not dest.with_name("file.bin.part").exists()
        assert dest.with_name("file.bin.sha256-mismatch").read_bytes() == data
    finally:
        server.shutdown()
        server.server_close()


def test_prepare_reports_a_short_download_in_one_line(tmp_path, capsys):
    data = os.urandom(50_000)
    server, url, _ = serve(data, [20_000])
    try:
        code, _, err = run_script(
            "prepare_pix3d", ["--source", url, "--out", str(tmp_path / "p"), "--no-progress"], capsys
        )
        assert code == 2 and "sent 20000 of 50000 bytes" in one_error_line(err)
    finally:
        server.shutdown()
        server.server_close()


# --------------------------------------------------------------------------- #
# Item 5: archive size
# --------------------------------------------------------------------------- #


def test_a_zip_bomb_is_refused_before_writing(tmp_path, capsys):
    bomb = tmp_path / "bomb.zip"
    with zipfile.ZipFile(bomb, "w", zipfile.ZIP_DEFLATED) as zf, zf.open("zeros.bin", "w") as handle:
        chunk = bytes(1 << 20)
        for _ in range(32):
            handle.write(chunk)
    assert bomb.stat().st_size < 100_000
    out = tmp_path / "out"
    with pytest.raises(ValueError, match=r"would expand to 32.0 MiB \(\d+x\), more than 200x its size"):
        safe_extract(bomb, out)
    assert not out.exists()
    code, _, err = run_script("prepare_pix3d", ["--source", str(bomb), "--out", str(out)], capsys)
    assert code == 2 and "bomb.zip" in one_error_line(err) and "200x" in err
    assert files_under(out) == []
    # Both limits are configurable.
    assert len(safe_extract(bomb, out, max_ratio=None)) == 1
    small = zip_with(tmp_path / "small.zip", {"a.bin": bytes(5000)})
    with pytest.raises(ValueError, match="expand to 4.9 KiB, more than the limit of 1000 bytes"):
        safe_extract(small, tmp_path / "o2", max_bytes=1000)
    code, _, err = run_script(
        "prepare_pix3d",
        ["--source", str(small), "--out", str(tmp_path / "o3"), "--max-extract-gib", "0.000001"],
        capsys,
    )
    assert code == 2 and "more than the limit" in one_error_line(err)


# --------------------------------------------------------------------------- #
# Damaged, encrypted and odd archives: one line, exit 2, nothing under final names
# --------------------------------------------------------------------------- #


def good_tgz(path: Path) -> Path:
    with tarfile.open(path, "w:gz") as tf:
        for i in range(3):
            data = os.urandom(40_000)  # incompressible: the cut falls inside the members
            info = tarfile.TarInfo(f"ShapeNetRendering/m{i}.bin")
            info.size = len(data)
            tf.addfile(info, io.BytesIO(data))
    return path


@pytest.mark.parametrize("suffix", ["tgz", "tar"])
@pytest.mark.usefixtures("tar_extraction")
def test_a_truncated_tar_is_reported(tmp_path, capsys, suffix):
    archive = good_tgz(tmp_path / "full.tgz")
    if suffix == "tar":
        import gzip

        archive = tmp_path / "full.tar"
        archive.write_bytes(gzip.decompress((tmp_path / "full.tgz").read_bytes()))
    cut = tmp_path / f"cut.{suffix}"
    cut.write_bytes(archive.read_bytes()[:70_000])
    out = tmp_path / "out"
    code, _, err = run_script(
        "prepare_shapenet", ["--out", str(out), "--renderings", str(cut), "--no-progress"], capsys
    )
    line = one_error_line(err)
    assert code == 2 and f"cut.{suffix}" in line and ("truncated" in line or "damaged" in line)
    assert files_under(out) == []


def test_a_zip_with_a_bad_crc_leaves_nothing_under_final_names(tmp_path, capsys):
    archive = zip_with(tmp_path / "crc.zip", {"data/a.txt": b"good file", "data/b.txt": b"HELLO WORLD"})
    patch(archive, b"HELLO WORLD", b"HELLO_WORLD", 1)  # stored data changed, CRC left as it was
    out = tmp_path / "out"
    code, _, err = run_script("prepare_pix3d", ["--source", str(archive), "--out", str(out)], capsys)
    line = one_error_line(err)
    assert code == 2 and "crc.zip: member 'data/b.txt' is damaged" in line and "CRC" in line
    assert files_under(out) == []  # not even the good a.txt, nor a temporary file


def test_an_encrypted_zip_is_refused(tmp_path, capsys):
    archive = zip_with(tmp_path / "secret.zip", {"a.txt": b"x"})
    # Set the "encrypted" flag bit in the local header and in the central directory.
    patch(archive, b"PK\x03\x04\x14\x00\x00\x00", b"PK\x03\x04\x14\x00\x01\x00", 1)
    patch(archive, b"PK\x01\x02\x14\x03\x14\x00\x00\x00", b"PK\x01\x02\x14\x03\x14\x00\x01\x00", 1)
    code, _, err = run_script("prepare_pix3d", ["--source", str(archive), "--out", str(tmp_path / "out")], capsys)
    assert code == 2 and "secret.zip: member 'a.txt' is encrypted" in one_error_line(err)
    assert files_under(tmp_path / "out") == []


def test_an_unsupported_compression_method_is_refused(tmp_path, capsys):
    archive = zip_with(tmp_path / "d64.zip", {"a.txt": b"x"}, compression=zipfile.ZIP_DEFLATED)
    patch(archive, b"PK\x03\x04\x14\x00\x00\x00\x08\x00", b"PK\x03\x04\x14\x00\x00\x00\x09\x00", 1)
    patch(archive, b"PK\x01\x02\x14\x03\x14\x00\x00\x00\x08\x00", b"PK\x01\x02\x14\x03\x14\x00\x00\x00\x09\x00", 1)
    code, _, err = run_script("prepare_pix3d", ["--source", str(archive), "--out", str(tmp_path / "out")], capsys)
    line = one_error_line(err)
    assert code == 2 and "d64.zip: member 'a.txt' uses the compression method 9 (deflate64)" in line
    assert "expected one of store, deflate, bzip2, lzma" in line


def test_member_names_that_are_not_utf8_are_refused(tmp_path, capsys):
    archive = zip_with(tmp_path / "names.zip", {"data/caf\u00e9.txt": b"x"})
    patch(archive, "caf\u00e9".encode(), b"caf\xff\xfe", 2)  # the UTF-8 flag stays set
    code, _, err = run_script("prepare_pix3d", ["--source", str(archive), "--out", str(tmp_path / "out")], capsys)
    assert code == 2 and "names.zip: a member name (b'data/caf\\xff\\xfe.txt') is not valid UTF-8" in one_error_line(
        err
    )


@pytest.mark.usefixtures("tar_extraction")
def test_tar_member_names_that_are_not_utf8_are_refused(tmp_path, capsys):
    tar = tmp_path / "names.tar"
    with tarfile.open(tar, "w", format=tarfile.GNU_FORMAT, encoding="latin-1") as tf:
        info = tarfile.TarInfo("data/caf\u00e9.txt")  # written as latin-1: not UTF-8
        tf.addfile(info, io.BytesIO(b""))
    code, _, err = run_script(
        "prepare_shapenet", ["--out", str(tmp_path / "o2"), "--renderings", str(tar), "--no-progress"], capsys
    )
    assert code == 2 and "names.tar: member 'data/caf\\udce9.txt' has a name that is not valid UTF-8" in one_error_line(
        err
    )


def test_a_damaged_zip_is_called_a_damaged_zip(tmp_path, capsys):
    archive = zip_with(tmp_path / "pix3d.zip", {"a.txt": b"x" * 1000})
    archive.write_bytes(archive.read_bytes()[:600])  # cut before the central directory
    code, _, err = run_script("prepare_pix3d", ["--source", str(archive), "--out", str(tmp_path / "out")], capsys)
    line = one_error_line(err)
    assert code == 2 and "pix3d.zip: looks like a zip archive, but a damaged one" in line
    assert "neither" not in line


def test_an_interrupted_extraction_leaves_no_temporary_files(tmp_path):
    archive = zip_with(tmp_path / "a.zip", {"x/1.txt": b"one", "x/2.txt": b"TWO!"})
    patch(archive, b"TWO!", b"TWO?", 1)
    with pytest.raises(ValueError, match="damaged"):
        extract_once(archive, tmp_path / "out")
    assert files_under(tmp_path / "out") == []  # no marker either: the next run extracts again


# --------------------------------------------------------------------------- #
# The target folder and the options of the scripts
# --------------------------------------------------------------------------- #


def refuses_writes(folder: Path) -> bool:
    try:
        (folder / ".lmnet-probe").write_text("")
    except OSError:
        return True
    (folder / ".lmnet-probe").unlink()
    return False


def unwritable_folder(tmp_path: Path) -> Path:
    """A folder this process cannot write in (root ignores permission bits: /sys refuses it too)."""
    folder = tmp_path / "read-only"
    folder.mkdir()
    folder.chmod(0o500)
    for candidate in (folder, Path("/sys")):
        if candidate.is_dir() and refuses_writes(candidate):
            return candidate
    pytest.skip("no folder that refuses writes to this user")


@pytest.mark.parametrize(
    "script", ["prepare_shapenet", "prepare_pix3d", "make_synthetic_shapenet", "make_synthetic_pix3d"]
)
def test_scripts_refuse_an_out_that_is_a_file_or_not_writable(tmp_path, capsys, script):
    a_file = tmp_path / "file.txt"
    a_file.write_text("x")
    code, _, err = run_script(script, ["--out", str(a_file)], capsys)
    assert code == 2 and f"--out: {a_file} is a file, expected a folder" in one_error_line(err)
    folder = unwritable_folder(tmp_path)
    code, _, err = run_script(script, ["--out", str(folder / "sub")], capsys)
    line = one_error_line(err)
    assert code == 2 and "--out: cannot write in" in line and "expected a writable folder" in line


@pytest.mark.parametrize(
    "script,argv,expected",
    [
        (
            "make_synthetic_shapenet",
            ["--models-per-category", "0"],
            "--models-per-category: expected an integer >= 1, got 0",
        ),
        ("make_synthetic_shapenet", ["--views", "x"], "--views: expected an integer >= 1, got 'x'"),
        ("make_synthetic_pix3d", ["--per-category", "-3"], "--per-category: expected an integer >= 1, got -3"),
        ("prepare_shapenet", ["--n-views", "0"], "--n-views: expected an integer >= 1, got 0"),
        ("prepare_pix3d", ["--sha256", "xyz", "--source", "a.zip"], "sha256: expected 64 hex digits, got 'xyz'"),
    ],
)
def test_script_options_are_checked_in_one_line(tmp_path, capsys, script, argv, expected):
    code, _, err = run_script(script, ["--out", str(tmp_path / "o"), *argv], capsys)
    assert code == 2 and expected in one_error_line(err)


# --------------------------------------------------------------------------- #
# Item 3, prepare side: an empty validation split is not "layout OK"
# --------------------------------------------------------------------------- #


def test_prepare_shapenet_refuses_an_empty_val_split(tmp_path, capsys):
    out = tmp_path / "data"
    (out / "splits").mkdir(parents=True)
    (out / "ShapeNetRendering").mkdir()
    (out / "splits" / "train_models.json").write_text(json.dumps({}))
    (out / "splits" / "val_models.json").write_text(json.dumps({}))
    code, printed, _ = run_script("prepare_shapenet", ["--out", str(out), "--no-progress"], capsys)
    assert code == 1 and "layout OK" not in printed
    assert f"{out / 'splits' / 'val_models.json'}: holds no models" in printed
