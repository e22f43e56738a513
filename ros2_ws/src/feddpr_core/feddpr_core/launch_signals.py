"""SIGTERM to ``ros2 launch`` shuts the launch down as Ctrl-C does, for feddpr's launch files.

Jazzy's launch (3.4) does not: the launch process dies by the signal (exit -15), rclpy's
handler, installed by launch_ros, re-raising it, and leaves running what it started; a node
sent nothing becomes an orphan. Launch's own SIGTERM handler, where it is reached, cancels
the run the same way ("can result in orphaned processes"; ros2/launch#666, open). A service
manager, ``timeout`` and ``kill`` all send SIGTERM, so each feddpr launch file lists
:func:`shutdown_on_sigterm` first. With it SIGTERM starts launch's ordinary shutdown (SIGINT
to every process, SIGTERM and SIGKILL after launch's timeouts), and ``ros2 launch`` ends with
the nodes, exit 0 when they exit 0.

Imported only by launch files, so ``launch`` need not exist where the nodes run.
"""

import signal

from launch.actions import LogInfo, OpaqueFunction
from launch.events import Shutdown
from launch.utilities import AsyncSafeSignalManager


def shutdown_on_sigterm():
    """Return the action that makes SIGTERM shut the launch down; list it first."""
    return OpaqueFunction(function=_route_sigterm)


def _route_sigterm(context):
    # launch reads every signal through the AsyncSafeSignalManager of its run, which has
    # a public handle() but no public way to reach it; its class keeps the current one.
    manager = getattr(AsyncSafeSignalManager, "_AsyncSafeSignalManager__current", None)
    if manager is None:
        return [LogInfo(msg="feddpr: this launch version keeps its own SIGTERM handling, "
                            "which may leave nodes running; stop it with SIGINT")]
    received = []

    def on_sigterm(signum):
        # Called on launch's event loop, as its handler of SIGINT is.
        if received:
            return  # launch escalates to SIGTERM and SIGKILL on its own timeouts
        received.append(signum)
        context.emit_event_sync(Shutdown(reason="SIGTERM", due_to_sigint=False))

    manager.handle(signal.SIGTERM, on_sigterm)
    # A Python-level handler makes SIGTERM reach the manager rather than end the process
    # (by default, or through rclpy's handler, which re-raises it).
    signal.signal(signal.SIGTERM, lambda signum, frame: None)
    return []
