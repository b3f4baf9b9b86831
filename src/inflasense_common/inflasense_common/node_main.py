"""The ``main()`` of every node: init, spin, clean exit on Ctrl-C or external shutdown."""
from __future__ import annotations

import sys
from collections.abc import Callable, Sequence
from typing import Any

from .errors import InflasenseError
from .ros_env import apply_localhost_default

#: how long a failed spin waits for a shutdown that a signal has started (s)
SHUTDOWN_GRACE_S = 1.0


def shutting_down(context: Any, grace_s: float = SHUTDOWN_GRACE_S) -> bool:
    """True once ``context`` (an rclpy Context, or the rclpy module for the default one) is
    shut down, or becomes so within ``grace_s``: an rcl error raised while a signal shuts the
    context down can come a moment before ``ok()`` reads False."""
    import time
    deadline = time.monotonic() + grace_s
    while context.ok():
        if time.monotonic() >= deadline:
            return False
        time.sleep(0.01)
    return True


def run_node(factory: Callable[..., Any], args: Sequence[str] | None = None,
             *, threads: int = 1) -> int:
    """Create the node with ``factory()`` and spin it until shutdown.

    A configuration error (``InflasenseError``) raised while the node is built is printed as one
    line on stderr and gives exit status 2, with no traceback: the launcher reports it.

    Args:
        factory: builds the node (after ``rclpy.init``).
        args: command line (default ``sys.argv``), ``--ros-args`` included.
        threads: > 1 spins a MultiThreadedExecutor with that many threads.

    Returns:
        The process exit status.
    """
    import rclpy
    from rclpy.executors import (
        ExternalShutdownException,
        MultiThreadedExecutor,
        SingleThreadedExecutor,
    )
    apply_localhost_default()
    rclpy.init(args=list(sys.argv if args is None else args))
    node = None
    status = 0
    try:
        node = factory()
        executor = MultiThreadedExecutor(threads) if threads > 1 else SingleThreadedExecutor()
        executor.add_node(node)
        executor.spin()
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    except InflasenseError as exc:
        name = getattr(factory, '__name__', 'node')
        print(f'[{name}] error: {exc}', file=sys.stderr, flush=True)
        status = 2
    except Exception:
        # SIGINT/SIGTERM shut the context down under the running executor (rclpy's signal
        # thread): rcl then fails wherever the spin was (wait set, take, a callback's publish),
        # and the error can come just before the context reads as shut down (seen: a take that
        # raised "Unable to convert call argument" while rclpy.ok() was still True). A failure
        # with the shutdown under way within a moment is a clean stop, not a crash.
        if not shutting_down(rclpy):
            raise
    finally:
        if node is not None:
            close = getattr(node, 'close', None)
            if close is not None:
                close()
            node.destroy_node()
        rclpy.try_shutdown()
    return status
