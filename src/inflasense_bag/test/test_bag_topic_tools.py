"""topic_tools: echo formatting as ros2 topic echo prints it, hz statistics, topic selection."""
from __future__ import annotations

import math

import numpy as np
import pytest
import yaml

from inflasense_bag.topic_tools import (
    FieldError,
    HzStats,
    adapt_qos,
    echo_text,
    get_field,
    select_topics,
    to_plain,
)
from inflasense_common.errors import InflasenseError


def _image(n: int = 307200):
    from sensor_msgs.msg import Image
    m = Image(height=480, width=n // 480, encoding='mono8', step=n // 480)
    m.header.frame_id = 'inflasense_camera'
    m.data = bytes(range(256)) * (n // 256) + bytes(n % 256)
    return m


def test_echo_is_a_yaml_document_in_field_order_ending_in_dashes():
    text = echo_text(_image())
    assert text.endswith('\n---\n')
    doc = yaml.safe_load(text[:-4])
    assert list(doc) == ['header', 'height', 'width', 'encoding', 'is_bigendian', 'step', 'data']
    assert doc['header'] == {'stamp': {'sec': 0, 'nanosec': 0}, 'frame_id': 'inflasense_camera'}
    # ros2's default truncate length: 128 elements, then '...'
    assert doc['data'][:3] == [0, 1, 2] and len(doc['data']) == 129 and doc['data'][-1] == '...'


def test_no_arr_and_truncate_length_as_ros2():
    doc = yaml.safe_load(echo_text(_image(), no_arr=True)[:-4])
    assert doc['data'] == '<sequence type: uint8, length: 307200>'
    doc = yaml.safe_load(echo_text(_image(), truncate_length=3)[:-4])
    assert doc['data'] == [0, 1, 2, '...'] and doc['encoding'] == 'mon...'
    doc = yaml.safe_load(echo_text(_image(1000), truncate_length=None)[:-4])
    assert doc['data'] == list(np.frombuffer(_image(1000).data, np.uint8))
    from test_msgs.msg import Arrays, BoundedSequences
    doc = yaml.safe_load(echo_text(Arrays(), no_arr=True)[:-4])
    assert doc['int32_values'] == '<array type: int32[3]>'
    b = BoundedSequences()
    b.int16_values = [1, 2]
    assert yaml.safe_load(echo_text(b, no_arr=True)[:-4])['int16_values'] == \
        '<sequence type: int16[3], length: 2>'


def test_fixed_arrays_and_floats_become_plain_values():
    from test_msgs.msg import Arrays
    a = Arrays()
    a.float32_values = [0.5, -1.25, 3.0]
    a.string_values = ['x', 'yy', 'zzz']
    plain = to_plain(a)
    assert plain['float32_values'] == [0.5, -1.25, 3.0]
    assert all(type(v) is float for v in plain['float32_values'])
    assert plain['string_values'] == ['x', 'yy', 'zzz']
    assert len(plain['basic_types_values']) == 3
    assert 'int32_value' in plain['basic_types_values'][0]
    nan = to_plain(a, truncate_length=None)
    assert not any(isinstance(v, float) and math.isnan(v) for v in nan['float64_values'])


def test_field_access_and_errors_name_the_field():
    m = _image(960)
    assert get_field(m, 'header.frame_id') == 'inflasense_camera'
    assert get_field(m, 'data.2') == 2
    assert echo_text(m, field='height') == '480\n---\n'
    assert echo_text(m, field='header.stamp') == 'sec: 0\nnanosec: 0\n---\n'
    with pytest.raises(FieldError, match=r"'header\.nope'.*header has no field 'nope'"):
        get_field(m, 'header.nope')
    with pytest.raises(FieldError, match="'height.x'"):
        get_field(m, 'height.x')
    with pytest.raises(FieldError, match='out of range'):
        get_field(m, 'data.5000')


def test_csv_line_is_the_leaves_in_order():
    from std_msgs.msg import Float32MultiArray
    m = Float32MultiArray()
    m.data = [0.25, 0.5]
    assert echo_text(m, csv=True) == '0,0.25,0.5\n'


def test_hz_statistics_match_numpy_and_ros2_format():
    rng = np.random.default_rng(1)
    t = np.cumsum(0.01 + 0.001 * rng.standard_normal(300))
    s = HzStats(window=100)
    assert s.report() == 'no new messages'
    for v in t:
        s.add(float(v))
    rate, lo, hi, std, n = s.stats()
    d = np.diff(t)[-100:]
    assert n == 101
    assert rate == pytest.approx(1 / d.mean())
    assert (lo, hi) == (pytest.approx(d.min()), pytest.approx(d.max()))
    assert std == pytest.approx(d.std())
    first, second = s.report().split('\n')
    assert first == f'average rate: {1 / d.mean():.3f}'
    assert second == (f'\tmin: {d.min():.3f}s max: {d.max():.3f}s '
                      f'std dev: {d.std():.5f}s window: 101')
    assert s.report() == 'no new messages'
    with pytest.raises(ValueError):
        HzStats(window=0)


def test_select_topics_follows_ros2_bag_record_rules():
    avail = ['/camera/image_raw', '/camera/camera_info', '/mocap/pose', '/rosout']
    assert select_topics(avail, topics=['/mocap/pose']) == ['/mocap/pose']
    assert select_topics(avail, all_topics=True, exclude='^/camera') == ['/mocap/pose',
                                                                         '/rosout']
    assert select_topics(avail, regex='camera', exclude='info') == ['/camera/image_raw']
    assert select_topics(avail, topics=['/camera/camera_info'], regex='pose',
                         exclude='camera') == ['/camera/camera_info', '/mocap/pose']
    with pytest.raises(InflasenseError, match='regular expression'):
        select_topics(avail, regex='(')


def test_adapt_qos_takes_the_least_strict_offer():
    assert adapt_qos([(True, True), (True, True)]) == (True, True)
    assert adapt_qos([(True, True), (False, True)]) == (False, True)
    assert adapt_qos([(True, False), (True, True)]) == (True, False)
    assert adapt_qos([]) == (True, False)


def test_fast_acks_profile_only_when_the_user_has_none(monkeypatch):
    import os
    import xml.etree.ElementTree as ET

    from inflasense_bag.player import use_fast_acks
    before = {v: os.environ.get(v) for v in ('FASTRTPS_DEFAULT_PROFILES_FILE',
                                             'FASTDDS_DEFAULT_PROFILES_FILE')}
    # set (empty: no profiles file), not deleted: monkeypatch then removes what use_fast_acks
    # writes, and later tests' processes do not inherit a path to a file this test deletes
    monkeypatch.setenv('FASTRTPS_DEFAULT_PROFILES_FILE', '')
    monkeypatch.setenv('FASTDDS_DEFAULT_PROFILES_FILE', '')
    monkeypatch.delenv('RMW_IMPLEMENTATION', raising=False)
    assert use_fast_acks()
    path = os.environ['FASTRTPS_DEFAULT_PROFILES_FILE']
    ns = '{http://www.eprosima.com/XMLSchemas/fastRTPS_Profiles}'
    period = ET.parse(path).getroot().find(f'{ns}data_writer/{ns}times/{ns}heartbeatPeriod')
    assert period.find(f'{ns}nanosec').text == '50000000'
    monkeypatch.setenv('FASTRTPS_DEFAULT_PROFILES_FILE', '/users/own.xml')
    assert not use_fast_acks()
    assert os.environ['FASTRTPS_DEFAULT_PROFILES_FILE'] == '/users/own.xml'
    os.unlink(path)
    monkeypatch.undo()          # what the tests after this one see
    assert {v: os.environ.get(v) for v in before} == before
