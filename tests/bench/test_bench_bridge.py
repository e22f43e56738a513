"""scripts/bench_bridge.py measures what it prints: latencies from its own probe's samples."""
import json
import re
import subprocess
import sys
from pathlib import Path

REPO = Path(__file__).resolve().parents[2]


def test_bench_bridge_reports_its_measurements(tmp_path):
    out = tmp_path / "bridge.json"
    proc = subprocess.run([sys.executable, "scripts/bench_bridge.py", "--vehicles", "2",
                           "--seconds", "3", "--stack", "as2", "--out", str(out)],
                          cwd=REPO, capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-3000:]
    data = json.loads(out.read_text())
    assert data["vehicles"] == 2 and data["stack"] == "as2"
    rows = data["rows"]
    for row in rows.values():
        assert row["samples"] > 2 * 3 * 10                    # 2 vehicles, 3 s, >= 10 Hz
        assert 0 < row["p50_ms"] <= row["p99_ms"] <= row["max_ms"]
    # answering each 40 Hz state doubles the 20 Hz timer's setpoints
    assert rows["on each state"]["setpoints_per_s"] > 1.5 * rows["20 Hz timer"]["setpoints_per_s"]
    assert len(rows) == 3
    printed = re.search(r"p99 ratio, on each state / timer: ([0-9.]+); "
                        r"one process / a process each: ([0-9.]+)", proc.stdout)
    each, timer = rows["on each state"], rows["20 Hz timer"]
    assert abs(float(printed[1]) - each["p99_ms"] / timer["p99_ms"]) < 0.006
    grouped = rows["on each state, one process"]
    assert abs(float(printed[2]) - grouped["p99_ms"] / each["p99_ms"]) < 0.006
