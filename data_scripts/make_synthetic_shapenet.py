"""Generate the synthetic ShapeNet dataset (the real data's layout) from procedural shapes.

    python data_scripts/make_synthetic_shapenet.py --out DIR --preset tiny
    python data_scripts/make_synthetic_shapenet.py --out DIR --categories chair,sofa --models-per-category 50

Re-running the same command skips what is complete and finishes an
interrupted run. Different settings into the same folder are refused unless
--force is given, which deletes the old dataset and generates it anew (also
the way to regenerate after the shapes or renderer code changed). See
lmnet_lib.synthetic.

Exit status: 0 on success, 2 for a usage or input error (a bad option, an
--out that is a file, not writable or holds another dataset), in one line.
"""

from __future__ import annotations

import argparse
import sys
import time

from lmnet_lib.synthetic.shapenet import PRESETS, make_dataset
from lmnet_lib.utils.cli import EXIT_OK, ArgumentParser, check_output_folder, non_negative_int, positive_int, report


def parse_args(argv=None) -> argparse.Namespace:
    parser = ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", required=True, help="output folder")
    parser.add_argument(
        "--preset",
        default="tiny",
        choices=sorted(PRESETS),
        help="tiny: 10 models per category, small: 100, varied: 200 from a richer shape space (default: tiny)",
    )
    parser.add_argument("--categories", default=None, help="comma-separated names or synsets (default: all)")
    parser.add_argument("--models-per-category", type=positive_int, default=None, help="overrides the preset")
    parser.add_argument("--views", type=positive_int, default=24, help="renderings per model (default: 24)")
    parser.add_argument("--seed", type=non_negative_int, default=0, help="global seed (default: 0)")
    parser.add_argument("--workers", type=positive_int, default=2, help="rendering processes (default: 2)")
    parser.add_argument("--force", action="store_true", help="delete the dataset already in --out and generate it anew")
    parser.add_argument("--no-progress", action="store_true", help="no progress bar")
    return parser.parse_args(argv)


def main(argv=None) -> int:
    args = parse_args(argv)
    start = time.perf_counter()
    try:
        check_output_folder(args.out, "--out")
        out = make_dataset(
            args.out,
            preset=args.preset,
            categories=args.categories,
            models_per_category=args.models_per_category,
            views=args.views,
            seed=args.seed,
            workers=args.workers,
            progress=not args.no_progress,
            force=args.force,
        )
    except (ValueError, OSError) as error:
        return report(error)
    print(f"synthetic ShapeNet ready in {out} ({time.perf_counter() - start:.1f} s); see {out / 'manifest.json'}")
    return EXIT_OK


if __name__ == "__main__":
    sys.exit(main())
