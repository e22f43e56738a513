"""report.py on synthetic runs written in the trainer's own format, with known numbers."""
import csv
import json
import math

import matplotlib.image
import pytest

from feddpr_server.metrics import MetricsLog, SUMMARY_KEYS, write_summary

import feddpr_plots
import report

R, J, EVAL_INTERVAL, P = 6, 3, 2, 1000
SEEDS = (0, 1, 2)
# Last-window (rounds 4-5) training EE / AoI per method, before the per-seed offsets.
EE = {"feddpr": 11.7, "fedprox": 11.2, "fedavg": 11.7, "fedkl": 7.0, "fmarl": 8.0}
LEARNER_EE = {"feddpr": 22.0, "fedavg": 21.9}
AOI = {"feddpr": 30.0, "fedprox": 31.0, "fedavg": 30.0, "fedkl": 60.0, "fmarl": 40.0}
EE_OFFSET = {"feddpr": (-0.1, 0.0, 0.1), "fedprox": (-0.12, 0.02, 0.1),
             "fedavg": (0.3, -0.4, 0.2), "fedkl": (-0.1, 0.05, 0.1),
             "fmarl": (-0.2, 0.0, 0.2)}
AOI_OFFSET = {"feddpr": (-0.2, 0.0, 0.2), "fedprox": (0.1, -0.1, 0.0),
              "fedavg": (0.5, -0.5, 0.1), "fedkl": (-0.5, 0.0, 0.6),
              "fmarl": (0.0, 1.0, -1.0)}


def train_ee(method, seed, r):
    value = EE[method] + EE_OFFSET[method][seed]
    if method == "feddpr" and r < 2:          # lags FedProx before R/3 = round 2 ...
        value = EE["fedprox"] + EE_OFFSET["fedprox"][seed] - 1.0 - 0.1 * seed
    return value                               # ... and is ahead afterwards


def write_run(root, job_id, method, seed, complete=True, final_eval=None):
    run = root / "runs" / job_id
    log = MetricsLog(run / "metrics.csv", J)
    rounds = R if complete else 3
    for r in range(rounds):
        ee, aoi = train_ee(method, seed, r), AOI[method] + AOI_OFFSET[method][seed]
        row = {"round": r, "mu_global": 1e-3, "participants": [1, 2, 3],
               "bytes_down": J * 4 * P, "bytes_up": J * 4 * P, "train_ee": ee,
               "train_aoi": aoi, "train_reward": 10.0 * ee}
        if r % EVAL_INTERVAL == 0:
            row.update(eval_ee=ee - 1.0, eval_aoi=aoi + 1.0, eval_aoi_all=aoi + 5.0,
                       eval_reward=10.0 * ee - 10.0)
        log.append(row)
    if complete:   # the final-model row R: the same evaluation as round 4's
        ee, aoi = train_ee(method, seed, R - 1), AOI[method] + AOI_OFFSET[method][seed]
        log.append({"round": R, "eval_ee": ee - 1.0, "eval_aoi": aoi + 1.0,
                    "eval_aoi_all": aoi + 5.0, "eval_reward": 10.0 * ee - 10.0})
    log.write()
    summary = {k: None for k in SUMMARY_KEYS}
    summary.update(complete=complete, method=method, seed=seed, config_hash="x" * 64,
                   param_count=P, num_uavs=J, rounds_total=R, rounds_completed=rounds,
                   bytes_down=rounds * J * 4 * P, bytes_up=rounds * J * 4 * P,
                   bytes_total=2 * rounds * J * 4 * P, bytes_per_model_copy=4 * P,
                   wall_time_s=1.0, train_last_rounds={}, final_eval=final_eval)
    write_summary(run / "summary.json", summary)
    (run / "config.yaml").write_text(f"fl:\n  eval_interval: {EVAL_INTERVAL}\n")


def job(job_id, method, seed, experiments, k=10, variant="paper"):
    return {"id": job_id, "kind": "train", "overrides": {}, "config_hash": "x" * 64,
            "experiments": experiments,
            "attrs": {"method": method, "variant": variant, "k_max": k, "map_size_m": 300.0,
                      "alpha": 0.03, "seed": seed, "rounds": R}}


