"""Downloading and unpacking the datasets safely.

What both data preparation scripts use: ``obtain`` (a source as a local
file), ``add_archive_options`` (their shared command-line options) and:

- ``fetch(source, dest, sha256=None)`` gets one file from a URL (http/https)
  or a local path. It writes to ``dest + ".part"`` first and continues that
  partial file on the next call (an HTTP ``Range`` request, or a seek in the
  local file), so a 12 GB download that broke at 90% does not start again.
  A download shorter than the server announced (Content-Length /
  Content-Range) stays a ``.part`` and raises ``IncompleteDownload``. When a
  SHA-256 digest is given the file is checked before it gets its final name:
  a corrupt download never passes as good; it is moved aside to
  ``dest + ".sha256-mismatch"`` and the message says so.
- ``safe_extract(archive, target)`` unpacks a .zip or .tar(.gz) archive, but
  first checks every member: an absolute path, a ``..`` component, a link that
  points outside ``target`` (a "path traversal" or "zip slip" attack), a
  member that would land outside ``target`` through a link already on disk
  (e.g. one left by an earlier archive), a device file, an encrypted member,
  an unreadable compression method, a name that is not UTF-8, or more bytes
  than ``max_bytes`` / ``max_ratio`` allow is refused before anything is
  written. A tar is checked and written by ``tarfile``'s own ``data`` filter
  (Python 3.10.12+ / 3.11.4+; without it, by the checks a zip gets), which
  also drops ownership and unsafe modes; this module adds what the filter does
  not do. Zip members are written under temporary names and renamed only when
  the whole archive has been read, so a damaged archive (bad CRC, truncated
  stream) leaves nothing under the final names; a tar is read through (all its
  headers, so all of a compressed stream) before anything is written.
"""

from __future__ import annotations

import hashlib
import http.client
import json
import lzma
import os
import posixpath
import re
import stat
import tarfile
import urllib.error
import urllib.parse
import urllib.request
import zipfile
import zlib
from pathlib import Path

from tqdm.auto import tqdm

from lmnet_lib.utils.cli import gibibytes, positive_float
from lmnet_lib.utils.fileio import write_text_atomic

CHUNK_SIZE = 1 << 20  # 1 MiB per read/write

# Limits on what an archive may expand to. The real archives are far below:
# ShapeNetRendering.tgz about 12 GB of PNGs (ratio about 1), the point clouds
# a few GB of float32 (about 1.1), pix3d.zip 3.6 GB (about 1.5).
DEFAULT_MAX_BYTES = 100 * 2**30  # 100 GiB in all
DEFAULT_MAX_RATIO = 200.0  # expanded size / archive size
RATIO_FLOOR = 16 * 2**20  # archives expanding to less than 16 MiB are never refused for their ratio

# What reading a damaged archive raises, besides the archive modules' own errors.
READ_ERRORS = (zipfile.BadZipFile, tarfile.TarError, EOFError, zlib.error, lzma.LZMAError, OSError)
ZIP_METHODS = {
    zipfile.ZIP_STORED: "store",
    zipfile.ZIP_DEFLATED: "deflate",
    zipfile.ZIP_BZIP2: "bzip2",
    zipfile.ZIP_LZMA: "lzma",
}


class IncompleteDownload(ConnectionError):
    """The server sent fewer bytes than it announced; the ``.part`` file is kept for a resume."""


# --------------------------------------------------------------------------- #
# fetch
# --------------------------------------------------------------------------- #


def is_url(source) -> bool:
    """True for an http(s):// or file:// URL, False for a local path."""
    return isinstance(source, str) and urllib.parse.urlsplit(source).scheme in ("http", "https", "file")


def source_name(source) -> str:
    """The file name a source would be saved under (last path component)."""
    if is_url(source):
        name = posixpath.basename(urllib.parse.unquote(urllib.parse.urlsplit(source).path))
    else:
        name = Path(source).name
    if not name:
        raise ValueError(f"source: cannot take a file name from {source!r}; pass dest as a file path")
    return name


