"""The real ``ros2`` command line for tests: a system one, else a build of ../shared/ros2cli.

``cli_environment()`` returns the environment in which ``ros2`` (and ``ros2 launch``) runs
over this workspace, or raises ``CliMissing`` with what is missing:

1. a ``ros2`` already on PATH (a system ROS 2 Jazzy): the workspace's install is sourced over it;
2. else the ros2cli/launch sources beside the project (``../shared/ros2cli``), built once by its
   ``build.sh`` into a cache directory outside the repository (~/.cache/feddpr, keyed by the
   venv and the sources), under a lock so parallel runs build it once;
3. else nothing: the tests skip and say so.

Nothing here is used at run time: the project never depends on the CLI (test tooling only).
"""

from __future__ import annotations

import fcntl
import hashlib
import os
import shutil
import signal
import socket
import subprocess
import sys
import time
from contextlib import contextmanager
from pathlib import Path
from typing import Iterator

REPO = Path(__file__).resolve().parents[2]
INSTALL = REPO / "ros2_ws" / "install"
# The kit beside the project, or wherever FEDDPR_ROS2CLI_KIT says (a clone elsewhere).
KIT = Path(os.environ.get("FEDDPR_ROS2CLI_KIT", REPO.parent / "shared" / "ros2cli"))
CACHE = Path(os.environ.get("XDG_CACHE_HOME", Path.home() / ".cache")) / "feddpr"
# The ros2 daemon's XML-RPC port for a domain (ros2cli.daemon.get_port).
DAEMON_BASE_PORT = 11511


class CliMissing(RuntimeError):
    """No ros2 CLI can be had here; the message says why (the reason a test skips with)."""


def _venv() -> Path:
    return Path(sys.prefix)


def _dump_env(script: str) -> dict:
    out = subprocess.run(["bash", "-c", f"{script} >/dev/null 2>&1; env -0"],
                         capture_output=True, check=True, cwd=REPO).stdout
    return dict(item.split("=", 1) for item in out.decode().split("\0") if "=" in item)


def _built_kit() -> Path:
    """Return the prefix of the ros2cli build for this venv, built now if it is not there yet."""
    tarball = KIT / "ros2cli-jazzy-src.tgz"
    if not (KIT / "build.sh").is_file() or not tarball.is_file():
        raise CliMissing(f"no ros2 on PATH and no ros2cli kit at {KIT} to build one from")
    key = hashlib.sha256(f"{_venv()}\0{tarball.stat().st_size}\0{tarball.stat().st_mtime_ns}"
                         .encode()).hexdigest()[:12]
    prefix = CACHE / f"ros2cli-{key}"
    CACHE.mkdir(parents=True, exist_ok=True)
    with open(CACHE / f"ros2cli-{key}.lock", "w") as lock:
        fcntl.flock(lock, fcntl.LOCK_EX)
        if not (prefix / "env.sh").is_file():
            log = CACHE / f"ros2cli-{key}.build.log"
            with open(log, "w") as fh:
                done = subprocess.run(["bash", str(KIT / "build.sh"), str(_venv()), str(prefix)],
                                      stdout=fh, stderr=subprocess.STDOUT)
            if done.returncode != 0:
                shutil.rmtree(prefix, ignore_errors=True)
                raise CliMissing(f"building the ros2 CLI from {KIT} failed; see {log}")
    return prefix


_ENV: dict | None = None


def cli_environment() -> dict:
    """os.environ plus a ``ros2`` that sees this workspace (cached for the session)."""
    global _ENV
    if _ENV is None:
        if not (INSTALL / "local_setup.bash").is_file():
            raise CliMissing(f"{INSTALL} is not built (scripts/feddpr setup)")
        if shutil.which("ros2"):
            env = _dump_env(f". {INSTALL}/local_setup.bash")
        else:
            env = _dump_env(f". {_built_kit()}/env.sh {INSTALL}")
        if not shutil.which("ros2", path=env.get("PATH")):
            raise CliMissing("ros2 is not on PATH even after sourcing the CLI environment")
        for key in ("ROS_DOMAIN_ID", "ROS_AUTOMATIC_DISCOVERY_RANGE"):
            env[key] = os.environ[key]
        env["PYTHONUNBUFFERED"] = "1"
        _ENV = env
    return dict(_ENV)


def ros2(*args: str, timeout_s: float = 60.0, env: dict | None = None
         ) -> subprocess.CompletedProcess:
    """Run ``ros2 ARGS`` to completion; stdout and stderr together in .stdout.

    Graph queries go through the test run's own daemon (``ros2_daemon``): on this domain
    only, so no ``ros2`` here starts a daemon of its own that would outlive the tests.
    """
    if env is not None and env.get("ROS_DOMAIN_ID") != os.environ["ROS_DOMAIN_ID"]:
        raise ValueError("ros2() runs on this test run's ROS_DOMAIN_ID (its daemon's)")
    return subprocess.run(["ros2", *args], env=env or cli_environment(), cwd=REPO,
                          stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
                          timeout=timeout_s)


