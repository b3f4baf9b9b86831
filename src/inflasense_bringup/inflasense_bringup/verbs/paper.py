"""Print a reproduction side by side with the paper's figures.

Reads the evaluation JSON that `inflasense evaluate --json` writes (and optionally the model
file and the grid-search CSV of `inflasense train --search`), as scripts/reproduce does.
"""
from __future__ import annotations

import argparse


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument('eval_json', metavar='EVAL_JSON', help='inflasense evaluate --json output')
    parser.add_argument('--model', metavar='MODEL', help='the model file (S, training figures)')
    parser.add_argument('--search-csv', metavar='CSV', help='inflasense train --search table')
    parser.add_argument('--faults', nargs='*', default=[], metavar='EVAL_JSON',
                        help='evaluations of fault runs (the guard\'s detection rates)')


def main(args: argparse.Namespace) -> int:
    from pathlib import Path

    from inflasense_analysis.paper import (
        beyond_the_paper,
        read_eval_json,
        read_search_best,
        side_by_side,
    )
    from inflasense_estimator.model import PositionModel
    ev = read_eval_json(args.eval_json)
    meta = None
    if args.model:
        m = PositionModel.load(args.model)
        meta = {**m.meta, 'S': m.S}
    best = read_search_best(args.search_csv) if args.search_csv else None
    print(side_by_side(ev, meta, best))
    faults = {Path(f).stem: read_eval_json(f) for f in args.faults}
    more = beyond_the_paper(ev, faults)
    if more:
        print()
        print(more)
    return 0
