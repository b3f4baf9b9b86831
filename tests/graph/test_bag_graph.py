"""record and play between real processes: every message, in order, bit-identical; clean stops.

Publishers are ``python -m inflasense_analysis.bench_record publish`` (message ``i`` is a pure
function of its kind and ``i``); bags are read back by the ``mcap`` package or python's sqlite3.
"""
from __future__ import annotations

import signal
import sys

import pytest
import yaml
from conftest import FIXTURES, wait_until
from helpers.bag_readers import all_same_cdr, read_independently, write_bag_with_uninstalled_type
from rclpy.serialization import deserialize_message

from inflasense_analysis.bench_record import KINDS, make_message
from inflasense_bag.bagio import BagReader, BagWriter, message_class, serialize

pytestmark = pytest.mark.graph

PUB = [sys.executable, '-m', 'inflasense_analysis.bench_record', 'publish']


def publisher(procs, topic, kind, count=0, rate=100.0, duration=0.0, subs=1):
    """The test publisher; it starts once ``subs`` subscribers have matched."""
    return procs.start([*PUB, '--topic', topic, '--kind', kind, '--rate', str(rate),
                        '--count', str(count), '--duration', str(duration),
                        '--wait-subscribers', str(subs)], name=f'pub {topic}')


def finish(proc, timeout=30.0):
    wait_until(lambda: proc.popen.poll() is not None, timeout, f'{proc.name} to exit')
    proc._t.join(2)
    return proc.popen.returncode


@pytest.mark.parametrize('storage', ['mcap', 'sqlite3'])
def test_record_round_trip_every_message_in_order_bit_identical(procs, probe, tmp_path,
                                                                 storage):
    from sensor_msgs.msg import Image
    from std_msgs.msg import String
    bag = tmp_path / 'bag'
    # what DDS delivers, byte for byte, to an independent raw subscriber
    probe.subscribe('/rt/string', String, qos=100, raw=True)
    probe.subscribe('/rt/image', Image, qos=100, raw=True)
    rec = procs.cli('record', '-o', str(bag), '-s', storage, '/rt/string', '/rt/image')
    rec.wait_for_output('Recording to', 20)
    n_str, n_img = 100, 40
    pubs = [publisher(procs, '/rt/string', 'string', n_str, subs=2),
            publisher(procs, '/rt/image', 'image', n_img, subs=2)]
    for p in pubs:
        assert finish(p, 60) == 0, p.output
    rec.signal(signal.SIGINT)
    assert finish(rec) == 0, rec.output
    assert rec.lines[-1].startswith(f'Recorded {n_str + n_img} messages on 2 topics'), rec.output
    assert '/rt/image: 40' in rec.lines[-1] and '/rt/string: 100' in rec.lines[-1]
    got = read_independently(bag, storage)
    for topic, kind, n in (('/rt/string', 'string', n_str), ('/rt/image', 'image', n_img)):
        data = [d for t, _, d in got if t == topic]
        assert data == probe.messages(topic), topic
        # (rclpy leaves CDR alignment padding uninitialized: compare values, not re-serialized
        # bytes, with what was sent)
        cls = message_class(KINDS[kind])
        assert [deserialize_message(d, cls) for d in data] == \
            [make_message(kind, i) for i in range(n)], topic
    assert [ts for _, ts, _ in got] == sorted(ts for _, ts, _ in got)
    meta = yaml.safe_load((bag / 'metadata.yaml').read_text())['rosbag2_bagfile_information']
    assert meta['version'] == 9 and meta['storage_identifier'] == storage
    assert meta['message_count'] == n_str + n_img
    for t in meta['topics_with_message_count']:
        offered = t['topic_metadata']['offered_qos_profiles']
        assert offered and offered[0]['reliability'] == 'reliable'


