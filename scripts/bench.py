#!/usr/bin/env python3
"""feddpr benchmarks: every figure next to its anchor, measured in the same run.

    scripts/feddpr bench [--quick | --full] [--out results/bench/bench-<date>.json]

Sizes: --quick (~35 s; the test suite; one tiny graph: 2 UAVs, 1 round, 5-step episodes),
default "medium" (a few minutes: graph runs of a few rounds), --full (the 300-round, 10-UAV
whole runs; tens of minutes).
Prints a table (figure, ours, anchor, ratio, target, pass) and writes the same figures, with
every raw repetition and the machine, to JSON. Targets are reported, never asserted.
Rows are described in docs/benchmarks.md.
"""

from __future__ import annotations

import argparse
import datetime as dt
import json
import os
import platform
import statistics
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

import numpy as np
import psutil

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO / "scripts"))

SIZES = {
    # graph_rounds: layout (a), a process per agent; graph_b_rounds: layouts (b), all agents in
    # one process, and (c), the sim and all agents in one process (the default of
    # `scripts/feddpr train`, the one the <= 2 target is read on)
    "quick":  dict(reps=3, sim_episodes=3, fwd_calls=300, sb3_iters=4, rtt_reps=20,
                   inproc_rounds=3, graph_rounds=1, graph_b_rounds=0, graph_tiny=True,
                   repro_rounds=3),
    "medium": dict(reps=5, sim_episodes=6, fwd_calls=1000, sb3_iters=8, rtt_reps=50,
                   inproc_rounds=8, graph_rounds=4, graph_b_rounds=8, target_pairs=3,
                   repro_rounds=12, service_pairs=2),
    "full":   dict(reps=7, sim_episodes=10, fwd_calls=2000, sb3_iters=12, rtt_reps=100,
                   inproc_rounds=300, graph_rounds=4, graph_b_rounds=300, target_pairs=0,
                   repro_rounds=40, service_pairs=2),
}
# The graph's process layouts, and the one the <= 2x target is read on (the main job's).
LAYOUTS = (("graph_a", "(a) separate agent processes"), ("graph_b", "(b) agents in one process"),
           ("graph_c", "(c) sim and agents in one process"))
TARGET_LAYOUT = "graph_c"
PAPER_PARAMS = 122_254            # the paper's model size (489,016 B as float32)
COMPANION_BUDGET_MIB = 4096       # companion-computer RAM budget for the 12-node graph (target)
REPRODUCTION_TARGET_S = 2 * 3600  # the whole reproduction at its default seeds, in process


# ------------------------------------------------------------------ statistics
def summarize(samples) -> dict:
    xs = sorted(float(x) for x in samples)
    if not xs:
        return {"n": 0}
    q = np.percentile(xs, [25, 75]) if len(xs) > 1 else [xs[0], xs[0]]
    return {"n": len(xs), "median": statistics.median(xs), "q1": float(q[0]), "q3": float(q[1]),
            "min": xs[0], "max": xs[-1], "raw": [float(x) for x in samples]}


def timed(fn, reps: int, warmup: int = 1) -> list[float]:
    for _ in range(warmup):
        fn()
    out = []
    for _ in range(reps):
        t0 = time.perf_counter()
        fn()
        out.append(time.perf_counter() - t0)
    return out


def machine_info() -> dict:
    import torch
    cpu = platform.processor()
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                cpu = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    try:
        commit = subprocess.run(["git", "rev-parse", "HEAD"], cwd=REPO, capture_output=True,
                                text=True, check=True).stdout.strip()
        dirty = bool(subprocess.run(["git", "status", "--porcelain"], cwd=REPO,
                                    capture_output=True, text=True).stdout.strip())
    except (OSError, subprocess.CalledProcessError):
        commit, dirty = None, None
    try:
        import stable_baselines3
        sb3 = stable_baselines3.__version__
    except ImportError:
        sb3 = None
    return {"cpu_model": cpu, "cores": os.cpu_count(),
            "affinity_cores": len(os.sched_getaffinity(0)), "loadavg": os.getloadavg(),
            "python": platform.python_version(), "torch": torch.__version__,
            "numpy": np.__version__, "stable_baselines3": sb3, "platform": platform.platform(),
            "git_commit": commit, "git_dirty": dirty}


# ------------------------------------------------------------------ 1. simulator
def bench_simulator(cfg, size) -> dict:
    import torch
    from feddpr_agents.client import LocalTrainer, episode_seeds_for
    from feddpr_agents.networks import build_layout, init_parameters
    from feddpr_sim.world import FleetWorld

    world = FleetWorld(cfg.env)
    j, t_steps = world.num_uavs, cfg.env.episode_steps
    rng = np.random.default_rng(0)
    actions = rng.uniform(-1, 1, (t_steps, j, 2)).astype(np.float32)

    def episode():
        world.reset(7)
        for t in range(t_steps):
            world.step(actions[t])

    ep = timed(episode, size["sim_episodes"])
    steps_per_s = [t_steps / s for s in ep]
    step_us = [s / t_steps * 1e6 for s in ep]

    layout = build_layout(world.obs_dim, cfg.ppo)
    trainer = LocalTrainer(cfg, layout, range(j), cfg.fl.seed)
    theta0 = init_parameters(layout, cfg.fl.seed, cfg.ppo.initial_log_std)
    trainer.start_round(0, theta0, 0.0)
    obs = torch.from_numpy(world.reset(3)).unsqueeze(1)          # (J, 1, obs_dim)
    tensors = trainer.model.split(trainer.theta)
    calls = size["fwd_calls"]

    def forwards():
        with torch.inference_mode():
            for _ in range(calls):
                trainer.model.policy_mean(tensors, obs)

    fwd_us = [s / calls * 1e6 for s in timed(forwards, size["reps"])]

    # one local iteration's update (C = J): rollout untimed, update() timed
    update_s = []
    for rep in range(size["reps"] + 1):
        trainer.start_round(rep, theta0, 0.0)
        seeds = episode_seeds_for(cfg, rep, 0)
        o = world.reset(seeds[0])
        done = False
        while not done:
            r = world.step(trainer.act(o))
            trainer.observe(r.reward, r.done)
            o, done = r.obs, r.done
        t0 = time.perf_counter()
        trainer.update()
        if rep > 0:                    # rep 0 is the warm-up
            update_s.append(time.perf_counter() - t0)
    return {"num_uavs": j, "obs_dim": world.obs_dim, "param_count": layout.total_size,
            "steps_per_s": summarize(steps_per_s), "step_us": summarize(step_us),
            "policy_forward_us": summarize(fwd_us), "ppo_update_ms": summarize(
                [s * 1e3 for s in update_s])}