def fetch(source, dest, sha256: str | None = None, progress: bool = True) -> Path:
    """Get ``source`` (URL or local path) into the file ``dest``; return its path.

    source: ``http://``, ``https://`` or ``file://`` URL, or a local path.
    dest: the final file path; an existing folder means ``dest/<source name>``.
    sha256: expected hex digest; when given the file is verified and a mismatch
        raises ValueError (naming the file, the expected and the actual digest);
        the bad bytes are moved aside to ``dest.sha256-mismatch``, never left
        under the final name.
    progress: show a tqdm bar on stderr.

    An existing ``dest`` is kept (and verified when ``sha256`` is given), so
    calling fetch twice downloads once. A ``dest.part`` file left by an
    interrupted call is continued, not restarted. A transfer that ends before
    the announced length raises IncompleteDownload and keeps the ``.part``.
    """
    dest = Path(dest)
    if dest.is_dir():
        dest = dest / source_name(source)
    expected = _check_digest_argument(sha256)
    if dest.exists():
        if expected is not None:
            _verify(dest, expected, move_aside=False)
        return dest
    dest.parent.mkdir(parents=True, exist_ok=True)
    part = dest.with_name(dest.name + ".part")
    if is_url(source) and urllib.parse.urlsplit(source).scheme != "file":
        _fetch_http(source, part, progress)
    else:
        path = Path(urllib.request.url2pathname(urllib.parse.urlsplit(source).path)) if is_url(source) else Path(source)
        _fetch_local(path, part, progress)
    if expected is not None:
        _verify(part, expected, move_aside=True, final_name=dest)
    os.replace(part, dest)  # atomic: dest is either absent or complete
    return dest


def check_sha256(path, sha256: str) -> None:
    """Raise ValueError naming ``path``, the expected and the actual digest when they differ."""
    _verify(Path(path), _check_digest_argument(sha256), move_aside=False)


def _check_digest_argument(sha256):
    if sha256 is None:
        return None
    digest = str(sha256).strip().lower()
    if len(digest) != 64 or any(c not in "0123456789abcdef" for c in digest):
        raise ValueError(f"sha256: expected 64 hex digits, got {sha256!r}")
    return digest


def _verify(path: Path, expected: str, move_aside: bool, final_name: Path | None = None) -> None:
    actual = _sha256(path)
    if actual != expected:
        name = final_name or path
        note = ""
        if move_aside:  # keep the bytes for inspection, but never under a name that looks good
            aside = name.with_name(name.name + ".sha256-mismatch")
            os.replace(path, aside)
            note = f"; the download was moved aside to {aside} (run again to fetch it afresh)"
        raise ValueError(f"{name}: SHA-256 mismatch: expected {expected}, got {actual}{note}")


def _sha256(path: Path) -> str:
    digest = hashlib.sha256()
    with open(path, "rb") as handle:
        for chunk in iter(lambda: handle.read(CHUNK_SIZE), b""):
            digest.update(chunk)
    return digest.hexdigest()


def _copy_stream(reader, part: Path, mode: str, done: int, total: int | None, progress: bool, label: str) -> None:
    """Append (mode 'ab') or write (mode 'wb') everything from ``reader`` to ``part``."""
    with (
        open(part, mode) as out,
        tqdm(
            total=total, initial=done, unit="B", unit_scale=True, desc=label, disable=not progress, leave=False
        ) as bar,
    ):
        for chunk in iter(lambda: reader.read(CHUNK_SIZE), b""):
            out.write(chunk)
            bar.update(len(chunk))
        out.flush()
        os.fsync(out.fileno())


def _fetch_local(path: Path, part: Path, progress: bool) -> None:
    if not path.is_file():
        raise FileNotFoundError(f"source: {path} does not exist or is not a file")
    total = path.stat().st_size
    done = part.stat().st_size if part.exists() else 0
    if done > total:  # the partial file cannot belong to this source: start again
        done = 0
    with open(path, "rb") as reader:
        reader.seek(done)
        _copy_stream(reader, part, "ab" if done else "wb", done, total, progress, path.name)


def _content_range(header) -> tuple:
    """(first byte, total size) from a ``Content-Range: bytes A-B/N`` header; None where absent or '*'."""
    match = re.fullmatch(r"\s*bytes\s+(\d+|\*)(?:-\d+)?/(\d+|\*)\s*", header or "")
    if not match:
        return None, None
    first, total = match.groups()
    return (None if first == "*" else int(first)), (None if total == "*" else int(total))