@pytest.fixture(scope="module")
def results_dir(tmp_path_factory):
    root = tmp_path_factory.mktemp("results")
    jobs = []
    for method in EE:
        for seed in SEEDS:
            job_id = f"{method}-s{seed}"
            write_run(root, job_id, method, seed)
            jobs.append(job(job_id, method, seed, ["fig3", "kmax"]))
    write_run(root, "stopped-s0", "feddpr", 0, complete=False)
    jobs.append(job("stopped-s0", "feddpr", 0, ["kmax"], k=4))
    for seed in SEEDS:
        floor_id = f"floor-hover-s{seed}"
        (root / "runs" / floor_id).mkdir(parents=True)
        (root / "runs" / floor_id / "floor.json").write_text(json.dumps(
            {"complete": True, "policy": "hover", "eval_ee": 0.5, "eval_aoi": 0.0,
             "eval_reward": -7.0}))
        jobs.append({"id": floor_id, "kind": "floor", "overrides": {}, "config_hash": "",
                     "experiments": ["floors"],
                     "attrs": {"policy": "hover", "method": "floor:hover", "variant": "floor",
                               "k_max": 10, "map_size_m": 300.0, "alpha": 0.03,
                               "seed": seed}})
    # the learner preset: final models against floors evaluated on the same layouts
    for method, ee in LEARNER_EE.items():
        for seed in SEEDS:
            job_id = f"{method}-learner-s{seed}"
            write_run(root, job_id, method, seed, final_eval={
                "ee": ee + 0.1 * seed, "reward": 10_000.0 + 100 * seed, "aoi": 15.0,
                "aoi_all": 58.0})
            jobs.append(job(job_id, method, seed, ["learner"], variant="learner"))
    # FedDPR's critic as the agents train it (fl.learner: target_critic): train jobs of
    # experiment "critic", paired with the learner preset's kmax_dash floor (+0.2 EE, +200)
    for seed in SEEDS:
        job_id = f"feddpr-critic-s{seed}"
        write_run(root, job_id, "feddpr", seed, final_eval={
            "ee": 21.7 + 0.01 * seed, "reward": 9_700.0 + 10 * seed, "aoi": 14.0,
            "aoi_all": 60.0})
        jobs.append(job(job_id, "feddpr", seed, ["critic"], variant="critic"))
    for policy, ee, reward in (("densest_hover", 21.6, 9876.0), ("hover", 9.7, 5883.0),
                               ("kmax_dash", 21.5, 9_500.0)):
        for seed in SEEDS:
            floor_id = f"floor-{policy}-learner-s{seed}"
            (root / "runs" / floor_id).mkdir(parents=True)
            (root / "runs" / floor_id / "floor.json").write_text(json.dumps(
                {"complete": True, "policy": policy, "eval_ee": ee, "eval_aoi": 15.3,
                 "eval_aoi_all": 58.9, "eval_reward": reward, "eval_seeds": list(range(10))}))
            jobs.append({"id": floor_id, "kind": "floor", "overrides": {}, "config_hash": "",
                         "experiments": ["floors"],
                         "attrs": {"policy": policy, "method": f"floor:{policy}",
                                   "variant": "floor", "k_max": 10, "map_size_m": 300.0,
                                   "alpha": 0.03, "seed": seed, "preset": "learner"}})
    # the target-critic jobs: FedDPR's critic above kmax_dash on the training layouts
    # (0.20-0.22 EE, +250-270 reward), not distinguishable on unseen ones

    def critic_job(method, seed, ee, reward, ee_unseen, reward_unseen):
        job_id = f"critic-{method}-s{seed}"
        (root / "runs" / job_id).mkdir(parents=True)
        (root / "runs" / job_id / "critic.json").write_text(json.dumps(
            {"complete": True, "method": method, "seed": seed, "spread": 0.3,
             "ee_fixed": ee, "reward_fixed": reward, "ee_per_episode": ee_unseen,
             "reward_per_episode": reward_unseen}))
        jobs.append({"id": job_id, "kind": "critic", "overrides": {}, "config_hash": "",
                     "experiments": ["critic"], "attrs": {
                         "method": method, "variant": "critic", "seed": seed,
                         "rounds": 0 if method in ("kmax_dash", "planner") else 200}})

    critic_job("kmax_dash", 0, 22.6, 11_500.0, 20.0, 9_000.0)
    critic_job("planner", 0, 23.02, 12_020.0, 20.5, 9_500.0)     # the model-based reference
    for seed in SEEDS:
        critic_job("feddpr", seed, 22.8 + 0.01 * seed, 11_750.0 + 10 * seed,
                   20.0 + 0.1 * (seed - 1), 9_000.0 + 100 * (seed - 1))
        critic_job("fedavg", seed, 22.7, 11_600.0, 20.0, 9_000.0)
    # the generalisation study's rows of the deployable critic and kmax_dash (unseen: +0.31)
    gen_rows = [{"row": row, "seed": seed, "layout": layout, "ee": ee + 0.01 * seed * (
                     row != "floor: kmax_dash"), "aoi": 15.0, "reward": reward}
                for seed in SEEDS
                for row, layout, ee, reward in (
                    ("feddpr critic", "fixed", 21.7, 9_700.0),
                    ("feddpr critic", "per_episode", 21.3, 9_400.0),
                    ("floor: kmax_dash", "fixed", 21.5, 9_500.0),
                    ("floor: kmax_dash", "per_episode", 21.0, 9_000.0))]
    (root / "generalisation").mkdir()
    with open(root / "generalisation" / "table.csv", "w", newline="") as fh:
        writer = csv.DictWriter(fh, fieldnames=list(gen_rows[0]))
        writer.writeheader()
        writer.writerows(gen_rows)
    (root / "generalisation" / "table.md").write_text("| a table |\n")
    (root / "manifest.json").write_text(json.dumps({
        "status": "complete", "command": "scripts/feddpr reproduce --test-fixture",
        "git_commit": "0123456789abcdef", "git_dirty": False, "started_utc": "t0",
        "updated_utc": "t1", "machine": {"hostname": "fixture"},
        "sizes": {"name": "fixture", "seeds": list(SEEDS)}, "jobs": jobs}))
    report.generate_report(root)
    return root


