"""A Ctrl-C or SIGTERM while a node is still starting ends it with exit 0, no traceback.

The nodes' modules take 0.4-1.1 s to import (rclpy, numpy, torch); the entry points
(feddpr_core/executables.py) hold the signals from before that import.
"""
import os
import signal
import subprocess
import sys
import time
from importlib.metadata import entry_points

import pytest

from ros_testing import REPO
from workspace_packages import PYTHON_PACKAGES

SLOW_NODE = """
import os, signal, time
os.kill(os.getpid(), signal.{name})   # a signal in the middle of the import
time.sleep(0.2)


def main():
    print("main ran")
    return 5
"""


def run_slow_node(tmp_path, name: str, sigint):
    """Run executables.run on a module that signals itself mid-import; SIGINT set to ``sigint``.

    SIG_DFL is what a terminal's foreground job has; a shell's background job (``cmd &``, as
    a CI runner may start this suite) inherits SIG_IGN.
    """
    (tmp_path / "slow_node.py").write_text(SLOW_NODE.format(name=name))
    code = ("import sys; sys.path.insert(0, sys.argv[1]); from feddpr_core import executables; "
            "executables.TARGETS['slow'] = 'slow_node:main'; sys.exit(executables.run('slow'))")
    return subprocess.run([sys.executable, "-c", code, str(tmp_path)], capture_output=True,
                          text=True, timeout=60,
                          preexec_fn=lambda: signal.signal(signal.SIGINT, sigint))


@pytest.mark.parametrize("name", ["SIGINT", "SIGTERM"])
def test_a_signal_during_the_import_ends_the_process_with_exit_0(tmp_path, name):
    proc = run_slow_node(tmp_path, name, signal.SIG_DFL)
    assert proc.returncode == 0, proc.stderr
    assert "Traceback" not in proc.stderr and "main ran" not in proc.stdout


def test_a_sigint_the_parent_ignores_stays_ignored(tmp_path):
    proc = run_slow_node(tmp_path, "SIGINT", signal.SIG_IGN)
    assert (proc.returncode, proc.stdout.strip()) == (5, "main ran"), proc.stderr


def test_every_executable_starts_through_the_signal_holding_entry_points():
    ours = {e.name: e.value for e in entry_points(group="console_scripts")
            if e.value.split(".")[0] in PYTHON_PACKAGES}
    from feddpr_core import executables

    assert set(ours) == set(executables.TARGETS)
    assert all(getattr(executables, name).__name__ == name for name in ours)
    assert all(value == f"feddpr_core.executables:{name}" for name, value in ours.items())


def caught_signals(pid: int) -> int:
    for line in open(f"/proc/{pid}/status"):
        if line.startswith("SigCgt:"):
            return int(line.split()[1], 16)
    return 0


@pytest.mark.parametrize("package, executable, signum",
                         [("feddpr_sim", "sim_node", signal.SIGINT),
                          ("feddpr_agents", "agents", signal.SIGTERM)])
def test_a_signal_right_after_start_ends_the_real_node_with_exit_0(tmp_path, package,
                                                                   executable, signum):
    exe = REPO / "ros2_ws" / "install" / package / "lib" / package / executable
    env = {**os.environ, "ROS_HOME": str(tmp_path)}
    # SIGINT as a terminal's foreground job has it (a background job would ignore it)
    proc = subprocess.Popen([str(exe)], stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
                            text=True, env=env,
                            preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL))
    try:
        deadline = time.monotonic() + 30.0
        # SIGTERM caught: the entry point holds the signals (the import is under way)
        while not caught_signals(proc.pid) & (1 << (signal.SIGTERM - 1)):
            assert proc.poll() is None and time.monotonic() < deadline, proc.stdout.read()
            time.sleep(0.001)
        proc.send_signal(signum)
        out, _ = proc.communicate(timeout=60)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    assert proc.returncode == 0, out
    assert "Traceback" not in out and "Error" not in out, out
