"""scripts/target_critic.py: the federated critic's study in miniature, and its committed runs.

The committed results (results/runs/critic-*, written by scripts/feddpr reproduce) are
checked by retraining FedDPR's seed 0 in full (200 rounds, about a minute). The study is numpy
alone: on another CPU its ridge solves may differ in the last bits, which moves the held-out
means by far less than RTOL unless a near tie between two candidates flips; a changed rule,
feature or objective moves them by more than 1e-3.
"""
import json
import sys
from pathlib import Path

import numpy as np
import pytest

RUNS = Path(__file__).resolve().parents[2] / "results" / "runs"
RTOL = 1e-6

sys.path.insert(0, str(Path(__file__).resolve().parents[2] / "scripts"))


def test_the_study_starts_at_kmax_dash_is_reproducible_and_tabulates_each_method(
        monkeypatch, tmp_path, capsys):
    import target_critic
    from feddpr_agents import target_critic as core
    from feddpr_sim.scripted import evaluate_floor

    monkeypatch.setattr(core, "CANDIDATES", 3)
    original = target_critic._config
    monkeypatch.setattr(target_critic, "_config", lambda *a, **kw: original(*a, **kw).replace(
        **{"fl.eval_episodes": 1}))
    floor = target_critic.job(("kmax_dash", 0, 0, {}))
    cfg = target_critic._config("feddpr")
    kmax = evaluate_floor(cfg, "kmax_dash")      # candidate 0 everywhere is the floor itself
    assert abs(floor["ee_fixed"] - kmax["eval_ee"]) < 1e-9 * kmax["eval_ee"]
    assert abs(floor["reward_fixed"] - kmax["eval_reward"]) < 1e-9 * abs(kmax["eval_reward"])

    first = target_critic.job(("feddpr", 0, 3, {}))
    assert target_critic.job(("feddpr", 0, 3, {})) == first     # the same seed, same numbers
    # FedAvg's local critics, with no proximal term, stray further from the global one
    assert target_critic.job(("fedavg", 0, 3, {}))["spread"] > first["spread"] > 0

    assert target_critic.main(["--methods", "feddpr", "--seeds", "0", "1", "--rounds", "2",
                               "--planner", "--jobs", "1", "--out", str(tmp_path)]) == 0
    text = (tmp_path / "table.md").read_text()
    assert "| feddpr (n=2) | held-out episodes, unseen layouts |" in text
    assert "| planner | held-out episodes, training layouts |" in text
    # header, kmax_dash, the planner, 2 seeds
    assert (tmp_path / "table.csv").read_text().count("\n") == 5
    for bad in (["--set", "method.mu_local=-1"], ["--methods", "fedkl"],
                ["--set", "fl.seed=1"]):        # a per-job key: --seeds says it
        with pytest.raises(SystemExit) as refused:     # before any episode is flown
            target_critic.main(bad)
        assert refused.value.code == 2
    err = capsys.readouterr().err
    assert "must be >= 0" in err and "fl.seed is chosen per job; use --seeds" in err


def test_the_committed_critic_is_what_the_code_gives_now():
    import reproduce
    import target_critic

    matches = sorted(RUNS.glob("critic-feddpr-s0-*"))
    assert len(matches) == 1, f"expected one committed FedDPR seed-0 critic, got {matches}"
    committed = json.loads((matches[0] / "critic.json").read_text())
    assert committed["config_hash"] == next(
        j.config_hash for j in reproduce._critic_jobs(["feddpr"], None,
                                                      reproduce.Sizes.full(), {})
        if j.id == matches[0].name), "the committed critic's configuration is not today's"
    ours = target_critic.job(("feddpr", 0, reproduce.CRITIC_ROUNDS, {}))
    for key in ("ee_fixed", "reward_fixed", "ee_per_episode", "reward_per_episode", "spread"):
        assert ours[key] == pytest.approx(float(committed[key]), rel=RTOL), key


def test_the_uavs_do_not_interact_so_the_planner_flies_each_uavs_best_safe_candidate():
    import target_critic
    from feddpr_agents import target_critic as core
    from feddpr_sim.world import FleetWorld

    cfg = target_critic._config("feddpr")
    world, seed = FleetWorld(cfg.env), cfg.fl.eval_seed
    world.reset(seed)
    per_row = [core.candidates(world, row, number=4) for row in range(world.num_uavs)]
    alike = core.fly_candidates(cfg, world, seed, per_row)    # (candidate, head, UAV)
    mixed = np.arange(world.num_uavs) % 4                       # UAV j flies candidate j % 4
    apart = core.fly_to(cfg, world, seed, np.array([t[i] for (t, _), i in zip(per_row, mixed)]))
    # each UAV's outcome is its own candidate's, whatever the others fly
    assert apart == pytest.approx(alike[mixed, :, np.arange(world.num_uavs)].T, rel=1e-12)

    picks = core.planned_choices(cfg, world, seed, per_row)
    flown = core.fly_to(cfg, world, seed, np.array([t[i] for (t, _), i in zip(per_row, picks)]))
    ee, ee_floor = flown[1] / flown[2], alike[0, 1] / alike[0, 2]
    assert np.all(ee >= ee_floor * (1 - 1e-12)) and np.all(flown[0] >= alike[0, 0])
    assert np.all(flown[0] >= np.where(alike[:, 1] / alike[:, 2] >= ee_floor * (1 - 1e-12),
                                       alike[:, 0], -np.inf).max(0) - 1e-9)
    assert (picks > 0).any(), "on this episode some UAV gains over kmax_dash's candidate"
