"""Prepare the real Pix3D dataset: fetch pix3d.zip, extract it safely, check the layout.

    python data_scripts/prepare_pix3d.py --source URL_OR_PATH --out DIR [--sha256 HEX]
    python data_scripts/prepare_pix3d.py --out DIR            (only check DIR)

The release is http://pix3d.csail.mit.edu/data/pix3d.zip (about 3.6 GB). A URL
is downloaded into DIR/downloads with resume (run the command again after a
broken download) and a progress bar; a local zip is read in place. The
checksum is verified when given. The archive is extracted with
lmnet_lib.download.safe_extract (no absolute paths, no "..", no links out of
DIR), once: a marker in DIR/.extracted remembers it. Then the layout is
checked (lmnet_lib.pix3d.check_layout): pix3d.json parses, every record is
well-formed, every referenced img, mask and model exists. Counts are printed;
every problem names its record; the exit status is 1 when there are problems
(2 when the download or extraction fails).
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from lmnet_lib.download import fetch, is_url, extract_once, source_name
from lmnet_lib.fileio import sha256_file
from lmnet_lib.pix3d import PAPER_CATEGORIES, check_layout, find_root

MAX_PROBLEMS_SHOWN = 20


def parse_args(argv=None) -> argparse.Namespace:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--source", default=None, help="URL or local path of pix3d.zip (omit to only check --out)")
    parser.add_argument("--out", required=True, help="folder to extract into")
    parser.add_argument("--sha256", default=None, help="expected SHA-256 of the archive")
    parser.add_argument("--no-progress", action="store_true", help="no download progress bar")
    return parser.parse_args(argv)


def obtain(source: str, out: Path, sha256, progress: bool) -> Path:
    """The archive as a local file: downloaded (resumable) for a URL, in place for a path."""
    if is_url(source):
        return fetch(source, out / "downloads" / source_name(source), sha256=sha256, progress=progress)
    path = Path(source)
    if not path.is_file():
        raise FileNotFoundError(f"--source: {path} does not exist")
    if sha256 is not None and sha256_file(path) != sha256.lower():
        raise ValueError(f"--source: {path} has SHA-256 {sha256_file(path)}, expected {sha256.lower()}")
    return path




def main(argv=None) -> int:
    args = parse_args(argv)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    if args.source:
        try:
            archive = obtain(args.source, out, args.sha256, not args.no_progress)
            members = extract_once(archive, out)
        except (ValueError, OSError) as error:
            print(f"error: {error}", file=sys.stderr)
            return 2
        print(f"extracted {archive} -> {out} ({members} members)")
    try:
        root = find_root(out)
    except FileNotFoundError as error:
        print(f"1 problem(s):\n  {error}")
        return 1
    report = check_layout(root)
    print(f"root: {root}")
    print(f"records: {report['records']}")
    for category, count in sorted(report["categories"].items()):
        print(f"  {category}: {count}")
    print(f"kept by the paper's selection ({', '.join(PAPER_CATEGORIES)}; not truncated or occluded): "
          f"{report['selected']}")
    problems = report["problems"]
    if problems:
        print(f"{len(problems)} problem(s):")
        for problem in problems[:MAX_PROBLEMS_SHOWN]:
            print(f"  {problem}")
        if len(problems) > MAX_PROBLEMS_SHOWN:
            print(f"  ... and {len(problems) - MAX_PROBLEMS_SHOWN} more")
        return 1
    print(f"layout OK: {root}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