# ------------------------------------------------------------------ 2. local training
def bench_local_training(cfg, size) -> dict:
    from feddpr_agents.client import LocalTrainer, episode_seeds_for
    from feddpr_agents.networks import build_layout, init_parameters
    from feddpr_sim.world import FleetWorld

    out = {}
    for label, ids in (("c1", [0]), ("c10", list(range(cfg.env.num_uavs)))):
        world = FleetWorld(cfg.env, uav_ids=[j + 1 for j in ids])
        layout = build_layout(world.obs_dim, cfg.ppo)
        trainer = LocalTrainer(cfg, layout, ids, cfg.fl.seed)
        trainer.start_round(0, init_parameters(layout, cfg.fl.seed, cfg.ppo.initial_log_std), 0.0)
        it = iter(range(10 ** 6))

        def one_iteration():
            trainer.collect_and_update(world, episode_seeds_for(cfg, 0, next(it)))

        secs = timed(one_iteration, size["reps"], warmup=1)
        out[f"iteration_ms_{label}"] = summarize([s * 1e3 for s in secs])
        out[f"per_uav_ms_{label}"] = summarize([s * 1e3 / len(ids) for s in secs])
    out["sb3"] = bench_sb3(cfg, size)
    return out


def bench_sb3(cfg, size) -> dict:
    try:
        import stable_baselines3  # noqa: F401
    except ImportError:
        return {"skipped": "stable-baselines3 is not installed: "
                           "pip install -r requirements/bench.txt"}
    import gymnasium as gym
    import torch
    from stable_baselines3 import PPO
    from stable_baselines3.common.callbacks import BaseCallback

    import feddpr_sim.gym_env  # noqa: F401  (registers the id)

    class IterationClock(BaseCallback):
        def __init__(self):
            super().__init__()
            self.starts: list[float] = []

        def _on_rollout_start(self) -> None:
            self.starts.append(time.perf_counter())

        def _on_step(self) -> bool:
            return True

    t = cfg.env.episode_steps
    env = gym.make("feddpr/UavMec-v0", env_cfg=cfg.env, uav_id=1)
    import warnings
    warnings.filterwarnings("ignore", message="You have specified a mini-batch size")
    model = PPO("MlpPolicy", env, n_steps=t, batch_size=cfg.ppo.batch_size,
                n_epochs=cfg.ppo.epochs, learning_rate=cfg.ppo.learning_rate,
                gamma=cfg.ppo.gamma, gae_lambda=cfg.ppo.gae_lambda,
                max_grad_norm=cfg.ppo.max_grad_norm, device="cpu", seed=0, verbose=0,
                policy_kwargs=dict(net_arch=dict(pi=list(cfg.ppo.policy_hidden),
                                                 vf=list(cfg.ppo.value_hidden)),
                                   activation_fn=torch.nn.Tanh,
                                   optimizer_class=torch.optim.SGD))
    clock = IterationClock()
    iters = size["sb3_iters"]
    # +1 warm-up iteration, +1 so the last timed iteration has an end mark
    model.learn(total_timesteps=t * (iters + 2), callback=clock)
    marks = clock.starts
    secs = [b - a for a, b in zip(marks[1:], marks[2:])]       # drop the warm-up iteration
    n_params = sum(p.numel() for p in model.policy.parameters())
    env.close()
    return {"iteration_ms": summarize([s * 1e3 for s in secs]), "param_count": int(n_params),
            "config": {"n_steps": t, "batch_size": cfg.ppo.batch_size, "n_epochs": cfg.ppo.epochs,
                       "lr": cfg.ppo.learning_rate, "optimizer": "SGD",
                       "max_grad_norm": cfg.ppo.max_grad_norm,
                       "pi": list(cfg.ppo.policy_hidden), "vf": list(cfg.ppo.value_hidden),
                       "activation": "tanh"}}


# ------------------------------------------------------------------ 3. compute limit
def layer_shapes(obs_dim: int, ppo_cfg, action_dim: int = 2) -> list[tuple[int, int]]:
    pol = [obs_dim, *ppo_cfg.policy_hidden, action_dim]
    val = [obs_dim, *ppo_cfg.value_hidden, 1]
    return [(a, b) for w in (pol, val) for a, b in zip(w[:-1], w[1:])]


def minibatch_flops(shapes, batch: int, obs_dim: int) -> int:
    """Count the matmul FLOPs of forward + backward of one minibatch of one model.

    Forward: 2·B·in·out per layer; backward: 2·B·in·out for the weight gradient and, except
    for each net's input layer (the observation needs no gradient), 2·B·in·out for the input
    gradient.
    """
    return sum(2 * batch * a * b * (2 if a == obs_dim else 3) for a, b in shapes)