def test_learner_section_pairs_final_models_with_the_best_floor_on_the_same_layouts(results_dir):
    rows = {r["group"]: r for r in read_csv(results_dir / "tables" / "learner.csv")}
    assert float(rows["FedDPR"]["ee_mean"]) == pytest.approx(22.1)        # 22.0, 22.1, 22.2
    assert float(rows["floor: densest_hover"]["reward_mean"]) == pytest.approx(9876.0)
    paired = {(r["pair"], r["metric"]): r
              for r in read_csv(results_dir / "tables" / "learner_paired.csv")}
    ee = paired[("FedDPR − floor: densest_hover", "EE (Kbits/J)")]     # the best floor on EE
    assert float(ee["mean_diff"]) == pytest.approx(0.5)
    assert float(ee["ci_lo"]) > 0
    reward = paired[("FedDPR − floor: densest_hover", "reward")]
    assert float(reward["mean_diff"]) == pytest.approx(10_100.0 - 9876.0)
    vs_avg = paired[("FedDPR − FedAvg", "EE (Kbits/J)")]
    assert float(vs_avg["mean_diff"]) == pytest.approx(LEARNER_EE["feddpr"] - LEARNER_EE["fedavg"])
    # equal rewards (d = 0 every seed): equivalent at any margin
    assert float(paired[("FedDPR − FedAvg", "reward")]["p_tost"]) == 0.0
    assert "## The learner preset (ours) against the floors" in (
        results_dir / "report.md").read_text()


def read_csv(path):
    with open(path, newline="") as fh:
        return list(csv.DictReader(fh))


def claims(root):
    return {row["id"]: row for row in read_csv(root / "tables" / "claims.csv")}


