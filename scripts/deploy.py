"""Fly a trained model on vehicles: the digital-twin sim, the pilot, one bridge per vehicle.

    scripts/feddpr deploy --model RUN_DIR/models/global.npz --emulate
    scripts/feddpr deploy --model RUN_DIR/models/global.npz --stack mavros \
        --vehicle-namespace /uav{j}/mavros

Starts the sim in ``twin`` mode (in real time: positions measured by the bridges), the pilot
node (the model, inference only), the bridges of the model's J vehicles in one process and,
with ``--emulate``, J emulated vehicles (offboard velocity mode) on the stack's topics. The
bridges of real vehicles start disabled: enable each with
``ros2 service call /feddpr/uav_<j>/bridge/enable std_srvs/srv/SetBool "{data: true}"``
(the script never arms or enables a real vehicle). Progress every 10 steps: served UEs and AoI
per step, the bridges' modes and safety interventions. After the last episode it evaluates the
same model on the same episodes in the sim alone (same layouts, same starts) and prints both
side by side; ``<out>/deploy.json`` has them. Ctrl-C stops everything.

    scripts/feddpr deploy --model RUN_DIR/models/global.npz --emulate --train 5

trains online with the vehicles in the loop instead: a federated server starting from the
model (``initial_model``), the agents of every UAV in place of the pilot, and the twin paced
by them (``twin_pacing:=agents``: a step once every agent answered, at most one per step_s).
The run (metrics.csv, models/, round_timing.jsonl) is written to ``<out>/run``; the script
prints each round's training EE, AoI and reward, measured on the vehicles.
"""

from __future__ import annotations

import argparse
import json
import os
import signal
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from feddpr_graph import (GraphError, GraphOptions, NodeProcess,  # noqa: E402
                          executable, graph_environment, write_params_file)

REPO = Path(__file__).resolve().parents[1]
STACKS = ("mavros", "ardupilot", "as2", "px4")


def parse_args(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--model", type=Path, required=True,
                        help="RUN_DIR/models/global.npz (its RUN_DIR/config.yaml is used)")
    parser.add_argument("--stack", choices=STACKS, default="mavros")
    parser.add_argument("--emulate", action="store_true",
                        help="start emulated vehicles and enable their bridges")
    parser.add_argument("--vehicle-namespace", default="/uav{j}",
                        help="prefix of vehicle j's stack topics ({j} = 1..J)")
    parser.add_argument("--episodes", type=int, default=1)
    parser.add_argument("--steps", type=int, default=None,
                        help="steps per episode (default: the model's env.episode_steps)")
    parser.add_argument("--action", choices=("mean", "sample"), default="mean")
    parser.add_argument("--out", type=Path, default=REPO / "logs" / "deploy")
    parser.add_argument("--domain-id", type=int, default=None)
    parser.add_argument("--train", type=int, default=0, metavar="ROUNDS",
                        help="train online for ROUNDS federated rounds from the model, the "
                             "vehicles in the loop (0: fly the model, inference only)")
    args = parser.parse_args(argv)
    if args.train < 0:
        parser.error("--train takes a number of rounds >= 1 (0: no training)")
    if args.emulate and args.stack == "px4":
        parser.error("--emulate emulates the standard-message stacks only (px4_msgs is not "
                     "on PyPI): use --stack mavros, ardupilot or as2")
    if args.episodes < 1 or (args.steps is not None and args.steps < 1):
        parser.error("--episodes and --steps must be >= 1")
    return args


def model_config(args):
    from feddpr_server.checkpoint import RunPaths
    from feddpr_core.config import load_config

    config = RunPaths.of_model(args.model).config
    if not args.model.is_file():
        raise SystemExit(f"[deploy] no model file {args.model}")
    overrides = {} if args.steps is None else {"env.episode_steps": args.steps}
    if args.train:
        overrides["fl.rounds"] = args.train
    return load_config(config if config.is_file() else None, overrides), config


