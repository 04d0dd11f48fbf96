"""Start-up bench: how long ``cotrainctl --help``, ``cotrainctl report --help`` and one Tab of
shell completion take, beside ``python -c pass`` and ``python -c 'import typer'``.

    python bench/bench_cli_start.py            # 10 runs each; writes bench/results/cli_start.json
    python bench/bench_cli_start.py --runs 20
    python bench/bench_cli_start.py --tree /tmp/old   # another checkout's cotrainctl (no JSON)

Every figure is a new process, timed from start to exit (wall clock) and by the CPU time it
used (user + system, from the children's resource usage). The runs go round-robin, one of each
in turn, so a change in the machine's load touches every row alike; each row is the median.
The completion request is what bash's hook sends on ``cotrainctl st<Tab>``
(``_COTRAINCTL_COMPLETE=complete_bash``). The load average is printed before and after, and the
commit measured: on a busy machine the seconds do not travel; the ratios to ``import typer``
(the floor of any typer program) do. The target is 0.3 s wall on an idle 2-core machine.
"""

from __future__ import annotations

import argparse
import os
import resource
import statistics
import subprocess
import sys
import time
from pathlib import Path

BENCH = Path(__file__).resolve().parent
sys.path.insert(0, str(BENCH))
from _common import REPO, Row, emit  # noqa: E402

TARGET_S = 0.3


#: what the ``cotrainctl`` console script runs, for a checkout given by --tree
ENTRY = "import sys; sys.argv[0] = 'cotrainctl'; from cotrainctl.cli.app import main; main()"


def _cotrainctl(tree: Path | None) -> list[str]:
    script = Path(sys.executable).with_name("cotrainctl")
    if tree is None and script.exists():
        return [str(script)]
    return [sys.executable, "-c", ENTRY]


def cases(tree: Path | None = None) -> dict[str, tuple[list[str], dict[str, str]]]:
    """name → (command line, extra environment); ``tree``: the checkout whose cotrainctl is
    measured (default: the installed one)."""
    cli = _cotrainctl(tree)
    complete = {"_COTRAINCTL_COMPLETE": "complete_bash", "COMP_WORDS": "cotrainctl st",
                "COMP_CWORD": "1"}
    return {
        "python -c pass": ([sys.executable, "-c", "pass"], {}),
        "python -c 'import typer'": ([sys.executable, "-c", "import typer"], {}),
        "cotrainctl --help": ([*cli, "--help"], {}),
        "cotrainctl report --help": ([*cli, "report", "--help"], {}),
        "completion (cotrainctl st<Tab>)": (cli, complete),
    }


def _run(argv: list[str], extra: dict[str, str], tree: Path | None) -> tuple[float, float]:
    """(wall s, CPU s) of one run of ``argv``."""
    env = {**os.environ, "COLUMNS": "100", **extra}
    if tree is not None:
        env["PYTHONPATH"] = str(tree)
    before = resource.getrusage(resource.RUSAGE_CHILDREN)
    start = time.perf_counter()
    # from the tree measured: ``python -c`` puts the working folder first on sys.path
    done = subprocess.run(argv, env=env, cwd=tree or REPO, stdout=subprocess.DEVNULL,
                          stderr=subprocess.PIPE, check=False)
    wall = time.perf_counter() - start
    after = resource.getrusage(resource.RUSAGE_CHILDREN)
    if done.returncode != 0:
        raise SystemExit(f"{' '.join(argv)} failed ({done.returncode}): {done.stderr.decode()}")
    return wall, (after.ru_utime - before.ru_utime) + (after.ru_stime - before.ru_stime)


def _commit(tree: Path) -> str:
    try:
        head = subprocess.run(["git", "rev-parse", "--short", "HEAD"], cwd=tree, check=True,
                              capture_output=True, text=True).stdout.strip()
        dirty = subprocess.run(["git", "status", "--porcelain", "--untracked-files=no"],
                               cwd=tree, check=True, capture_output=True, text=True).stdout
        return head + (" (with uncommitted changes)" if dirty.strip() else "")
    except (OSError, subprocess.CalledProcessError):
        return "unknown"


def measure(runs: int, tree: Path | None = None) -> dict[str, tuple[float, float]]:
    """name → (median wall s, median CPU s) over ``runs`` round-robin rounds (after one
    untimed round that warms the file cache)."""
    todo = cases(tree)
    for argv, extra in todo.values():
        _run(argv, extra, tree)
    walls: dict[str, list[float]] = {name: [] for name in todo}
    cpus: dict[str, list[float]] = {name: [] for name in todo}
    for _ in range(runs):
        for name, (argv, extra) in todo.items():
            wall, cpu = _run(argv, extra, tree)
            walls[name].append(wall)
            cpus[name].append(cpu)
    return {name: (statistics.median(walls[name]), statistics.median(cpus[name]))
            for name in todo}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--runs", type=int, default=10)
    parser.add_argument("--tree", type=Path, default=None,
                        help="measure the cotrainctl of this checkout (PYTHONPATH); prints only")
    args = parser.parse_args()
    load_before = os.getloadavg()
    figures = measure(args.runs, args.tree)
    load_after = os.getloadavg()
    commit = _commit(args.tree or REPO)
    print(f"commit {commit}; load average before {load_before[0]:.2f}/{load_before[1]:.2f}/"
          f"{load_before[2]:.2f}, after {load_after[0]:.2f}/{load_after[1]:.2f}/"
          f"{load_after[2]:.2f} (1/5/15 min); {os.cpu_count()} cores; median of {args.runs}")
    print(f"{'':36} {'wall s':>8} {'CPU s':>8}")
    for name, (wall, cpu) in figures.items():
        print(f"{name:36} {wall:8.3f} {cpu:8.3f}")
    if args.tree is not None:
        return
    typer_wall, typer_cpu = figures["python -c 'import typer'"]
    rows = []
    for name in ("cotrainctl --help", "cotrainctl report --help",
                 "completion (cotrainctl st<Tab>)"):
        wall, cpu = figures[name]
        rows.append(Row(f"{name}, median wall", "python -c 'import typer'", typer_wall, wall,
                        "s", higher_is_better=False,
                        extra={"cpu_s": cpu, "typer_cpu_s": typer_cpu}))
    pass_wall, _ = figures["python -c pass"]
    notes = (f"Commit {commit}; load average {load_before[0]:.2f} before, {load_after[0]:.2f} "
             f"after; `python -c pass` {pass_wall:.3f} s. Median of {args.runs} new processes "
             f"each, round-robin. Target: ≤ {TARGET_S} s wall on an idle 2-core machine.")
    emit("cli_start", rows, notes)


if __name__ == "__main__":
    main()
