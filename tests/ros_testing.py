"""Helpers for tests that talk DDS: isolated domain, graph waits, process cleanup.

Every test run already has its own ROS_DOMAIN_ID and localhost-only discovery (set by
tests/conftest.py). Waits poll the ROS graph with a deadline; nothing sleeps a fixed time.
"""
from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from contextlib import contextmanager
from pathlib import Path
from typing import TYPE_CHECKING, Callable, Iterator

if TYPE_CHECKING:
    import rclpy.node

REPO = Path(__file__).resolve().parents[1]


def wait_until(predicate: Callable[[], bool], timeout_s: float, spin: Callable[[], None],
               what: str) -> None:
    """Spin until predicate() holds; fail with `what` after timeout_s."""
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if predicate():
            return
        spin()
    raise AssertionError(f"timed out after {timeout_s:.0f} s waiting for {what}")


def call_service(node, client, request, timeout_s: float, resend_s: float | None = None):
    """Call ``client`` from ``node`` and return the reply, sending again every ``resend_s``.

    service_is_ready() says the server matched our request writer, not that it has found
    our reply reader: under load a first reply can be lost (seen once). Resend only calls
    that are idempotent (reads, refusals, an upload the server then says it holds).
    """
    deadline = time.monotonic() + timeout_s
    while True:
        future = client.call_async(request)
        try:
            wait_until(future.done, resend_s or timeout_s, node.spin_once, "a service reply")
            return future.result()
        except AssertionError:
            client.remove_pending_request(future)
            if resend_s is None or time.monotonic() > deadline:
                raise


@contextmanager
def ros_node(name: str) -> Iterator["rclpy.node.Node"]:
    """Yield a node in its own rclpy context, shut down on exit."""
    import rclpy
    from rclpy.executors import SingleThreadedExecutor

    context = rclpy.Context()
    rclpy.init(context=context)
    node = rclpy.create_node(name, context=context)
    executor = SingleThreadedExecutor(context=context)
    executor.add_node(node)
    node.spin_once = lambda timeout_sec=0.05: executor.spin_once(timeout_sec=timeout_sec)
    try:
        yield node
    finally:
        executor.shutdown()
        node.destroy_node()
        context.try_shutdown()


@contextmanager
def started_process(cmd: list[str], log_path: Path,
                    env: dict | None = None) -> Iterator[subprocess.Popen]:
    """Start cmd in its own process group; on exit end that group (and only it)."""
    log_path.parent.mkdir(parents=True, exist_ok=True)
    with open(log_path, "w") as log:
        proc = subprocess.Popen(cmd, stdout=log, stderr=subprocess.STDOUT, env=env,
                                cwd=REPO, start_new_session=True)
    try:
        yield proc
    finally:
        stop_process_group(proc)


def stop_process_group(proc: subprocess.Popen, grace_s: float = 5.0) -> None:
    if proc.poll() is not None:
        return
    try:
        os.killpg(proc.pid, signal.SIGINT)
        proc.wait(timeout=grace_s)
    except subprocess.TimeoutExpired:
        os.killpg(proc.pid, signal.SIGKILL)
        proc.wait()
    except ProcessLookupError:
        pass


def processes_naming(text: str) -> list[int]:
    """Return the pids whose command line contains ``text`` (other than this process)."""
    found = []
    for entry in Path("/proc").iterdir():
        if not entry.name.isdigit() or int(entry.name) == os.getpid():
            continue
        try:
            raw = (entry / "cmdline").read_bytes()
        except OSError:
            continue
        cmdline = raw.replace(b"\0", b" ").decode(errors="replace")
        if text in cmdline:
            found.append(int(entry.name))
    return found


def python_cmd(*args: str) -> list[str]:
    return [sys.executable, *args]
