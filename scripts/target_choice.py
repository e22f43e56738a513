#!/usr/bin/env python3
"""How much the choice of target can buy above kmax_dash, the best floor (issue #17's bar).

    scripts/feddpr target_choice            (about 5 minutes on one core)
    scripts/feddpr target_choice --fixed    (about 6 minutes more)
    scripts/feddpr target_choice --bandit   (about 5 minutes more)
    scripts/feddpr target_choice --set env.heterogeneity_alpha=0.06   (any key over the preset)

kmax_dash flies each UAV to the nearest point whose disc holds the most UEs, counted up to
K_max, and hovers there. Here each UAV of an episode has 40 candidate targets instead: the
points of the most UEs up to K_max (clear of the episode's no-fly discs), nearest the start
first, so candidate 0 is kmax_dash's own. Each is flown as kmax_dash flies, on the learner
preset's ten held-out episodes and on twenty other episodes (seeds 2000000-2000019) that
nothing else uses. Printed, as fleet EE and reward on the held-out episodes:
- kmax_dash (candidate 0);
- the oracle: the best candidate of each UAV and episode, known after the fact;
- the EE-safe oracle: the same among the candidates whose EE for that UAV is at least
  candidate 0's (the room a learner has that never trades the floor's EE for reward);
- a linear critic: a ridge regression of each candidate's reward over candidate 0's, on 8
  features of the candidate (count, travel, UEs passed on the way, ...), fitted on the other
  episodes, then the argmax on the held-out ones;
- the federated target critic's heads and EE-safe rule (``target_critic.choose``), fitted
  on every candidate of the other episodes: what that critic could do with full information;
- with --fixed, one target per area: the best of the area's points of the most UEs up to
  K_max on ten of the other episodes (where a no-fly disc covers it, kmax_dash's target);
- with --bandit, the same critic learned from its own episodes only, as a learner would:
  for each of 5 seeds, BANDIT_EPISODES training episodes of their own, each UAV flying the
  critic's best candidate or, with probability BANDIT_EXPLORE, a random one, and the ridge
  fit (of the reward itself: a learner never sees the candidates it did not fly) refitted
  every 25 episodes on every UAV's samples, as a server summing the UAVs' XᵀX and Xᵀy would.
  Printed: its held-out EE and reward over the seeds, paired with kmax_dash.
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from feddpr_agents import target_critic
from feddpr_agents.target_critic import capped_counts, fly_to
from feddpr_core.config import ConfigError, load_config, preset_path
from feddpr_sim.scripted import _grid
from feddpr_sim.world import FleetWorld

OTHER_SEEDS = range(2_000_000, 2_000_020)
RIDGE = 0.1
BANDIT_SEEDS = range(5)
BANDIT_EPISODES = 200
BANDIT_EXPLORE = 0.3
BANDIT_REFIT = 25


def fly(cfg, world: FleetWorld, seed: int, targets: np.ndarray):
    """Return per UAV (reward, energy [J], data [KB]) of one episode flown to ``targets``."""
    reward, data, energy = fly_to(cfg, world, seed, targets)
    return reward, energy, data


def flown_candidates(cfg, world: FleetWorld, seeds) -> list[dict]:
    """Fly every candidate of every UAV on each of ``seeds``."""
    episodes = []
    for seed in seeds:
        world.reset(seed)
        per_row = [target_critic.candidates(world, row) for row in range(world.num_uavs)]
        reward, data, energy = np.moveaxis(target_critic.fly_candidates(cfg, world, seed,
                                                                        per_row), 1, 0)
        episodes.append({"features": np.stack([c[1] for c in per_row], 1),  # (cand, J, F)
                         "reward": reward, "energy": energy, "data": data})   # (cand, J)
    return episodes


def _fleet_summary(runs: list) -> tuple[float, float]:
    """Fleet (EE [Kbits/J], reward) averaged over episodes, from ``fly``'s per-UAV results."""
    ee = np.mean([8.0 * data.sum() / energy.sum() for _, energy, data in runs])
    return float(ee), float(np.mean([reward.mean() for reward, _, _ in runs]))


def fleet(episodes: list[dict], picks: list[np.ndarray]) -> tuple[float, float]:
    """Fleet (EE [Kbits/J], reward) over episodes, each UAV flying its picked candidate."""
    ee, reward = [], []
    for ep, pick in zip(episodes, picks):
        cols = np.arange(len(pick))
        ee.append(8.0 * ep["data"][pick, cols].sum() / ep["energy"][pick, cols].sum())
        reward.append(ep["reward"][pick, cols].mean())
    return float(np.mean(ee)), float(np.mean(reward))


