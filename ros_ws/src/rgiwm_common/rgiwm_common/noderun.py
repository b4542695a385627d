"""How every rgiwm node process starts and stops (imports rclpy: for nodes only, not for cores).

rclpy's default SIGINT handling raises KeyboardInterrupt wherever the main thread happens to
be, possibly inside a subscription callback; on Jazzy a node interrupted that way can then hang
in ``destroy_node`` (busy-waiting in ``destroy_when_not_in_use``, seen here with a controller
stopped in the middle of its 1 kHz callback). So rgiwm's nodes take SIGINT and SIGTERM
themselves: the handler only sets a flag, the spin loop checks it between callbacks, and the
node is then torn down in order: the ``on_stop`` hook (zero torque on the car path), every
reliable publisher drained (``wait_for_all_acked``, so that a recorder still gets the last
samples), node destroyed, context shut down.
"""

from __future__ import annotations

import os
import signal
import sys
import threading
import time
from collections.abc import Callable, Iterable, Sequence
from types import FrameType

import rclpy
from rclpy.duration import Duration
from rclpy.executors import Executor, ExternalShutdownException, SingleThreadedExecutor
from rclpy.experimental import EventsExecutor
from rclpy.impl.implementation_singleton import rclpy_implementation as _rclpy
from rclpy.node import Node
from rclpy.signals import SignalHandlerOptions
from rclpy.subscription import Subscription

from rgiwm_common.params import ParameterError

__all__ = ['StopFlag', 'run_node', 'drain_publishers', 'make_executor', 'SubscriptionWaiter']


class StopFlag:
    """Set by SIGINT/SIGTERM; a second signal while stopping exits at once (``sys.exit(128 +
    signal)``), unless ``exit_on_second`` is False: then it is only counted (``signals``), and
    the loop decides (the recorder skips its drain but still closes the bag).

    ``signals``: how many arrived; ``at_monotonic_s``: ``time.monotonic()`` of the first one.
    """

    def __init__(self, exit_on_second: bool = True) -> None:
        self.event = threading.Event()
        self.signal_name = ''
        self.exit_on_second = exit_on_second
        self.signals = 0
        self.at_monotonic_s = 0.0

    def install(self) -> None:
        """Take over SIGINT and SIGTERM for this process."""
        for sig in (signal.SIGINT, signal.SIGTERM):
            signal.signal(sig, self._handle)

    def _handle(self, signum: int, _frame: FrameType | None) -> None:
        self.signals += 1
        if self.event.is_set():
            if self.exit_on_second:
                sys.exit(128 + signum)
            return
        self.at_monotonic_s = time.monotonic()
        self.signal_name = signal.Signals(signum).name
        self.event.set()

    def __bool__(self) -> bool:
        return self.event.is_set()


def drain_publishers(node: Node, timeout_s: float = 2.0) -> None:
    """Wait until every subscriber has acknowledged what ``node`` published (reliable QoS)."""
    timeout = Duration(seconds=timeout_s)
    for pub in list(node.publishers):
        try:
            pub.wait_for_all_acked(timeout)
        except Exception:  # noqa: BLE001 - a publisher that can't tell must not block shutdown
            pass


