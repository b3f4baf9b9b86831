"""GraphNode: the graph's publishers and subscriptions carry no default event handlers."""
from __future__ import annotations

import pytest

rclpy = pytest.importorskip('rclpy')


@pytest.fixture
def context():
    ctx = rclpy.Context()
    rclpy.init(context=ctx)
    yield ctx
    rclpy.try_shutdown(context=ctx)


def test_no_default_event_handlers_unless_asked_for(context):
    from diagnostic_msgs.msg import DiagnosticArray as Msg
    from rclpy.event_handler import PublisherEventCallbacks, SubscriptionEventCallbacks
    from rclpy.node import Node

    from inflasense_common.graph_node import GraphNode

    plain = Node('plain', context=context)
    node = GraphNode('graph', context=context)
    try:
        # rclpy's defaults (incompatible QoS, and incompatible type where the RMW has it)
        n_pub = len(plain.create_publisher(Msg, 'a', 1).event_handlers)
        n_sub = len(plain.create_subscription(Msg, 'a', lambda m: None, 1).event_handlers)
        assert n_pub >= 1 and n_sub >= 1
        assert node.create_publisher(Msg, 'a', 1).event_handlers == []
        assert node.create_subscription(Msg, 'a', lambda m: None, 1).event_handlers == []
        asked = node.create_publisher(
            Msg, 'b', 1, event_callbacks=PublisherEventCallbacks(matched=lambda e: None))
        assert len(asked.event_handlers) == n_pub + 1    # the matched handler, and the defaults
        sub = node.create_subscription(
            Msg, 'b', lambda m: None, 1,
            event_callbacks=SubscriptionEventCallbacks(matched=lambda e: None,
                                                       use_default_callbacks=False))
        assert len(sub.event_handlers) == 1
    finally:
        node.destroy_node()
        plain.destroy_node()
