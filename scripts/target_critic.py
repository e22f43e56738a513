#!/usr/bin/env python3
"""The federated target critic against kmax_dash, the best floor (issue #17's bar).

    scripts/feddpr target_critic [--methods feddpr fedprox fedavg] [--seeds 0 1 2 3 4]
                                 [--rounds 200] [--set SECTION.KEY=VALUE] [--planner]
                                 [--out results/target_critic]

For each FL method and seed, ``--rounds`` rounds of the learner preset's fleet: in each,
every UAV flies one training episode (seeds 3,000,000 + 10,000 seed + round) to the target
its critic chooses among feddpr_agents.target_critic.CANDIDATES, or to a random one 30 % of
the time; it then fits its critic under the method's local objective, and the server's
weighted FedAvg (feddpr_server.aggregation) makes the global critic, with the method's
mu_global schedule. The global critic is then evaluated greedily, and so is kmax_dash:
- on the held-out episodes of the reports (fl.eval_seed + k, k < fl.eval_episodes: the
  training layouts of the UEs, new starts and no-fly zones);
- on the same episodes with unseen UE layouts (env.ue_layout: per_episode).
With ``--planner`` the planner reference flies the same episodes too: each UAV flies all its
candidates in the simulator first and keeps the critic's rule's pick of the flown outcomes
(feddpr_agents.target_critic.planned_choices), the ceiling of the critic's rule.
Printed and written to ``--out`` (table.md, table.csv): fleet EE and reward per method over
the seeds, their paired differences from kmax_dash with 95 % CIs, t and sign-flip p-values,
and how far the last round's local critics were from the global one (relative distance).
Each (method, seed) is a job; ``--jobs`` run side by side (about 70 s each on one core).
"""

from __future__ import annotations

import argparse
import csv
import sys
import time
from concurrent.futures import ProcessPoolExecutor
from functools import partial
from pathlib import Path

import numpy as np

SCRIPTS = Path(__file__).resolve().parent
if str(SCRIPTS) not in sys.path:
    sys.path.insert(0, str(SCRIPTS))

LAYOUTS = (("fixed", "held-out episodes, training layouts"),
           ("per_episode", "held-out episodes, unseen layouts"))
ROUNDS = 200


def _config(method: str, overrides: dict | None = None):
    from feddpr_core.config import load_config, preset_path

    return load_config(preset_path("learner"), overrides={"method.name": method,
                                                          **(overrides or {})})


def fly_chosen(cfg, world, seed: int, pick) -> tuple[list, np.ndarray]:
    """Fly episode ``seed`` with each UAV to the candidate ``pick`` chooses for it.

    ``pick`` takes target_critic.candidates of each UAV and returns one index per UAV.
    Returns the flown candidates' features, one (F,) per UAV, and fly_to's outcomes.
    """
    from feddpr_agents import target_critic

    world.reset(seed)
    targets, flown = target_critic.choose_targets(world, pick)
    return flown, target_critic.fly_to(cfg, world, seed, targets)


def train(cfg, world, seed: int, rounds: int) -> tuple[np.ndarray | None, float]:
    """Return the global critic after ``rounds`` rounds, and the last round's spread.

    The spread is the mean over UAVs of ||W_j - W_global|| / ||W_global||.
    """
    from feddpr_agents import target_critic
    from feddpr_server.aggregation import weighted_fedavg
    from feddpr_server.schedules import make_schedule

    clients = target_critic.TargetCriticClients(cfg, world.num_uavs, seed)
    schedule = make_schedule(cfg.method)
    global_params, spread = None, 0.0
    for r in range(rounds):
        clients.start_round(r, global_params, schedule.mu_global(r))
        flown, outcome = fly_chosen(cfg, world, 3_000_000 + 10_000 * seed + r,
                                    target_critic.critic_pick(clients, training=True))
        for row, features in enumerate(flown):
            clients.record(row, features, outcome[:, row])
        uploads = clients.update()
        global_params = weighted_fedavg(uploads, clients.num_samples())
        schedule.observe_round(uploads, clients.num_samples())
        spread = float(np.mean(np.linalg.norm(uploads - global_params, axis=1))
                       / np.linalg.norm(global_params))
    return global_params, spread


