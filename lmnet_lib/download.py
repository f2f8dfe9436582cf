"""Downloading and unpacking the datasets safely.

Two functions, used by both data preparation scripts:

- ``fetch(source, dest, sha256=None)`` gets one file from a URL (http/https)
  or a local path. It writes to ``dest + ".part"`` first and continues that
  partial file on the next call (an HTTP ``Range`` request, or a seek in the
  local file), so a 12 GB download that broke at 90% does not start again.
  When a SHA-256 digest is given the file is checked before it gets its final
  name: a corrupt download never passes as good.
- ``safe_extract(archive, target)`` unpacks a .zip or .tar(.gz) archive, but
  first checks every member: an absolute path, a ``..`` component, a link that
  points outside ``target`` (a "path traversal" or "zip slip" attack) or a
  device file is refused before anything is written.
"""

from __future__ import annotations

import hashlib
import json
import os
import posixpath
import shutil
import stat
import tarfile
import urllib.error
import urllib.parse
import urllib.request
import zipfile
from pathlib import Path

from tqdm.auto import tqdm

from lmnet_lib.fileio import write_text_atomic

CHUNK_SIZE = 1 << 20  # 1 MiB per read/write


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
        raises ValueError (naming the file, the expected and the actual digest)
        and the bad bytes are deleted, never left under the final name.
    progress: show a tqdm bar on stderr.

    An existing ``dest`` is kept (and verified when ``sha256`` is given), so
    calling fetch twice downloads once. A ``dest.part`` file left by an
    interrupted call is continued, not restarted.
    """
    dest = Path(dest)
    if dest.is_dir():
        dest = dest / source_name(source)
    expected = _check_digest_argument(sha256)
    if dest.exists():
        if expected is not None:
            _verify(dest, expected, remove_on_mismatch=False)
        return dest
    dest.parent.mkdir(parents=True, exist_ok=True)
    part = dest.with_name(dest.name + ".part")
    if is_url(source) and urllib.parse.urlsplit(source).scheme != "file":
        _fetch_http(source, part, progress)
    else:
        path = Path(urllib.request.url2pathname(urllib.parse.urlsplit(source).path)) if is_url(source) else Path(source)
        _fetch_local(path, part, progress)
    if expected is not None:
        _verify(part, expected, remove_on_mismatch=True, final_name=dest)
    os.replace(part, dest)  # atomic: dest is either absent or complete
    return dest


def check_sha256(path, sha256: str) -> None:
    """Raise ValueError naming ``path``, the expected and the actual digest when they differ."""
    _verify(Path(path), _check_digest_argument(sha256), remove_on_mismatch=False)


def _check_digest_argument(sha256):
    if sha256 is None:
        return None
    digest = str(sha256).strip().lower()
    if len(digest) != 64 or any(c not in "0123456789abcdef" for c in digest):
        raise ValueError(f"sha256: expected 64 hex digits, got {sha256!r}")
    return digest


def _verify(path: Path, expected: str, remove_on_mismatch: bool, final_name: Path | None = None) -> None:
    actual = _sha256(path)
    if actual != expected:
        name = final_name or path
        if remove_on_mismatch:
            path.unlink()
        raise ValueError(
            f"{name}: SHA-256 mismatch: expected {expected}, got {actual}"
            + (" (the download was deleted; run again to fetch it afresh)" if remove_on_mismatch else "")
        )


def _sha256(path: Path) -> str:
    digest = hashlib.sha256()
    with open(path, "rb") as handle:
        for chunk in iter(lambda: handle.read(CHUNK_SIZE), b""):
            digest.update(chunk)
    return digest.hexdigest()


def _copy_stream(reader, part: Path, mode: str, done: int, total: int | None, progress: bool, label: str) -> None:
    """Append (mode 'ab') or write (mode 'wb') everything from ``reader`` to ``part``."""
    with open(part, mode) as out, tqdm(
        total=total, initial=done, unit="B", unit_scale=True, desc=label, disable=not progress, leave=False
    ) as bar:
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


def _fetch_http(url: str, part: Path, progress: bool) -> None:
    done = part.stat().st_size if part.exists() else 0
    request = urllib.request.Request(url, headers={"Range": f"bytes={done}-"} if done else {})
    try:
        response = urllib.request.urlopen(request, timeout=60)
    except urllib.error.HTTPError as error:
        if error.code == 416 and done:  # range past the end: the .part is stale, start again
            part.unlink()
            return _fetch_http(url, part, progress)
        raise
    with response:
        length = response.headers.get("Content-Length")
        if done and response.status == 206:
            mode = "ab"  # the server continues where the .part file stops
        else:
            mode, done = "wb", 0  # no range support: the whole file comes again
        total = done + int(length) if length is not None else None
        _copy_stream(response, part, mode, done, total, progress, source_name(url))


# --------------------------------------------------------------------------- #
# safe_extract
# --------------------------------------------------------------------------- #


def _member_path(name: str, archive: Path) -> str:
    """The member's normalised relative POSIX path; ValueError if it is unsafe."""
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
                raise ValueError(f"{archive}: member {path!r} links to {link!r}, outside the target; refusing to extract")
            if through:
                raise ValueError(
                    f"{archive}: member {path!r} goes through the symlink member {through!r}; refusing to extract"
                )
    return plan