def _fetch_http(url: str, part: Path, progress: bool) -> None:
    done = part.stat().st_size if part.exists() else 0
    request = urllib.request.Request(url, headers={"Range": f"bytes={done}-"} if done else {})
    try:
        response = urllib.request.urlopen(request, timeout=60)
    except urllib.error.HTTPError as error:
        if error.code == 416 and done:  # range past the end
            if _content_range(error.headers.get("Content-Range"))[1] == done:
                return  # the .part is already complete (a run stopped just before renaming it)
            part.unlink()  # the .part is stale: start again
            return _fetch_http(url, part, progress)
        raise
    with response:
        length = response.headers.get("Content-Length")
        length = int(length) if length is not None and length.strip().isdigit() else None
        if done and response.status == 206:
            mode = "ab"  # the server continues where the .part file stops
            first, total = _content_range(response.headers.get("Content-Range"))
            if first is not None and first != done:
                raise IncompleteDownload(
                    f"{url}: asked for the bytes from {done} on, the server sent them from "
                    f"{first}; the partial download {part} is kept"
                )
        else:
            mode, done, total = "wb", 0, None  # no range support: the whole file comes again
        expected = total if total is not None else (done + length if length is not None else None)
        try:
            _copy_stream(response, part, mode, done, expected, progress, source_name(url))
        except http.client.HTTPException as error:  # e.g. IncompleteRead of a chunked transfer
            raise IncompleteDownload(
                f"{url}: the transfer broke off ({type(error).__name__}); the partial "
                f"download is kept as {part}; run again to continue it"
            ) from None
    received = part.stat().st_size
    if expected is not None and received != expected:
        # A clean close mid-transfer reads as a normal end of file: only the length tells.
        raise IncompleteDownload(
            f"{url}: the server sent {received} of {expected} bytes and closed the "
            f"connection; the partial download is kept as {part}; run again to continue it"
        )


# --------------------------------------------------------------------------- #
# safe_extract
# --------------------------------------------------------------------------- #


def _member_path(name: str, archive: Path) -> str:
    """The member's normalised relative POSIX path; ValueError if it is unsafe."""
    try:
        name.encode("utf-8")
    except UnicodeEncodeError:  # tarfile keeps undecodable bytes as surrogates
        raise ValueError(
            f"{archive}: member {name!r} has a name that is not valid UTF-8; refusing to extract"
        ) from None
    if name.startswith(("/", "\\")) or (len(name) > 1 and name[1] == ":" and name[0].isalpha()):
        raise ValueError(f"{archive}: member {name!r} has an absolute path; refusing to extract")
    parts = [p for p in name.replace("\\", "/").split("/") if p not in ("", ".")]
    if ".." in parts:
        raise ValueError(f"{archive}: member {name!r} has a '..' component; refusing to extract")
    if not parts:
        raise ValueError(f"{archive}: member {name!r} has an empty path; refusing to extract")
    return "/".join(parts)


def _link_target(member: str, link: str, symbolic: bool, archive: Path) -> str:
    """The path a link member points to, relative to the target folder, not yet normalised."""
    if not link or link.startswith(("/", "\\")) or (len(link) > 1 and link[1] == ":" and link[0].isalpha()):
        raise ValueError(f"{archive}: member {member!r} links to the absolute path {link!r}; refusing to extract")
    try:
        link.encode("utf-8")
    except UnicodeEncodeError:
        raise ValueError(
            f"{archive}: member {member!r} links to {link!r}, a name that is not valid UTF-8; refusing to extract"
        ) from None
    # A symlink is resolved from the link's own folder, a tar hard link from the archive root.
    return posixpath.join(posixpath.dirname(member), link) if symbolic else link


def _walk(path: str, symlinks: set) -> tuple:
    """Follow ``path`` component by component: (escapes the target?, first symlink member passed through)."""
    current = []
    parts = [p for p in path.split("/") if p not in ("", ".")]
    for i, part in enumerate(parts):
        if part == "..":
            if not current:
                return True, None
            current.pop()
        else:
            current.append(part)
            if i < len(parts) - 1 and "/".join(current) in symlinks:
                return False, "/".join(current)
    return False, None


