"""bench/_common.py: every bench's machine line names the CPU (model, family and the
instruction sets its kernels use), so a figure says which CPU gave it."""

from __future__ import annotations

import importlib.util
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]

CPUINFO = """\
processor\t: 0
vendor_id\t: AuthenticAMD
cpu family\t: 26
model\t\t: 2
model name\t: AMD EPYC
stepping\t: 1
flags\t\t: fpu sse2 avx2 avx512f avx512_vnni avx512_bf16 sha_ni

processor\t: 1
model name\t: another core, not read
"""


def _common():  # type: ignore[no-untyped-def]
    spec = importlib.util.spec_from_file_location("bench_common", ROOT / "bench" / "_common.py")
    assert spec is not None and spec.loader is not None
    module = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = module  # its dataclasses look their module up
    spec.loader.exec_module(module)
    return module


def test_cpu_model_names_the_model_its_family_and_its_instruction_sets() -> None:
    common = _common()
    assert common.cpu_model(CPUINFO) == ("AMD EPYC (family/model/stepping 26/2/1), avx2 avx512f "
                                         "avx512_bf16 avx512_vnni")
    assert common.cpu_model("model name\t: Plain CPU\nflags\t: sse2\n") == "Plain CPU"


def test_the_machine_line_carries_the_cpu() -> None:
    common = _common()
    info = {**common.machine(), "host_cpu": "AMD EPYC (family/model/stepping 26/2/1)"}
    assert "CPU AMD EPYC (family/model/stepping 26/2/1), " in common.machine_line(info)
