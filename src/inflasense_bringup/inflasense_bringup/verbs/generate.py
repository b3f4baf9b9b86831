"""Write a simulated data set (camera, mocap, ToF, sim truth) to a bag without the graph.

Runs the simulated actuator with a hand scenario (collect: training data as the paper collected
it, lateral: the ToF experiment, undisturbed for 19 s then moved sideways, control: no hand) and
writes N camera frames at --rate Hz with /camera/camera_info, /mocap/pose (200 Hz), /tof/range
(50 Hz), /sim/state, /sim/pose and /sim/pressure (200 Hz) over the same span, the messages a
recording of the live graph holds, faster than real time. Same arguments, same bag.

Examples:
  inflasense generate -o bags/train --scenario collect --frames 9000 --seed 1
  inflasense generate -o bags/tof --scenario lateral --frames 600 --seed 2 --preview out/
  inflasense generate -o bags/smear --scenario collect --frames 300 --fault smear --fault-at 10
"""
from __future__ import annotations

import argparse
import sys


def _positive_float(text: str) -> float:
    try:
        v = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f'not a number: {text!r}') from None
    if not 0.0 < v <= 1000.0:
        raise argparse.ArgumentTypeError(f'must be in (0, 1000], got {v}')
    return v


def add_arguments(parser: argparse.ArgumentParser) -> None:
    from inflasense_sim.scenarios import SCENARIOS
    parser.add_argument('-o', '--output', required=True, metavar='BAG',
                        help='bag directory to create (must not exist)')
    # scenario and frames are checked by the generator, which says what is wrong in one line
    parser.add_argument('--scenario', required=True, metavar='NAME',
                        help=f'hand scenario: {" | ".join(SCENARIOS)}')
    parser.add_argument('--frames', required=True, type=int, metavar='N',
                        help='number of camera frames (> 0)')
    parser.add_argument('--seed', type=int, default=0, metavar='K', help='seed (default 0)')
    parser.add_argument('--rate', type=_positive_float, default=10.0, metavar='HZ',
                        help='camera frame rate (default 10 Hz, as the paper saved images)')
    parser.add_argument('--storage', choices=('mcap', 'sqlite3'), default='mcap',
                        help='bag storage (default mcap)')
    parser.add_argument('--encoding', choices=('mono8', 'bgr8'), default='mono8',
                        help='image encoding (default mono8)')
    parser.add_argument('--workers', type=int, default=None, metavar='N',
                        help='rendering processes (0: none; default: CPU count, at most 4)')
    parser.add_argument('--preview', metavar='DIR', default=None,
                        help='also write preview PNGs of the renderer to DIR')
    parser.add_argument('--nuisances', default='all', metavar='LIST',
                        help="the rig's nuisances: all (default), none, or a list such as "
                             "folds,led or all,-mount (folds, twist, mount, led, press)")
    from inflasense_sim.faults import FAULTS
    parser.add_argument('--fault', default='', metavar='NAME',
                        help='an unseen condition, never in training data, from --fault-at on: '
                             f'{" | ".join(FAULTS)} (default: none)')
    parser.add_argument('--fault-at', type=float, default=0.0, metavar='S',
                        help='time of the run (s) from which the fault is on (default 0)')
    parser.add_argument('--lid-layout', choices=('paper', 'dense'), default='dense',
                        help='how the lid is painted: densely where the cut-outs keep it in '
                             "view (default; see inflasense lidfit), or as the paper's lid")
    parser.add_argument('--no-progress', action='store_true', help='no progress bar')


def main(args: argparse.Namespace) -> int:
    from inflasense_sim.dataset import GenerateSpec, generate
    spec = GenerateSpec(scenario=args.scenario, frames=args.frames, seed=args.seed,
                        rate_hz=args.rate, storage=args.storage, encoding=args.encoding,
                        nuisances=args.nuisances, fault=args.fault,
                        fault_at_s=args.fault_at, lid_layout=args.lid_layout)
    spec.validate()
    if args.workers is not None and args.workers < 0:
        from inflasense_sim.dataset import GenerateError
        raise GenerateError(f'--workers must be >= 0, got {args.workers}')
    res = generate(args.output, spec, workers=args.workers, progress=not args.no_progress)
    counts = ', '.join(f'{t} {n}' for t, n in res['counts'].items())
    print(f"wrote {res['path']}: {spec.frames} frames of scenario {spec.scenario} "
          f"(seed {spec.seed}, nuisances {res['meta']['nuisances']}"
          f"{f', fault {spec.fault} from {spec.fault_at_s:g} s' if spec.fault else ''}"
          f", {spec.lid_layout} lid, "
          f"{spec.duration_s:.1f} s simulated) in {res['seconds']:.1f} s, "
          f"{res['frames_per_s']:.0f} frames/s")
    print(f'messages: {counts}')
    if args.preview:
        from inflasense_sim.camera_model import FisheyeRenderer
        from inflasense_sim.preview import write_preview
        # its default grid: plant states at 10..70 mm elongation, 0, 15 and 30 mm lateral
        paths = write_preview(args.preview, seed=spec.seed,
                              renderer=FisheyeRenderer(seed=spec.seed,
                                                       lid_layout=spec.lid_layout))
        print(f'preview: {len(paths)} files in {args.preview}')
    sys.stdout.flush()
    return 0