def bench_compute_limit(cfg, obs_dim: int, size) -> dict:
    import torch
    shapes = layer_shapes(obs_dim, cfg.ppo)
    c, n = cfg.env.num_uavs, cfg.env.episode_steps * cfg.ppo.episodes_per_iteration
    bsz = cfg.ppo.batch_size
    batches = [min(bsz, n - s) for s in range(0, n, bsz)]           # 64, 64, 22
    per_iter = cfg.ppo.epochs
    iters = cfg.fl.local_iterations
    flops_round = sum(minibatch_flops(shapes, b, obs_dim) for b in batches) * per_iter * iters * c

    g = torch.Generator().manual_seed(0)

    def mats(b):
        ops = []
        for k, (a, o) in enumerate(shapes):
            x = torch.randn(c, b, a, generator=g)
            w = torch.randn(c, o, a, generator=g)
            bias = torch.randn(c, 1, o, generator=g)
            gy = torch.randn(c, b, o, generator=g)
            input_layer = a == obs_dim
            ops.append((x, w, bias, gy, input_layer))
        return ops

    sets = {b: mats(b) for b in set(batches)}

    def run(b):
        for x, w, bias, gy, input_layer in sets[b]:
            torch.baddbmm(bias, x, w.transpose(1, 2))               # forward
            torch.bmm(gy.transpose(1, 2), x)                        # dW
            if not input_layer:
                torch.bmm(gy, w)                                    # dX

    reps = max(size["reps"], 5)
    inner = 20
    per_mb = {}
    for b in set(batches):
        secs = timed(lambda: [run(b) for _ in range(inner)], reps, warmup=2)
        per_mb[b] = [s / inner for s in secs]
    # lower bound of one round: every minibatch of every UAV (batched over C) at that speed
    round_s = [sum(per_mb[b][r] for b in batches) * per_iter * iters for r in range(reps)]
    gflops = [flops_round / s / 1e9 for s in round_s]
    return {"layer_shapes": shapes, "minibatch_sizes": batches, "num_uavs": c,
            "flops_per_round": int(flops_round), "matmul_gflops": summarize(gflops),
            "limit_round_ms": summarize([s * 1e3 for s in round_s]),
            "minibatch_matmul_ms": {str(b): summarize([s * 1e3 for s in v])
                                    for b, v in per_mb.items()}}


# ------------------------------------------------------------------ 4a. service round trip
def bench_model_rtt(sizes_p: list[int], reps: int) -> dict:
    import rclpy
    from rclpy.executors import SingleThreadedExecutor

    from feddpr_core.model_chunks import DEFAULT_CHUNK_SIZE, ChunkAssembler
    from feddpr_core.model_transfer import chunk_message
    from feddpr_msgs.srv import GetGlobalModel, UploadUpdate
    from feddpr_core.hashing import param_checksum

    domain = 150 + os.getpid() % 60
    ns = f"/feddpr_bench_{os.getpid()}"
    env = dict(os.environ, ROS_DOMAIN_ID=str(domain), OMP_NUM_THREADS="1")
    cmd = [sys.executable, str(REPO / "scripts" / "feddpr_bench_peer.py"), "--namespace", ns]
    for p in sizes_p:
        cmd += ["--params", str(p)]
    peer = subprocess.Popen(cmd, env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
                            text=True)
    context = rclpy.Context()
    rclpy.init(context=context, domain_id=domain)
    node = rclpy.create_node("bench_client", namespace=ns, context=context)
    executor = SingleThreadedExecutor(context=context)
    executor.add_node(node)
    out = {"chunk_size": DEFAULT_CHUNK_SIZE}
    try:
        def call(client, request):
            future = client.call_async(request)
            executor.spin_until_future_complete(future, timeout_sec=30.0)
            if not future.done():
                raise RuntimeError("service call timed out")
            return future.result()

        for p in sizes_p:
            get = node.create_client(GetGlobalModel, f"get_global_model_{p}")
            up = node.create_client(UploadUpdate, f"upload_update_{p}")
            t0 = time.monotonic()
            while not (get.service_is_ready() and up.service_is_ready()):
                if peer.poll() is not None or time.monotonic() - t0 > 60:
                    raise RuntimeError(f"bench peer not reachable: {peer.stdout.read()}")
                executor.spin_once(timeout_sec=0.1)
            local = np.random.default_rng(1).standard_normal(p).astype(np.float32)
            local_sum = param_checksum(local)
            assembler = ChunkAssembler(p)
            chunks = -(-p // DEFAULT_CHUNK_SIZE)

            parts = {"down": [], "up": []}

            def round_trip():
                model = None
                t0 = time.perf_counter()
                for k in range(chunks):                        # download, as an agent does
                    resp = call(get, GetGlobalModel.Request(uav_id=1, chunk_index=k))
                    model, err = assembler.add(resp.model, key=0)
                    if err:
                        raise RuntimeError(err)
                assert model is not None
                t1 = time.perf_counter()
                for k in range(chunks):                        # upload
                    req = UploadUpdate.Request(uav_id=1, round=0, num_samples=450)
                    req.model = chunk_message(local, k, DEFAULT_CHUNK_SIZE, local_sum)
                    resp = call(up, req)
                    if not resp.accepted:
                        raise RuntimeError(resp.reason)
                parts["down"].append((t1 - t0) * 1e3)
                parts["up"].append((time.perf_counter() - t1) * 1e3)

            secs = timed(round_trip, reps, warmup=3)
            src = np.random.default_rng(2).standard_normal(p).astype(np.float32)
            dst_down, dst_up = np.empty_like(src), np.empty_like(src)

            def mem_copy():
                for _ in range(100):
                    np.copyto(dst_down, src)
                    np.copyto(dst_up, dst_down)

            copy_s = [s / 100 for s in timed(mem_copy, reps, warmup=2)]
            out[str(p)] = {"bytes": 4 * p, "chunks": chunks,
                           "round_trip_ms": summarize([s * 1e3 for s in secs]),
                           "download_ms": summarize(parts["down"][-reps:]),
                           "upload_ms": summarize(parts["up"][-reps:]),
                           "memcpy_ms": summarize([s * 1e3 for s in copy_s])}
    finally:
        executor.shutdown()
        node.destroy_node()
        context.try_shutdown()
        peer.terminate()
        try:
            peer.wait(timeout=10)
        except subprocess.TimeoutExpired:
            peer.kill()
            peer.wait()
    return out


# ------------------------------------------------------------------ process memory
def _peak_rss_kib(pid: int) -> int | None:
    """Return VmHWM, the process's peak RSS in KiB (psutil gives the current RSS only)."""
    try:
        for line in Path(f"/proc/{pid}/status").read_text().splitlines():
            if line.startswith("VmHWM:"):
                return int(line.split()[1])
    except OSError:
        pass
    return None


class ChildMemoryWatch:
    """Polls every descendant process of this one for VmHWM and Pss.

    VmHWM is the peak RSS, monotonic, so the last reading before a process ends is its peak;
    Pss is the proportional share, from smaps_rollup (the peak over the samples).
    """

    def __init__(self, interval_s: float = 0.5):
        self.interval_s = interval_s
        self.procs: dict[int, dict] = {}
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._loop, daemon=True)

    def __enter__(self):
        self._thread.start()
        return self

    def __exit__(self, *exc):
        self._stop.set()
        self._thread.join()

    def _loop(self):
        while not self._stop.is_set():
            self.sample()
            self._stop.wait(self.interval_s)

    def sample(self):
        for child in psutil.Process().children(recursive=True):
            try:
                peak = _peak_rss_kib(child.pid)
                pss = child.memory_full_info().pss // 1024     # smaps_rollup's Pss
                parts = child.cmdline()
            except (psutil.Error, OSError):
                continue        # gone meanwhile
            if peak is None:
                continue
            rec = self.procs.setdefault(child.pid, {"pid": child.pid, "cmd": self._cmd(parts),
                                                    "vmhwm_kib": 0, "pss_peak_kib": 0})
            rec["vmhwm_kib"] = max(rec["vmhwm_kib"], peak)
            rec["pss_peak_kib"] = max(rec["pss_peak_kib"], pss)

    @staticmethod
    def _cmd(parts: list[str]) -> str:
        if not parts:
            return "?"
        name = next((Path(x).name for x in parts if "/lib/feddpr_" in x or x.endswith(".py")),
                    parts[0] if parts else "?")
        extra = [x for x in parts if x.startswith("uav_id:=") or x.startswith("--uav-ids")]
        if "--uav-ids" in parts:
            extra = ["uavs " + parts[parts.index("--uav-ids") + 1]]
        return " ".join([name, *extra])

    def report(self, exclude=()) -> dict:
        procs = [p for p in self.procs.values() if p["pid"] not in exclude]
        return {"processes": sorted(procs, key=lambda p: p["cmd"]),
                "total_vmhwm_mib": sum(p["vmhwm_kib"] for p in procs) / 1024,
                "total_pss_peak_mib": sum(p["pss_peak_kib"] for p in procs) / 1024}