def test_method_table_numbers(results_dir):
    rows = {r["method"]: r for r in read_csv(results_dir / "tables" / "fig3_methods.csv")}
    dpr = rows["feddpr"]
    half = 4.302653 * 0.1 / math.sqrt(3)       # EE 11.6, 11.7, 11.8: sd 0.1, t_{.975,2}
    assert float(dpr["train_ee_mean"]) == pytest.approx(11.7)
    assert float(dpr["train_ee_ci_lo"]) == pytest.approx(11.7 - half, abs=1e-5)
    assert float(dpr["train_ee_ci_hi"]) == pytest.approx(11.7 + half, abs=1e-5)
    assert int(dpr["train_ee_n"]) == 3
    # eval window = rows 4 and 6, both EE - 1
    assert float(dpr["eval_ee_mean"]) == pytest.approx(10.7)
    assert float(rows["fedkl"]["train_aoi_mean"]) == pytest.approx(60.0 + 0.1 / 3)
    assert float(rows["floor:hover"]["eval_ee_mean"]) == pytest.approx(0.5)
    assert rows["floor:hover"]["train_ee_mean"] == ""


def test_paired_table(results_dir):
    rows = read_csv(results_dir / "tables" / "paired_tests.csv")
    prox = next(r for r in rows if r["other_method"] == "fedprox" and r["metric"] == "train_ee")
    assert float(prox["mean_diff"]) == pytest.approx(0.5)    # d = 0.52, 0.48, 0.50
    assert int(prox["n_pairs"]) == 3
    half = 4.302653 * 0.02 / math.sqrt(3)
    assert float(prox["ci_lo"]) == pytest.approx(0.5 - half, abs=1e-5)
    assert float(prox["p_sign_flip"]) == pytest.approx(2 / 8)


def test_claim_verdicts(results_dir):
    c = claims(results_dir)
    assert c["C1"]["verdict_train"] == "holds"            # 11.7 [11.45, 11.95] in 11.7 +- 10%
    assert c["C2"]["verdict_train"] == "holds"            # 11.2 within [10.53, 12.87]
    assert c["C3"]["verdict_train"] == "does not hold"    # FMARL 8.0, band [9, 11]
    assert c["C4"]["verdict_train"] == "holds"            # FedKL 7.0 < 7.5
    assert c["C5"]["verdict_train"] == "holds"
    assert c["C8"]["verdict_train"] == "inconclusive"     # FedAvg ties FedDPR
    assert c["C9"]["verdict_train"] == "inconclusive"
    assert c["C10"]["verdict_train"] == "holds"           # 11.7/7.0 - 1 = +67%, within 61 +- 10
    assert c["C11"]["verdict_train"] == "holds"           # 30/60 - 1 = -50%
    assert c["C12"]["verdict_train"] == "holds"           # lags before round 2, ahead after
    assert c["C14"]["verdict_train"] == "does not hold"   # FedKL 60 s, not > 64 s
    assert c["C15"]["verdict_train"] == "does not hold"   # FedDPR 30 s, not < 29 s
    assert c["C16"]["verdict_train"] == "inconclusive"    # ratio CI straddles 2.0
    assert c["C17"]["verdict_train"] == "inconclusive"    # no map-size runs
    # per-seed 11.6/6.9, 11.7/7.05, 11.8/7.1 - 1 -> mean +66.8%
    assert c["C10"]["ours_train"].startswith("+66.8%")


def test_report_text_and_incomplete_runs(results_dir):
    text = (results_dir / "report.md").read_text()
    assert "0123456789abcdef" in text and "scripts/feddpr reproduce --test-fixture" in text
    assert "1 incomplete, excluded" in text and "stopped-s0" in text
    assert "| C1 | FedDPR reaches ≈ 11.7 Kbits/J | 11.7 | 11.70 [11.45, 11.95] | **holds** |" \
        in text
    comm = read_csv(results_dir / "tables" / "communication.csv")
    paper_both = next(r for r in comm if r["what"].startswith("paper: both"))
    assert int(paper_both["bytes"]) == 2 * 10 * 300 * 489_016
    ours = next(r for r in comm if r["what"].startswith("ours: measured bytes_total"))
    assert float(ours["bytes"]) == 2 * R * J * 4 * P
    assert "equal the formula" in text


