"""scripts/verify_results.py: a rerun compared with committed results, cited by the report."""
import json
import shutil

import report
import verify_results

from test_report import job, write_run

# the fingerprint of a machine (feddpr_core.numerics.fingerprint), and one of another CPU
INTEL = {"cpu": {"vendor": "GenuineIntel", "family": "6", "model": "143",
                 "isa": ["avx2", "avx512f"]}, "torch": "2.13.0+cpu", "mkl": "2024.2",
         "mkl_mode": "AUTO,STRICT", "aten_cpu_capability": "AVX512", "torch_threads": 1,
         "numpy": "2.4.6", "numpy_simd": ["X86_V3", "X86_V4"], "env": {}}
AMD = {**INTEL, "cpu": {"vendor": "AuthenticAMD", "family": "23", "model": "1",
                        "isa": ["avx2"]}, "aten_cpu_capability": "AVX2"}


def latest(committed):
    """Return the newest rerun's record in committed/verification.json."""
    return verify_results.recorded_verifications(committed)[-1]


def make_results(root, with_floor=True, fingerprint=INTEL):
    jobs = []
    for method, seed in (("feddpr", 0), ("fedavg", 0), ("fedkl", 1)):
        write_run(root, f"{method}-s{seed}", method, seed)
        summary_path = root / "runs" / f"{method}-s{seed}" / "summary.json"
        summary = json.loads(summary_path.read_text())
        summary_path.write_text(json.dumps({**summary, "numerics": fingerprint}))
        jobs.append(job(f"{method}-s{seed}", method, seed, ["fig3"]))
    if with_floor:
        floor = root / "runs" / "floor-hover-s0"
        floor.mkdir(parents=True)
        (floor / "floor.json").write_text(json.dumps({"complete": True, "eval_ee": 0.5,
                                                      "numerics": fingerprint}))
    (root / "manifest.json").write_text(json.dumps({
        "status": "complete", "command": "scripts/feddpr reproduce --seeds 0",
        "git_commit": "feedc0de", "git_dirty": False, "started_utc": "t0",
        "updated_utc": "t1", "sizes": {"name": "fixture"}, "jobs": jobs}))


def test_identical_rerun_is_verified_and_cited_in_the_report(tmp_path, capsys):
    committed, rerun = tmp_path / "results", tmp_path / "rerun"
    make_results(committed)
    make_results(rerun)
    shutil.rmtree(rerun / "runs" / "fedkl-s1")        # the rerun covered a subset
    assert verify_results.main(["--rerun", str(rerun), "--results", str(committed)]) == 0
    record = latest(committed)
    assert record["train"] == {"compared": 2, "identical": 2, "agree": 0, "differ": []}
    assert record["floor"] == {"compared": 1, "identical": 1, "agree": 0, "differ": []}
    assert record["rerun"]["git_commit"] == "feedc0de"
    manifest = json.loads((rerun / "manifest.json").read_text())
    manifest.update(git_dirty=True, git_dirty_paths=["docs/experiments.md"])
    (rerun / "manifest.json").write_text(json.dumps(manifest))
    assert verify_results.main(["--rerun", str(rerun), "--results", str(committed)]) == 0
    text = report.generate_report(committed).read_text()
    assert ("reproduced 2 of 2 training runs (final model hash and metrics.csv bytes) and 1 of "
            "1 floors bit for bit") in text
    assert "`scripts/feddpr reproduce --seeds 0`" in text
    assert ("its working tree had uncommitted changes: `docs/experiments.md`)" in text)
    assert "resumed runs of earlier invocations" not in text


