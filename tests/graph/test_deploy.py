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
