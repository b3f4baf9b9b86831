"""Evaluate the camera estimate by replaying a bag through the real nodes.

Starts features_node and estimator_node as processes, plays the bag's images into them with the
recorded timing (--rate scales it), matches every estimate to the bag's ground truth by stamp,
and prints RMSE x, y, z (mm), the maximum error, frames estimated (a missing estimate is
reported) and the latency image -> estimate (p50, p99). With --tof-calibration the calibrated
ToF z is compared on the undisturbed and the laterally disturbed part (the paper's Fig. 5). A
closed-loop control bag (/elongation/setpoint) also gets the control figures, and needs no
--model: the estimates recorded in it are used.
"""
from __future__ import annotations

import argparse
import sys
from typing import Any

from inflasense_common.errors import InflasenseError

from ..argtypes import positive


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument('bag', metavar='BAG', help='bag with images and /mocap/pose')
    parser.add_argument('--model', metavar='MODEL', help='model file (from inflasense train)')
    parser.add_argument('--report', metavar='DIR', help='write PNG plots into DIR')
    parser.add_argument('--json', metavar='FILE', help='write the figures as JSON')
    parser.add_argument('--tof-calibration', metavar='CAL',
                        help='ToF calibration (from `inflasense tof calibrate`) to compare with')
    parser.add_argument('--rate', type=positive, default=1.0,
                        help='playback rate factor on the recorded timing (1.0)')
    parser.add_argument('--lid-pattern', metavar='YAML',
                        help="the lid's painted dots (lid_pattern.yaml beside a generated bag): "
                             'estimator_node fits the lid to them (a slower '
                             'replay; docs/estimator.md)')
    parser.add_argument('--undisturbed', type=positive, metavar='S',
                        help='seconds from the start without lateral motion (default: the '
                             "bag's scenario metadata; 19 s for a lateral run)")


def _control(bag: str, report: str | None) -> dict[str, Any]:
    from inflasense_analysis.control_report import control_report
    res = control_report(bag, out_dir=report)
    return {k: v for k, v in res.items() if isinstance(v, (int, float, str)) or v is None}


def main(args: argparse.Namespace) -> int:
    from inflasense_analysis import evaluation as ev
    from inflasense_analysis.eval_report import write_report, write_shape_report
    from inflasense_analysis.replay import replay
    from inflasense_bag.bagio import require_topics
    from inflasense_estimator.dataset import IMAGE_TOPIC, TRUTH_TOPIC
    from inflasense_estimator.lidfit import LidPattern, require_shape_head
    from inflasense_estimator.model import PositionModel

    bag = args.bag
    topics, t0 = ev.bag_topics(bag)
    is_control = topics.get(ev.SETPOINT_TOPIC, ('', 0))[1] > 0
    split = args.undisturbed if args.undisturbed is not None else ev.undisturbed_span_s(bag)
    result: dict[str, Any] = {'bag': str(bag), 'undisturbed_s': split}
    camera = tof = shape = None
    cal = None
    if args.tof_calibration:
        from inflasense_tof.calibration import TofCalibration
        cal = TofCalibration.load(args.tof_calibration)
    if args.lid_pattern:
        LidPattern.load(args.lid_pattern)            # a bad file: one line, before the nodes
        if not args.model:
            raise InflasenseError('--lid-pattern goes with --model (the replay fits the lid)')
    if args.model:
        model = PositionModel.load(args.model)
        require_topics(bag, topics, [IMAGE_TOPIC, TRUTH_TOPIC])
        result['model'] = str(args.model)
        result['S'] = model.S
        if args.lid_pattern:
            require_shape_head(model, args.model, '--lid-pattern')
            result['lid_pattern'] = str(args.lid_pattern)
        rep = replay(bag, args.model, model.S, rate=args.rate, lid_pattern=args.lid_pattern,
                     log=lambda m: print(m, file=sys.stderr))
        camera = ev.camera_eval(bag, rep.stamps_ns, rep.estimates, rep.latency_ms,
                                rep.duration_s)
        shape = ev.shape_eval(bag, rep.stamps_ns, rep.extra, model.meta.get('train_range_mm'))
    elif is_control and topics.get(ev.ESTIMATE_TOPIC, ('', 0))[1] > 0:
        t, p = ev.read_stamped(bag, ev.ESTIMATE_TOPIC)
        camera = ev.camera_eval(bag, t, dict(zip(t.tolist(), p, strict=True)), [])
    elif not is_control:
        raise InflasenseError(f'{bag}: --model is required (the bag is not a control recording '
                       'with /estimate/position)')
    if camera is not None:
        result['camera'] = camera.summary(t0, split)
    if shape is not None:
        result.update(shape.summary())
    if cal is not None:
        tof = ev.tof_eval(bag, cal, split)
        result['tof'] = tof.summary
        result['tof_calibration'] = str(args.tof_calibration)
    if is_control:
        result['control'] = _control(bag, args.report)
    print(ev.format_table(result))
    if args.report:
        files = write_report(args.report, camera, tof, t0, split)
        if shape is not None:
            files += write_shape_report(args.report, shape, t0)
        for f in files:
            print(f'wrote {f}')
    if args.json:
        ev.write_json(args.json, ev.flatten_for_json(result))
        print(f'wrote {args.json}')
    return 0