def evaluate(cfg, world, global_params: np.ndarray | None,
             planner: bool = False) -> tuple[float, float]:
    """Fleet (EE [Kbits/J], reward) of the greedy critic on cfg's held-out episodes.

    ``global_params`` None flies candidate 0 everywhere: kmax_dash itself. With ``planner``
    each UAV flies the candidate target_critic.planned_choices picks (the critic's rule on
    outcomes flown in the simulator), a model-based reference above the critic.
    """
    from feddpr_agents import target_critic

    clients = target_critic.TargetCriticClients(cfg, world.num_uavs, 0)
    clients.start_round(0, global_params, 0.0)
    ee, reward = [], []
    for k in range(cfg.fl.eval_episodes):
        seed = cfg.fl.eval_seed + k
        pick = (partial(target_critic.planned_choices, cfg, world, seed) if planner
                else target_critic.critic_pick(clients, training=False))
        fly_chosen(cfg, world, seed, pick)
        fleet = world.episode_metrics().fleet
        ee.append(fleet.energy_efficiency_kbits_per_j)
        reward.append(fleet.cumulative_reward)
    return float(np.mean(ee)), float(np.mean(reward))


REFERENCES = ("kmax_dash", "planner")     # rows that fly a fixed rule and train nothing


def run_critic(cfg, reference: str | None = None) -> dict:
    """Train cfg's method's critic and evaluate it on both episode sets (``LAYOUTS``).

    It trains for ``fl.rounds`` rounds from seed ``fl.seed``. A ``reference`` (one of
    ``REFERENCES``) trains nothing: "kmax_dash" flies candidate 0 everywhere, "planner"
    the candidates target_critic.planned_choices picks. Returns the held-out
    ``ee_<layout>`` [Kbits/J] and ``reward_<layout>``, and the local critics' ``spread``
    (None for a reference).
    """
    from feddpr_sim.world import FleetWorld

    if reference not in (None, *REFERENCES):
        raise ValueError(f"reference must be one of {REFERENCES} or None, not {reference!r}")
    params, spread = (None, None) if reference else \
        train(cfg, FleetWorld(cfg.env), cfg.fl.seed, cfg.fl.rounds)
    row = {"spread": spread}
    for layout, _ in LAYOUTS:
        layout_cfg = cfg.replace(**{"env.ue_layout": layout})
        row[f"ee_{layout}"], row[f"reward_{layout}"] = evaluate(
            layout_cfg, FleetWorld(layout_cfg.env), params, planner=reference == "planner")
    return row


def job(task: tuple[str, int, int, dict]) -> dict:
    """Run one (method or reference, seed, rounds, overrides) of the study."""
    method, seed, rounds, overrides = task
    reference = method if method in REFERENCES else None
    trained = {} if reference else {"fl.rounds": rounds}     # a reference trains nothing
    cfg = _config("feddpr" if reference else method,
                  overrides={**overrides, **trained, "fl.seed": seed})
    return {"method": method, "seed": seed, **run_critic(cfg, reference)}


def table(rows: list[dict], methods: list[str]) -> list[str]:
    """Return the markdown table: per method and layout, means and differences from kmax_dash."""
    from feddpr_stats import mean_ci, paired_test

    floor = next(r for r in rows if r["method"] == "kmax_dash")
    lines = ["| method | episodes | EE (Kbits/J) | minus kmax_dash | p (t), p (sign-flip) | "
             "reward | minus kmax_dash | p (t), p (sign-flip) | local spread |",
             "|---|---|---|---|---|---|---|---|---|"]
    for reference in (r for r in rows if r["method"] in REFERENCES):
        for layout, label in LAYOUTS:
            lines.append(f"| {reference['method']} | {label} | "
                         f"{reference[f'ee_{layout}']:.3f} | | | "
                         f"{reference[f'reward_{layout}']:,.0f} | | | |")
    for method in methods:
        mine = {r["seed"]: r for r in rows if r["method"] == method}
        spread = np.mean([r["spread"] for r in mine.values()])
        for layout, label in LAYOUTS:
            cells = []
            for metric, digits in (("ee", 3), ("reward", 0)):
                key = f"{metric}_{layout}"
                values = {seed: r[key] for seed, r in mine.items()}
                ci = mean_ci(list(values.values()))
                test = paired_test(values, {seed: floor[key] for seed in values})
                cells += [f"{ci.mean:,.{digits}f} [{ci.lo:,.{digits}f}, {ci.hi:,.{digits}f}]",
                          f"{test.mean_diff:+,.{digits}f} [{test.ci.lo:+,.{digits}f}, "
                          f"{test.ci.hi:+,.{digits}f}]",
                          f"{test.p_t:.2g}, {test.p_perm:.4f}"]
            lines.append(f"| {method} (n={len(mine)}) | {label} | " + " | ".join(cells)
                         + f" | {spread:.3f} |")
    return lines


