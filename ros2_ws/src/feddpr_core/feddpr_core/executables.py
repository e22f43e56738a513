"""Every feddpr executable's entry point: SIGINT and SIGTERM are held from the first moment.

A node's module imports rclpy, numpy and torch before it can install any handler: 0.4 s for
the sim, 1.1 s for the agents and the server (their packages pin torch's BLAS mode when
imported). A Ctrl-C or SIGTERM in that time ended the process with a KeyboardInterrupt
traceback and exit code -2. These entry points live here because importing feddpr_core takes
about a millisecond: they hold both signals before the node's module is imported, and a
signal held by then ends the process with exit code 0 before any node is built. From there
``ros_params.run_node``'s handlers take over, and ask ``signalled_early`` once they are in
place, so no signal falls between the two. A signal the parent process set to be ignored
(a shell's background job ignores SIGINT) stays ignored.

The console scripts of every package (``setup.py``) name a function below.
"""

from __future__ import annotations

import importlib
import signal

# executable -> "module:function" of its main
TARGETS = {
    "sim_node": "feddpr_sim.sim_node:main",
    "agent_node": "feddpr_agents.agent_node:main",
    "agents": "feddpr_agents.agent_node:main_fleet",
    "sim_with_agents": "feddpr_agents.agent_node:main_sim_with_agents",
    "server_node": "feddpr_server.server_node:main",
    "bridge_node": "feddpr_bridge.bridge_node:main",
    "bridges": "feddpr_bridge.bridge_node:main_fleet",
    "emulator_node": "feddpr_bridge.emulator_node:main",
    "pilot_node": "feddpr_bridge.pilot_node:main",
}

_held: list[int] = []


def _hold(signum, frame) -> None:
    _held.append(signum)


def signalled_early() -> bool:
    """Answer whether a SIGINT or SIGTERM came before the node's own handlers."""
    return bool(_held)


def run(name: str) -> int:
    """Run executable ``name``: hold the signals, import its module, then call its main."""
    for sig in (signal.SIGINT, signal.SIGTERM):
        if signal.getsignal(sig) is not signal.SIG_IGN:
            signal.signal(sig, _hold)
    module, _, function = TARGETS[name].partition(":")
    main = getattr(importlib.import_module(module), function)
    if _held:
        return 0            # stopped while starting: nothing was built, nothing to undo
    return main()


def _entry_point(name: str):
    """Return the console script ``name``'s function (setup.py names it)."""
    def main() -> int:
        return run(name)

    main.__name__ = main.__qualname__ = name
    return main


sim_node = _entry_point("sim_node")
agent_node = _entry_point("agent_node")
agents = _entry_point("agents")
sim_with_agents = _entry_point("sim_with_agents")
server_node = _entry_point("server_node")
bridge_node = _entry_point("bridge_node")
bridges = _entry_point("bridges")
emulator_node = _entry_point("emulator_node")
pilot_node = _entry_point("pilot_node")
