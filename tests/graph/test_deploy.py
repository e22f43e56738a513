"""scripts/feddpr deploy --emulate flies a committed model on 10 emulated vehicles, end to end.

The twin sim (positions measured by the bridges), the pilot, the bridges and the emulator
run as processes; the deployment's EE is compared with the same model in the sim alone on
the same episode, as the script reports it.
"""
import json
import subprocess
import sys

from ros_testing import REPO

MODEL = REPO / "results" / "runs" / "feddpr-learner-k10-L300-a0.03-s0-6b40a754" / "models" \
    / "global.npz"


def test_deploy_emulated_fleet_end_to_end(tmp_path):
    out = tmp_path / "deploy"
    proc = subprocess.run([sys.executable, "scripts/deploy.py", "--model", str(MODEL),
                           "--emulate", "--steps", "12", "--out", str(out)],
                          cwd=REPO, capture_output=True, text=True, timeout=240)
    assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-3000:]
    assert "10 policy" in proc.stdout                       # every bridge flew its vehicle
    report = json.loads((out / "deploy.json").read_text())
    assert report["emulate"] and report["steps"] == 12
    (episode,) = report["episodes"]
    twin, alone = episode["twin"], episode["sim_only"]
    assert alone["same_starts"]                             # the twin's own starts
    # the emulated vehicles lag and are noisy, so close to the sim, not equal
    assert abs(twin["ee"] - alone["ee"]) < 0.2 * alone["ee"], episode
    assert twin["ee"] > 5.0
    for name in ("sim", "pilot", "bridges", "emulator"):
        assert (out / "logs" / f"{name}.log").is_file()


def test_deploy_trains_online_with_the_emulated_vehicles_in_the_loop(tmp_path):
    """--train: the server goes on from the model, the agents fly and learn on the twin."""
    import numpy as np

    from feddpr_server.checkpoint import RunPaths, load_model
    from feddpr_server.metrics import read_round_timing

    out = tmp_path / "deploy"
    proc = subprocess.run([sys.executable, "scripts/deploy.py", "--model", str(MODEL),
                           "--emulate", "--steps", "1", "--train", "1", "--out", str(out)],
                          cwd=REPO, capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-3000:]
    training = json.loads((out / "deploy.json").read_text())["training"]
    assert training["complete"]
    (trained,) = training["rounds"]
    assert trained["round"] == 0 and trained["train_ee"] > 5.0     # flown by the vehicles
    assert f"| 0 | {trained['train_ee']:.2f} |" in proc.stdout
    # every vehicle's agent took part, and the model moved on from the deployed one
    (closed,) = read_round_timing(RunPaths(out / "run").round_timing)
    assert closed["uav_ids"] == list(range(1, 11))
    initial, final = load_model(MODEL)[0], load_model(training["final_model"])[0]
    assert initial.shape == final.shape and not np.array_equal(initial, final)
    for name in ("sim", "fl_server", "agents", "bridges", "emulator"):
        assert (out / "logs" / f"{name}.log").is_file()
