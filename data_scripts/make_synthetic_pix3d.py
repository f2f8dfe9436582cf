"""Generate a synthetic Pix3D (the real data's format) from procedural chairs, sofas and tables.

    python data_scripts/make_synthetic_pix3d.py --out DIR [--per-category N] [--seed S]

Photo-like images over textured walls and floors, masks, bboxes, Pix3D
cameras, model.obj files in Pix3D's model frame and a pix3d.json with the
real keys and types, including truncated and occluded records. Re-running the
same command over a complete folder writes nothing; other settings into the
same folder are refused unless --force. See lmnet_lib.synthetic.pix3d.

Exit status: 0 on success, 2 for a usage or input error (a bad option, an
--out that is a file, not writable or holds another set), in one line.
"""

from __future__ import annotations

import argparse
import sys
import time

from lmnet_lib.pix3d_records import PAPER_CATEGORIES
from lmnet_lib.synthetic.pix3d import make_synthetic_pix3d
from lmnet_lib.utils.cli import EXIT_OK, ArgumentParser, check_output_folder, non_negative_int, positive_int, report


def parse_args(argv=None) -> argparse.Namespace:
    parser = ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", required=True, help="output folder")
    parser.add_argument("--per-category", type=positive_int, default=4, help="records per category (default: 4)")
    parser.add_argument("--seed", type=non_negative_int, default=0, help="global seed (default: 0)")
    parser.add_argument(
        "--categories",
        default=",".join(PAPER_CATEGORIES),
        help="comma-separated categories (default: chair,sofa,table)",
    )
    parser.add_argument("--progress", action="store_true", help="print one line per record")
    parser.add_argument("--force", action="store_true", help="replace a set made here with other settings")
    return parser.parse_args(argv)


def main(argv=None) -> int:
    args = parse_args(argv)
    start = time.perf_counter()
    try:
        check_output_folder(args.out, "--out")
        out = make_synthetic_pix3d(
            args.out,
            per_category=args.per_category,
            seed=args.seed,
            categories=args.categories.split(","),
            progress=args.progress,
            force=args.force,
        )
    except (ValueError, OSError) as error:
        return report(error)
    print(f"synthetic Pix3D ready in {out} ({time.perf_counter() - start:.1f} s); see {out / 'pix3d.json'}")
    return EXIT_OK


if __name__ == "__main__":
    sys.exit(main())