def plan(cfg, config: Path, args, params: Path) -> list[NodeProcess]:
    from feddpr_core.run_identity import ros_argument

    j, logs = cfg.env.num_uavs, args.out / "logs"
    ros = ["--ros-args", "--params-file", str(params)]
    nodes = []
    if args.emulate:
        vehicles = [args.vehicle_namespace.replace("{j}", str(k)) for k in range(1, j + 1)]
        nodes.append(NodeProcess("emulator", [
            str(executable("feddpr_bridge", "emulator_node")), "--ros-args", "-r",
            "__ns:=/feddpr", "-p", f"stack:={args.stack}", "-p",
            "vehicle_namespaces:=[" + ",".join(f"'{v}'" for v in vehicles) + "]",
            "-p", f"heterogeneity_alpha:={cfg.env.heterogeneity_alpha}"], logs / "emulator.log"))
    nodes.append(NodeProcess("bridges", [
        str(executable("feddpr_bridge", "bridges")), "--count", str(j), "--vehicle-namespace",
        args.vehicle_namespace, *ros, "-p", f"stack:={args.stack}",
        "-p", f"enable_on_start:={str(args.emulate).lower()}"], logs / "bridges.log"))
    twin = ["-p", "mode:=twin", "-p", f"rate_hz:={1.0 / cfg.env.step_s}"]
    if args.train:
        # the server goes on from the model; the agents fly and learn; the twin waits for them
        run = ["-p", ros_argument(args.run_id)]
        nodes.append(NodeProcess("fl_server", [
            str(executable("feddpr_server", "server_node")), *ros, *run,
            "-p", f"out_dir:={args.out / 'run'}", "-p", "resume:=false",
            "-p", f"initial_model:={args.model.resolve()}"], logs / "fl_server.log"))
        nodes.append(NodeProcess("agents", [
            str(executable("feddpr_agents", "agents")), *ros, *run], logs / "agents.log"))
        twin += [*run, "-p", "twin_pacing:=agents"]
    else:
        nodes.append(NodeProcess("pilot", [
            str(executable("feddpr_bridge", "pilot_node")), "--ros-args",
            "-p", f"model:={args.model}", "-p", f"config_file:={config}",
            "-p", f"action:={args.action}"], logs / "pilot.log"))
        twin += ["-p", f"max_episodes:={args.episodes}"]
    nodes.append(NodeProcess("sim", [str(executable("feddpr_sim", "sim_node")), *ros, *twin],
                             logs / "sim.log"))
    return nodes


class Monitor:
    """Watches the twin's steps, the bridges' statuses and the episodes' metrics."""

    def __init__(self, num_uavs: int):
        import rclpy
        from feddpr_msgs.msg import BridgeStatus, EpisodeMetrics, FleetState
        from rclpy.executors import SingleThreadedExecutor

        from feddpr_core import qos

        self.context = rclpy.Context()
        rclpy.init(context=self.context)
        self.node = rclpy.create_node("deploy_monitor", namespace="feddpr",
                                      context=self.context)
        self.executor = SingleThreadedExecutor(context=self.context)
        self.executor.add_node(self.node)
        self.status: dict[int, object] = {}
        self.episodes: list = []
        self.starts: dict[int, np.ndarray] = {}
        self.last_state = None
        self.node.create_subscription(FleetState, "fleet_state", self.on_fleet, qos.COMMAND)
        self.node.create_subscription(EpisodeMetrics, "episode_metrics", self.on_episode,
                                      qos.EPISODE_METRICS)
        self.interventions_at_end: dict[int, int] = {}
        for uav in range(1, num_uavs + 1):
            self.node.create_subscription(
                BridgeStatus, f"uav_{uav}/bridge_status",
                lambda msg, uav=uav: self.status.__setitem__(uav, msg), 10)

    def interventions(self) -> int:
        return sum(s.interventions for s in self.status.values())

    def on_episode(self, msg) -> None:
        # counted when the episode ends: after the last one the bridges hold (no actions)
        self.episodes.append(msg)
        self.interventions_at_end[msg.episode] = self.interventions()

    def on_fleet(self, msg) -> None:
        self.last_state = msg
        if msg.step == 0:
            self.starts[msg.episode] = np.array(
                [[u.position.x - u.area_origin.x, u.position.y - u.area_origin.y]
                 for u in msg.uavs])

    def progress(self) -> str:
        msg = self.last_state
        if msg is None:
            return "waiting for the twin's first step"
        served = np.mean([u.num_served for u in msg.uavs]) if msg.uavs else 0.0
        aoi = np.mean([u.mean_aoi_served for u in msg.uavs]) if msg.uavs else 0.0
        modes = [s.mode for s in self.status.values()]
        interventions = self.interventions()
        refused = sum(s.refused for s in self.status.values())
        counts = ", ".join(f"{modes.count(m)} {m}" for m in ("policy", "hold", "disabled")
                           if modes.count(m))
        return (f"episode {msg.episode} step {msg.step}/{msg.episode_steps}: "
                f"{served:.1f} UEs served per UAV, AoI {aoi:.1f} s; bridges {counts or 'none'}, "
                f"{interventions} interventions, {refused} refused")

    def spin(self, seconds: float) -> None:
        end = time.monotonic() + seconds
        while time.monotonic() < end:
            self.executor.spin_once(timeout_sec=0.05)

    def close(self) -> None:
        self.executor.shutdown()
        self.node.destroy_node()
        self.context.try_shutdown()