@pytest.mark.parametrize('sig', [signal.SIGINT, signal.SIGTERM])
def test_recorder_stopped_mid_stream_leaves_a_complete_bag(procs, probe, tmp_path, sig):
    from std_msgs.msg import String
    bag = tmp_path / 'bag'
    probe.subscribe('/mid/string', String)
    rec = procs.cli('record', '-o', str(bag), '/mid/string', '/mid/pose')
    rec.wait_for_output('Recording to', 20)
    publisher(procs, '/mid/string', 'string', 0, 100.0, 30.0)
    publisher(procs, '/mid/pose', 'pose', 0, 200.0, 30.0)
    for t in ('/mid/string', '/mid/pose'):
        rec.wait_for_output(f"Subscribed to topic '{t}'", 30)
    n0 = probe.count('/mid/string')
    wait_until(lambda: probe.count('/mid/string') >= n0 + 100, 30, 'a second of stream')
    rec.signal(sig)
    assert finish(rec) == 0, rec.output
    assert rec.lines[-1].startswith('Recorded '), rec.output
    with BagReader(bag) as r:
        assert r.warnings == []
        counts = {t: n for t, (_, n) in r.topics.items()}
    meta = yaml.safe_load((bag / 'metadata.yaml').read_text())['rosbag2_bagfile_information']
    assert {t['topic_metadata']['name']: t['message_count']
            for t in meta['topics_with_message_count']} == counts
    got = read_independently(bag, 'mcap')
    assert len(got) == meta['message_count'] == sum(counts.values())
    assert counts['/mid/string'] > 0 and counts['/mid/pose'] > 0
    assert meta['duration']['nanoseconds'] == got[-1][1] - got[0][1]
    # reliable and in order: one contiguous run of the publisher's messages
    first = [d for t, _, d in got if t == '/mid/string']
    idx = [int(deserialize_message(d, String).data.split()[1]) for d in first]
    assert idx == list(range(idx[0], idx[0] + len(idx)))


def _write_bag(path, storage, n=60):
    with BagWriter(path, storage=storage) as w:
        w.add_topic('/pb/string', KINDS['string'])
        w.add_topic('/pb/pose', KINDS['pose'])
        for i in range(n):
            w.write('/pb/string', 1_000_000_000 + i * 10_000_000,
                    serialize(make_message('string', i)))
            w.write('/pb/pose', 1_000_000_000 + i * 10_000_000 + 5_000_000,
                    serialize(make_message('pose', i)))


@pytest.mark.parametrize('storage', ['mcap', 'sqlite3'])
def test_play_delivers_every_message_first_included_bit_identical(procs, probe, tmp_path,
                                                                    storage):
    from geometry_msgs.msg import PoseStamped
    from std_msgs.msg import String
    bag = tmp_path / 'bag'
    _write_bag(bag, storage)
    probe.subscribe('/pb/string', String, qos=1000, raw=True)
    probe.subscribe('/pb/pose', PoseStamped, qos=1000, raw=True)
    # (without --wait-subscribers the player waits for the graph to settle, which a loaded
    # machine can outlast; the test wants certainty)
    play = procs.cli('play', str(bag), '--wait-subscribers', '1')
    assert finish(play, 60) == 0, play.output
    assert 'Published 120 messages' in play.output
    assert '/pb/string: 60 published' in play.output
    wait_until(lambda: probe.count('/pb/pose') == 60, 10,
               lambda: f'all poses (got {probe.count("/pb/pose")}); play said:\n{play.output}')
    with BagReader(bag) as r:
        for t in ('/pb/string', '/pb/pose'):
            assert all_same_cdr(probe.messages(t), [m.data for m in r.messages([t])]), t
    # the original timing: 60 messages 10 ms apart take ~0.6 s
    ts = [t for t, _ in probe.received['/pb/string']]
    assert 0.3 < ts[-1] - ts[0] < 3.0


@pytest.mark.parametrize('bag', ['talker_mcap', 'talker_sqlite3', 'cdr_test_mcap',
                                 'cdr_test_sqlite3'])
def test_real_fixtures_play_every_message(procs, probe, bag):
    with BagReader(FIXTURES / bag) as r:
        expected = {t: [m.data for m in r.messages([t])] for t in r.topics}
        for t, (msgtype, _) in r.topics.items():
            probe.subscribe(t, message_class(msgtype), qos=1000, raw=True)
    play = procs.cli('play', str(FIXTURES / bag), '--rate', '5', '--wait-subscribers', '1')
    assert finish(play, 60) == 0, play.output
    total = sum(len(v) for v in expected.values())
    assert total == (20 if bag.startswith('talker') else 7)
    assert f'Published {total} messages' in play.output
    for t, data in expected.items():
        wait_until(lambda t=t, n=len(data): probe.count(t) >= n, 10,
                   lambda t=t: f'{t} from {bag} (got {probe.count(t)}); play said:\n{play.output}')
        got = probe.messages(t)
        if t == '/parameter_events':  # the player's own node announces its parameters there
            from rcl_interfaces.msg import ParameterEvent
            got = [d for d in got if not deserialize_message(d, ParameterEvent).node.startswith(
                '/inflasense_player')]
        assert all_same_cdr(got, data), t