# ------------------------------------------------------------------ 4b/5. graph runs
class FleetStateClock:
    """Own rclpy context on the graph's domain: stamps of FleetState and RoundStatus."""

    def __init__(self, domain: int):
        import rclpy
        from rclpy.executors import SingleThreadedExecutor
        from rclpy.qos import QoSProfile, ReliabilityPolicy

        from feddpr_msgs.msg import FleetState, RoundStatus

        self.steps: list[tuple[int, int, float]] = []
        self.rounds: list[tuple[int, float, float]] = []
        self.context = rclpy.Context()
        rclpy.init(context=self.context, domain_id=domain)
        self.node = rclpy.create_node("bench_clock", namespace="/feddpr", context=self.context)
        qos = QoSProfile(depth=100, reliability=ReliabilityPolicy.RELIABLE)
        self.node.create_subscription(FleetState, "/feddpr/fleet_state", self.on_state, qos)
        self.node.create_subscription(RoundStatus, "/feddpr/round_status", self.on_round, qos)
        self.executor = SingleThreadedExecutor(context=self.context)
        self.executor.add_node(self.node)
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._spin, daemon=True)
        self._thread.start()

    @staticmethod
    def _stamp(header) -> float:
        return header.stamp.sec + header.stamp.nanosec * 1e-9

    def on_state(self, msg):
        self.steps.append((int(msg.episode), int(msg.step), self._stamp(msg.header)))

    def on_round(self, msg):
        self.rounds.append((int(msg.round), float(msg.round_duration), self._stamp(msg.header)))

    def _spin(self):
        while not self._stop.is_set():
            self.executor.spin_once(timeout_sec=0.05)

    def close(self):
        self._stop.set()
        self._thread.join()
        self.executor.shutdown()
        self.node.destroy_node()
        self.context.try_shutdown()

    def step_intervals_ms(self) -> list[float]:
        """sim-side period of consecutive steps of one episode (step k -> k+1, k >= 1)."""
        out = []
        for (e0, s0, t0), (e1, s1, t1) in zip(self.steps, self.steps[1:]):
            if e1 == e0 and s1 == s0 + 1 and s0 >= 1:
                out.append((t1 - t0) * 1e3)
        return out


def sim_step_timing(timing_path: Path) -> dict:
    """Summarize the sim's own per-episode lockstep timing over the episodes.

    Read from the JSON lines the sim node writes (its ``step_timing_file``, set by the
    launcher). Per episode: median latency (observations published -> every action in)
    and median period (step k published -> step k+1).
    """
    try:
        lines = timing_path.read_text().splitlines()
    except OSError:
        lines = []
    episodes = [json.loads(line) for line in lines if line.strip()]
    return {"episodes": len(episodes),
            "latency_ms": summarize([e["latency_ms"]["median"] for e in episodes]),
            "period_ms": summarize([e["period_ms"]["median"] for e in episodes])}