def _plan(entries, archive: Path) -> list:
    """Check all members first. entries: (name, kind, link) with kind in file/dir/symlink/hardlink."""
    plan = []
    for name, kind, link in entries:
        path = _member_path(name, archive)
        if kind in ("symlink", "hardlink"):
            plan.append((path, kind, link, _link_target(path, link, kind == "symlink", archive)))
        elif kind in ("file", "dir"):
            plan.append((path, kind, None, None))
        else:
            raise ValueError(f"{archive}: member {name!r} is a {kind}; only files, folders and links are extracted")
    # A path that goes through a symlink member could end up anywhere the
    # link chain leads (e.g. 'a' -> '..' then 'b' -> 'a/../..'); refuse it
    # rather than follow links by hand. Then every path resolves lexically.
    symlinks = {path for path, kind, _, _ in plan if kind == "symlink"}
    for path, kind, link, joined in plan:
        for checked in (path, joined) if joined else (path,):
            escapes, through = _walk(checked, symlinks)
            if escapes:
                raise ValueError(
                    f"{archive}: member {path!r} links to {link!r}, outside the target; refusing to extract"
                )
            if through:
                raise ValueError(
                    f"{archive}: member {path!r} goes through the symlink member {through!r}; refusing to extract"
                )
        if kind == "hardlink" and posixpath.normpath(joined) in symlinks:
            # The same link read from another folder: its relative target would point elsewhere.
            raise ValueError(
                f"{archive}: member {path!r} is a hard link to the symlink member {link!r}; refusing to extract"
            )
    return plan


def _inside(path: str, root: str) -> bool:
    return path == root or path.startswith(root.rstrip(os.sep) + os.sep)


def _check_on_disk(plan: list, target: Path, archive: Path) -> None:
    """Every member must also resolve inside ``target`` through what is on disk already.

    Links left by an earlier archive count: 'deep/s' -> '..' is harmless on its
    own, but a later 't' -> 'deep/s/..' would be the target's parent. Each
    member's folder (the member itself for a folder) and each link's
    destination is resolved with the links on disk followed. The members of
    this archive cannot change that: paths through its own links are refused
    by ``_plan``, and its links are created last.
    """
    root = os.path.realpath(target)
    for path, kind, link, joined in plan:
        out = target / path
        folder = os.path.realpath(out if kind == "dir" else out.parent)
        if not _inside(folder, root):
            raise ValueError(
                f"{archive}: member {path!r} would be written outside {target} "
                f"(to {folder}) through a link already on disk; refusing to extract"
            )
        if kind == "symlink":  # resolved from the folder the link will be in
            destination = os.path.realpath(os.path.join(folder, link))
        elif kind == "hardlink":  # the file linked to, from the target (a link there is followed too)
            destination = os.path.realpath(target / joined)
        else:
            continue
        if not _inside(destination, root):
            raise ValueError(
                f"{archive}: member {path!r} links to {link!r}, which resolves to {destination}, "
                f"outside {target}, through a link already on disk; refusing to extract"
            )


def _check_size(total: int, archive: Path, max_bytes: int | None, max_ratio: float | None) -> None:
    """Refuse an archive whose members would expand beyond the limits (a "zip bomb")."""
    size = archive.stat().st_size
    if max_bytes is not None and total > max_bytes:
        raise ValueError(
            f"{archive}: its members would expand to {_human(total)}, more than the limit of "
            f"{_human(max_bytes)}; refusing to extract (raise the limit if this is expected)"
        )
    if max_ratio is not None and total > RATIO_FLOOR and total > max_ratio * max(size, 1):
        raise ValueError(
            f"{archive}: {_human(size)} would expand to {_human(total)} ({total / max(size, 1):.0f}x), "
            f"more than {max_ratio:g}x its size; refusing to extract (raise the limit if this is expected)"
        )


def _human(n: float) -> str:
    for unit in ("bytes", "KiB", "MiB", "GiB"):
        if n < 1024 or unit == "GiB":
            return f"{n:.0f} {unit}" if unit == "bytes" else f"{n:.1f} {unit}"
        n /= 1024


def _tar_kind(info: tarfile.TarInfo) -> str:
    if info.isreg():
        return "file"
    if info.isdir():
        return "dir"
    if info.issym():
        return "symlink"
    if info.islnk():
        return "hardlink"
    return "device or fifo"


