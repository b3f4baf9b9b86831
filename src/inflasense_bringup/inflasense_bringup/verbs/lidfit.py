"""Fit the lid's pose to its painted dots: what each lid layout gives the lid's tilt.

Without --bag: renders a lateral run (every nuisance on) with the lid painted as in the paper
(`paper`) or densely where the cut-outs keep it in view (`dense`), and fits the lid's centre and
tilt to the dots it sees from a start a few mm and degrees off the truth (a stand-in for the
shape head's estimate, so that the fit is judged alone).

With --bag and --model: fits the images of a simulated bag (inflasense generate, with its
--lid-layout) from the model's own shape-head estimate, and compares the head's lid tilt, the
fit's, and the two together (the fit where it is accepted, the head elsewhere) with the bag's
/mocap/shape.

Both print per band of the lid's height how many fits were accepted, their tilt and centre
errors, and the tilt error of the start (docs/estimator.md, "Pattern-feature combinations").

Examples:
  inflasense lidfit
  inflasense lidfit --layout dense --seed 14 --every 5 --json
  inflasense lidfit --bag bags/dense/lateral_test --model bags/dense/model.npz
"""
from __future__ import annotations

import argparse
import json
import math
import sys

import numpy as np

from ..argtypes import non_negative, number

#: the options of the simulated study, which --bag does not take (its run says all that)
SIM_ONLY = ('layout', 'seed', 'frames', 'start_mm', 'start_deg')


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument('--layout', choices=('paper', 'dense', 'both'), default='both',
                        help='how the lid is painted (default both)')
    parser.add_argument('--seed', type=number(int, minimum=0), default=13, metavar='K',
                        help='seed of the lateral run (default 13)')
    parser.add_argument('--frames', type=number(int, minimum=1), default=500, metavar='N',
                        help='frames of the run at 10 Hz (default 500)')
    parser.add_argument('--every', type=number(int, minimum=1), default=10, metavar='N',
                        help='fit every N-th frame (default 10)')
    parser.add_argument('--start-mm', type=non_negative, default=3.0, metavar='MM',
                        help="the start's error per axis, 1 sigma (default 3 mm)")
    parser.add_argument('--start-deg', type=non_negative, default=3.0, metavar='DEG',
                        help="the start's tilt error per axis, 1 sigma (default 3 deg)")
    parser.add_argument('--bag', default=None, metavar='BAG',
                        help='fit the images of this simulated bag instead (needs --model)')
    parser.add_argument('--model', default=None, metavar='FILE',
                        help='the model whose shape head gives the start (with --bag)')
    parser.add_argument('--track', action='store_true',
                        help="start each fit from the previous image's where that was accepted "
                             '(skips the vote; the whole fit runs when tracking fails)')
    parser.add_argument('--json', action='store_true', help='print the figures as JSON')
    parser.add_argument('--no-progress', action='store_true', help='no progress bar')
    parser.set_defaults(defaults={o: parser.get_default(o) for o in SIM_ONLY})


def _every(n: int, what: str) -> str:
    if n == 1:
        return f'every {what}'
    suffix = 'th' if 10 <= n % 100 <= 20 else {1: 'st', 2: 'nd', 3: 'rd'}.get(n % 10, 'th')
    return f'every {n}{suffix} {what}'


def _fmt(v: float, digits: int = 2) -> str:
    return '-' if not math.isfinite(v) else f'{v:.{digits}f}'


def table(rows: list[dict]) -> str:
    """The summaries as a text table."""
    head = (f'{"layout":<7} {"lid above":>9} {"frames":>6} {"accepted":>8} {"tilt RMSE":>9} '
            f'{"median":>6} {"centre RMSE x / y / z":>22} {"start":>6} {"fits+start":>10} '
            f'{"3-D start":>9} {"fits+start":>10}')
    lines = [head, '-' * len(head)]
    for r in rows:
        c = ' / '.join(_fmt(v) for v in r['centre_rmse_mm'])
        lines.append(f'{r["layout"]:<7} {r["above_mm"]:>6.0f} mm {r["frames"]:>6d} '
                     f'{r["accepted"]:>8d} {_fmt(r["tilt_rmse_deg"]):>9} '
                     f'{_fmt(r["tilt_median_deg"]):>6} {c:>22} '
                     f'{_fmt(r["start_tilt_rmse_deg"]):>6} '
                     f'{_fmt(r["with_start_tilt_rmse_deg"]):>10} '
                     f'{_fmt(r["start_centre_rmse_3d_mm"]):>9} '
                     f'{_fmt(r["with_start_centre_rmse_3d_mm"]):>10}')
    return '\n'.join(lines)


