"""The numeric fingerprint: what decides whether two runs can end on the same bits.

feddpr promises bit-identical numbers only between runs of the same *numeric class*: the same
CPU (vendor, family, model and the instruction sets its kernels dispatch on), the same torch,
MKL and numpy builds, the same kernel paths (ATen's CPU capability, numpy's SIMD targets,
MKL's reproducibility mode), one torch thread, and the simulator stepping in C or in numpy
alike (both give the same bits; only a C compiler's absence changes which). Between numeric
classes the same seed gives runs that agree to a few units in the last place at first and
drift apart over rounds the way two seeds do not (docs/experiments.md, "The numeric
contract"). ``fingerprint()`` records a class and ``numeric_class()`` names it; manifests and
run summaries carry both, so a comparison knows which promise applies.

torch is imported only when ``fingerprint`` is called, so the ROS-free sim core stays light.
"""

from __future__ import annotations

import ctypes
import hashlib
import json
import os
import platform
import warnings
from pathlib import Path
from typing import Any, Mapping

# Variables that switch kernel paths (their values are part of the class).
NUMERIC_ENV = ("MKL_CBWR", "MKL_ENABLE_INSTRUCTIONS", "ATEN_CPU_CAPABILITY",
               "NPY_DISABLE_CPU_FEATURES", "NPY_ENABLE_CPU_FEATURES", "FEDDPR_BLAS_MODE")
# The instruction sets BLAS, ATen and numpy dispatch on (a CPU's other flags do not matter).
DISPATCH_FLAGS = ("sse4_2", "avx", "fma", "avx2", "avx512f", "avx512dq", "avx512cd",
                  "avx512bw", "avx512vl", "avx512_vnni", "avx512_bf16", "avx512_fp16",
                  "amx_tile", "amx_bf16")
FORMAT = "feddpr-numerics"
VERSION = 1

# MKL's conditional numerical reproducibility (mkl_cbwr.h). AUTO,STRICT: MKL's own choice of
# code path for this CPU, but results that do not depend on the operands' memory alignment
# (or on the batch a matrix sits in): without it, on AMD EPYC, a client's policy forward gave
# other last bits when its weights sat 32 bytes off a 64-byte boundary in a batch of clients
# than alone, so the graph's process-per-agent layout and the batched in-process run parted.
MKL_CBWR_ALL = -1
MKL_CBWR_AUTO = 2
MKL_CBWR_STRICT = 0x10000
MKL_CBWR_MODE_CHANGE_FAILURE = -8
_MKL_BRANCHES = {0: "OFF", 1: "BRANCH_OFF", 2: "AUTO", 3: "COMPATIBLE", 4: "SSE2", 6: "SSSE3",
                 7: "SSE4_1", 8: "SSE4_2", 9: "AVX", 10: "AVX2", 11: "AVX512_MIC",
                 12: "AVX512", 13: "AVX512_MIC_E1", 14: "AVX512_E1"}


def _mkl_cbwr_functions():
    """(get, set) of the MKL linked into torch, or None where torch has none (e.g. Arm)."""
    import torch
    try:
        lib = ctypes.CDLL(str(Path(torch.__file__).parent / "lib" / "libtorch_cpu.so"))
        get, set_ = lib.mkl_serv_cbwr_get, lib.mkl_serv_cbwr_set
    except (OSError, AttributeError):
        return None
    get.argtypes, get.restype = [ctypes.c_int], ctypes.c_int
    set_.argtypes, set_.restype = [ctypes.c_int], ctypes.c_int
    return get, set_


def mkl_mode() -> str | None:
    """Return MKL's reproducibility mode in force; None without MKL.

    E.g. "AUTO,STRICT" or "BRANCH_OFF" (MKL's default dispatch).
    """
    functions = _mkl_cbwr_functions()
    if functions is None:
        return None
    value = functions[0](MKL_CBWR_ALL)
    name = _MKL_BRANCHES.get(value & 0xFFFF, str(value & 0xFFFF))
    return name + (",STRICT" if value & MKL_CBWR_STRICT else "")


def pin_blas_mode() -> str | None:
    """Put MKL into AUTO,STRICT before its first call; return the mode in force.

    Every package that computes with torch calls this on import. Left alone where the user
    chose: ``MKL_CBWR`` set, or ``FEDDPR_BLAS_MODE=default`` (MKL's default dispatch, outside
    the numeric contract).
    """
    functions = _mkl_cbwr_functions()
    if functions is None:
        return None
    if "MKL_CBWR" not in os.environ and os.environ.get("FEDDPR_BLAS_MODE", "strict") != "default":
        status = functions[1](MKL_CBWR_AUTO | MKL_CBWR_STRICT)
        if status == MKL_CBWR_MODE_CHANGE_FAILURE and mkl_mode() != "AUTO,STRICT":
            warnings.warn("MKL computed before feddpr could pin its reproducible mode, so "
                          "runs in this process are outside the numeric contract: import "
                          "feddpr before using torch, or set MKL_CBWR=AUTO,STRICT",
                          RuntimeWarning, stacklevel=2)
    return mkl_mode()


def cpu() -> dict[str, Any]:
    """Vendor, model and dispatch-relevant flags of this CPU (from /proc/cpuinfo on Linux)."""
    fields: dict[str, str] = {}
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if not line.strip():
                break                               # the first processor is enough
            key, _, value = line.partition(":")
            fields[key.strip()] = value.strip()
    except OSError:
        pass
    flags = set(fields.get("flags", "").split())
    return {"vendor": fields.get("vendor_id", platform.processor() or "unknown"),
            "model_name": fields.get("model name", "unknown"),
            "family": fields.get("cpu family"), "model": fields.get("model"),
            "isa": [f for f in DISPATCH_FLAGS if f in flags],
            "machine": platform.machine()}