def ee_safe_best(episode: dict) -> np.ndarray:
    """Per UAV, the candidate of the highest reward whose EE is at least candidate 0's."""
    return target_critic.ee_safe_pick(episode["reward"], episode["data"], episode["energy"])


def full_information_heads(fitted_on: list[dict]) -> np.ndarray:
    """Fit the target critic's heads (reward, data, energy) on every candidate flown."""
    x = np.concatenate([ep["features"].reshape(-1, ep["features"].shape[-1])
                        for ep in fitted_on])
    y = np.concatenate([np.stack([ep["reward"], ep["data"], ep["energy"]], -1).reshape(-1, 3)
                        for ep in fitted_on])
    return target_critic.local_fit(x.T @ x / len(x), x.T @ y / len(x), [])


def ee_safe_critic_picks(heads: np.ndarray, held: list[dict]) -> list[np.ndarray]:
    """Return the target critic's choices on ``held``: its EE-safe rule over ``heads``.

    ``heads`` from full_information_heads: fitted on every flown candidate, where the
    federated critic sees only the candidates it flies.
    """
    return [np.array([target_critic.choose(ep["features"][:, j], heads)
                      for j in range(ep["features"].shape[1])]) for ep in held]


def ee_gain_error(heads: np.ndarray, held: list[dict]) -> float:
    """Return the error of ``heads``' EE gain over candidate 0: its sd, / the mean EE.

    Over every other candidate of every UAV of ``held``: how far the predicted difference
    of the UAV's EE from candidate 0's is from the flown one, relative to candidate 0's EE.
    """
    errors = []
    for ep in held:
        predicted = ep["features"] @ heads                  # (candidate, J, heads)
        ee_predicted = predicted[..., 1] / predicted[..., 2]
        ee_flown = ep["data"] / ep["energy"]
        errors.append((((ee_predicted - ee_predicted[0]) - (ee_flown - ee_flown[0]))[1:]
                       / ee_flown[0].mean()).ravel())
    return float(np.concatenate(errors).std())


def fixed_per_area(cfg, world: FleetWorld, held_seeds) -> tuple[float, float]:
    """Fleet (EE, reward) on the held-out seeds of one target per area, chosen on others."""
    world.reset(0)
    grid = _grid(cfg.env.map_size_m)
    points = []
    for row in range(world.num_uavs):
        raw, _ = capped_counts(world, row, grid)
        capped = np.minimum(raw, cfg.env.k_max)
        points.append(grid[capped == capped.max()])
    choose_on = list(OTHER_SEEDS)[:10]
    scores = np.full((max(len(p) for p in points), world.num_uavs), -np.inf)
    for i in range(len(scores)):
        targets = np.array([p[min(i, len(p) - 1)] for p in points])
        scores[i] = np.mean([fly(cfg, world, s, targets)[0] for s in choose_on], axis=0)
    best = scores.argmax(0)
    targets = np.array([points[r][min(best[r], len(points[r]) - 1)] for r in range(len(best))])
    return _fleet_summary([fly(cfg, world, s, targets) for s in held_seeds])


def bandit_critic(cfg, world: FleetWorld, seed: int, held_seeds) -> tuple[float, float]:
    """Fleet (EE, reward) on the held-out seeds of a critic learned from its own episodes."""
    rng = np.random.default_rng([seed, 0xBA4D17])
    samples_x, samples_y, weights = [], [], None

    def picks(greedy: bool) -> tuple[np.ndarray, list]:
        per_row = [target_critic.candidates(world, row) for row in range(world.num_uavs)]
        chosen = []
        for _, features in per_row:
            best = 0 if weights is None else int(np.argmax(features @ weights))
            explore = not greedy and rng.random() < BANDIT_EXPLORE
            chosen.append(int(rng.integers(len(features))) if explore else best)
        targets = np.array([c[0][i] for c, i in zip(per_row, chosen)])
        return targets, [c[1][i] for c, i in zip(per_row, chosen)]

    for n in range(BANDIT_EPISODES):
        episode = 3_000_000 + 10_000 * seed + n      # training episodes of this seed's own
        world.reset(episode)
        targets, features = picks(greedy=False)
        reward, _, _ = fly(cfg, world, episode, targets)
        samples_x += features
        samples_y += list(reward)
        if (n + 1) % BANDIT_REFIT == 0:
            x, y = np.array(samples_x), np.array(samples_y)
            weights = np.linalg.solve(x.T @ x + RIDGE * np.eye(x.shape[1]), x.T @ y)
    runs = []
    for s in held_seeds:
        world.reset(s)
        runs.append(fly(cfg, world, s, picks(greedy=True)[0]))
    return _fleet_summary(runs)


