"""Odometry-to-setpoint latency of the bridge for a fleet of emulated vehicles.

    scripts/feddpr bench_bridge [--vehicles 10] [--seconds 15] [--stack mavros]

Starts an emulator with N vehicles and one bridge process per vehicle (as on N companion
computers; or all in one ``bridges`` process), all enabled, the policy's actions sent at
1 Hz, and a probe subscribed to each vehicle's state and setpoint topics. A setpoint's
latency is its arrival at the probe minus the arrival there of the vehicle's latest state
before it. Three configurations side by side
in one run: a setpoint on each state (the default) and on a 20 Hz timer only (a typical
offboard loop), a process per bridge; and every bridge in one process. Target: p99 <= 20 ms
for 10 vehicles.
"""

from __future__ import annotations

import argparse
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
LIB = REPO / "ros2_ws" / "install" / "feddpr_bridge" / "lib" / "feddpr_bridge"
TARGET_P99_MS = 20.0


def start(cmd: list[str], log: Path) -> subprocess.Popen:
    with open(log, "w") as out:
        return subprocess.Popen(cmd, stdout=out, stderr=subprocess.STDOUT,
                                start_new_session=True)


def stop(processes: list[subprocess.Popen]) -> None:
    for proc in processes:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGINT)
    for proc in processes:
        try:
            proc.wait(timeout=10)
        except subprocess.TimeoutExpired:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.wait()


def measure(stack: str, vehicles: int, seconds: float, answer_each_state: bool,
            one_process: bool, logs: Path) -> dict:
    """Run one configuration; return its latencies [ms] and setpoint rate."""
    import rclpy
    from feddpr_bridge.stacks import stack_profile
    from feddpr_msgs.msg import UavAction
    from geometry_msgs.msg import PoseStamped, TwistStamped
    from nav_msgs.msg import Odometry
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.qos import qos_profile_sensor_data

    profile = stack_profile(stack)
    state_msg = Odometry if profile.state == "odometry" else PoseStamped   # the first topic
    namespaces = [f"/uav{j}" for j in range(1, vehicles + 1)]
    processes = [start([sys.executable, str(LIB / "emulator_node"), "--ros-args",
                        "-p", f"stack:={stack}", "-p",
                        f"vehicle_namespaces:={namespaces!r}".replace('"', "")],
                       logs / "emulator.log")]
    common = ["-p", f"stack:={stack}", "-p", "enable_on_start:=true",
              "-p", f"answer_each_state:={str(answer_each_state).lower()}"]
    if one_process:
        processes.append(start([sys.executable, str(LIB / "bridges"), "--count", str(vehicles),
                                "--vehicle-namespace", "/uav{j}", "--ros-args", *common],
                               logs / "bridges.log"))
    for j, ns in enumerate(namespaces if not one_process else [], start=1):
        processes.append(start([
            sys.executable, str(LIB / "bridge_node"), "--ros-args", "-r",
            f"__ns:=/feddpr/uav_{j}", "-p", f"uav_id:={j}", "-p", f"vehicle_namespace:={ns}",
            *common], logs / f"bridge_{j}.log"))
    context = rclpy.Context()
    rclpy.init(context=context)
    node = rclpy.create_node("bench_bridge_probe", context=context)
    executor = SingleThreadedExecutor(context=context)
    executor.add_node(node)
    last_state = [None] * vehicles
    latencies: list[list[float]] = [[] for _ in range(vehicles)]
    recording = [False]

    def on_state(k):
        def callback(_msg):
            last_state[k] = time.perf_counter()
        return callback

    def on_setpoint(k):
        def callback(_msg):
            if recording[0] and last_state[k] is not None:
                latencies[k].append((time.perf_counter() - last_state[k]) * 1e3)
        return callback

    for k, ns in enumerate(namespaces):
        node.create_subscription(state_msg, f"{ns}/{profile.state_topics[0]}", on_state(k),
                                 qos_profile_sensor_data)
        node.create_subscription(TwistStamped, f"{ns}/{profile.command_topic}",
                                 on_setpoint(k), 10)
    actions = [node.create_publisher(UavAction, f"/feddpr/uav_{j}/action", 10)
               for j in range(1, vehicles + 1)]

    def send_actions():
        for j, pub in enumerate(actions, start=1):
            msg = UavAction()
            msg.uav_id, msg.acceleration = j, [0.2, 0.1]
            pub.publish(msg)

    try:
        deadline = time.monotonic() + 120
        recording[0] = True
        next_action = 0.0
        # warm-up: until every vehicle's setpoints flow
        while not all(latencies) and time.monotonic() < deadline:
            if time.monotonic() >= next_action:
                send_actions()
                next_action = time.monotonic() + 1.0
            executor.spin_once(timeout_sec=0.01)
        if not all(latencies):
            raise SystemExit("bench_bridge: setpoints did not start within 120 s; "
                             f"logs in {logs}")
        latencies = [[] for _ in range(vehicles)]
        end = time.monotonic() + seconds
        while time.monotonic() < end:
            if time.monotonic() >= next_action:
                send_actions()
                next_action = time.monotonic() + 1.0
            executor.spin_once(timeout_sec=0.01)
    finally:
        executor.shutdown()
        node.destroy_node()
        context.try_shutdown()
        stop(processes)
    flat = np.concatenate([np.asarray(v) for v in latencies])
    return {"p50_ms": float(np.percentile(flat, 50)), "p99_ms": float(np.percentile(flat, 99)),
            "max_ms": float(flat.max()), "setpoints_per_s": len(flat) / seconds,
            "samples": int(len(flat))}


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--vehicles", type=int, default=10)
    parser.add_argument("--seconds", type=float, default=15.0)
    parser.add_argument("--stack", default="mavros", choices=["mavros", "ardupilot", "as2"])
    parser.add_argument("--out", type=Path, default=None, help="write the results as JSON")
    args = parser.parse_args()
    logs = REPO / "logs" / "bench_bridge"
    logs.mkdir(parents=True, exist_ok=True)
    rows = {}
    for label, each, one in (("on each state", True, False), ("20 Hz timer", False, False),
                             ("on each state, one process", True, True)):
        print(f"[bench_bridge] {args.vehicles} {args.stack} vehicles, setpoint {label}, "
              f"{args.seconds:g} s ...", flush=True)
        rows[label] = measure(args.stack, args.vehicles, args.seconds, each, one, logs)
    print("\n| bridge loop | p50 (ms) | p99 (ms) | max (ms) | setpoints/s |")
    print("|---|---|---|---|---|")
    for label, row in rows.items():
        print(f"| {label} | {row['p50_ms']:.2f} | {row['p99_ms']:.2f} | {row['max_ms']:.1f} "
              f"| {row['setpoints_per_s']:.0f} |")
    event, timer = rows["on each state"], rows["20 Hz timer"]
    grouped = rows["on each state, one process"]
    print(f"\np99 ratio, on each state / timer: {event['p99_ms'] / timer['p99_ms']:.2f}; "
          f"one process / a process each: {grouped['p99_ms'] / event['p99_ms']:.2f}")
    for label, row in rows.items():
        if row is not timer:
            print(f"target p99 <= {TARGET_P99_MS:g} ms, {label}: "
                  f"{'met' if row['p99_ms'] <= TARGET_P99_MS else 'NOT met'}")
    if args.out:
        args.out.write_text(json.dumps({"vehicles": args.vehicles, "stack": args.stack,
                                        "seconds": args.seconds, "rows": rows}, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
