"""Prepare the real Pix3D dataset: fetch pix3d.zip, extract it safely, check the layout.

    python data_scripts/prepare_pix3d.py --source URL_OR_PATH --out DIR [--sha256 HEX]
    python data_scripts/prepare_pix3d.py --out DIR            (only check DIR)

The release is http://pix3d.csail.mit.edu/data/pix3d.zip (about 3.6 GB). A URL
is downloaded into DIR/downloads with resume (run the command again after a
broken download) and a progress bar; a local zip is read in place. The
checksum is verified when given. The archive is extracted with
lmnet_lib.utils.download.safe_extract (no absolute paths, no "..", no links out of
DIR), once: a marker in DIR/.extracted remembers it. Then the layout is
checked (lmnet_lib.pix3d_records.check_layout): pix3d.json parses, every record is
well-formed, every referenced img, mask and model exists. Counts are printed;
every problem names its record. When the layout is complete, a few records
are checked (``lmnet_lib.frames.check_pix3d_frames``): the model projected with
the record's camera lands on the mask, and after the frame change to ShapeNet
(``PIX3D_TO_SHAPENET``) up is +Y and the cameras face the front (azimuth 0,
their mean within 45 degrees of it);
``--skip-frame-check`` leaves that out.

Exit status: 0 when the layout is complete, 1 when the check found problems
(pix3d.json missing, not UTF-8, not a list, empty, malformed records, missing
files) or the frame check failed, 2 for a usage or input error (a bad option,
an --out that is a file or not writable, a download that failed or was cut
short, a checksum mismatch, an unsafe, damaged or oversized archive), each
reported in one line.
"""

from __future__ import annotations

import argparse
import sys

from lmnet_lib.frames import check_pix3d_frames, run_frame_check
from lmnet_lib.pix3d_records import PAPER_CATEGORIES, check_layout, find_root
from lmnet_lib.utils.cli import (
    EXIT_DATA,
    EXIT_OK,
    ArgumentParser,
    check_output_folder,
    print_problems,
    report,
    sha256_hex,
)
from lmnet_lib.utils.download import add_archive_options, extract_once, obtain

MAX_PROBLEMS_SHOWN = 20


def parse_args(argv=None) -> argparse.Namespace:
    parser = ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--source", default=None, help="URL or local path of pix3d.zip (omit to only check --out)")
    parser.add_argument("--out", required=True, help="folder to extract into")
    parser.add_argument("--sha256", default=None, type=sha256_hex, help="expected SHA-256 of the archive")
    parser.add_argument(
        "--skip-frame-check",
        action="store_true",
        help="do not check the cameras and the frame change to ShapeNet (lmnet_lib.frames)",
    )
    add_archive_options(parser)
    return parser.parse_args(argv)


def main(argv=None) -> int:
    args = parse_args(argv)
    try:
        out = check_output_folder(args.out, "--out")
    except ValueError as error:
        return report(error)
    if args.source:
        try:
            archive = obtain(args.source, out, args.sha256, not args.no_progress)
            members = extract_once(archive, out, max_bytes=args.max_extract_gib, max_ratio=args.max_expansion)
        except (ValueError, OSError) as error:  # the source cannot be used: an input error (2)
            return report(error, prefix="--source: ")
        print(f"extracted {archive} -> {out} ({members} members)")
    try:
        root = find_root(out)
    except FileNotFoundError as error:
        print(f"1 problem(s):\n  {error}")
        return EXIT_DATA
    layout = check_layout(root)
    print(f"root: {root}")
    print(f"records: {layout['records']}")
    for category, count in sorted(layout["categories"].items()):
        print(f"  {category}: {count}")
    print(
        f"kept by the paper's selection ({', '.join(PAPER_CATEGORIES)}; not truncated or occluded): "
        f"{layout['selected']}"
    )
    problems = layout["problems"]
    if problems:
        print_problems(problems, MAX_PROBLEMS_SHOWN)
        return EXIT_DATA
    print(f"layout OK: {root}")
    if args.skip_frame_check:
        print("frame check skipped (--skip-frame-check)")
        return EXIT_OK
    return run_frame_check(check_pix3d_frames, root)


if __name__ == "__main__":
    sys.exit(main())
