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
    floor = target_critic.job((None, 0, 0, {}))
    cfg = target_critic._config("feddpr")
    kmax = evaluate_floor(cfg, "kmax_dash")      # candidate 0 everywhere is the floor itself
    assert abs(floor["ee_fixed"] - kmax["eval_ee"]) < 1e-9 * kmax["eval_ee"]
    assert abs(floor["reward_fixed"] - kmax["eval_reward"]) < 1e-9 * abs(kmax["eval_reward"])

    first = target_critic.job(("feddpr", 0, 3, {}))
    assert target_critic.job(("feddpr", 0, 3, {})) == first     # the same seed, same numbers
    # FedAvg's local critics, with no proximal term, stray further from the global one
    assert target_critic.job(("fedavg", 0, 3, {}))["spread"] > first["spread"] > 0

    assert target_critic.main(["--methods", "feddpr", "--seeds", "0", "1", "--rounds", "2",
                               "--jobs", "1", "--out", str(tmp_path)]) == 0
    text = (tmp_path / "table.md").read_text()
    assert "| feddpr (n=2) | held-out episodes, unseen layouts |" in text
    assert (tmp_path / "table.csv").read_text().count("\n") == 4     # header, floor, 2 seeds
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
