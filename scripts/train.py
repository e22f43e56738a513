"""The main job: train one FL method (FedDPR by default) with the paper's configuration.

    scripts/feddpr train                          FedDPR, Table 2, over the ROS 2 node graph
    scripts/feddpr train --in-process             the same run in one process (same numbers)
    scripts/feddpr train --method fedkl --rounds 50 --uavs 4 --seed 3 --out runs/try

Leaves in a fresh run directory (default runs/<method>-<time>): metrics.csv, summary.json,
config.yaml (the config actually used), models/ (global and per-UAV), checkpoint.npz, per-node
logs (graph mode) and learning-curve plots (PNG) of energy efficiency, AoI and cumulative
reward against rounds, as in the paper's Fig. 3. An interrupted run resumes with --out DIR.
"""

from __future__ import annotations

import argparse
import datetime as dt
import sys
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO / "scripts"))


def parse_args(argv):
    parser = argparse.ArgumentParser(prog="scripts/feddpr train", description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--method", help="feddpr (default), fedavg, fedprox, fedkl, fmarl")
    parser.add_argument("--rounds", type=int, help="FL rounds R (default 300)")
    parser.add_argument("--uavs", type=int, help="UAVs J (default 10)")
    parser.add_argument("--seed", type=int, help="run seed (default 0)")
    parser.add_argument("--config", type=Path, help="YAML merged over the paper's Table 2")
    parser.add_argument("--set", dest="overrides", action="append", default=[],
                        metavar="KEY=VALUE", help="any config key, e.g. --set env.k_max=12")
    parser.add_argument("--out", type=Path, help="run directory (default runs/<method>-<time>)")
    parser.add_argument("--in-process", action="store_true",
                        help="run Algorithm 1 in one process instead of over the node graph")
    parser.add_argument("--agents-per-process", type=int, default=0,
                        help="graph mode: agent nodes per process, trained as one batch "
                             "(default 0 = all in one process; 1 = a process per agent)")
    parser.add_argument("--separate-sim", action="store_true",
                        help="graph mode: the sim node in a process of its own; by default it "
                             "shares the agents' process when they are all in one")
    parser.add_argument("--domain-id", type=int, help="graph mode: ROS_DOMAIN_ID (default random)")
    parser.add_argument("--discovery-range", default="LOCALHOST",
                        choices=["LOCALHOST", "SUBNET", "SYSTEM_DEFAULT"],
                        help="graph mode: ROS_AUTOMATIC_DISCOVERY_RANGE (default LOCALHOST)")
    parser.add_argument("--static-peers", default="",
                        help="graph mode: ROS_STATIC_PEERS, the other hosts' addresses "
                             "(\"10.0.0.2;10.0.0.3\") for unicast discovery across hosts")
    parser.add_argument("--lossy-link", action="store_true",
                        help="graph mode: Fast DDS with 1,400-byte datagrams (ros2_ws/src/"
                             "feddpr_server/config/fastdds_lossy_link.xml), for lossy links")
    parser.add_argument("--discovery-server", nargs="?", const="local", default="",
                        metavar="HOST:PORT",
                        help="graph mode: discover through a Fast DDS discovery server instead "
                             "of multicast; alone, start one on this host's loopback; with "
                             "HOST:PORT, use that running one (fastdds discovery -i 0 ...)")
    parser.add_argument("--keys", type=Path, metavar="DIR",
                        help="graph mode: sign every upload with the UAVs' keys in DIR (made "
                             "by scripts/feddpr keys) and have the server refuse any other; "
                             "default: keys made for the run in OUT/keys")
    parser.add_argument("--fresh", action="store_true",
                        help="start over even if --out holds a run")
    args = parser.parse_args(argv)
    if args.keys is not None:
        from feddpr_core.credentials import KEYRING_FILE
        if args.in_process:
            parser.error("--keys signs uploads over the node graph; in process there are none")
        if not (args.keys / KEYRING_FILE).is_file():
            parser.error(f"--keys {args.keys}: no {KEYRING_FILE} there (make one with "
                         f"scripts/feddpr keys --uavs N --out {args.keys})")
    return args


def build_config(args):
    from feddpr_agents.methods.registry import get_method
    from feddpr_core.config import load_config

    overrides = list(args.overrides)
    if args.method:
        overrides.append(f"method.name={args.method}")
    if args.rounds is not None:
        overrides.append(f"fl.rounds={args.rounds}")
    if args.uavs is not None:
        overrides.insert(0, f"env.num_uavs={args.uavs}")
        if not any(o.startswith("fl.min_clients=") for o in args.overrides):
            overrides.insert(1, f"fl.min_clients={args.uavs}")  # Table 2: full participation
    if args.seed is not None:
        overrides.append(f"fl.seed={args.seed}")
    cfg = load_config(args.config, overrides)
    get_method(cfg.method.name)   # unknown method: refused before anything starts
    return cfg


CURVE_FLOORS = ("hover", "densest_hover")   # the plain and the strongest scripted floor


def make_plots(out_dir: Path, method: str, cfg=None) -> list[Path]:
    """Plot training and evaluation curves, with scripted floors on the run's held-out layouts.

    ``cfg``: the run's configuration; without it, no floors.
    """
    from feddpr_plots import plot_learning_curves
    from feddpr_sim.scripted import evaluate_floor

    floors = None
    if cfg is not None:
        floors = {}
        for name in CURVE_FLOORS:
            floor = evaluate_floor(cfg, name)
            floors[name] = {m: floor[f"eval_{m}"] for m in ("ee", "aoi", "reward")}
    written = [plot_learning_curves({method: out_dir}, out_dir / "learning_curves.png",
                                    f"{method}: training rollouts (floors: held-out)",
                                    source="train", floors=floors)]
    written.append(plot_learning_curves({method: out_dir}, out_dir / "evaluation_curves.png",
                                        f"{method}: global policy on held-out layouts",
                                        source="eval", floors=floors))
    return written


def main(argv=None) -> int:
    args = parse_args(sys.argv[1:] if argv is None else argv)
    from feddpr_core.config import ConfigError

    try:
        cfg = build_config(args)
    except ConfigError as exc:
        print(f"feddpr train: {exc}", file=sys.stderr)
        return 2
    stamp = dt.datetime.now().strftime("%Y%m%d-%H%M%S")
    out_dir = (args.out or REPO / "runs" / f"{cfg.method.name}-{stamp}").resolve()
    mode = "in process" if args.in_process else "over the ROS 2 node graph"
    print(f"training {cfg.method.name} with {cfg.env.num_uavs} UAVs for {cfg.fl.rounds} rounds "
          f"(I={cfg.fl.local_iterations}, seed {cfg.fl.seed}) {mode}; results in {out_dir}",
          flush=True)
    start = time.monotonic()
    try:
        if args.in_process:
            from feddpr_server.trainer import TrainingError, print_progress, run_training
            try:
                summary = run_training(cfg, out_dir, resume=not args.fresh,
                                       progress=print_progress)
            except TrainingError as exc:
                print(f"feddpr train: {exc}", file=sys.stderr)
                return 2
        else:
            from feddpr_graph import GraphError, GraphOptions, run_graph
            if args.fresh and (out_dir / "checkpoint.npz").exists():
                (out_dir / "checkpoint.npz").unlink()
            per_process = args.agents_per_process or cfg.env.num_uavs
            options = GraphOptions(agents_per_process=per_process,
                                   sim_with_agents=(per_process >= cfg.env.num_uavs
                                                    and not args.separate_sim),
                                   domain_id=args.domain_id,
                                   discovery_range=args.discovery_range,
                                   static_peers=args.static_peers,
                                   lossy_link=args.lossy_link, keys_dir=args.keys,
                                   discovery_server=args.discovery_server)
            try:
                summary = run_graph(cfg, out_dir, options, say=lambda m: print(m, flush=True))
            except GraphError as exc:
                print(f"feddpr train: {exc}", file=sys.stderr)
                return 1
    except KeyboardInterrupt:
        print(f"\ninterrupted: {out_dir} is resumable (summary.json says complete: false); "
              f"run again with --out {out_dir}", file=sys.stderr)
        return 130
    plots = make_plots(out_dir, cfg.method.name, cfg)
    final = summary.get("final_eval") or {}
    first = summary.get("initial_eval") or {}
    train = summary.get("train_last_rounds") or {}
    print(f"\nresults: {out_dir}  (plots: {', '.join(p.name for p in plots)})")
    print(f"  global policy, held-out layouts: EE {final.get('ee', float('nan')):.3f} Kbit/J, "
          f"AoI {final.get('aoi', float('nan')):.2f} s, reward "
          f"{final.get('reward', float('nan')):.1f} "
          f"(round 0: {first.get('reward', float('nan')):.1f})")
    print(f"  training, last {train.get('rounds', 0)} rounds: "
          f"EE {train.get('ee') or float('nan'):.3f} "
          f"Kbit/J, AoI {train.get('aoi') or float('nan'):.2f} s, reward "
          f"{train.get('reward') or float('nan'):.1f}")
    print(f"  {summary['param_count']} parameters, "
          f"{summary['bytes_total'] / 1e9:.3f} GB exchanged, "
          f"{time.monotonic() - start:.0f} s, final model {summary['final_model_sha256'][:16]}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
