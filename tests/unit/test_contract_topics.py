"""The topic contract against what reads it: the architecture's topic table, the message
packages, the recorder's default topics."""
from __future__ import annotations

from conftest import ROOT

from inflasense_common.contract import IMAGE_TOPICS, RECORD_TOPICS, TOPICS


def _topic_table() -> dict[str, list[str]]:
    """topic -> the cells of its row in docs/architecture.md's topic table."""
    rows: dict[str, list[str]] = {}
    for line in (ROOT / 'docs/architecture.md').read_text().splitlines():
        cells = [c.strip() for c in line.strip().strip('|').split('|')]
        if len(cells) == 6 and cells[0].startswith('/'):
            rows[cells[0]] = cells
    return rows


def test_every_contract_topic_is_in_the_architecture_table_with_its_type_and_depth():
    rows = _topic_table()
    for name, t in TOPICS.items():
        assert name in rows, f'{name} missing from the topic table of docs/architecture.md'
        _, typ, _, _, depth, _ = rows[name]
        assert typ == t.type, name
        assert int(depth.split(',')[0]) == t.depth, name


def test_every_contract_type_is_a_message_of_the_installed_packages():
    from inflasense_bag.bagio import message_class
    for name, t in TOPICS.items():
        assert message_class(t.type).__name__ == t.type.rsplit('/', 1)[1], name


def test_the_recorder_takes_every_contract_topic_but_the_images():
    assert set(RECORD_TOPICS) | set(IMAGE_TOPICS) == set(TOPICS)
    for name in ('/mocap/shape', '/estimate/pose', '/estimate/shape', '/estimate/quality'):
        assert name in RECORD_TOPICS
    assert TOPICS['/mocap/shape'].depth == TOPICS['/mocap/pose'].depth
    assert all(TOPICS[n].depth == TOPICS['/estimate/position'].depth
               for n in ('/estimate/pose', '/estimate/shape', '/estimate/quality'))
