"""The numeric contract's same-machine promises under the kernel paths of other CPUs.

CI runs on one CPU, but users have others: an AVX-512 Intel, an AVX2 AMD, a CPU without AVX2.
Each kernel path here is what ATen and MKL pick on such a CPU, forced on this one
(``ATEN_CPU_CAPABILITY`` and ``MKL_ENABLE_INSTRUCTIONS`` only narrow the dispatch, so every
path runs on any x86-64 machine). Under each, the tests that promise bits on one machine
(batched == alone, the hand-written backward == autograd, resume == uninterrupted, C step ==
numpy step, the graph's process-per-agent layout == in process) must pass again in a
subprocess, and the fingerprint must tell the paths apart.
"""
import itertools
import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[2]
PATHS = {
    "scalar ATen, SSE4.2 MKL (a CPU without AVX)": {"ATEN_CPU_CAPABILITY": "default",
                                                    "MKL_ENABLE_INSTRUCTIONS": "SSE4_2"},
    "AVX2 ATen and MKL (an AMD EPYC; an AVX-512 Intel capped to AVX2)": {
        "ATEN_CPU_CAPABILITY": "avx2", "MKL_ENABLE_INSTRUCTIONS": "AVX2"},
}
SAME_MACHINE_TESTS = [
    "tests/agents/test_trainer.py::test_batched_equals_alone_bitwise",
    "tests/agents/test_trainer.py::test_state_dict_round_trip_resumes_exactly",
    "tests/agents/test_networks.py::test_hand_written_backward_gives_autograds_bits",
    "tests/agents/test_networks.py::test_batched_linear_is_bitwise_independent_of_batch",
    "tests/agents/test_loss_head.py",
    "tests/sim/test_native_step.py::test_c_step_matches_numpy_bit_for_bit",
    "tests/server/test_run_training.py::test_resume_after_round_1_is_bit_identical",
    "tests/graph/test_graph_training.py::test_graph_run_equals_in_process_run_file_for_file"
    "[process-per-agent]",
]


# What forces a kernel path. "This machine's" run clears them, so it takes the CPU's own path
# even where the suite itself runs under a forced one (as a CI job for another CPU does).
KERNEL_VARIABLES = {name for variables in PATHS.values() for name in variables}


def run_in(env_extra: dict, args: list[str], timeout: float = 600) -> subprocess.CompletedProcess:
    env = {**{k: v for k, v in os.environ.items() if k not in KERNEL_VARIABLES}, **env_extra}
    return subprocess.run([sys.executable, *args], cwd=REPO, env=env, capture_output=True,
                          text=True, timeout=timeout)


@pytest.mark.parametrize("variables", PATHS.values(), ids=PATHS.keys())
def test_same_machine_promises_hold_on_another_kernel_path(variables):
    result = run_in(variables, ["-m", "pytest", "-q", "-p", "no:cacheprovider",
                                *SAME_MACHINE_TESTS])
    assert result.returncode == 0, result.stdout[-4000:] + result.stderr[-2000:]


def test_fingerprint_tells_the_kernel_paths_apart():
    # ... and that they compute other bits: else forcing them would test nothing new
    probe = ("import json, hashlib, feddpr_agents, torch; from feddpr_core import numerics; "
             "g = torch.Generator().manual_seed(0); x = torch.randn(64, 223, generator=g); "
             "w = torch.randn(223, 100, generator=g); "
             "bits = hashlib.sha256(torch.tanh(x @ w).sum(0).numpy().tobytes()).hexdigest(); "
             "fp = numerics.fingerprint(); "
             "print(json.dumps([numerics.numeric_class(fp), fp, bits]))")
    seen = {}
    for name, variables in {"this machine's": {}, **PATHS}.items():
        result = run_in(variables, ["-c", probe], timeout=120)
        assert result.returncode == 0, result.stderr
        seen[name] = json.loads(result.stdout.splitlines()[-1])
    classes = {name: got[0] for name, got in seen.items()}
    scalar = seen["scalar ATen, SSE4.2 MKL (a CPU without AVX)"][1]
    assert scalar["aten_cpu_capability"] == "DEFAULT" and scalar["mkl_mode"] == "AUTO,STRICT"
    assert classes["this machine's"] != classes["scalar ATen, SSE4.2 MKL (a CPU without AVX)"]
    assert len(set(classes.values())) >= 2
    bits = {name: got[2] for name, got in seen.items()}
    for a, b in itertools.combinations(seen, 2):
        if bits[a] != bits[b]:              # other bits are always another class
            assert classes[a] != classes[b], (a, b)
    if seen["this machine's"][1]["aten_cpu_capability"] != "DEFAULT":
        # a CPU with vector kernels of its own: the scalar path computes other bits, so
        # forcing it tests something new (on a CPU without AVX it is this machine's path)
        assert bits["this machine's"] != bits["scalar ATen, SSE4.2 MKL (a CPU without AVX)"]