def test_a_rerun_resumed_over_invocations_names_them_all(tmp_path):
    committed, rerun = tmp_path / "results", tmp_path / "rerun"
    make_results(committed)
    make_results(rerun)
    manifest = json.loads((rerun / "manifest.json").read_text())
    manifest["history"] = [{"command": "scripts/feddpr reproduce --seeds 0 --sweep-seeds 0",
                            "git_commit": "0ddba11", "started_utc": "t-2",
                            "updated_utc": "t-1", "status": "complete"}]
    (rerun / "manifest.json").write_text(json.dumps(manifest))
    assert verify_results.main(["--rerun", str(rerun), "--results", str(committed)]) == 0
    text = report.generate_report(committed).read_text()
    assert ("the rerun resumed runs of earlier invocations: `scripts/feddpr reproduce --seeds 0 "
            "--sweep-seeds 0` at commit `0ddba11` (t-2 → t-1)") in text


def test_a_changed_trajectory_or_floor_is_reported(tmp_path):
    committed, rerun = tmp_path / "results", tmp_path / "rerun"
    make_results(committed)
    make_results(rerun)
    csv_path = rerun / "runs" / "fedavg-s0" / "metrics.csv"
    csv_path.write_text(csv_path.read_text().replace("11.", "12.", 1))   # one round's metric
    (rerun / "runs" / "floor-hover-s0" / "floor.json").write_text(
        json.dumps({"complete": True, "eval_ee": 0.6, "numerics": INTEL}))
    assert verify_results.main(["--rerun", str(rerun), "--results", str(committed)]) == 1
    record = latest(committed)
    promised = " (same numeric class: bits promised)"
    assert record["train"]["differ"] == [{"id": "fedavg-s0", "why": "metrics.csv differs"
                                          + promised}]
    assert record["floor"]["differ"] == [{"id": "floor-hover-s0", "why": "floor.json differs"
                                          + promised}]
    assert record["numeric_class"] == {"same": True, "differences": []}
    assert f"**differ:** fedavg-s0 (metrics.csv differs{promised})" in report.generate_report(
        committed).read_text()


def seeds_of_one_configuration(root, fingerprint, ee_by_seed, floor_ee=0.5):
    """Write three seeds of one configuration with their last-window means, and a floor.

    The runs are named as reproduce names them.
    """
    for seed, ee in ee_by_seed.items():
        run = root / "runs" / f"fedavg-k10-L300-a0.03-s{seed}-0123abcd"
        run.mkdir(parents=True)
        (run / "metrics.csv").write_text(f"round,train_ee\n0,{ee}\n")
        (run / "summary.json").write_text(json.dumps({
            "complete": True, "final_model_sha256": f"{ee:.17g}", "numerics": fingerprint,
            "train_last_rounds": {"rounds": 1, "ee": ee, "aoi": 20.0 + ee / 100,
                                  "reward": 100 * ee}}))
    floor = root / "runs" / "floor-hover-k10-L300-a0.03-s0-0123abcd"
    floor.mkdir(parents=True)
    (floor / "floor.json").write_text(json.dumps({"complete": True, "eval_ee": floor_ee,
                                                  "numerics": fingerprint}))
    (root / "manifest.json").write_text(json.dumps({
        "status": "complete", "command": "c", "git_commit": "feedc0de", "jobs": []}))


def test_another_cpu_is_judged_by_the_seed_spread_not_by_bits(tmp_path, capsys):
    committed, rerun = tmp_path / "results", tmp_path / "rerun"
    seeds_of_one_configuration(committed, INTEL, {0: 17.0, 1: 17.4, 2: 16.8})
    # last-bits drift amplified over the rounds: other hashes, means well inside the spread
    seeds_of_one_configuration(rerun, AMD, {0: 17.05, 1: 17.38}, floor_ee=0.5 * (1 + 1e-9))
    assert verify_results.main(["--rerun", str(rerun), "--results", str(committed)]) == 0
    record = latest(committed)
    assert record["train"] == {"compared": 2, "identical": 0, "agree": 2, "differ": []}
    assert record["floor"] == {"compared": 1, "identical": 0, "agree": 1, "differ": []}
    assert any("vendor" in d for d in record["numeric_class"]["differences"])
    out = capsys.readouterr().out
    assert "REPRODUCED" in out and "another numeric class" in out
    text = report.generate_report(committed).read_text()
    assert "differ in numeric class (" in text
    assert "2 training runs and 1 floors that differ in bits agree within it" in text
    # a real change (here seed 1's EE 1.5 Kbits/J off, > 3 sd of 0.31) is still caught
    shutil.rmtree(rerun)
    seeds_of_one_configuration(rerun, AMD, {0: 17.05, 1: 18.9}, floor_ee=0.55)
    assert verify_results.main(["--rerun", str(rerun), "--results", str(committed)]) == 1
    record = latest(committed)
    assert [d["id"] for d in record["train"]["differ"]] == [
        "fedavg-k10-L300-a0.03-s1-0123abcd"]
    assert "seed standard deviations apart" in record["train"]["differ"][0]["why"]
    assert record["floor"]["agree"] == 0 and len(record["floor"]["differ"]) == 1