def sim_only(cfg, args, episode: int, starts: np.ndarray | None) -> dict:
    """Fly the same model on the same episode in the sim alone (same layout, same starts)."""
    from feddpr_agents.evaluation import Pilot
    from feddpr_agents.networks import build_layout
    from feddpr_server.checkpoint import load_model
    from feddpr_sim.world import FleetWorld, episode_seed

    world = FleetWorld(cfg.env)
    params, _ = load_model(args.model)
    pilot = Pilot(cfg, build_layout(world.obs_dim, cfg.ppo), params, world.num_uavs,
                  args.action)
    obs = world.reset(episode_seed(cfg.fl.seed, episode), start_m=starts)
    pilot.reset(episode)
    while not world.done:
        obs = world.step(pilot.act(obs)).obs
    fleet = world.episode_metrics().fleet
    return {"ee": fleet.energy_efficiency_kbits_per_j, "aoi": fleet.avg_aoi_s,
            "reward": fleet.cumulative_reward, "collisions": fleet.collisions,
            "same_starts": starts is not None}


def training_report(args) -> dict:
    """Print and return each round's training metrics, measured on the vehicles."""
    from feddpr_server.checkpoint import RunPaths
    from feddpr_server.metrics import read_metrics_csv, read_summary

    paths = RunPaths(args.out / "run")
    # (the last row, R, is the final model's evaluation: nothing was trained in it)
    rounds = [{"round": int(row["round"]), "train_ee": float(row["train_ee"]),
               "train_aoi": float(row["train_aoi"]), "train_reward": float(row["train_reward"])}
              for row in read_metrics_csv(paths.metrics) if row["train_ee"]]
    summary = read_summary(paths.summary)
    print("\n| round | EE on the vehicles (Kbits/J) | AoI (s) | reward |")
    print("|---|---|---|---|")
    for row in rounds:
        print(f"| {row['round']} | {row['train_ee']:.2f} | {row['train_aoi']:.1f} | "
              f"{row['train_reward']:.0f} |")
    return {"run": str(paths.root), "rounds": rounds, "complete": bool(summary.get("complete")),
            "final_model": str(paths.models / "global.npz"),
            "final_model_sha256": summary.get("final_model_sha256")}


def _terminated(signum, frame):
    raise KeyboardInterrupt     # SIGTERM stops the deployment as Ctrl-C does


