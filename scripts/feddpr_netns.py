"""Two test hosts on one machine: network namespaces joined by a veth pair, with packet loss.

    with HostPair(loss=0.1) as hosts:
        subprocess.Popen(hosts.exec_prefix("a") + ["server_node", ...], env=hosts.env(...))

Host "a" is 10.203.<k>.1 and host "b" 10.203.<k>.2 (k from this process's pid), each with
its loopback and a route for multicast. ``loss`` drops that share of the packets leaving each
side, at random: a classic BPF program on the veth's clsact egress hook, in direct-action
mode (it reads the kernel's random number and answers TC_ACT_SHOT above the threshold), since
this kind of sandbox kernel has neither netem nor the tc action modules. The namespaces
exist only while the ``with`` block runs; their veth goes with them. Needs root, ``ip`` and
``tc``; ``unavailable()`` says why not.
"""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import time
from pathlib import Path

SKF_AD_RANDOM = 0xFFFFF000 + 56     # SKF_AD_OFF + SKF_AD_RANDOM: "ld rand" in classic BPF
TC_ACT_SHOT = 2


def _run(*cmd: str) -> None:
    subprocess.run(cmd, check=True, capture_output=True, text=True, timeout=30)


def random_drop_bytecode(loss: float) -> str:
    """Return classic BPF for tc: drop a packet when a random u32 exceeds (1 - loss) 2^32."""
    if not 0.0 <= loss < 1.0:
        raise ValueError(f"loss is a probability in [0, 1), got {loss}")
    threshold = int((1.0 - loss) * 2 ** 32) - 1
    # ld rand; jgt #threshold, 0, 1; ret #SHOT; ret #OK
    return (f"4,32 0 0 {SKF_AD_RANDOM},37 0 1 {threshold},6 0 0 {TC_ACT_SHOT},6 0 0 0")


def unavailable() -> str | None:
    """Return why namespaced hosts cannot be made here, or None when they can."""
    if os.geteuid() != 0:
        return "network namespaces need root"
    for tool in ("ip", "tc"):
        if shutil.which(tool) is None:
            return f"{tool} (iproute2) is not installed"
    probe = f"fdpr{os.getpid()}probe"
    try:
        _run("ip", "netns", "add", probe)
    except (subprocess.CalledProcessError, OSError) as exc:
        return f"ip netns add failed: {getattr(exc, 'stderr', exc)}".strip()
    _run("ip", "netns", "del", probe)
    return None


class HostPair:
    """Hosts "a" and "b": two network namespaces, a veth between them, optional loss."""

    def __init__(self, loss: float = 0.0):
        self.loss = loss
        tag = os.getpid() % 100000
        self.names = {"a": f"fdpr{tag}a", "b": f"fdpr{tag}b"}
        subnet = f"10.203.{tag % 250}"
        self.addresses = {"a": f"{subnet}.1", "b": f"{subnet}.2"}
        self.links = {"a": f"fdpr{tag}va", "b": f"fdpr{tag}vb"}

    def __enter__(self) -> "HostPair":
        try:
            for host in ("a", "b"):
                _run("ip", "netns", "add", self.names[host])
            _run("ip", "link", "add", self.links["a"], "type", "veth", "peer", "name",
                 self.links["b"])
            for host in ("a", "b"):
                ns, link = self.names[host], self.links[host]
                _run("ip", "link", "set", link, "netns", ns)
                _run("ip", "-n", ns, "addr", "add", f"{self.addresses[host]}/24", "dev", link)
                _run("ip", "-n", ns, "link", "set", "lo", "up")
                _run("ip", "-n", ns, "link", "set", link, "up")
                _run("ip", "-n", ns, "route", "add", "224.0.0.0/4", "dev", link)
            if self.loss:
                self.set_loss(self.loss)
        except BaseException:
            self.__exit__(None, None, None)
            raise
        return self

    def set_loss(self, loss: float) -> None:
        """Drop ``loss`` of the packets each side sends (replaces a previous setting)."""
        bytecode = random_drop_bytecode(loss)
        for host in ("a", "b"):
            ns, link = self.names[host], self.links[host]
            subprocess.run(["ip", "netns", "exec", ns, "tc", "qdisc", "del", "dev", link,
                            "clsact"], capture_output=True, timeout=30)
            _run("ip", "netns", "exec", ns, "tc", "qdisc", "add", "dev", link, "clsact")
            if loss:
                _run("ip", "netns", "exec", ns, "tc", "filter", "add", "dev", link, "egress",
                     "bpf", "da", "bytecode", bytecode)
        self.loss = loss

    def partition(self, cut: bool = True) -> None:
        """Drop every packet both ways (``cut``), or go back to the configured loss."""
        if not cut:
            self.set_loss(self.loss)
            return
        for host in ("a", "b"):
            ns, link = self.names[host], self.links[host]
            subprocess.run(["ip", "netns", "exec", ns, "tc", "qdisc", "del", "dev", link,
                            "clsact"], capture_output=True, timeout=30)
            _run("ip", "netns", "exec", ns, "tc", "qdisc", "add", "dev", link, "clsact")
            _run("ip", "netns", "exec", ns, "tc", "filter", "add", "dev", link, "egress",
                 "bpf", "da", "bytecode", f"1,6 0 0 {TC_ACT_SHOT}")   # ret #SHOT

    def limit_rate(self, rate: str) -> None:
        """Cap each side's sending rate with a token bucket (tc tbf), e.g. "2mbit"."""
        for host in ("a", "b"):
            ns, link = self.names[host], self.links[host]
            _run("ip", "netns", "exec", ns, "tc", "qdisc", "replace", "dev", link, "root",
                 "tbf", "rate", rate, "burst", "32kbit", "latency", "400ms")

    def exec_prefix(self, host: str) -> list[str]:
        """Return the command prefix that runs a program on ``host``."""
        return ["ip", "netns", "exec", self.names[host]]

    def static_peers(self) -> str:
        """Return ROS_STATIC_PEERS naming both hosts."""
        return ";".join(self.addresses.values())

    def __exit__(self, *exc) -> None:
        for ns in self.names.values():
            subprocess.run(["ip", "netns", "del", ns], capture_output=True, timeout=30)