def graph_run(cfg, out_dir: Path, agents_per_process: int, say,
              sim_with_agents: bool = False, extra_env: dict | None = None) -> dict:
    from feddpr_graph import STEP_TIMING_FILE, GraphOptions, run_graph

    domain = 1 + (os.getpid() + agents_per_process * 37 + sim_with_agents * 11) % 100
    clock = FleetStateClock(domain)
    t0 = time.perf_counter()
    try:
        with ChildMemoryWatch() as mem:
            summary = run_graph(cfg, out_dir, GraphOptions(agents_per_process=agents_per_process,
                                                           sim_with_agents=sim_with_agents,
                                                           domain_id=domain,
                                                           monitoring_every_steps=0,
                                                           extra_env=extra_env or {}),
                                say=lambda m: say(f"    graph: {m}"))
            mem.sample()
    finally:
        clock.close()
    wall = time.perf_counter() - t0
    durations = {r: d for r, d, _ in clock.rounds}
    memory = mem.report()
    logs = out_dir / "logs"
    timing = sim_step_timing(logs / STEP_TIMING_FILE)
    return {"agents_per_process": agents_per_process, "sim_with_agents": sim_with_agents,
            "rounds": cfg.fl.rounds,
            "num_uavs": cfg.env.num_uavs, "wall_s": wall,
            "server_wall_time_s": summary.get("wall_time_s"),
            "final_model_sha256": summary.get("final_model_sha256"),
            "step_latency_ms": timing["latency_ms"], "step_period_ms": timing["period_ms"],
            "timed_episodes": timing["episodes"],
            "step_interval_ms": summarize(clock.step_intervals_ms()),
            "round_duration_s": {str(r): d for r, d in sorted(durations.items())},
            "memory": memory, "num_processes": len(memory["processes"])}


INPROC_CHILD = r"""
import json, resource, sys, time
sys.path.insert(0, sys.argv[1])
# load_config as the tree's own trainer imports it (before feddpr_core, from feddpr_sim)
from feddpr_server.trainer import load_config, run_training
cfg = load_config(overrides=json.loads(sys.argv[2]))
marks = []
t0 = time.perf_counter()
summary = run_training(cfg, sys.argv[3], resume=False,
                       progress=lambda p: marks.append((p.round, time.perf_counter() - t0,
                                                        p.eval_ee is not None)))
wall = time.perf_counter() - t0
json.dump({"marks": marks, "wall_s": wall, "final_model_sha256": summary["final_model_sha256"],
           "maxrss_kib": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss},
          open(sys.argv[4], "w"))
"""


def inprocess_run(overrides: dict | list, out_dir: Path, env: dict | None = None) -> dict:
    """run_training in a child process (its own peak RSS, single-threaded torch).

    ``overrides``: what load_config takes (a dict, or "KEY=VALUE" strings); ``env``: the
    child's environment (default this one's; scripts/bench_compare.py points PYTHONPATH at
    another revision's cores).
    """
    result = out_dir / "inprocess.json"
    env = dict(os.environ if env is None else env, OMP_NUM_THREADS="1")
    subprocess.run([sys.executable, "-c", INPROC_CHILD, str(REPO / "scripts"),
                    json.dumps(overrides), str(out_dir / "run"), str(result)],
                   env=env, check=True)
    data = json.loads(result.read_text())
    marks = data["marks"]
    rounds, prev = [], 0.0
    for r, t, evaluated in marks:
        rounds.append({"round": r, "seconds": t - prev, "eval_round": evaluated})
        prev = t
    return {"wall_s": data["wall_s"], "final_model_sha256": data["final_model_sha256"],
            "peak_rss_mib": data["maxrss_kib"] / 1024, "round_times": rounds}


def graph_plain_round_s(g: dict) -> list[float]:
    """Return the graph run's rounds comparable with plain_round_s.

    Not an eval round, not round 0, not the last (round_status.round counts rounds completed:
    round r has round = r + 1).
    """
    from feddpr_core.config import load_config

    eval_interval = load_config().fl.eval_interval
    last = g["rounds"] - 1
    return [d for r, d in g["round_duration_s"].items()
            if (int(r) - 1) % eval_interval and 0 < int(r) - 1 < last]


def target_pair(rounds: int, out_dir: Path, say) -> dict:
    """One in-process run and one run on the target layout, back to back, same rounds."""
    from feddpr_core.config import load_config

    ip = inprocess_run({"fl.rounds": rounds}, out_dir / "inproc")
    gcfg = load_config(overrides={"fl.rounds": rounds})
    g = graph_run(gcfg, out_dir / "graph", gcfg.env.num_uavs, say, True)
    ip_s, g_s = med(summarize(plain_round_s(ip["round_times"]))), med(
        summarize(graph_plain_round_s(g)))
    return {"inprocess_round_s": ip_s, "graph_round_s": g_s, "ratio": ratio(g_s, ip_s),
            "same_model": ip["final_model_sha256"] == g["final_model_sha256"]}


def service_pair(rounds: int, out_dir: Path, say) -> dict:
    """Run the target layout without, then with, the agents' parameter services.

    With them the services spin on a thread of their own (feddpr_agents.agent_node); the
    ratio says what answering ``ros2 param`` costs the lockstep.
    """
    from feddpr_agents.agent_node import PARAMETER_SERVICES_ENV
    from feddpr_core.config import load_config

    gcfg = load_config(overrides={"fl.rounds": rounds})
    runs = {}
    for services in ("off", "on"):
        say(f"  parameter services {services}")
        g = graph_run(gcfg, out_dir / services, gcfg.env.num_uavs, say, True,
                      extra_env={PARAMETER_SERVICES_ENV: services})
        runs[services] = med(summarize(graph_plain_round_s(g)))
    return {"off_round_s": runs["off"], "on_round_s": runs["on"],
            "ratio": ratio(runs["on"], runs["off"])}