def _numpy_simd() -> list[str]:
    try:
        from numpy._core._multiarray_umath import __cpu_dispatch__, __cpu_features__
    except ImportError:                              # numpy < 2
        from numpy.core._multiarray_umath import __cpu_dispatch__, __cpu_features__
    return [name for name in __cpu_dispatch__ if __cpu_features__.get(name)]


def _mkl_version() -> str | None:
    import torch
    for line in torch.__config__.show().splitlines():
        if "Math Kernel Library Version" in line:
            return line.split("Version", 1)[1].split()[0].split("-")[0]
    return None


def fingerprint(native_step: str | None = None) -> dict[str, Any]:
    """Return this process's numeric fingerprint.

    ``native_step`` is how the simulator steps, "c" or "numpy"
    (``feddpr_sim.native.step_kind()``; None: not recorded). It is not part of the class:
    both steppers give the same bits.
    """
    import numpy as np
    import torch
    return {
        "format": FORMAT, "version": VERSION,
        "cpu": cpu(),
        "torch": torch.__version__, "mkl": _mkl_version(), "mkl_mode": mkl_mode(),
        "aten_cpu_capability": torch.backends.cpu.get_cpu_capability(),
        "torch_threads": torch.get_num_threads(),
        "numpy": np.__version__, "numpy_simd": _numpy_simd(),
        "native_step": native_step,
        "env": {name: os.environ.get(name) for name in NUMERIC_ENV if os.environ.get(name)},
    }


def _class_fields(fp: Mapping[str, Any]) -> dict[str, Any]:
    cpu_part = fp.get("cpu", {})
    return {"vendor": cpu_part.get("vendor"), "family": cpu_part.get("family"),
            "model": cpu_part.get("model"), "isa": cpu_part.get("isa"),
            **{k: fp.get(k) for k in ("torch", "mkl", "mkl_mode", "aten_cpu_capability",
                                      "torch_threads", "numpy", "numpy_simd", "env")}}


def numeric_class(fp: Mapping[str, Any]) -> str:
    """Return a short name for the class: runs of one class end on the same bits."""
    blob = json.dumps(_class_fields(fp), sort_keys=True).encode()
    return hashlib.sha256(blob).hexdigest()[:12]


def differences(a: Mapping[str, Any] | None, b: Mapping[str, Any] | None) -> list[str]:
    """Say what separates two fingerprints' classes, in words ([] = the same class).

    A missing fingerprint (results recorded before fingerprints existed) is a difference of
    its own.
    """
    if not a or not b:
        return ["no numeric fingerprint recorded"]
    fa, fb = _class_fields(a), _class_fields(b)
    return [f"{key}: {fa[key]!r} vs {fb[key]!r}" for key in fa if fa[key] != fb.get(key)]


def describe(fp: Mapping[str, Any]) -> str:
    """One line for logs and reports."""
    cpu_part = fp.get("cpu", {})
    isa = "/".join(cpu_part.get("isa", [])[-3:]) or "no SIMD flags"
    return (f"{cpu_part.get('model_name')} ({cpu_part.get('vendor')}, {isa}), "
            f"torch {fp.get('torch')} ATen {fp.get('aten_cpu_capability')}, "
            f"MKL {fp.get('mkl')} {fp.get('mkl_mode')}, numpy {fp.get('numpy')}, "
            f"step {fp.get('native_step') or 'not recorded'}, class {numeric_class(fp)}")


def recorded_fingerprints(results: Path) -> list[dict | None]:
    """Return the fingerprint each run and floor under ``results/runs`` recorded.

    None: made before fingerprints existed.
    """
    found = []
    for run in sorted(p for p in (results / "runs").glob("*") if p.is_dir()):
        for name in ("summary.json", "floor.json"):
            if (run / name).exists():
                try:
                    found.append(json.loads((run / name).read_text()).get("numerics"))
                except (OSError, ValueError):
                    found.append(None)
                break
    return found


def main(argv: list[str] | None = None) -> int:
    """Print this machine's numeric class and the promise between it and each recorded run.

    ``python -m feddpr_core.numerics [RESULTS_DIR]``: this machine's numeric class, and
    which promise applies between it and each run recorded in RESULTS_DIR/runs.
    """
    import argparse
    parser = argparse.ArgumentParser(prog="python -m feddpr_core.numerics",
                                     description=main.__doc__.split("\n")[0])
    parser.add_argument("results", nargs="?", type=Path,
                        help="a results directory (its runs/) to compare with")
    args = parser.parse_args(argv)
    pin_blas_mode()
    here = fingerprint()
    print(f"this machine: {describe(here)}")
    if args.results is not None:
        recorded = recorded_fingerprints(args.results)
        if not recorded:
            parser.error(f"no runs under {args.results / 'runs'}")
        same = sum(1 for fp in recorded if not differences(fp, here))
        unrecorded = sum(1 for fp in recorded if not fp)
        print(f"{args.results}: {len(recorded)} runs and floors; {same} of this numeric class "
              f"(expect the same bits), {len(recorded) - same - unrecorded} of another class "
              f"and {unrecorded} recorded before fingerprints existed (expect agreement "
              f"within the numeric contract's tolerances, not bits)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
