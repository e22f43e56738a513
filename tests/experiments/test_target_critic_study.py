"""scripts/target_critic.py: the federated critic's study, in miniature."""
import sys
from pathlib import Path

import pytest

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
    for bad in (["--set", "method.mu_local=-1"], ["--methods", "fedkl"]):
        with pytest.raises(SystemExit) as refused:     # before any episode is flown
            target_critic.main(bad)
        assert refused.value.code == 2
    assert "must be >= 0" in capsys.readouterr().err
