"""The real ``sim-collect`` profile: its params file and nodes run together and stop cleanly."""
from __future__ import annotations

import re
import signal

import pytest
from conftest import wait_until

from inflasense_bringup.profiles import get_profile, missing_modules

pytestmark = pytest.mark.graph

START_S = 60.0  # five nodes, one rendering images, on a loaded 2-core machine


def test_sim_collect_publishes_the_sensor_topics_and_stops_cleanly(procs, probe):
    profile = get_profile('sim-collect')
    missing = missing_modules(profile.nodes)
    if missing:
        pytest.skip(f'nodes not written yet: {missing}')
    from geometry_msgs.msg import PoseStamped
    from sensor_msgs.msg import Image, Range

    from inflasense_common.contract import qos
    for topic, cls in (('/features', Image), ('/tof/range', Range), ('/mocap/pose', PoseStamped)):
        probe.subscribe(topic, cls, qos(topic))
    p = procs.cli('launch', 'sim-collect')
    wait_until(lambda: all(probe.count(t) >= 3 for t in ('/features', '/tof/range',
                                                          '/mocap/pose')),
               START_S, lambda: f'the sensor topics; got:\n{p.output[-3000:]}')
    pids = [int(x) for x in re.findall(r'\[launch\] started \S+ \(pid (\d+)\)', p.output)]
    assert len(pids) == len(profile.nodes)
    assert not re.search(r'\[launch\] \S+ (exited|finished)', p.output), p.output[-3000:]
    p.signal(signal.SIGINT)
    assert p.popen.wait(30) == 0, p.output[-3000:]
    assert any(ln.startswith('[launch] done (received SIGINT): every process stopped cleanly')
               for ln in p.lines), p.output[-3000:]
