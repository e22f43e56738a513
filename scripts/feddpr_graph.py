"""Start the feddpr node graph for one training run and watch it to the end.

``run_graph(cfg, out_dir)`` starts the federated server, the sim node in lockstep mode and one
agent node per UAV (each in its own process, or ``agents_per_process`` of them on one
executor), on an isolated ROS_DOMAIN_ID with localhost-only discovery unless told otherwise.
It waits for discovery by checking the graph, shows progress from the server's round status,
writes one log per node under ``<out_dir>/logs/``, and on completion, on Ctrl-C and when any
node dies it stops every process it started (process groups) and says which node failed and
where its log is. The run directory then holds what the in-process trainer writes.
"""

from __future__ import annotations

import dataclasses
import os
import random
import shutil
import signal
import socket
import subprocess
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable

import yaml

REPO = Path(__file__).resolve().parents[1]
INSTALL = REPO / "ros2_ws" / "install"
NAMESPACE = "/feddpr"
DISCOVERY_TIMEOUT_S = 120.0
STEP_TIMING_FILE = "sim_step_timing.jsonl"   # the sim's per-episode lockstep timing
LOSSY_LINK_PROFILE = REPO / "ros2_ws" / "src" / "feddpr_server" / "config" / \
    "fastdds_lossy_link.xml"


class GraphError(RuntimeError):
    """A node failed or the graph did not come up; the message names the node and its log."""


def executable(package: str, name: str) -> Path:
    path = INSTALL / package / "lib" / package / name
    if not path.exists():
        raise GraphError(f"{path} is missing: build the workspace (scripts/feddpr setup)")
    return path


@dataclass
class NodeProcess:
    name: str
    cmd: list[str]
    log_path: Path
    proc: subprocess.Popen | None = None

    def start(self, env: dict) -> None:
        self.log_path.parent.mkdir(parents=True, exist_ok=True)
        with open(self.log_path, "w") as log:
            self.proc = subprocess.Popen(self.cmd, stdout=log, stderr=subprocess.STDOUT,
                                         env=env, cwd=REPO, start_new_session=True)

    def alive(self) -> bool:
        return self.proc is not None and self.proc.poll() is None

    def stop(self, grace_s: float = 5.0) -> None:
        if not self.alive():
            return
        try:
            os.killpg(self.proc.pid, signal.SIGINT)
            self.proc.wait(timeout=grace_s)
        except subprocess.TimeoutExpired:
            os.killpg(self.proc.pid, signal.SIGKILL)
            self.proc.wait()
        except ProcessLookupError:
            pass

    def tail(self, lines: int = 8) -> str:
        try:
            return "\n".join(self.log_path.read_text(errors="replace").splitlines()[-lines:])
        except OSError:
            return ""


@dataclass
class GraphOptions:
    agents_per_process: int = 1                # >1: that many agent nodes per process, batched
    sim_with_agents: bool = False              # the sim and every agent node in one process
    domain_id: int | None = None               # default: a random one of 1..101
    discovery_range: str = "LOCALHOST"          # SUBNET to run the same graph across hosts
    static_peers: str = ""                     # ROS_STATIC_PEERS: "10.0.0.2;10.0.0.3" (unicast)
    lossy_link: bool = False                   # 1,400-byte datagrams (LOSSY_LINK_PROFILE)
    # signed uploads: the keys in DIR (scripts/feddpr keys); None: run_graph makes a set
    # for the run in <out>/keys (HandStartedGraph and other plan_nodes callers: unsigned)
    keys_dir: Path | None = None
    # Fast DDS discovery server: "" none, "local" one started here on loopback, or the
    # "HOST:PORT" of a running one (every host of the run gives the same address)
    discovery_server: str = ""
    watchdog_s: float | None = None            # no round closed this long: fail (watchdog_limit)
    monitoring_every_steps: int = 10           # odom/AoI/markers cadence (0 = off)
    step_deadline_s: float = 5.0
    lockstep_spin_s: float | None = None       # None: LOCKSTEP_SPIN_S if the cores allow
    extra_env: dict = field(default_factory=dict)
    processes: list = field(default_factory=list)  # filled by run_graph: what it started
    start_discovery_server: bool = False       # start it here (resolve_discovery_server)