def _replaceable(out: Path, target: Path, archive: Path) -> None:
    """Make room for a member at ``out``: its folder must really lie in ``target`` (no
    symlink already on disk leads elsewhere) and an old link at ``out`` is removed, not followed."""
    out.parent.mkdir(parents=True, exist_ok=True)
    if not out.parent.resolve().is_relative_to(target.resolve()):
        raise ValueError(f"{archive}: member {out.relative_to(target).as_posix()!r} would be written outside "
                         f"{target} through an existing symlink; refusing to extract it")
    if out.is_symlink():
        out.unlink()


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


def safe_extract(archive, target) -> list:
    """Extract a .zip or .tar(.gz/.bz2/.xz) ``archive`` into ``target``; return the extracted paths.

    Every member is checked before anything is written. Refused (ValueError
    naming the member): absolute paths, ``..`` components, symlinks or hard
    links pointing outside ``target``, paths through a symlink member, and
    device files or fifos. Returns ``target / member`` for every member, in
    archive order.
    """
    archive, target = Path(archive), Path(target)
    if not archive.is_file():
        raise FileNotFoundError(f"archive: {archive} does not exist or is not a file")
    if zipfile.is_zipfile(archive):
        with zipfile.ZipFile(archive) as zf:
            infos = zf.infolist()
            entries = [(i.filename, _zip_kind(i), None) for i in infos]
            links = {i.filename: zf.read(i).decode("utf-8") for i in infos if _zip_kind(i) == "symlink"}
            entries = [(n, k, links.get(n)) for n, k, _ in entries]
            plan = _plan(entries, archive)
            target.mkdir(parents=True, exist_ok=True)
            for info, (path, kind, link, _) in zip(infos, plan):
                out = target / path
                if kind == "dir":
                    out.mkdir(parents=True, exist_ok=True)
                    continue
                _replaceable(out, target, archive)
                if kind == "symlink":
                    os.symlink(link, out)
                else:
                    with zf.open(info) as src, open(out, "wb") as dst:
                        shutil.copyfileobj(src, dst, CHUNK_SIZE)
    elif tarfile.is_tarfile(archive):
        with tarfile.open(archive) as tf:
            members = tf.getmembers()
            plan = _plan([(m.name, _tar_kind(m), m.linkname or None) for m in members], archive)
            target.mkdir(parents=True, exist_ok=True)
            # The "data" filter (Python >= 3.11.4) repeats the checks and drops
            # permission bits such as setuid: a second line of defence.
            options = {"filter": "data"} if hasattr(tarfile, "data_filter") else {}
            tf.extractall(target, members=members, **options)
    else:
        raise ValueError(f"archive: {archive} is neither a zip nor a tar archive")
    return [target / path for path, _, _, _ in plan]


def extract_once(archive, out) -> int:
    """Extract ``archive`` into ``out`` unless a marker says this very file was; return the member count.

    The marker (``out/.extracted/<archive name>.json``) records the archive's
    name, size and mtime, so a re-run skips an extraction already done, and a
    changed archive is extracted again.
    """
    archive, out = Path(archive), Path(out)
    marker = out / ".extracted" / f"{archive.name}.json"
    info = archive.stat()
    identity = {"archive": archive.name, "size": info.st_size, "mtime_ns": info.st_mtime_ns}
    if marker.is_file():
        recorded = json.loads(marker.read_text(encoding="utf-8"))
        if {k: recorded.get(k) for k in identity} == identity:
            return recorded["members"]
    members = len(safe_extract(archive, out))
    write_text_atomic(marker, json.dumps({**identity, "members": members}, indent=1) + "\n")
    return members