def test_play_a_real_bag_into_record_reproduces_it(procs, tmp_path):
    bag = tmp_path / 'copy'
    rec = procs.cli('record', '-o', str(bag), '/array_topic', '/test_topic')
    rec.wait_for_output('Recording to', 20)
    play = procs.cli('play', str(FIXTURES / 'cdr_test_mcap'), '--wait-subscribers', '1')
    assert finish(play, 60) == 0, play.output
    wait_until(lambda: 'Subscribed' in rec.output, 5, 'recorder subscribed')
    rec.signal(signal.SIGINT)
    assert finish(rec) == 0, rec.output
    assert rec.lines[-1].startswith('Recorded 7 messages on 2 topics'), rec.output
    with BagReader(FIXTURES / 'cdr_test_mcap') as a, BagReader(bag) as b:
        assert b.topics == a.topics
        for t in a.topics:
            assert all_same_cdr([m.data for m in b.messages([t])],
                                [m.data for m in a.messages([t])])


def test_record_all_picks_up_topics_that_appear_later(procs, tmp_path):
    bag = tmp_path / 'all'
    rec = procs.cli('record', '-o', str(bag), '-a', '-x', '^/(rosout|parameter_events)$')
    rec.wait_for_output('Recording to', 20)
    p = publisher(procs, '/late/string', 'string', 30)
    assert finish(p, 60) == 0, p.output
    rec.signal(signal.SIGINT)
    assert finish(rec) == 0, rec.output
    with BagReader(bag) as r:
        assert r.topics == {'/late/string': ('std_msgs/msg/String', 30)}


def test_play_start_offset_rate_and_topic_selection(procs, probe, tmp_path):
    from geometry_msgs.msg import PoseStamped
    from std_msgs.msg import String
    bag = tmp_path / 'bag'
    _write_bag(bag, 'mcap')
    probe.subscribe('/pb/string', String, qos=1000)
    probe.subscribe('/pb/pose', PoseStamped, qos=1000)
    play = procs.cli('play', str(bag), '--topics', '/pb/string', '--start-offset', '0.3',
                     '--rate', '2', '--wait-subscribers', '1')
    assert finish(play, 60) == 0, play.output
    assert 'Published 30 messages' in play.output and '/pb/pose' not in play.output
    wait_until(lambda: probe.count('/pb/string') == 30, 10, 'the last 30 strings')
    assert [m.data for m in probe.messages('/pb/string')] == \
        [f'message {i}' for i in range(30, 60)]
    ts = [t for t, _ in probe.received['/pb/string']]
    assert ts[-1] - ts[0] < 0.29 / 2 + 1.0  # 29 intervals of 10 ms at rate 2, with slack
    assert probe.count('/pb/pose') == 0


def test_play_bag_in_a_process_that_has_rclpy_and_a_node_of_its_own(probe, tmp_path):
    """play_bag as evaluate calls it: in-process, next to the caller's initialized rclpy."""
    import rclpy
    from std_msgs.msg import String

    from inflasense_bag.player import play_bag
    bag = tmp_path / 'bag'
    _write_bag(bag, 'sqlite3', n=20)
    probe.subscribe('/pb/string', String, qos=1000)
    rclpy.init()
    try:
        node = rclpy.create_node('caller_node')
        result = play_bag(bag, rate=4.0, topics=['/pb/string'], wait_subscribers=1)
        assert node.context.ok()  # the caller's rclpy is untouched
        node.destroy_node()
    finally:
        rclpy.try_shutdown()
    assert result.published == {'/pb/string': 20} and result.matched['/pb/string'] >= 1
    wait_until(lambda: probe.count('/pb/string') == 20, 10, 'all 20 strings')
    assert [m.data for m in probe.messages('/pb/string')] == [f'message {i}' for i in range(20)]


@pytest.mark.parametrize('limit', [('-d', '4'), ('-b', '2000000')])
def test_record_stops_by_itself_at_its_duration_or_size(procs, tmp_path, limit):
    bag = tmp_path / 'bag'
    publisher(procs, '/lim/image', 'image', 0, 50.0, 60.0, subs=0).wait_for_output(
        'publishing', 30)
    rec = procs.cli('record', '-o', str(bag), *limit, '/lim/image')
    assert finish(rec, 60) == 0, rec.output
    assert rec.lines[-1].startswith('Recorded '), rec.output
    with BagReader(bag) as r:
        n = r.topics['/lim/image'][1]
        assert r.warnings == [] and n > 0
        if limit[0] == '-b':
            # it stops at the first message that reaches the size
            assert sum(len(m.data) for m in r.messages()) >= 2_000_000
            assert n == 2_000_000 // 307_248 + 1
        else:
            assert r.duration_ns < 4e9