def _zip_kind(info: zipfile.ZipInfo) -> str:
    mode = info.external_attr >> 16
    if stat.S_ISLNK(mode):
        return "symlink"
    return "dir" if info.is_dir() else "file"


def _open_zip(archive: Path) -> zipfile.ZipFile:
    try:
        return zipfile.ZipFile(archive)
    except UnicodeDecodeError as error:  # the UTF-8 flag is set but a name is not UTF-8
        raise ValueError(
            f"{archive}: a member name ({error.object!r}) is not valid UTF-8 although the zip "
            f"says it is; refusing to extract"
        ) from None
    except (zipfile.BadZipFile, EOFError, OSError, ValueError) as error:
        raise ValueError(f"{archive}: the zip archive is damaged ({error}); download it again") from None


def _zip_members(zf: zipfile.ZipFile, archive: Path) -> tuple:
    """(entries for _plan, bytes the members expand to); refuses members that cannot be read."""
    entries, total = [], 0
    for info in zf.infolist():
        kind = _zip_kind(info)
        if info.flag_bits & 0x1:
            raise ValueError(
                f"{archive}: member {info.filename!r} is encrypted; extract the archive with its "
                f"password yourself, then run again on the folder"
            )
        if info.compress_type not in ZIP_METHODS:
            method = zipfile.compressor_names.get(info.compress_type, "unknown")
            raise ValueError(
                f"{archive}: member {info.filename!r} uses the compression method "
                f"{info.compress_type} ({method}), which cannot be read here; expected one of "
                f"{', '.join(ZIP_METHODS.values())}"
            )
        link = None
        if kind == "symlink":
            try:
                link = zf.read(info).decode("utf-8")
            except UnicodeDecodeError:
                raise ValueError(
                    f"{archive}: member {info.filename!r} is a link whose target is not UTF-8; refusing to extract"
                ) from None
            except READ_ERRORS as error:
                raise ValueError(f"{archive}: member {info.filename!r} is damaged ({error})") from None
        entries.append((info.filename, kind, link))
        total += info.file_size  # zipfile never reads past it, so the declared size bounds the output
    return entries, total


def _open_tar(archive: Path) -> tuple:
    """(TarFile, its members); a truncated or damaged archive raises ValueError naming it."""
    try:
        tf = tarfile.open(archive)
    except READ_ERRORS as error:
        raise ValueError(f"{archive}: the tar archive is damaged ({error}); download it again") from None
    try:
        return tf, tf.getmembers()
    except READ_ERRORS as error:
        tf.close()
        raise ValueError(
            f"{archive}: the tar archive is truncated or damaged ({type(error).__name__}: {error}); download it again"
        ) from None


def _data_filter(archive: Path):
    """tarfile's data filter for extractall, its refusals (FilterError) a ValueError naming archive and member."""

    def checked(member: tarfile.TarInfo, target) -> tarfile.TarInfo:
        try:
            return tarfile.data_filter(member, target)  # the '/' it strips off a name: _member_path refuses it
        except tarfile.FilterError as error:
            link = member.linkname
            reasons = (
                (tarfile.AbsolutePathError, "has an absolute path"),
                (tarfile.OutsideDestinationError, f"would be written outside the target {target}"),
                (tarfile.SpecialFileError, "is a device or fifo; only files, folders and links are extracted"),
                (tarfile.AbsoluteLinkError, f"links to the absolute path {link!r}"),
                (tarfile.LinkOutsideDestinationError, f"links to {link!r}, outside the target {target}"),
            )
            reason = next((text for kind, text in reasons if isinstance(error, kind)), f"is refused ({error})")
            raise ValueError(f"{archive}: member {member.name!r} {reason}; refusing to extract") from None

    return checked


def _archive_type(archive: Path) -> str:
    """'zip' or 'tar'; ValueError that says what the file looks like otherwise."""
    if zipfile.is_zipfile(archive):
        return "zip"
    with open(archive, "rb") as handle:
        head = handle.read(6)
    if head.startswith(b"PK"):
        raise ValueError(
            f"{archive}: looks like a zip archive, but a damaged one (its central directory is "
            f"missing or corrupt: a truncated download?); download it again"
        )
    if tarfile.is_tarfile(archive):
        return "tar"
    compressed = {b"\x1f\x8b": "gzip", b"BZh": "bzip2", b"\xfd7zXZ": "xz"}
    for magic, name in compressed.items():
        if head.startswith(magic):
            raise ValueError(
                f"{archive}: a {name} file that holds no readable tar archive (truncated or "
                f"damaged?); download it again"
            )
    raise ValueError(f"archive: {archive} is neither a zip nor a tar archive")


