"""report_studies: the report's sections on the μ sweeps and generalisation, from their files."""
import csv
import json

import matplotlib.image

import report_studies

CRITIC_KEYS = ("method", "seed", "spread", "ee_fixed", "reward_fixed", "ee_per_episode",
               "reward_per_episode")


def write_csv(path, header, rows):
    path.parent.mkdir(parents=True, exist_ok=True)
    with open(path, "w", newline="") as f:
        writer = csv.writer(f)
        writer.writerow(header)
        writer.writerows(rows)


def critic_rows(floor_ee, floor_reward, ee_gains, spread):
    rows = [["kmax_dash", 0, "nan", floor_ee, floor_reward, floor_ee - 1, floor_reward - 500]]
    for seed, gain in enumerate(ee_gains):
        rows.append(["feddpr", seed, spread, floor_ee + gain, floor_reward + 100 * (seed + 1),
                     floor_ee - 1 + gain, floor_reward - 500])
    return rows


def write_studies(out):
    write_csv(out / "proximal" / "sweep.csv",
              ["label", "seed", "rounds", "predicted_pull_first_round", "local_drift",
               "train_ee", "train_reward", "eval_ee", "eval_reward", "drift_vs_fedavg"],
              [["fedavg (mu = 0)", 0, 100, 0.0, 0.17, 13.0, 2500, 15.3, 3965, 1.0],
               [report_studies.PAPER_FEDDPR, 0, 100, 0.0054, 0.175, 13.2, 2650, 15.0, 3816,
                1.012],
               ["fedprox mu=1", 0, 100, 0.597, 0.142, 12.5, 2127, 14.6, 3515, 0.818]])
    (out / "proximal" / "sweep.md").write_text("| configuration | … |\n|---|---|\n")
    study = out / "target_critic" / "sweep" / "mu_local_1"
    write_csv(study / "table.csv", CRITIC_KEYS, critic_rows(22.6, 11500, (0.2, 0.3, 0.25),
                                                            0.05))
    (study / "table.md").write_text("Federated target critic, learner preset, 200 rounds, "
                                    "seeds [0, 1, 2], {'method.mu_local': 1}; kmax_dash is "
                                    "the same for every seed.\n")
    for row in critic_rows(22.6, 11500, (0.1, 0.2, 0.15), 0.5):    # the plan's critic jobs
        run = out / "runs" / f"critic-{row[0]}-s{row[1]}-abcd1234"
        run.mkdir(parents=True)
        values = {**dict(zip(CRITIC_KEYS, row)), "spread": None if row[0] == "kmax_dash"
                  else row[2]}
        (run / "critic.json").write_text(json.dumps({"complete": True, **values}))
    write_csv(out / "generalisation" / "table.csv", ["row", "seed", "layout", "ee", "aoi",
                                                     "reward"],
              [["feddpr", 0, "fixed", 17.9, 19.7, 5200], ["feddpr", 0, "per_episode", 13.1,
                                                          23.5, 1950],
               ["floor: kmax_dash", 0, "fixed", 22.6, 15.5, 11500],
               ["floor: kmax_dash", 0, "per_episode", 22.0, 16.9, 10900]])
    (out / "generalisation" / "table.md").write_text("| | EE … |\n|---|---|\n")


def test_each_study_gets_its_section_table_and_figure(tmp_path):
    write_studies(tmp_path)
    figures = tmp_path / "figures"
    text = "\n".join(report_studies.sections(tmp_path, figures))
    # the PPO sweep: its arithmetic, its numbers, where the drift first falls below 0.9
    assert "FedDPR at the paper's μ pulls 0.54 % a round, and its drift is 1.012" in text
    assert "below 0.9 of FedAvg's only from a predicted pull of 60 % a round (fedprox mu=1)" \
        in text
    # the critic: the plan's point first, then the study, each minus its own kmax_dash
    assert "| 1 | feddpr: the paper's μ | 3 | 0.500 | +0.15 [+0.03, +0.27] | +200 " in text
    assert "| 2 | feddpr: mu_local 1 | 3 | 0.050 | +0.25 [+0.13, +0.37] | +200 " in text
    assert "22.60 / 11,500" in text
    assert "## Generalisation: the training layout against unseen ones" in text
    for name in ("proximal_sweep", "target_critic_sweep", "generalisation"):
        assert f"(figures/{name}.png)" in text
        assert matplotlib.image.imread(figures / f"{name}.png").shape[0] > 100


def test_absent_studies_add_nothing(tmp_path):
    (tmp_path / "runs" / "critic-kmax_dash-s0-abcd1234").mkdir(parents=True)
    assert report_studies.sections(tmp_path, tmp_path / "figures") == []
