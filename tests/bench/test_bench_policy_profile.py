"""bench/bench_policy_profile.py: its pieces measure what they say, and bad options exit 2."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]
BENCH = ROOT / "bench" / "bench_policy_profile.py"


@pytest.fixture(scope="module")
def bench():  # type: ignore[no-untyped-def]
    sys.path.insert(0, str(BENCH.parent))
    try:
        import bench_policy_profile

        yield bench_policy_profile
    finally:
        sys.path.remove(str(BENCH.parent))


def test_timed_adds_each_calls_seconds_even_when_it_raises(bench) -> None:  # type: ignore[no-untyped-def]
    ticks = iter([10.0, 10.5, 20.0, 21.25, 30.0, 30.75])  # start, end of each of three calls
    clock = ticks.__next__
    total = [0.0]
    call = bench.timed(lambda: None, total, clock)
    call()
    call()
    assert total[0] == 1.75

    def fails() -> None:
        raise ValueError("x")

    with pytest.raises(ValueError):
        bench.timed(fails, total, clock)()
    assert total[0] == 2.5


def test_profile_groups_counts_convolutions_and_their_flops(bench) -> None:  # type: ignore[no-untyped-def]
    import torch

    conv = torch.nn.Conv1d(8, 16, 5)
    x = torch.randn(4, 8, 32, requires_grad=True)

    def step() -> None:
        torch.nn.functional.mish(conv(x)).sum().backward()

    groups, gflop = bench.profile_groups(step, 3)
    assert groups["convolutions"] > 0 and groups["Mish"] > 0
    # forward 2·B·L_out·C_in·C_out·k, backward twice that (input and weight gradients)
    forward = 2 * 4 * 28 * 8 * 16 * 5
    assert gflop * 1e9 == pytest.approx(3 * forward, rel=0.01)


@pytest.mark.parametrize("option", [["--steps", "0"], ["--trials", "0"], ["--time-limit", "-1"]])
def test_a_bad_option_is_a_usage_error(option: list[str]) -> None:
    result = subprocess.run([sys.executable, str(BENCH), *option], capture_output=True,
                            text=True, timeout=120, cwd=ROOT)
    assert result.returncode == 2
    assert option[0] in result.stderr and "Traceback" not in result.stderr