def test_play_names_the_topic_whose_type_cannot_be_loaded(procs, probe, tmp_path):
    from std_msgs.msg import String
    bag = tmp_path / 'bag'
    write_bag_with_uninstalled_type(bag)
    probe.subscribe('/s', String, qos=1000)
    play = procs.cli('play', str(bag), '--wait-subscribers', '1', '--topics', '/s', '/tf')
    assert finish(play, 60) == 1, play.output
    assert '/s: 3 published' in play.output
    assert '/tf: 3 NOT published: message type tf2_msgs/msg/TFMessage is not installed' \
        in play.output
    wait_until(lambda: probe.count('/s') == 3, 10, 'the 3 strings')


def test_record_adapts_qos_to_the_offers(procs, probe, tmp_path):
    """A transient-local publisher's history reaches a recorder started later; a best-effort
    publisher is recorded best effort; both offers land in the metadata."""
    from rclpy.qos import qos_profile_sensor_data
    from std_msgs.msg import String
    bag = tmp_path / 'bag'
    tl = procs.start([*PUB, '--topic', '/qos/latched', '--kind', 'string', '--count', '5',
                      '--transient-local', '--linger', '60'], name='latched')
    tl.wait_for_output('published 5', 30)
    be = procs.start([*PUB, '--topic', '/qos/be', '--kind', 'string', '--rate', '100',
                      '--duration', '60', '--best-effort'], name='best effort')
    be.wait_for_output('publishing', 30)
    probe.subscribe('/qos/be', String, qos=qos_profile_sensor_data)
    rec = procs.cli('record', '-o', str(bag), '/qos/latched', '/qos/be')
    rec.wait_for_output("Subscribed to topic '/qos/latched' (std_msgs/msg/String, reliable, "
                        "transient local)", 30)
    rec.wait_for_output("Subscribed to topic '/qos/be' (std_msgs/msg/String, best effort)", 30)
    n0 = probe.count('/qos/be')
    wait_until(lambda: probe.count('/qos/be') >= n0 + 50, 30, 'half a second of /qos/be')
    rec.signal(signal.SIGINT)
    assert finish(rec) == 0, rec.output
    with BagReader(bag) as r:
        latched = [deserialize_message(m.data, String).data for m in r.messages(['/qos/latched'])]
        assert latched == [f'message {i}' for i in range(5)]
        assert r.topics['/qos/be'][1] > 0
    meta = yaml.safe_load((bag / 'metadata.yaml').read_text())['rosbag2_bagfile_information']
    offered = {t['topic_metadata']['name']: t['topic_metadata']['offered_qos_profiles'][0]
               for t in meta['topics_with_message_count']}
    assert offered['/qos/latched']['durability'] == 'transient_local'
    assert offered['/qos/latched']['reliability'] == 'reliable'
    assert offered['/qos/be']['reliability'] == 'best_effort'


def test_record_to_bag_as_a_library_in_a_thread(procs, tmp_path):
    import threading

    from inflasense_bag.recorder import record_to_bag
    bag = tmp_path / 'lib'
    stop = threading.Event()
    lines: list[str] = []
    out: dict = {}
    t = threading.Thread(target=lambda: out.update(r=record_to_bag(
        bag, ['/lib/string'], stop=stop, log=lines.append)))
    t.start()
    try:
        p = publisher(procs, '/lib/string', 'string', 25)
        assert finish(p, 60) == 0, p.output
    finally:
        stop.set()
        t.join(30)
    result = out['r']
    assert result.counts == {'/lib/string': 25} and result.total == 25
    assert result.summary().startswith(f'Recorded 25 messages on 1 topics to {bag}')
    assert any("Subscribed to topic '/lib/string'" in ln for ln in lines)
    with BagReader(bag) as r:
        assert r.topics == {'/lib/string': ('std_msgs/msg/String', 25)}


def test_play_loop_until_sigterm(procs, probe, tmp_path):
    from std_msgs.msg import String
    bag = tmp_path / 'bag'
    _write_bag(bag, 'mcap', n=10)
    probe.subscribe('/pb/string', String, qos=1000)
    play = procs.cli('play', str(bag), '--loop', '--topics', '/pb/string',
                     '--wait-subscribers', '1')
    wait_until(lambda: probe.count('/pb/string') >= 25, 30, 'two and a half loops')
    play.signal(signal.SIGTERM)
    assert finish(play, 30) == 0, play.output
    assert '(stopped)' in play.output
    got = [m.data for m in probe.messages('/pb/string')]
    assert got[:20] == [f'message {i}' for i in range(10)] * 2