class SubscriptionWaiter:
    """The 1 kHz path without the executor: wait on a few subscriptions, take, call back.

    rclpy's executor rebuilds its wait set from every entity of the node and walks generators
    on each round (~150-600 us of Python per message here, the largest cost of a lockstep step).
    This keeps one rcl wait set of just the given subscriptions and takes their messages
    directly (``take_message``), calling each subscription's own callback, in arrival order per
    subscription. Everything else of the node (timers, services, the latched reference) still
    runs through the executor, which the caller spins now and then.
    """

    def __init__(self, node: Node, subscriptions: Iterable[Subscription]) -> None:
        self._subs = list(subscriptions)
        self._context = node.context
        self._wait_set = _rclpy.WaitSet(len(self._subs), 0, 0, 0, 0, 0, self._context.handle)

    def wait_and_take(self, timeout_s: float) -> int:
        """Wait up to ``timeout_s`` for a message on any of the subscriptions, then take one
        message from each ready one and run its callback. Returns how many were taken."""
        ws = self._wait_set
        ws.clear_entities()
        for sub in self._subs:
            ws.add_subscription(sub.handle)
        ws.wait(int(timeout_s * 1e9))
        ready = ws.get_ready_entities('subscription')
        n = 0
        for sub in self._subs:
            # One message per ready subscription and wait: a take that finds nothing costs as
            # much as one that finds something; a further queued message wakes the next wait.
            if sub.handle.pointer in ready:
                taken = sub.handle.take_message(sub.msg_type, sub.raw)
                if taken is not None:
                    sub.callback(taken[0])
                    n += 1
        return n

    def take_all(self) -> int:
        """Without waiting: take every message already queued on the subscriptions, in order
        per subscription, and run the callbacks (the real-time loop at its tick). Returns how
        many were taken."""
        n = 0
        for sub in self._subs:
            while True:
                taken = sub.handle.take_message(sub.msg_type, sub.raw)
                if taken is None:
                    break
                sub.callback(taken[0])
                n += 1
        return n


    def wait(self, timeout_s: float) -> bool:
        """Wait up to ``timeout_s`` until a message is queued on any of the subscriptions;
        take nothing. True when one is (a batch consumer then takes with ``take_batch``)."""
        ws = self._wait_set
        ws.clear_entities()
        for sub in self._subs:
            ws.add_subscription(sub.handle)
        ws.wait(int(timeout_s * 1e9))
        return bool(ws.get_ready_entities('subscription'))

    def take_batch(self, sink: Callable[[int, object], None]) -> int:
        """Without waiting: take every message already queued, subscription by subscription
        (in the order given to the constructor), each in its arrival order, and hand it to
        ``sink(index of the subscription, message)`` instead of the subscription's callback
        (the recorder's batch). Returns how many were taken."""
        n = 0
        for i, sub in enumerate(self._subs):
            take = sub.handle.take_message
            msg_type, raw = sub.msg_type, sub.raw
            while True:
                taken = take(msg_type, raw)
                if taken is None:
                    break
                sink(i, taken[0])
                n += 1
        return n


def make_executor() -> Executor:
    """The executor of rgiwm's nodes: ``RGIWM_EXECUTOR=events`` takes rclpy's experimental
    EventsExecutor (C++), anything else the SingleThreadedExecutor."""
    if os.environ.get('RGIWM_EXECUTOR', 'single') == 'events':
        return EventsExecutor()
    return SingleThreadedExecutor()


def run_node(factory: Callable[[], object], main: Callable | None = None,
             on_stop: Callable | None = None, *, args: Sequence[str] | None = None,
             executor_factory: Callable[[], object] | None = None,
             stop: StopFlag | None = None) -> int:
    """Create the node with ``factory()`` and run it until SIGINT/SIGTERM (or ``main`` returns).

    ``main(node, executor, stop)``, if given, runs instead of plain spinning (the lockstep
    simulator drives its own loop, the recorder its drain) and returns the exit code.
    ``on_stop(node)`` runs before the teardown. A ParameterError at start-up prints
    ``error: ...`` and returns 2. ``args``: rclpy's arguments (default ``sys.argv``);
    ``executor_factory``: default make_executor; ``stop``: default ``StopFlag()``.
    """
    stop = StopFlag() if stop is None else stop
    stop.install()
    rclpy.init(args=list(sys.argv if args is None else args),
               signal_handler_options=SignalHandlerOptions.NO)
    node = None
    executor = None
    code = 0
    try:
        node = factory()
        executor = (executor_factory or make_executor)()
        executor.add_node(node)
        if main is not None:
            code = main(node, executor, stop) or 0
        else:
            while not stop and rclpy.ok():
                executor.spin_once(timeout_sec=0.1)
    except ParameterError as err:
        print(f'error: {err}', file=sys.stderr)
        code = 2
    except ExternalShutdownException:
        pass
    finally:
        if node is not None:
            if on_stop is not None:
                try:
                    on_stop(node)
                except Exception as err:  # noqa: BLE001 - teardown goes on
                    print(f'error while stopping: {err}', file=sys.stderr)
            drain_publishers(node)
            if executor is not None:
                executor.remove_node(node)
                executor.shutdown(timeout_sec=1.0)
            node.destroy_node()
        rclpy.try_shutdown()
    return code