def main(argv=None) -> int:
    from feddpr_core.run_identity import new_run_id

    args = parse_args(argv)
    args.run_id = new_run_id()
    cfg, config = model_config(args)
    args.out.mkdir(parents=True, exist_ok=True)
    params = write_params_file(cfg, args.out)
    env = graph_environment(GraphOptions(domain_id=args.domain_id))
    os.environ["ROS_DOMAIN_ID"] = env["ROS_DOMAIN_ID"]         # the monitor joins the graph
    os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"] = env["ROS_AUTOMATIC_DISCOVERY_RANGE"]
    try:
        nodes = plan(cfg, config, args, params)
    except GraphError as exc:
        print(f"[deploy] {exc}", file=sys.stderr)
        return 2
    signal.signal(signal.SIGTERM, _terminated)
    monitor = Monitor(cfg.env.num_uavs)
    sim = nodes[-1]
    code = 0
    episodes = (f"{args.train} round(s) of online training, "
                f"{cfg.episodes_per_round} episodes each,"
                if args.train else f"{args.episodes} episode(s)")
    print(f"[deploy] {cfg.env.num_uavs} {'emulated ' if args.emulate else ''}{args.stack} "
          f"vehicles, {episodes} of {cfg.env.episode_steps} steps in real "
          f"time ({cfg.env.episode_steps * cfg.env.step_s:.0f} s each), domain "
          f"{env['ROS_DOMAIN_ID']}; logs in {args.out / 'logs'}", flush=True)
    if not args.emulate:
        print("[deploy] the bridges are disabled: enable each vehicle with ros2 service call "
              "/feddpr/uav_<j>/bridge/enable std_srvs/srv/SetBool \"{data: true}\"",
              flush=True)
    try:
        # The sim first: its step 0 (where the vehicles start, which the comparison reuses)
        # waits for every vehicle, and by then it must know this monitor is listening.
        sim.start(env)
        deadline = time.monotonic() + 60.0
        while not monitor.node.count_publishers("/feddpr/fleet_state"):
            if not sim.alive() or time.monotonic() > deadline:
                raise GraphError(f"the sim did not come up; its log {sim.log_path}:\n"
                                 f"{sim.tail()}")
            monitor.spin(0.1)
        for node in nodes[:-1]:
            node.start(env)
        last_print = 0.0
        while sim.alive():
            monitor.spin(1.0)
            for node in nodes[:-1]:
                # training over, the agents exit 0 (the server stays up, idle, till stopped)
                if not node.alive() and not (args.train and node.proc.returncode == 0):
                    raise GraphError(f"{node.name} exited ({node.proc.returncode}); its log "
                                     f"{node.log_path}:\n{node.tail()}")
            if time.monotonic() - last_print >= 10.0:
                print(f"[deploy] {monitor.progress()}", flush=True)
                last_print = time.monotonic()
        monitor.spin(1.0)
        if sim.proc.returncode != 0:
            raise GraphError(f"the sim exited {sim.proc.returncode}; its log {sim.log_path}:\n"
                             f"{sim.tail()}")
    except GraphError as exc:
        print(f"[deploy] {exc}", file=sys.stderr)
        code = 1
    except KeyboardInterrupt:
        print("[deploy] stopped", file=sys.stderr)
        code = 130
    finally:
        for node in reversed(nodes):
            node.stop()
        monitor.close()
    if code:
        return code
    if args.train:
        training = training_report(args)
        (args.out / "deploy.json").write_text(json.dumps({
            "model": str(args.model), "stack": args.stack, "emulate": args.emulate,
            "steps": cfg.env.episode_steps, "training": training,
            "bridge_interventions": monitor.interventions()}, indent=1))
        print(f"[deploy] done: {len(training['rounds'])} round(s) trained on the vehicles; "
              f"the model is {training['final_model']}; {args.out / 'deploy.json'}")
        return 0 if training["complete"] else 1
    rows = []
    for metrics in monitor.episodes:
        alone = sim_only(cfg, args, metrics.episode, monitor.starts.get(metrics.episode))
        rows.append({"episode": metrics.episode,
                     "bridge_interventions": monitor.interventions_at_end[metrics.episode],
                     "twin": {"ee": metrics.energy_efficiency, "aoi": metrics.average_aoi,
                              "reward": metrics.cumulative_reward},
                     "sim_only": alone})
    print("\n| episode | EE twin / sim (Kbits/J) | AoI twin / sim (s) | reward twin / sim |")
    print("|---|---|---|---|")
    for row in rows:
        t, s = row["twin"], row["sim_only"]
        print(f"| {row['episode']} | {t['ee']:.2f} / {s['ee']:.2f} | {t['aoi']:.1f} / "
              f"{s['aoi']:.1f} | {t['reward']:.0f} / {s['reward']:.0f} |")
    interventions = max(monitor.interventions_at_end.values(), default=0)
    (args.out / "deploy.json").write_text(json.dumps({
        "model": str(args.model), "stack": args.stack, "emulate": args.emulate,
        "steps": cfg.env.episode_steps, "action": args.action, "episodes": rows,
        "bridge_interventions": interventions}, indent=1))
    print(f"[deploy] done: {len(rows)} episode(s), {interventions} setpoints held or capped "
          "by the bridges' safety layer while the model flew; "
          f"{args.out / 'deploy.json'}")
    return 0 if rows else 1


if __name__ == "__main__":
    sys.exit(main())