# Sim and agent processes poll this long for the next lockstep message before they block (a
# lockstep step: 1.12 -> 0.89 ms here, measured) -- but only where every lockstep process
# (the sim and each agent process) has a core of its own: ten polling agent processes would
# take the cores the sim needs.
LOCKSTEP_SPIN_S = 0.0005


def lockstep_spin_s(num_uavs: int, options: GraphOptions) -> float:
    if options.lockstep_spin_s is not None:
        return options.lockstep_spin_s
    if options.sim_with_agents:
        return 0.0   # one thread: the sim drives its agents, nothing to poll for
    per_process = max(1, options.agents_per_process)
    processes = 1 + -(-num_uavs // per_process)
    return LOCKSTEP_SPIN_S if processes <= len(os.sched_getaffinity(0)) else 0.0


# Tells a node process started here to die with the launcher (ros_params.run_node: Linux's
# parent-death signal), so a launcher killed outright leaves no node training on its own.
DIE_WITH_PARENT_ENV = "FEDDPR_DIE_WITH_PARENT"


def resolve_discovery_server(options: GraphOptions) -> GraphOptions:
    """Return the options with ``discovery_server`` "local" made a HOST:PORT to start here.

    It picks a free UDP port on 127.0.0.1 once, so the server process and every node agree;
    the caller's options are left as they are (``processes`` is the same list).
    """
    if options.discovery_server != "local":
        return options
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as probe:
        probe.bind(("127.0.0.1", 0))
        address = f"127.0.0.1:{probe.getsockname()[1]}"
    return dataclasses.replace(options, discovery_server=address, start_discovery_server=True)


def discovery_server_process(address: str, logs: Path) -> NodeProcess:
    """Return the Fast DDS discovery server process at ``address`` (server id 0)."""
    fastdds = shutil.which("fastdds")
    if fastdds is None:
        raise GraphError("--discovery-server local needs the fastdds tool on PATH (the "
                         "project's venv and /opt/ros/jazzy both have it)")
    host, port = address.rsplit(":", 1)
    return NodeProcess("discovery_server", [fastdds, "discovery", "-i", "0", "-l", host,
                                            "-p", port], logs / "discovery_server.log")


def graph_environment(options: GraphOptions) -> dict:
    env = dict(os.environ)
    env[DIE_WITH_PARENT_ENV] = str(os.getpid())
    env["ROS_DOMAIN_ID"] = str(options.domain_id if options.domain_id is not None
                               else random.SystemRandom().randint(1, 101))
    env["ROS_AUTOMATIC_DISCOVERY_RANGE"] = options.discovery_range
    if options.static_peers:
        env["ROS_STATIC_PEERS"] = options.static_peers
    if options.discovery_server == "local":
        raise GraphError("resolve_discovery_server(options) first: 'local' names no port yet")
    server = options.discovery_server
    if server:
        # Clients of the server instead of multicast discovery (ROS_DISCOVERY_SERVER lists
        # servers by id; this one is id 0).
        env["ROS_DISCOVERY_SERVER"] = server
    if options.lossy_link:
        env["FASTDDS_DEFAULT_PROFILES_FILE"] = str(LOSSY_LINK_PROFILE)
        env["FASTRTPS_DEFAULT_PROFILES_FILE"] = str(LOSSY_LINK_PROFILE)   # Fast DDS 2.x name
    env["OMP_NUM_THREADS"] = "1"
    env["PYTHONUNBUFFERED"] = "1"
    env.update(options.extra_env)
    return env


def write_params_file(cfg, out_dir: Path) -> Path:
    """One ROS parameters file for every node: the config's dotted keys under /**."""
    from feddpr_core.config import to_nested_dict

    path = out_dir / "graph_params.yaml"
    path.write_text(yaml.safe_dump({"/**": {"ros__parameters": to_nested_dict(cfg)}},
                                   sort_keys=False))
    return path


def plan_nodes(cfg, out_dir: Path, params: Path, options: GraphOptions,
               run_id: str = "", keys_dir: Path | None = None) -> list[NodeProcess]:
    """Return the graph's processes.

    ``run_id`` '' lets each node follow the first server heard; uploads are signed with the
    keys in ``keys_dir`` (default ``options.keys_dir``; None: unsigned).
    """
    from feddpr_core.run_identity import ros_argument

    logs = out_dir / "logs"
    ros = ["--ros-args", "--params-file", str(params)]
    if run_id:
        ros += ["-p", ros_argument(run_id)]
    spin = ["-p", f"lockstep_spin_s:={lockstep_spin_s(cfg.env.num_uavs, options)}"]
    # lockstep_channel fleet: the launcher's agents answer on fleet_action only, so no other
    # publisher on uav_<j>/action can answer for a UAV, not even before its agent's first
    sim_args = [*ros, "-p", "mode:=lockstep", "-p", "lockstep_channel:=fleet",
                "-p", f"monitoring_every_steps:={options.monitoring_every_steps}",
                "-p", f"step_deadline_s:={options.step_deadline_s}", *spin,
                "-p", f"step_timing_file:={logs / STEP_TIMING_FILE}"]
    ids = list(range(1, cfg.env.num_uavs + 1))
    # the clients' start-of-round state: a resumed graph goes on exactly (client_state.py)
    server_args, agent_args = [], ["-p", f"state_dir:={out_dir / 'agent_state'}"]
    keys_dir = options.keys_dir if keys_dir is None else keys_dir
    if keys_dir is not None:
        from feddpr_core.credentials import KEYRING_FILE

        keys = Path(keys_dir).resolve()
        server_args = ["-p", f"keyring:={keys / KEYRING_FILE}"]
        agent_args += ["-p", f"keys_dir:={keys}"]
    nodes = [NodeProcess("fl_server", [str(executable("feddpr_server", "server_node")), *ros,
                                       "-p", f"out_dir:={out_dir}", *server_args],
                         logs / "fl_server.log")]
    if options.start_discovery_server:     # first up, last down
        nodes.insert(0, discovery_server_process(options.discovery_server, logs))
    if options.sim_with_agents:
        # One process, one thread: the sim node driving every agent node (one batched group).
        nodes.append(NodeProcess(
            "sim_with_agents", [str(executable("feddpr_agents", "sim_with_agents")),
                                "--uav-ids", ",".join(map(str, ids)), *sim_args,
                                *agent_args],
            logs / "sim_with_agents.log"))
        return nodes
    nodes.append(NodeProcess("uav_mec_sim", [str(executable("feddpr_sim", "sim_node")),
                                             *sim_args], logs / "uav_mec_sim.log"))
    if options.agents_per_process <= 1:
        for j in ids:
            nodes.append(NodeProcess(
                f"uav_{j}/agent",
                [str(executable("feddpr_agents", "agent_node")), *ros, "-p", f"uav_id:={j}",
                 *spin, *agent_args, "-r", f"__ns:={NAMESPACE}/uav_{j}"],
                logs / f"agent_uav_{j}.log"))
    else:
        k = options.agents_per_process
        for first in range(0, len(ids), k):
            group = ids[first:first + k]
            label = ",".join(map(str, group))
            nodes.append(NodeProcess(
                f"agents {label}",
                [str(executable("feddpr_agents", "agents")), "--uav-ids", label, *ros, *spin,
                 *agent_args],
                logs / f"agents_{'_'.join(map(str, group))}.log"))
    return nodes


def expected_node_names(cfg) -> set[tuple[str, str]]:
    names = {("fl_server", NAMESPACE), ("uav_mec_sim", NAMESPACE)}
    names |= {("agent", f"{NAMESPACE}/uav_{j}") for j in range(1, cfg.env.num_uavs + 1)}
    return names


def _terminated(signum, frame):
    raise KeyboardInterrupt(f"signal {signum}")


def format_progress(status, started_at: float, rounds_at_start: int) -> str:
    """Return a RoundStatus as the run's one progress line (trainer.Progress.line)."""
    from feddpr_server.trainer import Progress

    done = status.round - rounds_at_start
    elapsed = time.monotonic() - started_at
    eta = elapsed / done * (status.total_rounds - status.round) if done > 0 else float("nan")
    return Progress(round=status.round - 1, rounds_total=status.total_rounds,
                    mu_global=status.mu_global, ee=status.train_energy_efficiency,
                    aoi=status.train_average_aoi, reward=status.train_cumulative_reward,
                    eval_ee=None, eval_aoi=None, eval_reward=None, elapsed_s=elapsed,
                    eta_s=eta).line()


def watchdog_limit(cfg, options: GraphOptions, longest_round_s: float) -> float:
    """Seconds without a closed round after which the launcher fails the run.

    The server closes a round at ``fl.round_deadline_s`` with the uploads it has (or stops
    the run below ``fl.min_clients``), so a graph that goes longer than that, with margin,
    without a round is stuck: a frozen node, a partitioned host. The limit also grows with
    the slowest round seen, so slow rounds are not mistaken for a stall.
    """
    if options.watchdog_s is not None:
        return options.watchdog_s
    return max(1.5 * cfg.fl.round_deadline_s + DISCOVERY_TIMEOUT_S, 10.0 * longest_round_s)


def graph_run_id(out_dir: Path) -> str:
    """Return the run id to name to every node.

    The run's own where the server goes on with it (a checkpoint, or a complete run), else a
    new one.
    """
    from feddpr_server.checkpoint import RunPaths
    from feddpr_server.metrics import read_summary
    from feddpr_core.run_identity import new_run_id

    paths = RunPaths(out_dir)
    going_on = paths.checkpoint.exists() or (
        paths.summary.exists() and read_summary(paths.summary).get("complete"))
    return (going_on and paths.saved_run_id()) or new_run_id()


def run_keys(out_dir: Path, num_uavs: int) -> Path:
    """Return ``<out>/keys``: upload keys for the run's UAVs, made once per run directory.

    The launcher starts every node, so it can give each its key: a node it did not start
    (another on the domain) has none, and its uploads are refused. A resumed run keeps them.
    """
    from feddpr_core.credentials import (KEYRING_FILE, CredentialError, generate_keys,
                                         load_keyring, write_keys)

    keys_dir = out_dir / "keys"
    try:
        if set(range(1, num_uavs + 1)) <= set(load_keyring(keys_dir / KEYRING_FILE)):
            return keys_dir
    except CredentialError:
        pass
    write_keys(keys_dir, generate_keys(num_uavs))
    return keys_dir


def run_graph(cfg, out_dir: Path, options: GraphOptions | None = None,
              say: Callable[[str], None] = print) -> dict:
    """Train cfg over the node graph into out_dir; returns the server's summary."""
    import rclpy
    from feddpr_core import qos

    from feddpr_msgs.msg import EvaluationMetrics, RoundStatus
    from feddpr_server.metrics import read_summary
    from feddpr_core.run_identity import RunFollower

    options = resolve_discovery_server(options or GraphOptions())
    out_dir = Path(out_dir).resolve()
    # SIGTERM (timeout, a supervisor) is handled like Ctrl-C: the finally below stops every
    # node this launcher started.
    if threading.current_thread() is threading.main_thread():
        previous_sigterm = signal.signal(signal.SIGTERM, _terminated)
    else:
        previous_sigterm = None
    out_dir.mkdir(parents=True, exist_ok=True)
    env = graph_environment(options)
    params = write_params_file(cfg, out_dir)
    run_id = graph_run_id(out_dir)
    keys_dir = options.keys_dir or run_keys(out_dir, cfg.env.num_uavs)
    nodes = plan_nodes(cfg, out_dir, params, options, run_id, keys_dir)
    options.processes[:] = nodes     # the caller's list too: what this launcher started
    say(f"starting {len(nodes)} processes on ROS_DOMAIN_ID {env['ROS_DOMAIN_ID']} "
        f"({options.discovery_range}); logs in {out_dir / 'logs'}")

    # The launcher's own node joins the same domain to watch the graph.
    watched = ("ROS_DOMAIN_ID", "ROS_AUTOMATIC_DISCOVERY_RANGE", "ROS_DISCOVERY_SERVER",
               "ROS_SUPER_CLIENT")
    saved = {k: os.environ.get(k) for k in watched}
    os.environ["ROS_DOMAIN_ID"] = env["ROS_DOMAIN_ID"]
    os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"] = env["ROS_AUTOMATIC_DISCOVERY_RANGE"]
    if "ROS_DISCOVERY_SERVER" in env:
        # a super client learns of every node, as multicast discovery would (graph checks).
        # Fast DDS reads these once per process: later graphs in this process stay clients
        # of this server (tests run such graphs in a process of their own).
        os.environ["ROS_DISCOVERY_SERVER"] = env["ROS_DISCOVERY_SERVER"]
        os.environ["ROS_SUPER_CLIENT"] = "TRUE"
    context = rclpy.Context()
    rclpy.init(context=context)
    watcher = rclpy.create_node("graph_launcher", namespace=NAMESPACE, context=context)
    from rclpy.executors import SingleThreadedExecutor
    executor = SingleThreadedExecutor(context=context)
    executor.add_node(watcher)
    latest: dict = {"status": None}
    run = RunFollower(run_id)

    def on_status(msg) -> None:
        if run.follows(msg.run_id):
            latest["status"] = msg
        elif line := run.refusal(msg.run_id, "round_status"):   # another server: not ours
            say(line)

    watcher.create_subscription(RoundStatus, f"{NAMESPACE}/round_status", on_status,
                                qos.ROUND_STATUS)
    evaluations: list = []
    watcher.create_subscription(
        EvaluationMetrics, f"{NAMESPACE}/evaluation", evaluations.append,
        qos.EVALUATION)

    def training_finished(wait_s: float = 0.0) -> bool:
        deadline = time.monotonic() + wait_s
        while True:
            status = latest["status"]
            if status is not None and status.finished:
                return True
            if time.monotonic() >= deadline:
                return False
            executor.spin_once(timeout_sec=0.1)

    def check_alive() -> None:
        for node in nodes:
            if not node.alive():
                code = node.proc.returncode if node.proc else None
                # The sim and the agents exit 0 once the server says training is complete;
                # its round status may still be on its way here.
                if code == 0 and training_finished(wait_s=10.0):
                    continue
                raise GraphError(f"node {node.name} exited (code {code}); its log is "
                                 f"{node.log_path}:\n{node.tail()}")

    try:
        for node in nodes:
            node.start(env)
        expected = expected_node_names(cfg)
        deadline = time.monotonic() + DISCOVERY_TIMEOUT_S
        while True:
            check_alive()
            present = set(watcher.get_node_names_and_namespaces())
            if expected <= present or training_finished():   # (a complete run: at once)
                break
            if time.monotonic() > deadline:
                missing = sorted(f"{ns}/{n}" for n, ns in expected - present)
                raise GraphError(f"graph incomplete after {DISCOVERY_TIMEOUT_S:.0f} s; missing "
                                 f"nodes {missing}; logs in {out_dir / 'logs'}")
            executor.spin_once(timeout_sec=0.1)
        say(f"graph up: {len(expected)} nodes discovered")
        started_at, shown, first_round = time.monotonic(), -1, None
        shown_evals = 0
        last_round_at, longest_round_s, last_round = time.monotonic(), 0.0, None
        while True:
            check_alive()
            executor.spin_once(timeout_sec=0.1)
            status = latest["status"]
            if status is not None and first_round is None:
                first_round = status.round
            now = time.monotonic()
            if status is not None and status.round != last_round:
                longest_round_s = max(longest_round_s, now - last_round_at)
                last_round_at, last_round = now, status.round
            limit = watchdog_limit(cfg, options, longest_round_s)
            if now - last_round_at > limit:
                raise GraphError(
                    f"no round closed for {limit:.0f} s (round {last_round or 0} is open): the "
                    f"graph is stuck. The last words of each node:\n" + "\n".join(
                        f"-- {node.name} ({node.log_path}):\n{node.tail(4)}" for node in nodes))
            if status is not None and status.round != shown and status.round > 0:
                shown = status.round
                say(format_progress(status, started_at, first_round or 0))
            while shown_evals < len(evaluations):
                m = evaluations[shown_evals]
                shown_evals += 1
                say(f"  eval round {m.round}: EE {m.energy_efficiency:.3f} Kbit/J, AoI "
                    f"{m.average_aoi:.2f} s, reward {m.cumulative_reward:.1f}")
            if status is not None and status.finished:
                break
        summary = read_summary(out_dir / "summary.json")
        if not summary.get("complete"):
            raise GraphError(f"the server reported completion but {out_dir}/summary.json is "
                             "not complete")
        return summary
    finally:
        for node in reversed(nodes):
            node.stop()
        if previous_sigterm is not None:
            signal.signal(signal.SIGTERM, previous_sigterm)
        executor.shutdown()
        watcher.destroy_node()
        context.try_shutdown()
        for key, value in saved.items():
            if value is None:
                os.environ.pop(key, None)
            else:
                os.environ[key] = value
