"""The base class of the graph's nodes: an rclpy Node whose publishers and subscriptions carry no
middleware event handlers unless asked for.

By default rclpy gives every publisher and subscription two event handlers (incompatible QoS,
incompatible type), each logging a warning. Each handler is one more entity that the Python
executor adds to its wait set, and checks, at every wake. A node wakes hundreds of times per
second of sim time (every /clock tick, every sensor message), so in lockstep this bookkeeping is
a large part of what each node spends per message, and the closed loop's real-time factor
(``inflasense launch sim --duration S`` logs it) rises without it.

Nothing is left unreported by it. Both endpoints of an incompatible pair get the event, so a
tool or a user's node with rclpy's defaults still warns; between two of the graph's own nodes
the QoS is fixed by the topic contract (``inflasense_common.contract``), which the tests check.
A caller that wants an event passes ``event_callbacks`` as with rclpy.
"""
from __future__ import annotations

from typing import Any

from rclpy.event_handler import PublisherEventCallbacks, SubscriptionEventCallbacks
from rclpy.node import Node


class GraphNode(Node):
    """:class:`rclpy.node.Node` without rclpy's default event handlers (see the module)."""

    def create_publisher(self, *args: Any, **kwargs: Any) -> Any:
        kwargs.setdefault('event_callbacks',
                          PublisherEventCallbacks(use_default_callbacks=False))
        return super().create_publisher(*args, **kwargs)

    def create_subscription(self, *args: Any, **kwargs: Any) -> Any:
        kwargs.setdefault('event_callbacks',
                          SubscriptionEventCallbacks(use_default_callbacks=False))
        return super().create_subscription(*args, **kwargs)