def _default_sigint() -> None:
    signal.signal(signal.SIGINT, signal.SIG_DFL)


class Started:
    """A process started in its own group, its output in a log file."""

    def __init__(self, cmd: list[str], log: Path, env: dict, cwd: Path):
        self.cmd, self.log = cmd, log
        log.parent.mkdir(parents=True, exist_ok=True)
        with open(log, "w") as fh:
            # With Ctrl-C's default disposition, as a terminal starts it: a suite run in the
            # background (nohup, a CI runner) passes SIGINT down ignored, and a process
            # started so rightly ignores a SIGINT sent to it alone.
            self.proc = subprocess.Popen(cmd, env=env, cwd=cwd, stdout=fh,
                                         stderr=subprocess.STDOUT, start_new_session=True,
                                         preexec_fn=_default_sigint)

    def output(self) -> str:
        return self.log.read_text(errors="replace")

    def wait_for_output(self, text: str, timeout_s: float) -> None:
        deadline = time.monotonic() + timeout_s
        while text not in self.output():
            if self.proc.poll() is not None:
                raise AssertionError(f"{self.cmd} exited ({self.proc.returncode}) before "
                                     f"printing {text!r}:\n{self.output()[-3000:]}")
            if time.monotonic() > deadline:
                raise AssertionError(f"{self.cmd} did not print {text!r} in {timeout_s:.0f} s:"
                                     f"\n{self.output()[-3000:]}")
            time.sleep(0.1)

    def signal_group(self, sig: int) -> None:
        try:
            os.killpg(self.proc.pid, sig)
        except ProcessLookupError:
            pass

    def signal_leader(self, sig: int) -> None:
        """Signal the started process alone, as ``kill PID`` does."""
        self.proc.send_signal(sig)

    def wait(self, timeout_s: float) -> int:
        return self.proc.wait(timeout=timeout_s)

    def group_alive(self) -> bool:
        """Any process of its group still running (an orphan, once the leader is gone)."""
        try:
            os.killpg(self.proc.pid, 0)
            return True
        except ProcessLookupError:
            return False
        except PermissionError:
            return True

    def stop(self) -> None:
        """End the group: SIGINT, then SIGKILL after 10 s (only what this test started)."""
        if self.proc.poll() is None or self.group_alive():
            self.signal_group(signal.SIGINT)
            try:
                self.proc.wait(timeout=10)
            except subprocess.TimeoutExpired:
                pass
            deadline = time.monotonic() + 5
            while self.group_alive() and time.monotonic() < deadline:
                time.sleep(0.1)
            self.signal_group(signal.SIGKILL)
            if self.proc.poll() is None:
                self.proc.wait()


@contextmanager
def started(cmd: list[str], log: Path, cwd: Path | None = None,
            env: dict | None = None) -> Iterator[Started]:
    process = Started(cmd, log, env or cli_environment(), cwd or REPO)
    try:
        yield process
    finally:
        process.stop()


@contextmanager
def ros2_daemon(env: dict, log: Path) -> Iterator[None]:
    """Run the ros2 daemon for this test run's domain, as a child of this process.

    With it a ``ros2 param``/``node``/``topic`` call asks the daemon's graph instead of
    discovering it anew: ~2 s a call instead of ~12 s with ``--no-daemon --spin-time 5``
    (its fixed discovery wait, twice for ``ros2 param``). Started here, in its own process
    group, and ended with the session: ``ros2`` would otherwise spawn one that outlives
    the tests. A daemon already serving the domain is used as it is, and left alone.
    """
    port = DAEMON_BASE_PORT + int(env["ROS_DOMAIN_ID"])
    rmw = env.get("RMW_IMPLEMENTATION", "rmw_fastrtps_cpp")
    cmd = ["python3", "-c", "from ros2cli.daemon import main; main()", "--rmw-implementation", rmw,
           "--ros-domain-id", env["ROS_DOMAIN_ID"], "--timeout", "7200"]
    process = Started(cmd, log, env, REPO)
    try:
        deadline = time.monotonic() + 60.0
        while True:
            try:
                socket.create_connection(("127.0.0.1", port), timeout=1.0).close()
                break
            except OSError:
                if process.proc.poll() is not None or time.monotonic() > deadline:
                    raise AssertionError(f"the ros2 daemon does not listen on port {port}:\n"
                                         f"{process.output()[-2000:]}")
                time.sleep(0.1)
        yield
    finally:
        process.stop()


def wait_for_node(name: str, timeout_s: float = 60.0, env: dict | None = None) -> None:
    """Until ``ros2 node list`` shows the fully qualified node ``name``."""
    deadline = time.monotonic() + timeout_s
    while True:
        listed = ros2("node", "list", env=env).stdout.split()
        if name in listed:
            return
        if time.monotonic() > deadline:
            raise AssertionError(f"node {name} not on the graph after {timeout_s:.0f} s; "
                                 f"listed: {listed}")