def test_figures_are_valid_pngs(results_dir):
    for name in ("fig3_learning_curves.png", "fig3_eval_curves.png", "fig4_kmax.png"):
        path = results_dir / "figures" / name
        assert path.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
        assert matplotlib.image.imread(path).shape[0] > 100
    assert not list((results_dir / "figures").glob("*.tmp"))


def test_plot_learning_curves_accepts_single_paths_and_lists(results_dir, tmp_path):
    runs = results_dir / "runs"
    out = feddpr_plots.plot_learning_curves(
        {"FedDPR": runs / "feddpr-s0" / "metrics.csv",
         "FedProx": [runs / f"fedprox-s{s}" for s in SEEDS]}, tmp_path / "c.png", "curves")
    assert out.read_bytes()[:4] == b"\x89PNG"


def test_report_without_manifest_is_refused(tmp_path, capsys):
    assert report.main(["--out", str(tmp_path)]) == 2
    assert "manifest.json" in capsys.readouterr().err


def test_column_mapping_is_defensive(tmp_path):
    """An aliased column is found, a missing one reads as 'no values', blanks are NaN."""
    import feddpr_results

    (tmp_path / "metrics.csv").write_text(
        "round,train_energy_efficiency,train_aoi\n0,1.5,3.0\n1,2.5,\n2,,\n")
    run = feddpr_results.load_run(tmp_path / "metrics.csv")
    rounds, ee = run.train("ee")
    assert rounds.tolist() == [0, 1] and ee.tolist() == [1.5, 2.5]
    assert run.train("aoi")[1].tolist() == [3.0]
    assert run.eval("ee")[0].size == 0 and run.rounds_total == 2 and not run.complete
    means = feddpr_results.window_means(run)          # R = 2: window of 1 round (round 1)
    assert means["train_ee"] == 2.5 and math.isnan(means["train_aoi"])


def test_the_report_carries_every_deviation_of_docs_deviations(results_dir):
    text = (results_dir / "report.md").read_text()
    rows = [line for line in report.DEVIATIONS_DOC.read_text().splitlines()
            if line.startswith("| ") and not line.startswith("| what")]
    assert len(rows) >= 10
    assert "## Deviations from the paper" in text
    for row in rows:
        assert row in text


def test_conclusions_are_computed_from_the_numbers(results_dir):
    text = (results_dir / "report.md").read_text()
    conclusions = text[text.index("## Conclusions"):text.index("## Deviations")]
    # fixture: EE 22.0-22.2 against 21.6 (t p 0.013), but Holm over the family lifts it
    assert "is not distinguishable from the best floor on EE (Kbits/J) (densest_hover)" \
        in conclusions
    # rewards 10,000-10,200 against 9,876: CI [-24, 472] at n = 3, not shown
    assert "is not distinguishable from the best floor on reward (densest_hover)" in conclusions
    # FedDPR - FedAvg: reward equal on every seed (equivalent), EE +0.1 on every seed (sd 0)
    sentence = next(line for line in conclusions.splitlines() if "FedDPR is equivalent" in line)
    assert "FedAvg (reward)" in sentence.split("; it differs")[0]
    assert "differs (Holm p < 0.05) from FedAvg (EE (Kbits/J))" in sentence
    # the paper configuration: every method's held-out EE (~7-11) is above hover's 0.5
    assert "At the paper's configuration" in conclusions and "beats the best" in conclusions
    assert "10 hold, 3 do not hold, 6 are inconclusive, of 19" in conclusions