def _damaged(archive: Path, name: str, error: Exception) -> ValueError:
    return ValueError(
        f"{archive}: member {name!r} is damaged ({type(error).__name__}: {error}); "
        f"nothing was extracted; download the archive again"
    )


def _temporary(out: Path, index: int) -> Path:
    """Where member ``index`` is written before it gets its final name ``out``."""
    return out.with_name(f".{out.name}.{index}.extracting")


def _write_member(open_member, index: int, out: Path, archive: Path, name: str) -> None:
    """Copy member ``index`` to its temporary file next to ``out``."""
    out.parent.mkdir(parents=True, exist_ok=True)
    temporary = _temporary(out, index)
    # O_NOFOLLOW: never write through a link planted under the temporary name.
    descriptor = os.open(temporary, os.O_WRONLY | os.O_CREAT | os.O_TRUNC | getattr(os, "O_NOFOLLOW", 0), 0o666)
    with os.fdopen(descriptor, "wb") as handle:
        try:
            source = open_member(index)
        except READ_ERRORS as error:  # e.g. a broken local header
            raise _damaged(archive, name, error) from None
        with source:
            while True:
                try:  # only reading is guarded: a full disk is reported as itself
                    chunk = source.read(CHUNK_SIZE)
                except READ_ERRORS as error:  # a bad CRC, a truncated stream
                    raise _damaged(archive, name, error) from None
                if not chunk:
                    break
                handle.write(chunk)


def _extract(plan: list, target: Path, archive: Path, open_member) -> None:
    """Write every file to a temporary name, then rename them all and make the links.

    open_member(index) returns a file object for member ``index`` of the plan.
    """
    temporaries = {}
    try:
        for index, (path, kind, _, _) in enumerate(plan):
            out = target / path
            if kind == "dir":
                out.mkdir(parents=True, exist_ok=True)
            elif kind == "file":
                temporaries[index] = _temporary(out, index)  # removed again if anything fails
                _write_member(open_member, index, out, archive, path)
        for index, (path, kind, link, joined) in enumerate(plan):
            out = target / path
            if kind == "file":
                os.replace(temporaries.pop(index), out)  # replaces an old file or link, never follows it
                continue
            if kind == "dir":
                continue
            out.parent.mkdir(parents=True, exist_ok=True)
            if out.is_symlink() or out.is_file():
                out.unlink()  # an old link is replaced, not followed
            if kind == "symlink":
                os.symlink(link, out)
            else:
                os.link(target / joined, out)  # to the file a link on disk names (checked inside), not to the link
    finally:
        for temporary in temporaries.values():  # what was not renamed: an error happened
            temporary.unlink(missing_ok=True)