def test_the_verified_line_gives_the_reruns_elapsed_time(tmp_path):
    committed, rerun = tmp_path / "results", tmp_path / "rerun"
    make_results(committed)
    make_results(rerun)
    manifest = json.loads((rerun / "manifest.json").read_text())
    manifest.update(started_utc="2026-12-15T04:47:06+00:00",
                    updated_utc="2026-12-15T06:39:40+00:00")
    (rerun / "manifest.json").write_text(json.dumps(manifest))
    assert verify_results.main(["--rerun", str(rerun), "--results", str(committed)]) == 0
    text = report.generate_report(committed).read_text()
    assert "(2026-12-15T04:47:06+00:00 → 2026-12-15T06:39:40+00:00, 1 h 53 min)" in text
    assert report.time_span("2026-12-15T04:47:06+00:00", "2026-12-15T05:29:00+00:00").endswith(
        ", 42 min")


def test_target_critic_runs_are_compared_like_floors(tmp_path):
    committed, rerun = tmp_path / "results", tmp_path / "rerun"
    for root, ee in ((committed, 22.8), (rerun, 22.8)):
        make_results(root)
        for job_id, value in (("critic-feddpr-s0", ee), ("critic-feddpr-s1", 22.7)):
            (root / "runs" / job_id).mkdir(parents=True)
            (root / "runs" / job_id / "critic.json").write_text(json.dumps(
                {"complete": True, "ee_fixed": value, "numerics": INTEL}))
    (rerun / "runs" / "critic-feddpr-s1" / "critic.json").write_text(json.dumps(
        {"complete": True, "ee_fixed": 22.9, "numerics": INTEL}))
    assert verify_results.main(["--rerun", str(rerun), "--results", str(committed)]) == 1
    record = latest(committed)
    assert record["critic"]["compared"] == 2 and record["critic"]["identical"] == 1
    assert record["critic"]["differ"] == [{"id": "critic-feddpr-s1", "why": "critic.json "
                                           "differs (same numeric class: bits promised)"}]
    assert record["floor"]["compared"] == 1        # the floor is still a floor


def test_critic_runs_alone_that_agree_on_another_cpu_are_said_so(tmp_path):
    committed, rerun = tmp_path / "results", tmp_path / "rerun"
    make_results(committed)
    (rerun / "runs" / "critic-feddpr-s0").mkdir(parents=True)
    shutil.copy(committed / "manifest.json", rerun / "manifest.json")
    for root, ee, numerics in ((committed, 22.8, INTEL), (rerun, 22.8 * (1 + 1e-9), AMD)):
        (root / "runs" / "critic-feddpr-s0").mkdir(parents=True, exist_ok=True)
        (root / "runs" / "critic-feddpr-s0" / "critic.json").write_text(json.dumps(
            {"complete": True, "ee_fixed": ee, "numerics": numerics}))
    assert verify_results.main(["--rerun", str(rerun), "--results", str(committed)]) == 0
    record = latest(committed)
    assert record["critic"] == {"compared": 1, "identical": 0, "agree": 1, "differ": []}
    assert record["train"]["compared"] == record["floor"]["compared"] == 0
    text = report.generate_report(committed).read_text()
    assert "reproduced 0 of 1 target-critic runs bit for bit" in text
    assert "1 target-critic runs differ in bits and agree" in text
    assert "training runs and" not in text.split("**Verified")[1].split("\n- ")[0]
    # one beyond the floors' tolerance is caught
    (rerun / "runs" / "critic-feddpr-s0" / "critic.json").write_text(json.dumps(
        {"complete": True, "ee_fixed": 22.9, "numerics": AMD}))
    assert verify_results.main(["--rerun", str(rerun), "--results", str(committed)]) == 1
    assert latest(committed)["critic"]["differ"][0]["id"] == "critic-feddpr-s0"


