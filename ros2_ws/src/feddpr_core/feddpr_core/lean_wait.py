"""A lean wait on one subscription for the lockstep hot path: the one use of rclpy's private API.

rclpy's executor rebuilds its wait set from every entity of every node on each pass: 0.1-0.3
ms here, measured per message (docs/architecture.md, "The lockstep channel"), against a
lockstep step of about 1.2 ms in all. Between two lockstep steps a node waits for just the
one message that answers its last publish, so ``SubscriptionWaiter`` waits for that alone,
on one reused wait set (``rclpy.impl``'s ``WaitSet``, the subscription's ``handle``):
private API, kept to this module. docs/benchmarks.md has the graph round's history with the
fleet-level messages and these waits, which came in together (9.5 s -> 1.0-1.1 s a round);
the waits alone were not measured apart, except the polling below (``spin_s``), which took
a lockstep step from 1.12 to 0.89 ms.
"""

from __future__ import annotations

import time

# After answering a lockstep step, wait this long at most for the next message on the lean
# path before handing control back to the executor (timers, services, other subscriptions) ...
PUMP_WAIT_S = 0.002
# ... and never stay on it longer than this at a time.
PUMP_SLICE_S = 0.05


class SubscriptionWaiter:
    """A lean wait on one subscription for a lockstep hot path.

    It takes its next message, waiting up to ``timeout_s`` on one reused wait set, without a
    pass through the executor.

    rclpy's executor rebuilds its wait set from every entity of every node on each spin (a
    few hundred microseconds here); between two lockstep steps a node only waits for the one
    message that answers its last publish, so it waits for just that. Whatever this does not
    take stays queued for the executor, which still serves the node's timers, services and
    other subscriptions between bursts.
    """

    def __init__(self, node, subscription, spin_s: float = 0.0):
        from rclpy.impl.implementation_singleton import rclpy_implementation as _rclpy

        self.sub = subscription
        # Poll this long before blocking: the answer usually arrives within ~0.5 ms, and a
        # thread that blocks pays a wake-up per message (measured: a lockstep step 1.12 ->
        # 0.89 ms). Worth it only while every lockstep process has a core to itself.
        self.spin_s = max(0.0, float(spin_s))
        self.context = node.context
        with self.context.handle:
            self.wait_set = _rclpy.WaitSet(1, 0, 0, 0, 0, 0, self.context.handle)
        self._pumping = False

    def pump(self, handle, keep_going) -> None:
        """Run the lean lockstep path.

        While ``keep_going()``, take the next message (waiting up to PUMP_WAIT_S for each,
        PUMP_SLICE_S in all) and ``handle(msg)`` it; then hand back to the executor. Changes
        when messages are taken, never what is computed. Re-entrant calls (from inside
        ``handle``) return at once.
        """
        if self._pumping:
            return
        self._pumping = True
        try:
            until = time.monotonic() + PUMP_SLICE_S
            while keep_going() and time.monotonic() < until:
                msg = self.take(PUMP_WAIT_S)
                if msg is None:
                    return
                handle(msg)
        finally:
            self._pumping = False

    def take(self, timeout_s: float = 0.0):
        """Return the next message, or None when none arrived within timeout_s (or on shutdown)."""
        sub = self.sub
        try:
            with sub.handle:
                taken = sub.handle.take_message(sub.msg_type, sub.raw)
                if taken is None and timeout_s > 0 and self.spin_s > 0:
                    until = time.perf_counter() + min(self.spin_s, timeout_s)
                    while taken is None and time.perf_counter() < until:
                        taken = sub.handle.take_message(sub.msg_type, sub.raw)
                if taken is None and timeout_s > 0:
                    with self.context.handle:
                        self.wait_set.clear_entities()
                        self.wait_set.add_subscription(sub.handle)
                        self.wait_set.wait(int(timeout_s * 1e9))
                    taken = sub.handle.take_message(sub.msg_type, sub.raw)
        except Exception:  # shutting down (invalid handle, context gone): the executor ends
            return None
        return None if taken is None else taken[0]