PER_JOB_KEYS = {"method.name": "--methods", "fl.seed": "--seeds", "fl.rounds": "--rounds"}


def _study_override(text: str) -> tuple[str, object]:
    from feddpr_core.config import ConfigError, parse_override

    try:
        key, value = parse_override(text)     # load_config checks the key and the value
    except ConfigError as exc:
        raise argparse.ArgumentTypeError(str(exc)) from None
    if key in PER_JOB_KEYS:
        raise argparse.ArgumentTypeError(f"{key} is chosen per job; use {PER_JOB_KEYS[key]}")
    return key, value


def main(argv: list[str] | None = None) -> int:
    from feddpr_agents.target_critic import TargetCriticClients
    from feddpr_core.config import ConfigError

    parser = argparse.ArgumentParser(prog="scripts/feddpr target_critic",
                                     description=__doc__.split("\n\n")[0])
    parser.add_argument("--methods", nargs="+", default=["feddpr", "fedprox", "fedavg"])
    parser.add_argument("--seeds", nargs="+", type=int, default=[0, 1, 2, 3, 4])
    parser.add_argument("--rounds", type=int, default=ROUNDS)
    parser.add_argument("--set", dest="overrides", action="append", default=[],
                        type=_study_override, metavar="SECTION.KEY=VALUE",
                        help="any config key over the learner preset, for every job (kmax_dash "
                             "too), e.g. method.mu_global_init=0.5, env.heterogeneity_alpha="
                             "0.06; env.ue_layout sets the training layouts (the evaluation "
                             "flies both)")
    parser.add_argument("--planner", action="store_true",
                        help="also fly the planner reference (target_critic.planned_choices: "
                             "every candidate flown in the simulator first; about 3 min)")
    parser.add_argument("--jobs", type=int, default=2)
    parser.add_argument("--out", type=Path, help="write table.md and table.csv here")
    args = parser.parse_args(argv)
    overrides = dict(args.overrides)
    try:
        for method in args.methods:     # refuse a bad method or value before any work
            TargetCriticClients(_config(method, overrides=overrides), 1, 0)
    except ConfigError as exc:
        parser.error(str(exc))
    references = REFERENCES if args.planner else REFERENCES[:1]
    tasks = [(name, 0, 0, overrides) for name in references]
    tasks += [(method, seed, args.rounds, overrides)
              for method in args.methods for seed in args.seeds]
    start, rows = time.monotonic(), []
    with ProcessPoolExecutor(max_workers=args.jobs) as pool:
        for row in pool.map(job, tasks):
            rows.append(row)
            print(f"[target_critic] {len(rows)}/{len(tasks)} {row['method']} seed "
                  f"{row['seed']}: EE {row['ee_fixed']:.3f}, reward {row['reward_fixed']:,.0f}"
                  f" ({time.monotonic() - start:.0f} s)", flush=True)
    lines = [f"Federated target critic, learner preset, {args.rounds} rounds, seeds "
             f"{args.seeds}{', ' + str(overrides) if overrides else ''}; kmax_dash is the "
             "same for every seed, so a difference is tested against 0.", "", *table(
                 rows, args.methods)]
    print("\n".join(lines))
    if args.out:
        args.out.mkdir(parents=True, exist_ok=True)
        (args.out / "table.md").write_text("\n".join(lines) + "\n", encoding="utf-8")
        with open(args.out / "table.csv", "w", newline="", encoding="utf-8") as f:
            writer = csv.DictWriter(f, fieldnames=list(rows[0]))
            writer.writeheader()
            writer.writerows(rows)
        print(f"[target_critic] wrote {args.out}/table.md and table.csv")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
