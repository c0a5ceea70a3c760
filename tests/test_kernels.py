"""The variables CI uses to run the kernel-sensitive tests without AVX-512 really change the kernels.

.ci/run runs tests/test_stacked.py, test_sweep.py, test_crosschecks.py and this file a second time with
ATEN_CPU_CAPABILITY=avx2 MKL_ENABLE_INSTRUCTIONS=AVX2 ONEDNN_MAX_CPU_ISA=AVX2, so that a test which only holds on
AVX-512 kernels (a bitwise comparison of two kernels, say) fails on any CI machine, not only on an AVX2 one.
That is worth something only if torch obeys the variables; these tests check that it does.
"""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest
import torch

PROBE = """
import hashlib, torch
torch.manual_seed(0); torch.set_num_threads(1)
a, b, x = torch.randn(256, 301), torch.randn(301, 257), torch.randn(4096)
bits = (a @ b).numpy().tobytes() + torch.nn.functional.gelu(x * 1.7).exp().numpy().tobytes()
print("PROBE-RESULT", torch.backends.cpu.get_cpu_capability(), hashlib.sha1(bits).hexdigest())
"""
AVX2_ONLY = {"ATEN_CPU_CAPABILITY": "avx2", "MKL_ENABLE_INSTRUCTIONS": "AVX2", "ONEDNN_MAX_CPU_ISA": "AVX2"}
KERNEL_VARIABLES = (*AVX2_ONLY, "MKL_VERBOSE")


def _cpu_flags() -> set[str]:
    try:
        text = Path("/proc/cpuinfo").read_text()
    except OSError:
        return set()
    line = next((ln for ln in text.splitlines() if ln.startswith("flags")), "")
    return set(line.partition(":")[2].split())


def _probe(**env) -> tuple[str, str, str]:
    """(ATen's CPU capability, a hash of the bits of a matmul and of element-wise kernels, stderr) in a fresh
    process with `env` set on top of this one's environment (the kernel variables of this process removed)."""
    full = {k: v for k, v in os.environ.items() if k not in KERNEL_VARIABLES}
    full.update(env)
    out = subprocess.run([sys.executable, "-c", PROBE], env=full, capture_output=True, text=True, timeout=120,
                         check=True)
    # oneMKL writes its MKL_VERBOSE lines to stdout too: read only the probe's own line.
    results = [ln.split()[1:] for ln in out.stdout.splitlines() if ln.startswith("PROBE-RESULT ")]
    assert len(results) == 1 and len(results[0]) == 2, out.stdout
    capability, digest = results[0]
    return capability, digest, out.stdout + out.stderr


def test_aten_capability_variable_changes_the_kernels():
    native, native_bits, _ = _probe()
    generic, generic_bits, _ = _probe(ATEN_CPU_CAPABILITY="default")
    assert generic == "DEFAULT" and native != "DEFAULT", (native, generic)
    assert generic_bits != native_bits  # other kernels really ran: the same inputs round differently


@pytest.mark.skipif("avx2" not in _cpu_flags(), reason="the CPU has no AVX2")
def test_avx2_variables_give_avx2_kernels():
    capability, _, _ = _probe(**AVX2_ONLY)
    assert capability == "AVX2"


@pytest.mark.skipif("avx512f" not in _cpu_flags(), reason="the CPU has no AVX-512: its kernels are AVX2 already")
def test_avx2_variables_turn_avx512_off_on_an_avx512_cpu():
    native, native_bits, native_log = _probe(MKL_VERBOSE="1")
    capped, capped_bits, capped_log = _probe(MKL_VERBOSE="1", **AVX2_ONLY)
    assert native.startswith("AVX512") and capped == "AVX2", (native, capped)
    # oneMKL names the instruction set it dispatched to in its first verbose line (where it prints one)
    capped_mkl = [ln for ln in capped_log.splitlines() if ln.startswith("MKL_VERBOSE")]
    if capped_mkl:
        assert "AVX-512" not in capped_mkl[0], capped_mkl[0]


def test_this_process_runs_the_kernels_its_variables_ask_for():
    """In CI's second pass (the variables set) the tests really ran on AVX2 kernels."""
    asked = os.environ.get("ATEN_CPU_CAPABILITY")
    if asked is None:
        pytest.skip("ATEN_CPU_CAPABILITY is not set: the native kernels run")
    assert torch.backends.cpu.get_cpu_capability() == asked.upper()