def bench_reproduction(rounds: int, out_dir: Path, say) -> dict:
    """Project the whole reproduction from two in-process runs side by side.

    The reproduction is scripts/feddpr reproduce, default seeds; the two runs are of the
    paper's configuration, one per core as its workers run: train runs x R rounds x the
    measured seconds per round, plus each run's measured fixed cost (start, final evaluation,
    files), divided by the workers. Measured on a real invocation (every configuration at
    seed 0, docs/experiments.md), the sweep points cost the same as the paper's configuration
    within noise and the five methods within +-8 % of their mean, so the FedDPR + FedAvg pair
    stands for the plan's mix.
    """
    from reproduce import EXPERIMENTS, METHODS, Sizes, build_plan

    jobs = [j for j in build_plan(Sizes.full(), METHODS, None, {}, EXPERIMENTS)
            if j.kind == "train"]
    workers = max(1, min(2, os.cpu_count() or 1))
    results: list = [None] * workers

    def one(k: int) -> None:
        results[k] = inprocess_run({"fl.rounds": rounds, "method.name": METHODS[k],
                                    "fl.seed": k}, out_dir / f"run{k}")

    say(f"reproduction projection: {workers} in-process runs of {rounds} rounds side by side")
    threads = [threading.Thread(target=one, args=(k,)) for k in range(workers)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    per_round, fixed = [], []
    for run in results:
        middle = [r["seconds"] for r in run["round_times"] if 0 < r["round"] < rounds - 1]
        per_round += middle
        fixed.append(run["wall_s"] - statistics.mean(middle) * rounds)
    total_rounds = sum(j.attrs["rounds"] for j in jobs)
    projected = (total_rounds * statistics.mean(per_round)
                 + len(jobs) * max(0.0, statistics.mean(fixed))) / workers
    return {"train_runs": len(jobs), "rounds_total": total_rounds, "workers": workers,
            "sample_rounds": rounds, "round_s": summarize(per_round),
            "fixed_s_per_run": statistics.mean(fixed), "projected_s": projected}


def plain_round_s(rounds: list[dict]) -> list[float]:
    """Return the per-round seconds of the rounds that are not evaluation rounds.

    Round 0 (warm-up) and the last round (final evaluation and model files) are excluded.
    """
    last = max((r["round"] for r in rounds), default=0)
    return [r["seconds"] for r in rounds if not r["eval_round"] and 0 < r["round"] < last]


# ------------------------------------------------------------------ table
def ratio(a, b):
    try:
        return a / b if a is not None and b else None
    except TypeError:
        return None


def med(s):
    return s.get("median") if isinstance(s, dict) else s


def build_rows(res: dict) -> list[dict]:
    rows = []

    def row(figure, ours, anchor, unit, anchor_name, target=None, limit=None, note="",
            spread=None):
        r = ratio(ours, anchor)
        passed = None if limit is None or r is None else bool(r <= limit)
        rows.append({"figure": figure, "ours": ours, "anchor": anchor, "unit": unit,
                     "anchor_name": anchor_name, "ratio": r, "target": target, "pass": passed,
                     "note": note, "spread": spread})

    def iqr(s):
        return f"IQR {s['q1']:.4g}-{s['q3']:.4g}" if isinstance(s, dict) and s.get("n") else None

    sim = res["simulator"]
    row("sim fleet step, J=10 (steps/s)", med(sim["steps_per_s"]), None, "steps/s", "-",
        spread=iqr(sim["steps_per_s"]))
    row("sim fleet step vs policy forward (10 obs)", med(sim["step_us"]),
        med(sim["policy_forward_us"]), "us", "policy forward", spread=iqr(sim["step_us"]))
    row("PPO update of 1 local iteration (C=10) vs fleet step", med(sim["ppo_update_ms"]),
        med(sim["step_us"]) / 1e3, "ms", "fleet step", spread=iqr(sim["ppo_update_ms"]))

    lt = res["local_training"]
    sb3 = lt["sb3"]
    sb3_ms = med(sb3["iteration_ms"]) if "iteration_ms" in sb3 else None
    note = sb3.get("skipped", "")
    row("local iteration C=1 vs SB3 PPO", med(lt["iteration_ms_c1"]), sb3_ms, "ms",
        "SB3 iteration", "<= 1/3", 1 / 3, note, iqr(lt["iteration_ms_c1"]))
    row("local iteration C=10, per UAV vs SB3 PPO", med(lt["per_uav_ms_c10"]), sb3_ms, "ms",
        "SB3 iteration", "<= 1/10", 1 / 10, note, iqr(lt["per_uav_ms_c10"]))
    row("local iteration C=10, per UAV vs ours C=1", med(lt["per_uav_ms_c10"]),
        med(lt["iteration_ms_c1"]), "ms", "ours C=1")

    cl = res["compute_limit"]
    row("matmul throughput, paper shapes (GFLOP/s)", med(cl["matmul_gflops"]), None, "GFLOP/s",
        "-", spread=iqr(cl["matmul_gflops"]))
    ip_round = res.get("inprocess_round_s")
    row("round in process vs compute limit",
        med(ip_round) * 1e3 if med(ip_round) is not None else None,
        med(cl["limit_round_ms"]), "ms", "FLOPs / measured matmul rate",
        note=f"{cl['flops_per_round'] / 1e9:.2f} GFLOP per round")

    tr = res["transport"]
    inproc_step_us = med(sim["step_us"]) + med(sim["policy_forward_us"])
    for key, label in LAYOUTS:
        g = tr.get(key)
        if g and med(g.get("step_period_ms")) is not None:
            row(f"lockstep step period over DDS, J={g['num_uavs']} {label}",
                med(g["step_period_ms"]), inproc_step_us / 1e3, "ms",
                "in-process step + forward", spread=iqr(g["step_period_ms"]),
                note=f"per-episode medians of {g['timed_episodes']} episodes")
            row(f"lockstep step latency (obs out -> actions in), J={g['num_uavs']} {label}",
                med(g["step_latency_ms"]), None, "ms", "-", spread=iqr(g["step_latency_ms"]))
        else:
            row(f"lockstep step period over DDS {label}", None, inproc_step_us / 1e3, "ms",
                "in-process step + forward", note=(g or {}).get("skipped", "skipped"))
    rtt = tr.get("model_rtt", {})
    for p, v in rtt.items():
        if isinstance(v, dict) and "round_trip_ms" in v:
            row(f"model down+up over services, {v['bytes'] / 1000:.0f} kB ({v['chunks']} chunk"
                f"{'s' if v['chunks'] > 1 else ''})", med(v["round_trip_ms"]),
                med(v["memcpy_ms"]), "ms", "in-memory copy", spread=iqr(v["round_trip_ms"]))
    if "skipped" in rtt:
        row("model down+up over services", None, None, "ms", "in-memory copy",
            note=rtt["skipped"])
    pairs = [p for p in tr.get("target_pairs", []) if p.get("ratio") is not None]
    target_label = dict(LAYOUTS)[TARGET_LAYOUT]
    if pairs:
        ratios = ", ".join(f"{p['ratio']:.2f}" for p in pairs)
        same = all(p["same_model"] for p in pairs)
        row(f"round over the graph vs in process, {target_label}, {len(pairs)} back-to-back "
            "pairs", statistics.median(p["graph_round_s"] for p in pairs),
            statistics.median(p["inprocess_round_s"] for p in pairs), "s", "in-process round",
            "<= 2", 2.0, f"pair ratios {ratios}; same model hash in every pair: {same}")
    services = [p for p in tr.get("service_pairs", []) if p.get("ratio") is not None]
    if services:
        ratios = ", ".join(f"{p['ratio']:.2f}" for p in services)
        row(f"round with the agents' parameter services vs without, {target_label}, "
            f"{len(services)} back-to-back pairs",
            statistics.median(p["on_round_s"] for p in services),
            statistics.median(p["off_round_s"] for p in services), "s",
            "round without them", "<= 1.05", 1.05, f"pair ratios {ratios}")
    for key, label in LAYOUTS[::-1]:
        # the target is read on the pairs where there are any, else on the single run
        target, limit = ("<= 2", 2.0) if key == TARGET_LAYOUT and not pairs else (None, None)
        gr = tr.get(f"{key}_round_s")
        g = tr.get(key) or {}
        note = (f"{gr['n']} rounds" if med(gr) is not None else
                g.get("skipped") or "no comparable graph round at this size")
        row(f"round over the graph vs in process, {label}", med(gr) if gr else None,
            med(ip_round), "s", "in-process round", target, limit, note, iqr(gr))

    wr = res["whole_runs"]
    ip = wr["inprocess"]
    ga = tr.get("graph_a")
    row(f"whole run in process, {ip['rounds']} rounds x J={ip['num_uavs']}", ip["wall_s"], None,
        "s", "-")
    if ga and "wall_s" in ga:
        row(f"whole run over the graph, {ga['rounds']} rounds x J={ga['num_uavs']} (incl. start)",
            ga["wall_s"], ip["wall_s"] if ip["rounds"] == ga["rounds"] else None, "s",
            "in-process run" if ip["rounds"] == ga["rounds"] else "-")
        mem = ga["memory"]
        row(f"graph peak memory, {ga['num_processes']} processes (sum of VmHWM)",
            mem["total_vmhwm_mib"], COMPANION_BUDGET_MIB, "MiB", "companion budget", "<= 1",
            1.0, f"sum of peak PSS {mem['total_pss_peak_mib']:.0f} MiB")
    else:
        row("graph peak memory (sum of VmHWM)", None, COMPANION_BUDGET_MIB, "MiB",
            "companion budget", "<= 1", 1.0, "skipped (no graph run)")
    for key, label in LAYOUTS[1:]:
        g = tr.get(key)
        if g and "memory" in g:
            row(f"graph {label.split()[0]} peak memory, {g['num_processes']} processes (sum of "
                f"VmHWM)", g["memory"]["total_vmhwm_mib"], COMPANION_BUDGET_MIB, "MiB",
                "companion budget", "<= 1", 1.0,
                f"sum of peak PSS {g['memory']['total_pss_peak_mib']:.0f} MiB")
    row("in-process run peak RSS", ip["peak_rss_mib"], None, "MiB", "-")
    rp = res.get("reproduction")
    if rp:
        row(f"whole reproduction, projected ({rp['train_runs']} runs x "
            f"{rp['rounds_total'] // rp['train_runs']} rounds, {rp['workers']} workers)",
            rp["projected_s"] / 3600, REPRODUCTION_TARGET_S / 3600, "h", "2 h", "<= 1", 1.0,
            f"from {rp['workers']} runs side by side (FedDPR, FedAvg): "
            f"{med(rp['round_s']):.3f} s per round")
    return rows


def fmt(x) -> str:
    if x is None:
        return "-"
    if isinstance(x, bool):
        return "pass" if x else "FAIL"
    if abs(x) >= 100:
        return f"{x:.0f}"
    return f"{x:.3g}"


def print_table(rows) -> str:
    header = ["figure", "ours", "anchor", "unit", "anchor is", "ratio", "target", "pass",
              "spread / note"]
    body = [[r["figure"], fmt(r["ours"]), fmt(r["anchor"]), r["unit"], r["anchor_name"],
             fmt(r["ratio"]), r["target"] or "-", fmt(r["pass"]),
             "; ".join(x for x in (r["spread"], r["note"]) if x) or ""] for r in rows]
    widths = [max(len(h), *(len(b[i]) for b in body)) for i, h in enumerate(header)]
    lines = [" | ".join(h.ljust(w) for h, w in zip(header, widths)),
             "-+-".join("-" * w for w in widths)]
    lines += [" | ".join(c.ljust(w) for c, w in zip(b, widths)) for b in body]
    text = "\n".join(lines)
    print(text, flush=True)
    return text


# ------------------------------------------------------------------ main
def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    g = parser.add_mutually_exclusive_group()
    g.add_argument("--quick", action="store_true", help="~35 s: for the test suite, tiny graph")
    g.add_argument("--full", action="store_true", help="300-round whole runs (tens of minutes)")
    parser.add_argument("--out", type=Path, default=None,
                        help="JSON output (default results/bench/bench-<date>.json)")
    parser.add_argument("--no-graph", action="store_true", help="skip the graph runs")
    parser.add_argument("--layouts", default="a,b,c",
                        help="graph layouts to run, of a,b,c (default all; c is the target's)")
    args = parser.parse_args(argv)
    size_name = "quick" if args.quick else "full" if args.full else "medium"
    size = SIZES[size_name]
    layouts = {f"graph_{x.strip()}" for x in args.layouts.split(",") if x.strip()}
    unknown = layouts - {key for key, _ in LAYOUTS}
    if unknown:
        parser.error(f"--layouts: unknown {sorted(k[6:] for k in unknown)}, choose from a, b, c")
    now = dt.datetime.now(dt.timezone.utc)
    out = args.out or REPO / "results" / "bench" / f"bench-{now:%Y-%m-%dT%H%M%S}.json"

    import torch
    torch.set_num_threads(1)
    from feddpr_core.config import load_config

    def say(msg):
        print(f"[bench] {msg}", file=sys.stderr, flush=True)

    cfg = load_config()
    res: dict = {"size": size_name, "size_params": size, "date": now.isoformat(),
                 "command": [sys.executable, *sys.argv], "machine": machine_info(),
                 "torch_threads": torch.get_num_threads()}
    started = time.perf_counter()
    say(f"size {size_name}: simulator")
    res["simulator"] = bench_simulator(cfg, size)
    obs_dim = res["simulator"]["obs_dim"]
    say("local training (ours C=1, C=10, SB3)")
    res["local_training"] = bench_local_training(cfg, size)
    say("compute limit")
    res["compute_limit"] = bench_compute_limit(cfg, obs_dim, size)

    tr: dict = {}
    say("model round trip over services")
    try:
        tr["model_rtt"] = bench_model_rtt([res["simulator"]["param_count"], PAPER_PARAMS],
                                          size["rtt_reps"])
    except Exception as exc:             # a broken DDS setup must not hide the other rows
        tr["model_rtt"] = {"skipped": f"failed: {exc!r}"}

    with tempfile.TemporaryDirectory(prefix="feddpr-bench-") as tmp:
        tmp = Path(tmp)
        rounds = size["inproc_rounds"]
        say(f"in-process run: {rounds} rounds, J={cfg.env.num_uavs}")
        ip = inprocess_run({"fl.rounds": rounds}, tmp / "inproc")
        ip.update(rounds=rounds, num_uavs=cfg.env.num_uavs)
        res["whole_runs"] = {"inprocess": ip}
        if size.get("repro_rounds"):
            res["reproduction"] = bench_reproduction(size["repro_rounds"], tmp / "repro", say)
        res["inprocess_round_s"] = summarize(plain_round_s(ip["round_times"]))
        if size["graph_rounds"] and not args.no_graph:
            # --quick: one tiny graph (2 UAVs, 1 round, 5-step episodes) to exercise the path
            tiny = {"env.num_uavs": 2, "fl.min_clients": 2, "env.episode_steps": 5} \
                if size.get("graph_tiny") else {}
            for key, per_proc, composed, nrounds in (
                    ("graph_a", 1, False, size["graph_rounds"]),
                    ("graph_b", cfg.env.num_uavs, False, size["graph_b_rounds"]),
                    ("graph_c", cfg.env.num_uavs, True, size["graph_b_rounds"])):
                if not nrounds:
                    tr[key] = {"skipped": f"skipped ({size_name} size)"}
                    continue
                if key not in layouts:
                    tr[key] = {"skipped": "skipped (--layouts)"}
                    continue
                gcfg = load_config(overrides={"fl.rounds": nrounds, **tiny})
                per_proc = min(per_proc, gcfg.env.num_uavs)
                say(f"graph run {key}: {nrounds} rounds, J={gcfg.env.num_uavs}, "
                    f"T={gcfg.env.episode_steps}, agents_per_process={per_proc}")
                try:
                    tr[key] = graph_run(gcfg, tmp / key, per_proc, say, composed)
                except Exception as exc:
                    tr[key] = {"skipped": f"failed: {exc!r}"}
            for key, _ in LAYOUTS:
                g = tr.get(key, {})
                if "round_duration_s" in g:
                    tr[f"{key}_round_s"] = summarize(graph_plain_round_s(g))
            # The target, read on pairs run back to back (in process, then the target layout,
            # same rounds): this VM's speed drifts by up to ~1.5x within minutes, which a
            # single in-process run at the start would put into the ratio.
            pairs = []
            if TARGET_LAYOUT in layouts:
                for k in range(size.get("target_pairs", 0)):
                    say(f"target pair {k + 1}/{size['target_pairs']}: in process, then "
                        f"{TARGET_LAYOUT}, {size['graph_b_rounds']} rounds each")
                    try:
                        pairs.append(target_pair(size["graph_b_rounds"], tmp / f"pair{k}", say))
                    except Exception as exc:
                        pairs.append({"skipped": f"failed: {exc!r}"})
            tr["target_pairs"] = pairs
            services = []
            if TARGET_LAYOUT in layouts:
                for k in range(size.get("service_pairs", 0)):
                    say(f"parameter-services pair {k + 1}/{size['service_pairs']}: "
                        f"{TARGET_LAYOUT}, {size['graph_b_rounds']} rounds each")
                    try:
                        services.append(service_pair(size["graph_b_rounds"],
                                                     tmp / f"services{k}", say))
                    except Exception as exc:
                        services.append({"skipped": f"failed: {exc!r}"})
            tr["service_pairs"] = services
        else:
            why = "skipped (--no-graph)"
            for key, _ in LAYOUTS:
                tr[key] = {"skipped": why}
    res["transport"] = tr
    res["bench_wall_s"] = time.perf_counter() - started
    rows = build_rows(res)
    res["rows"] = rows
    res["table"] = print_table(rows)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps(res, indent=1, default=str))
    say(f"wrote {out} ({res['bench_wall_s']:.0f} s)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
