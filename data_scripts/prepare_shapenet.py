"""Prepare the real 3D-LMNet training data: ShapeNet renderings, point clouds, splits.

For users who have (or can download) the real files:

- the 3D-R2N2 renderings ``ShapeNetRendering.tgz`` (about 12 GB),
- the 3D-LMNet point clouds, an archive holding ``ShapeNet_pointclouds/...``,
- the splits (``train_models.json`` / ``val_models.json``, or an archive
  holding ``splits/...``; often inside the point cloud archive already).

    python data_scripts/prepare_shapenet.py --out DIR \\
        --renderings URL_OR_PATH --pointclouds URL_OR_PATH [--splits URL_OR_PATH ...] \\
        [--sha256-renderings HEX] [--sha256-pointclouds HEX]

URLs are downloaded into DIR/downloads with resume (run the command again
after a broken download) and a progress bar; local archives are read in place.
Checksums are verified when given. Archives are extracted safely
(``lmnet_lib.utils.download.safe_extract``) into DIR, each only once (a marker in
DIR/.extracted remembers it). Finally the layout is checked
(``lmnet_lib.data.check_layout``): counts are printed, every problem names its
file. With no sources given only the check runs. When the layout is complete,
a few val models' point clouds are projected into their renderings
(``lmnet_lib.frames.check_shapenet_frames``): clouds in another frame than the
renderings (turned about the up axis, lying on a side) stop here, with the
model and view named, instead of giving a wrong table after training.
``--skip-frame-check`` leaves that out.

Exit status: 0 when the layout is complete, 1 when the check found problems
(an empty or missing split included) or the frame check failed, 2 for a usage
or input error (a bad option, an --out that is a file or not writable, a
download that failed or was cut short, a checksum mismatch, an unsafe, damaged
or oversized archive), each reported in one line.
"""

from __future__ import annotations

import argparse
import sys

from lmnet_lib.data import check_layout
from lmnet_lib.frames import check_shapenet_frames, run_frame_check
from lmnet_lib.utils.cli import (
    EXIT_DATA,
    EXIT_OK,
    ArgumentParser,
    check_output_folder,
    positive_int,
    print_problems,
    report,
    sha256_hex,
)
from lmnet_lib.utils.download import add_archive_options, extract_once, fetch, obtain, source_name

MAX_PROBLEMS_SHOWN = 50


def parse_args(argv=None) -> argparse.Namespace:
    parser = ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", required=True, help="dataset folder to create or complete")
    parser.add_argument("--renderings", help="ShapeNetRendering.tgz: URL or local path")
    parser.add_argument("--pointclouds", help="archive with ShapeNet_pointclouds/: URL or local path")
    parser.add_argument(
        "--splits", action="append", default=[], help="a *_models.json file or an archive with splits/ (repeatable)"
    )
    parser.add_argument("--sha256-renderings", type=sha256_hex, help="expected SHA-256 of the renderings archive")
    parser.add_argument("--sha256-pointclouds", type=sha256_hex, help="expected SHA-256 of the point cloud archive")
    parser.add_argument(
        "--sha256-splits",
        action="append",
        default=[],
        type=sha256_hex,
        help="expected SHA-256 of each --splits source, in the same order",
    )
    parser.add_argument("--n-views", type=positive_int, default=24, help="renderings per model to expect (default: 24)")
    parser.add_argument(
        "--skip-frame-check",
        action="store_true",
        help="do not check that the point clouds are in the renderings' frame (lmnet_lib.frames)",
    )
    add_archive_options(parser)
    args = parser.parse_args(argv)
    if args.sha256_splits and len(args.sha256_splits) != len(args.splits):
        parser.error(
            f"--sha256-splits: expected one digest per --splits source ({len(args.splits)}), "
            f"got {len(args.sha256_splits)}"
        )
    return args


def main(argv=None) -> int:
    args = parse_args(argv)
    try:
        out = check_output_folder(args.out, "--out")
    except ValueError as error:
        return report(error)
    progress = not args.no_progress
    sources = []
    if args.renderings:
        sources.append(("renderings", args.renderings, args.sha256_renderings))
    if args.pointclouds:
        sources.append(("pointclouds", args.pointclouds, args.sha256_pointclouds))
    digests = args.sha256_splits or [None] * len(args.splits)
    sources += [("splits", source, digest) for source, digest in zip(args.splits, digests)]

    for kind, source, digest in sources:
        try:
            if kind == "splits" and source_name(source).endswith(".json"):
                path = fetch(source, out / "splits" / source_name(source), sha256=digest, progress=progress)
                print(f"{kind}: {path}")
                continue
            archive = obtain(source, out, digest, progress)
            members = extract_once(archive, out, max_bytes=args.max_extract_gib, max_ratio=args.max_expansion)
            print(f"{kind}: {archive} -> {out} ({members} members)")
        except (ValueError, OSError) as error:  # the source cannot be used: an input error (2)
            return report(error, prefix=f"{kind}: ")

    layout = check_layout(out, n_views=args.n_views)
    for name, count in layout["counts"].items():
        print(f"{name}: {count}")
    problems = layout["problems"]
    if problems:
        print_problems(problems, MAX_PROBLEMS_SHOWN)
        return EXIT_DATA
    print(f"layout OK: {out}")
    if args.skip_frame_check:
        print("frame check skipped (--skip-frame-check)")
        return EXIT_OK
    return run_frame_check(check_shapenet_frames, out)


if __name__ == "__main__":
    sys.exit(main())