def safe_extract(
    archive, target, max_bytes: int | None = DEFAULT_MAX_BYTES, max_ratio: float | None = DEFAULT_MAX_RATIO
) -> list:
    """Extract a .zip or .tar(.gz/.bz2/.xz) ``archive`` into ``target``; return the extracted paths.

    Every member is checked before anything is written. Refused (ValueError
    naming the archive and the member): absolute paths, ``..`` components,
    symlinks or hard links pointing outside ``target``, paths through a
    symlink member, hard links to a symlink member, members that resolve
    outside ``target`` through links already on disk, device files or fifos,
    encrypted zip members, zip compression methods other than
    store/deflate/bzip2/lzma, names that are not UTF-8, and archives whose
    members add up to more than ``max_bytes`` or (beyond 16 MiB) more than
    ``max_ratio`` times the archive's size (None: no limit). A tar is checked
    and written with ``tarfile``'s ``data`` filter where Python has it. A
    damaged archive (bad CRC, truncated) raises ValueError and leaves nothing
    under the final names. Returns ``target / member`` for every member, in
    archive order.
    """
    archive, target = Path(archive), Path(target)
    if not archive.is_file():
        raise FileNotFoundError(f"archive: {archive} does not exist or is not a file")
    if target.exists() and not target.is_dir():
        raise NotADirectoryError(f"target: {target} is a file, expected a folder")
    if _archive_type(archive) == "zip":
        with _open_zip(archive) as zf:
            infos = zf.infolist()
            entries, total = _zip_members(zf, archive)
            plan = _plan(entries, archive)
            _check_size(total, archive, max_bytes, max_ratio)
            _check_on_disk(plan, target, archive)
            target.mkdir(parents=True, exist_ok=True)
            _extract(plan, target, archive, lambda index: zf.open(infos[index]))
    else:
        tf, members = _open_tar(archive)
        with tf:
            checked = _data_filter(archive) if hasattr(tarfile, "data_filter") else None  # 3.10.12+, 3.11.4+
            for member in members if checked else ():  # the stdlib's checks first: a refusal names them
                checked(member, target)
            # What the filter does not do: names that are not UTF-8, '/' and '..' in names, paths through
            # this archive's own symlinks (it sees a link only once it is written) and hard links to them.
            plan = _plan([(m.name, _tar_kind(m), m.linkname or None) for m in members], archive)
            _check_size(sum(m.size for m in members if m.isreg()), archive, max_bytes, max_ratio)
            if checked:
                target.mkdir(parents=True, exist_ok=True)
                tf.extractall(target, members, filter=checked)  # which checks each member again as it goes
            else:
                _check_on_disk(plan, target, archive)
                target.mkdir(parents=True, exist_ok=True)
                _extract(plan, target, archive, lambda index: tf.extractfile(members[index]))
    return [target / path for path, _, _, _ in plan]


def extract_once(
    archive, out, max_bytes: int | None = DEFAULT_MAX_BYTES, max_ratio: float | None = DEFAULT_MAX_RATIO
) -> int:
    """Extract ``archive`` into ``out`` unless a marker says this very file was; return the member count.

    The marker (``out/.extracted/<archive name>.json``) records the archive's
    name, size and mtime, so a re-run skips an extraction already done, and a
    changed archive is extracted again. max_bytes, max_ratio: see safe_extract.
    """
    archive, out = Path(archive), Path(out)
    marker = out / ".extracted" / f"{archive.name}.json"
    info = archive.stat()
    identity = {"archive": archive.name, "size": info.st_size, "mtime_ns": info.st_mtime_ns}
    if marker.is_file():
        try:
            recorded = json.loads(marker.read_text(encoding="utf-8"))
        except ValueError:  # a damaged marker: extract again
            recorded = {}
        if isinstance(recorded, dict) and {k: recorded.get(k) for k in identity} == identity:
            return recorded.get("members", 0)
    members = len(safe_extract(archive, out, max_bytes=max_bytes, max_ratio=max_ratio))
    write_text_atomic(marker, json.dumps({**identity, "members": members}, indent=1) + "\n")
    return members


def obtain(source, out, sha256: str | None = None, progress: bool = True) -> Path:
    """A source as a local file: a URL is downloaded into ``out/downloads`` (``fetch``, resumable), a local
    path is used in place. FileNotFoundError for a missing local file; the SHA-256 is checked when given."""
    if is_url(source):
        return fetch(source, Path(out) / "downloads" / source_name(source), sha256=sha256, progress=progress)
    path = Path(source)
    if not path.is_file():
        raise FileNotFoundError(f"{path}: file not found")
    if sha256 is not None:
        check_sha256(path, sha256)
    return path


def add_archive_options(parser) -> None:
    """The options of both preparation scripts that bound an extraction (``safe_extract``) and the progress bars."""
    parser.add_argument(
        "--max-extract-gib",
        type=gibibytes,
        default=DEFAULT_MAX_BYTES,
        help=f"refuse an archive that expands to more GiB (default: {DEFAULT_MAX_BYTES / 2**30:g})",
    )
    parser.add_argument(
        "--max-expansion",
        type=positive_float,
        default=DEFAULT_MAX_RATIO,
        help=f"refuse an archive that expands to more than this many times its size (default: {DEFAULT_MAX_RATIO:g})",
    )
    parser.add_argument("--no-progress", action="store_true", help="no progress bars")
