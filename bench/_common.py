"""What every bench prints: the machine, and rows that compare against a reference of the same run.

Each bench measures its subject *and* a reference in one process (a plain-torch replica, raw
Drake, K = 1, a no-op baseline …), so the ratio holds on the machine and load it was taken on.
:func:`emit` prints the machine line and the table, and writes ``bench/results/<bench>.json``;
``python bench/table.py`` (``make bench``) gathers those files into ``docs/benchmarks.md``.

    sys.path.insert(0, str(Path(__file__).resolve().parent))
    from _common import Row, emit

    emit("train", [Row("samples/s, paper config", "plain-torch replica", 15.0, 18.1,
                       "samples/s")])
"""

from __future__ import annotations

import argparse
import datetime as _dt
import json
import os
import platform
import sys
from collections.abc import Callable
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

BENCH_DIR = Path(__file__).resolve().parent
REPO = BENCH_DIR.parent
RESULTS_DIR = BENCH_DIR / "results"
# the benches import the project from the checkout they live in, wherever they are started
if str(REPO) not in sys.path:
    sys.path.insert(0, str(REPO))


def _version(module: str) -> str | None:
    try:
        from importlib import metadata

        return metadata.version(module)
    except Exception:  # not installed
        return None


#: the instruction sets that decide which CPU kernels torch and oneDNN run
ISA_FLAGS = ("avx2", "avx512f", "avx512_bf16", "avx512_vnni", "amx_tile", "amx_bf16")


def cpu_model(cpuinfo: str | None = None) -> str:
    """The CPU as ``/proc/cpuinfo`` names it: model name, family/model/stepping and the
    instruction sets of :data:`ISA_FLAGS` it has (``cpuinfo``: that file's text; read when
    None). A virtual machine often names only the vendor ("AMD EPYC"): the family and the
    flags still tell two CPUs apart. ``unknown CPU`` where the file is absent."""
    if cpuinfo is None:
        try:
            cpuinfo = Path("/proc/cpuinfo").read_text()
        except OSError:
            return platform.processor() or platform.machine() or "unknown CPU"
    fields: dict[str, str] = {}
    for line in cpuinfo.split("\n\n", 1)[0].splitlines():
        key, _, value = line.partition(":")
        fields.setdefault(key.strip(), value.strip())
    name = fields.get("model name") or platform.processor() or "unknown CPU"
    ident = "/".join(fields[k] for k in ("cpu family", "model", "stepping") if k in fields)
    flags = set(fields.get("flags", "").split())
    have = [flag for flag in ISA_FLAGS if flag in flags]
    return (f"{name}" + (f" (family/model/stepping {ident})" if ident else "")
            + (f", {' '.join(have)}" if have else ""))


def machine() -> dict[str, Any]:
    """The machine a figure was measured on: cores, load average, versions, torch threads."""
    info: dict[str, Any] = {
        "date": _dt.datetime.now(_dt.timezone.utc).strftime("%Y-%m-%d %H:%M UTC"),
        "host_cpu": cpu_model(),
        "cores": os.cpu_count(),
        "load_average": [round(x, 2) for x in os.getloadavg()],
        "python": platform.python_version(),
        "cotrainctl": _version("cotrainctl"),
        "code": _code_version(),
        "torch": _version("torch"),
        "drake": _version("drake"),
    }
    if "torch" in sys.modules:  # only if the bench uses torch: importing it costs seconds
        import torch

        info["torch_threads"] = torch.get_num_threads()
        info["torch_cpu_capability"] = torch.backends.cpu.get_cpu_capability()
        info["cuda"] = torch.cuda.get_device_name(0) if torch.cuda.is_available() else None
    return info


def _code_version() -> str:
    from cotrainctl.version import code_version

    return code_version()


def machine_line(info: dict[str, Any] | None = None) -> str:
    """One line: date, commit, cores, load, versions (a figure names the code it measured)."""
    info = info or machine()
    load = "/".join(f"{x:.2f}" for x in info["load_average"])
    code = info.get("code") or "commit not recorded (measured before 2026-12-24)"
    parts = [info["date"], f"code {code}" if info.get("code") else code,
             f"CPU {info.get('host_cpu') or 'unknown'}", f"{info['cores']} cores", f"load {load} (1/5/15 min)", f"python {info['python']}"]
    for key in ("torch", "drake"):
        if info.get(key):
            parts.append(f"{key} {info[key]}")
    if "torch_threads" in info:
        parts.append(f"{info['torch_threads']} torch threads")
    if info.get("torch_cpu_capability"):
        parts.append(f"torch kernels {info['torch_cpu_capability']}")
    if info.get("cuda"):
        parts.append(str(info["cuda"]))
    return ", ".join(parts)


@dataclass
class Row:
    """One measured figure beside its reference, measured in the same run."""

    what: str
    reference: str
    ref_value: float
    value: float
    unit: str
    higher_is_better: bool = True
    extra: dict[str, Any] = field(default_factory=dict)

    @property
    def ratio(self) -> float:
        """How many times better than the reference (> 1 is better, whatever the unit)."""
        if self.higher_is_better:
            return self.value / self.ref_value if self.ref_value else float("inf")
        return self.ref_value / self.value if self.value else float("inf")


def _fmt(x: float) -> str:
    return f"{x:.3g}" if abs(x) < 1000 else f"{x:,.0f}"


def table(rows: list[Row]) -> str:
    """A Markdown table of ``rows``: what, reference, both values and the ratio."""
    lines = ["| what | reference | reference value | value | unit | × better |",
             "|---|---|---|---|---|---|"]
    for r in rows:
        lines.append(f"| {r.what} | {r.reference} | {_fmt(r.ref_value)} | {_fmt(r.value)} "
                     f"| {r.unit} | {r.ratio:.2f} |")
    return "\n".join(lines)


def run_configs(parser: argparse.ArgumentParser, names: str, known: dict[str, Any],
                bench_setup: Callable[[str, Any, int], tuple[list[Row], str]],
                rounds: int) -> tuple[list[Row], list[str]]:
    """Run ``bench_setup`` for each of the comma-separated configuration ``names`` (refused
    through ``parser`` when unknown); every configuration's rows and its note."""
    rows: list[Row] = []
    notes: list[str] = []
    for name in names.split(","):
        if name not in known:
            parser.error(f"--configs: unknown configuration {name!r}; known: "
                         f"{', '.join(known)}")
        print(f"… {name}", file=sys.stderr, flush=True)
        setup_rows, note = bench_setup(name, known[name], rounds)
        rows += setup_rows
        notes.append(note)
    return rows, notes


def emit(bench: str, rows: list[Row], notes: str = "") -> Path:
    """Print the machine and ``rows``; write ``bench/results/<bench>.json``; return its path."""
    info = machine()
    print(f"\n{bench}: {machine_line(info)}")
    print(table(rows))
    if notes:
        print(notes)
    RESULTS_DIR.mkdir(exist_ok=True)
    path = RESULTS_DIR / f"{bench}.json"
    payload = {"bench": bench, "machine": info, "notes": notes,
               "rows": [{**asdict(r), "ratio": r.ratio} for r in rows]}
    tmp = path.with_suffix(".json.tmp")
    tmp.write_text(json.dumps(payload, indent=2) + "\n")
    tmp.replace(path)
    return path