def print_paired(label: str, learned: dict, floor: tuple[float, float]) -> None:
    """Print a learner's held-out EE and reward over seeds, paired with kmax_dash's."""
    from feddpr_stats import mean_ci, paired_test

    print(f"{label}, held-out, mean [95% CI]; minus kmax_dash, paired:")
    for k, name in enumerate(("EE (Kbits/J)", "reward")):
        values = {seed: v[k] for seed, v in learned.items()}
        ci = mean_ci(list(values.values()))
        test = paired_test(values, {seed: floor[k] for seed in values})
        print(f"  {name}: {ci.mean:.3f} [{ci.lo:.3f}, {ci.hi:.3f}]; "
              f"{test.mean_diff:+.3f} [{test.ci.lo:+.3f}, {test.ci.hi:+.3f}], "
              f"p (t) {test.p_t:.4f}, p (sign-flip) {test.p_perm:.4f}", flush=True)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="scripts/feddpr target_choice",
                                     description=__doc__.split("\n\n")[0])
    parser.add_argument("--fixed", action="store_true",
                        help="also one fixed target per area (about 6 minutes more)")
    parser.add_argument("--bandit", action="store_true",
                        help="also the critic learned from its own episodes, 5 seeds "
                             "(about 5 minutes more)")
    parser.add_argument("--set", dest="overrides", action="append", default=[],
                        metavar="SECTION.KEY=VALUE",
                        help="any config key over the learner preset, e.g. "
                             "env.heterogeneity_alpha=0.06")
    args = parser.parse_args(argv)
    try:
        cfg = load_config(preset_path("learner"), overrides=args.overrides)
    except ConfigError as exc:
        parser.error(str(exc))
    world = FleetWorld(cfg.env)
    held_seeds = [cfg.fl.eval_seed + k for k in range(cfg.fl.eval_episodes)]
    start = time.monotonic()
    other = flown_candidates(cfg, world, OTHER_SEEDS)
    print(f"[target_choice] {len(other)} other episodes flown ({time.monotonic() - start:.0f} s)",
          flush=True)
    held = flown_candidates(cfg, world, held_seeds)
    print(f"[target_choice] {len(held)} held-out episodes flown "
          f"({time.monotonic() - start:.0f} s)", flush=True)

    x = np.concatenate([ep["features"].reshape(-1, ep["features"].shape[-1]) for ep in other])
    gain = np.concatenate([(ep["reward"] - ep["reward"][0]).reshape(-1) for ep in other])
    weights = np.linalg.solve(x.T @ x + RIDGE * np.eye(x.shape[1]), x.T @ gain)
    heads = full_information_heads(other)
    rows = [("kmax_dash (candidate 0)", [np.zeros(ep["reward"].shape[1], int) for ep in held]),
            ("oracle: best candidate, after the fact", [ep["reward"].argmax(0) for ep in held]),
            ("EE-safe oracle: best candidate at least as efficient as candidate 0",
             [ee_safe_best(ep) for ep in held]),
            ("linear critic fitted on the other episodes",
             [(ep["features"] @ weights).argmax(0) for ep in held]),
            ("EE-safe critic (the federated one's heads and rule) fitted on the other episodes",
             ee_safe_critic_picks(heads, held))]
    print("| choice of target | EE (Kbits/J) | reward |\n|---|---|---|")
    for name, picks in rows:
        ee, reward = fleet(held, picks)
        print(f"| {name} | {ee:.2f} | {reward:,.0f} |")
    if args.fixed:
        ee, reward = fixed_per_area(cfg, world, held_seeds)
        print(f"| one fixed target per area, chosen on ten other episodes | {ee:.2f} | "
              f"{reward:,.0f} |")
    print(f"[target_choice] the EE-safe critic's predicted EE gain over candidate 0 is off by "
          f"{100 * ee_gain_error(heads, held):.1f} % of the EE (standard deviation)")
    print(f"[target_choice] critic weights {np.round(weights, 1).tolist()} "
          f"({time.monotonic() - start:.0f} s)")
    floor = fleet(held, rows[0][1])
    if args.bandit:
        learned = {seed: bandit_critic(cfg, world, seed, held_seeds) for seed in BANDIT_SEEDS}
        print_paired(f"critic learned from its own {BANDIT_EPISODES} episodes, seeds "
                     f"{list(BANDIT_SEEDS)}", learned, floor)
    print(f"[target_choice] done ({time.monotonic() - start:.0f} s)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