def _print(rows: list[dict], title: str, args: argparse.Namespace, extra: dict,
           fit_s: list[float]) -> None:
    from inflasense_analysis.evaluation import json_safe
    from inflasense_estimator.lidfit import MIN_MATCHED, MIN_MATCHED_SHARE
    ms = float(np.median(fit_s)) * 1e3 if fit_s else float('nan')
    if args.json:
        print(json.dumps(json_safe({**extra, 'fit_median_ms': ms, 'track': bool(args.track),
                                    'min_matched': MIN_MATCHED,
                                    'min_matched_share': MIN_MATCHED_SHARE, 'bands': rows}),
                         indent=1))
        return
    print(f'{title}; a fit is accepted when it matches at least {MIN_MATCHED} dots and '
          f'{MIN_MATCHED_SHARE:.0%} of the dots it puts in view')
    print(table(rows))
    print('tilt in deg, centre in mm; "start": the start\'s tilt RMSE and, last, the 3-D RMSE of '
          'its lid centre; "fits+start": the same with the accepted fits, the start elsewhere')
    print(f'fit (detection included): median {_fmt(ms, 1)} ms an image on this machine'
          + (f'; {rows[0]["tracked"]} of the first band\'s fits tracked' if args.track else ''))


def main(args: argparse.Namespace) -> int:
    from tqdm import tqdm

    from inflasense_common.errors import ConfigError

    from ..lidfit import study_bag, study_sim
    if (args.bag is None) != (args.model is None):
        raise ConfigError('--bag and --model go together')
    if args.bag is not None:
        given = [o for o in SIM_ONLY if getattr(args, o) != args.defaults[o]]
        if given:
            opts = ', '.join('--' + o.replace('_', '-') for o in given)
            raise ConfigError(f'{opts}: only without --bag (the bag is the run)')
        bars: list = []           # the bar comes with the first fit: a refused run shows none

        def tick(n: int) -> None:
            if not bars:
                bars.append(tqdm(desc='lidfit', unit='frame', file=sys.stderr,
                                 disable=args.no_progress))
            bars[0].update(n - bars[0].n)
        try:
            res = study_bag(args.bag, args.model, every=args.every, track=args.track,
                            progress=tick)
        finally:
            for b in bars:
                b.close()
        rows = [dict(layout=res.lid_layout, **s) for s in res.summary()]
        _print(rows, f"lid fitted to its dots: {res.source}, {_every(args.every, 'image')}; "
               "start: the model's shape head", args,
               {'bag': args.bag, 'model': args.model, 'every': args.every}, res.fit_s)
        return 0
    layouts = ('paper', 'dense') if args.layout == 'both' else (args.layout,)
    per = len(range(0, args.frames, args.every))
    rows, fit_s = [], []
    with tqdm(total=per * len(layouts), desc='lidfit', unit='frame', file=sys.stderr,
              disable=args.no_progress) as bar:
        for lay in layouts:
            base = bar.n
            res = study_sim(seed=args.seed, frames=args.frames, every=args.every,
                            lid_layout=lay, start_mm=args.start_mm, start_deg=args.start_deg,
                            track=args.track,
                            progress=lambda n, base=base: bar.update(base + n - bar.n))
            rows += [dict(layout=lay, **s) for s in res.summary()]
            fit_s += res.fit_s
    _print(rows, f'lid fitted to its dots: lateral run, seed {args.seed}, '
           f"{_every(args.every, 'frame')} of {args.frames}; start off by normal errors of "
           f'{args.start_mm:g} mm and {args.start_deg:g} deg per axis (1 sigma)', args,
           {'seed': args.seed, 'frames': args.frames, 'every': args.every,
            'start_mm': args.start_mm, 'start_deg': args.start_deg}, fit_s)
    return 0
