"""Train the camera position model (three RBF SVRs) from recorded or generated bags.

Every image is paired with /mocap/pose interpolated at its stamp (images without ground truth
within 10 ms are dropped and counted). Without --search: S and the paper's hyperparameters.
With --search: 5-fold CV successive-halving grid search over S = 1..4 and (eps, C, gamma)
around the paper's values; the table is printed and saved as <model>_search.csv.

When the bags hold /mocap/shape (every layer's pose), the model also gets the shape head (every
layer's pose and the lid's orientation from the same features), its calibrated intervals and
the out-of-distribution guard (docs/estimator.md); --no-shape leaves them out.
"""
from __future__ import annotations

import argparse
import time

from ..argtypes import number


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument('bags', nargs='+', metavar='BAG', help='training bags')
    parser.add_argument('-o', '--output', required=True, metavar='MODEL',
                        help='model file to write (.npz; refuses to overwrite)')
    parser.add_argument('--S', type=number(int, minimum=1), default=3,
                        help='pooling grid size (3)')
    parser.add_argument('--search', action='store_true',
                        help='grid search S = 1..4 and the hyperparameters (5-fold CV)')
    parser.add_argument('--workers', type=number(int, minimum=1), default=2,
                        help='processes for features, threads for fitting (2)')
    parser.add_argument('--cache', metavar='DIR',
                        help='keep the bags\' features in DIR and reuse them (S = 1..4)')
    parser.add_argument('--calibration', nargs='+', default=[], metavar='BAG',
                        help='held-out runs of other sessions (with /mocap/shape) for the '
                             'intervals, besides the training run\'s out-of-fold errors, and '
                             'for the SVRs\' weight in the pose\'s point of interest')
    parser.add_argument('--compare-features', metavar='MD',
                        help='also compare pattern-feature combinations for the shape head '
                             '(5-fold CV in blocks of time) and write the table to MD')
    parser.add_argument('--no-shape', action='store_true',
                        help='the SVRs only: no shape head, intervals or guard')
    parser.add_argument('--quiet', action='store_true', help='no progress bars')


def main(args: argparse.Namespace) -> int:
    from inflasense_estimator.train import train
    t0 = time.perf_counter()
    report = train(args.bags, args.output, S=args.S, do_search=args.search,
                   workers=args.workers, progress=not args.quiet, cache_dir=args.cache,
                   shape=not args.no_shape, calibration=args.calibration)
    print(report.text())
    if args.compare_features:
        from pathlib import Path

        from inflasense_estimator.dataset import load_dataset
        from inflasense_estimator.train import (
            FEATURE_COMBOS,
            compare_document,
            compare_features,
            compare_table,
        )
        data = load_dataset(args.bags, sorted({s for _, ss, _ in FEATURE_COMBOS for s in ss}),
                            workers=args.workers, progress=not args.quiet,
                            cache_dir=args.cache)
        table = compare_table(compare_features(data, progress=not args.quiet))
        Path(args.compare_features).write_text(compare_document(table, args.bags, data.n))
        print(table)
        print(f'wrote {args.compare_features}')
    print(f'total {time.perf_counter() - t0:.1f} s')
    return 0