def test_the_target_critic_is_tested_against_kmax_dash_and_concluded(results_dir):
    text = (results_dir / "report.md").read_text()
    section = text[text.index("## The federated target critic"):text.index("## Communication")]
    assert "the best on EE is densest_hover and on reward densest_hover" in section
    assert "weighted FedAvg, 200 rounds of one episode" in section
    assert "critic-" not in text[:text.index("## Conclusions")]     # no "incomplete" jobs
    row = next(line for line in section.splitlines()
               if line.startswith("| FedDPR − kmax_dash | training layouts | reward |"))
    assert "| 3 | 11760.00 | 11500.00 | 260.00 |" in row
    conclusions = text[text.index("## Conclusions"):text.index("## Deviations")]
    assert ("**FedDPR's federated target critic** is better than kmax_dash on EE (Kbits/J) "
            "(held-out episodes, training layouts): 0.21") in conclusions
    assert ("is not distinguishable from kmax_dash on EE (Kbits/J) (held-out episodes, "
            "unseen layouts)") in conclusions
    assert "FedAvg's federated" not in conclusions     # the bar is FedDPR's
    # the deployable critic's final models against the kmax_dash floor, with curves
    assert "| FedDPR (agents' learner) | 3 | 21.71 [" in section
    assert "| floor: kmax_dash | 3 | 21.50 [" in section
    assert "figures/critic_eval_curves.png" in section
    assert (results_dir / "figures" / "critic_eval_curves.png").stat().st_size > 0
    assert ("**FedDPR's critic as the agents train it over the node graph** (`fl.learner: "
            "target_critic`) is better than the kmax_dash floor on reward (final global "
            "model, held-out episodes, training layouts): 210.00") in conclusions
    # ... and on unseen layouts, from the generalisation study's rows of the same models
    assert ("is better than the kmax_dash floor on EE (Kbits/J) (final global model, "
            "held-out episodes, unseen layouts): 0.31") in conclusions
    # the planner is a reference, tested against nothing; the critic takes half the room to
    # it on the training layouts (+0.21 of 0.42 EE, +260 of 520 reward), none on unseen ones
    assert "planner −" not in section and "− planner" not in section
    assert "| planner | 1 | 23.02 | 12020.00 | 20.50 | 9500.00 |" in section
    assert "| FedDPR critic | 3 | 22.81 | 11760.00 | 20.00 | 9000.00 |" in section
    planner = next(line for line in conclusions.splitlines() if "**The planner**" in line)
    assert ("training layouts: EE (Kbits/J) 23.02 (kmax_dash 22.60; FedDPR's critic takes 50% "
            "of the room), reward 12020.00 (kmax_dash 11500.00; FedDPR's critic takes 50% of "
            "the room); unseen layouts: EE (Kbits/J) 20.50 (kmax_dash 20.00; FedDPR's critic "
            "takes 0% of the room)") in planner
    # FedDPR's critic against FedAvg's, paired by seed: +0.11 EE and +160 reward (training
    # layouts), equal on unseen layouts in mean (EE 20.0 against 20.0)
    versus = next(line for line in conclusions.splitlines() if "other methods' critics" in line)
    assert "FedAvg (EE (Kbits/J), unseen layouts)" in versus.split("; it differs")[0]
    assert "from FedAvg (EE (Kbits/J), training layouts), FedAvg (reward, training layouts)" \
        in versus


@pytest.mark.parametrize("diffs, higher, p, word", [
    ((0.4, 0.5, 0.6), True, 0.01, "better than"),
    ((0.4, 0.5, 0.6), False, 0.01, "worse than"),     # e.g. AoI: higher is worse
    ((-0.4, -0.5, -0.6), False, 0.01, "better than"),
    ((0.4, 0.5, 0.6), True, 0.07, "not distinguishable from"),   # Holm decides
])
def test_direction_words_follow_the_adjusted_p_and_the_metric(diffs, higher, p, word):
    test = report.st.paired_test({s: d for s, d in enumerate(diffs)}, {s: 0.0 for s in range(3)})
    assert report._direction_word(test, higher, p) == word


def test_the_date_line_counts_every_invocation_that_wrote_the_results():
    last = {"started_utc": "t2", "updated_utc": "t3", "status": "complete", "git_commit": "c",
            "history": [{"started_utc": "t0", "git_commit": "a"},
                        {"started_utc": "t1", "git_commit": "b"}]}
    assert report._date_line(last) == (
        "- **Date (UTC):** t2 → t3; status `complete`. The results were written by 3 "
        "invocations at 3 commits, the first started t0 (`manifest.json`, `history`)")
    alone = {k: v for k, v in last.items() if k != "history"}
    assert report._date_line(alone) == "- **Date (UTC):** t2 → t3; status `complete`"