def test_a_partial_rerun_stands_beside_the_earlier_ones(tmp_path):
    """A rerun of part of the plan adds its record; one that covers an earlier one replaces it.

    A version-1 file (one rerun, no job ids) stays until a rerun compares every job again.
    """
    committed, rerun = tmp_path / "results", tmp_path / "rerun"
    make_results(committed)
    old = {"format": "feddpr-verification", "version": 1, "date_utc": "2026-12-15",
           "rerun": {"command": "scripts/feddpr reproduce", "git_commit": "b0d6d08",
                     "started_utc": "t0", "updated_utc": "t1"},
           "train": {"compared": 2, "identical": 2, "differ": []},
           "floor": {"compared": 0, "identical": 0, "differ": []}}
    (committed / "verification.json").write_text(json.dumps(old))

    def rerun_of(*job_ids, commit):
        shutil.rmtree(rerun, ignore_errors=True)
        make_results(rerun)
        for run in (rerun / "runs").iterdir():
            if run.name not in job_ids:
                shutil.rmtree(run)
        manifest = json.loads((rerun / "manifest.json").read_text())
        (rerun / "manifest.json").write_text(json.dumps({**manifest, "git_commit": commit}))
        assert verify_results.main(["--rerun", str(rerun), "--results", str(committed)]) == 0
        return [r["rerun"]["git_commit"] for r in
                verify_results.recorded_verifications(committed)]

    assert rerun_of("fedkl-s1", "floor-hover-s0", commit="c0ffee1") == ["b0d6d08", "c0ffee1"]
    text = report.generate_report(committed).read_text()
    assert "- **Verified,** by these reruns (a rerun of part of the plan stands beside" in text
    assert "  - a rerun at commit `b0d6d08`" in text and "reproduced 2 of 2 training" in text
    assert ("  - a rerun at commit `c0ffee1`, `scripts/feddpr reproduce --seeds 0` (t0 → t1), "
            "reproduced 1 of 1 training runs") in text
    # a rerun of another part stands beside both; one covering c0ffee1's jobs replaces it
    assert rerun_of("feddpr-s0", commit="c0ffee2") == ["b0d6d08", "c0ffee1", "c0ffee2"]
    # a rerun of floors only names what it compared, not "0 of 0 training runs"
    assert rerun_of("floor-hover-s0", commit="c0ffee5")[-1] == "c0ffee5"
    text = report.generate_report(committed).read_text()
    assert "(t0 → t1), reproduced 1 of 1 floors bit for bit" in text
    assert "0 of 0" not in text
    assert rerun_of("fedkl-s1", "floor-hover-s0", "fedavg-s0",
                    commit="c0ffee3") == ["b0d6d08", "c0ffee2", "c0ffee3"]  # c0ffee1, 5 replaced
    # every committed job again: the one record left
    assert rerun_of("feddpr-s0", "fedavg-s0", "fedkl-s1", "floor-hover-s0",
                    commit="c0ffee4") == ["c0ffee4"]
    assert "- **Verified:** a rerun at commit `c0ffee4`" in report.generate_report(
        committed).read_text()