# a Fast DDS discovery server's customary port (fastdds discovery's default)
DISCOVERY_SERVER_PORT = 11811


def train_across_hosts(hosts: HostPair, cfg, out: Path, during=None,
                       domain_id: int | None = None, timeout_s: float = 180.0,
                       discovery_server: bool = False) -> dict:
    """Train ``cfg`` with the server on host a and sim_with_agents on host b; the summary.

    Discovery is unicast between the two (ROS_STATIC_PEERS), or with ``discovery_server``
    through a Fast DDS discovery server on host a's address (no multicast, no static
    peers); over UDP only, with the lossy-link profile. ``during(rounds_closed)`` is called
    while the run goes on, with the rounds closed so far. Raises RuntimeError, with the
    nodes' last lines, when a node dies or the run takes longer than ``timeout_s``.
    """
    import feddpr_graph
    from feddpr_graph import GraphOptions, graph_environment, plan_nodes
    from feddpr_server.metrics import rounds_recorded
    from feddpr_core.run_identity import new_run_id

    out.mkdir()
    if discovery_server:
        peers = {"discovery_server": f"{hosts.addresses['a']}:{DISCOVERY_SERVER_PORT}",
                 "start_discovery_server": True}
    else:
        peers = {"static_peers": hosts.static_peers()}
    options = GraphOptions(domain_id=int(os.environ["ROS_DOMAIN_ID"]) if domain_id is None
                           else domain_id,
                           sim_with_agents=True, discovery_range="SUBNET", lossy_link=True,
                           **peers)
    env = graph_environment(options)
    env.pop(feddpr_graph.DIE_WITH_PARENT_ENV)     # ip netns exec sits between us
    params = feddpr_graph.write_params_file(cfg, out)
    nodes = plan_nodes(cfg, out, params, options, new_run_id())
    on_host = {"discovery_server": "a", "fl_server": "a", "sim_with_agents": "b"}
    for node in nodes:
        node.cmd = hosts.exec_prefix(on_host[node.name]) + node.cmd
    try:
        for node in nodes:
            node.start(env)
        deadline = time.monotonic() + timeout_s
        summary = out / "summary.json"
        while not (summary.exists() and json.loads(summary.read_text())["complete"]):
            alive = all(n.alive() for n in nodes)
            if time.monotonic() > deadline or not alive:
                what = "lost a node" if not alive else f"took over {timeout_s:.0f} s"
                raise RuntimeError(f"the run across hosts {what}:\n"
                                   + "\n".join(n.tail(15) for n in nodes))
            if during is not None:
                during(rounds_recorded(out))
            time.sleep(0.5)
    finally:
        for node in reversed(nodes):
            node.stop()
    return json.loads(summary.read_text())
