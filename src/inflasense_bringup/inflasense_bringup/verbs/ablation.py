"""Run the nuisance ablation: camera RMSE with all of the rig's nuisances, none, each removed.

Each variant generates a training run (collect) and a test run (lateral, another seed) with the
same seeds, trains the paper's model (S = 3) and tests it offline with the nodes' own feature and
model code. Prints the RMSE table per axis, x/y, and the share of the error variance the
nuisances add that each one accounts for; writes DIR/ablation.json. --asymmetry adds the
experiments on the paper's x/y question (the camera turned 90 deg, a square image, another
pattern, an isotropic fabric).

Examples:
  inflasense ablation -o bags/ablation
  inflasense ablation -o bags/ablation --asymmetry --frames 3000 --seed 2
"""
from __future__ import annotations

import argparse

from ..argtypes import number


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument('-o', '--output', required=True, metavar='DIR',
                        help='directory for the runs and ablation.json (variants replaced)')
    parser.add_argument('--frames', type=number(int, minimum=50), default=3000, metavar='N',
                        help='training frames per variant (default 3000)')
    parser.add_argument('--test-frames', type=number(int, minimum=50), default=500, metavar='N',
                        help='test frames per variant (default 500)')
    parser.add_argument('--seed', type=number(int, minimum=0), default=1, metavar='K',
                        help='seeds K*10+1 (training) and K*10+3 (test), as scripts/reproduce')
    parser.add_argument('--asymmetry', action='store_true',
                        help='also the x/y experiments')
    parser.add_argument('--only', metavar='NAMES', default=None,
                        help='comma-separated variant names to run (e.g. all,none,-folds)')
    parser.add_argument('--markdown', metavar='FILE', default=None,
                        help='also write the tables as a generated document (e.g. '
                             'docs/ablation.md)')
    parser.add_argument('--no-progress', action='store_true', help='no progress bar')


def main(args: argparse.Namespace) -> int:
    import shlex
    import sys
    from pathlib import Path

    from inflasense_common.errors import ConfigError

    from ..ablation import markdown, run, table, variants
    only = None
    if args.only:
        only = [s.strip() for s in args.only.split(',') if s.strip()]
        known = {v.name for v in variants(True)}
        bad = [s for s in only if s not in known]
        if bad:
            raise ConfigError(f'unknown variant(s) {", ".join(bad)} (expected: '
                              f'{", ".join(sorted(known))})')
    results = run(args.output, frames=args.frames, test_frames=args.test_frames, seed=args.seed,
                  asymmetry=args.asymmetry, only=only, progress=not args.no_progress)
    print()
    print(f'camera RMSE (mm), {args.frames} training frames (collect, seed {args.seed * 10 + 1}),'
          f' {args.test_frames} test frames (lateral, seed {args.seed * 10 + 3}), S = 3')
    print(table(results))
    print(f'written: {args.output}/ablation.json')
    if args.markdown:
        cmd = 'inflasense ablation ' + ' '.join(shlex.quote(a) for a in sys.argv[2:])
        Path(args.markdown).write_text(markdown(results, args.frames, args.test_frames,
                                                args.seed, cmd.strip()))
        print(f'written: {args.markdown}')
    return 0
