"""Real-world results: operator-judged trials of a policy against a named set of initial conditions.

A real policy is run from each of the 20 initial conditions of ``real20`` (90 s each) and an
operator judges every trial: a success is a final slider pose an operator would not readjust.
The outcomes come in as a CSV file or through an interactive prompt, one line per trial.

CSV format (header required; ``note`` optional; ``trial`` is the 0-based index in the set)::

    trial,success,note
    0,s,
    1,f,slider rotated past the goal
"""

from __future__ import annotations

import csv
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from cotrainctl.errors import UsageError
from cotrainctl.evaluate.criteria import REAL_TIME_LIMIT_S
from cotrainctl.evaluate.initial_conditions import initial_condition_set
from cotrainctl.rates import standard_error

REAL_WORLD_SET = "real20"
CSV_COLUMNS: tuple[str, ...] = ("trial", "success", "note")
SUCCESS_WORDS = frozenset({"s", "success", "1", "true", "yes", "y"})
FAILURE_WORDS = frozenset({"f", "fail", "failure", "0", "false", "no", "n"})
QUIT_WORDS = frozenset({"q", "quit"})


@dataclass(frozen=True)
class RealTrial:
    """One operator-judged real-world trial."""

    trial: int
    success: bool
    note: str = ""


def parse_success(value: str) -> bool | None:
    """True/False for a success/failure word (``s``, ``f``, ``1``, ``0``, …); None otherwise."""
    word = value.strip().lower()
    if word in SUCCESS_WORDS:
        return True
    if word in FAILURE_WORDS:
        return False
    return None


def read_results_csv(path: Path | str, *, set_name: str = REAL_WORLD_SET) -> list[RealTrial]:
    """Read real-world outcomes from a CSV file, in trial order.

    Raises:
        UsageError: naming ``file:line`` for a missing column, a bad trial index or success
            value, or a trial given twice.
    """
    path = Path(path)
    n_trials = _set_size(set_name)
    if not path.is_file():
        raise UsageError(f"{path}: no such results file")
    with open(path, newline="") as fh:
        reader = csv.DictReader(fh)
        missing = [c for c in ("trial", "success") if c not in (reader.fieldnames or [])]
        if missing:
            raise UsageError(f"{path}:1: missing column(s) {', '.join(missing)}; the header must "
                             f"be {','.join(CSV_COLUMNS)} (note is optional)")
        seen: dict[int, int] = {}
        trials = []
        for row in reader:
            line = reader.line_num
            if not any((v or "").strip() for v in row.values()):
                continue
            trial = _parse_trial(row.get("trial") or "", n_trials, f"{path}:{line}")
            if trial in seen:
                raise UsageError(f"{path}:{line}: trial {trial} given twice (first on line "
                                 f"{seen[trial]})")
            success = parse_success(row.get("success") or "")
            if success is None:
                raise UsageError(f"{path}:{line}: success must be one of s/f, success/failure, "
                                 f"1/0, true/false, yes/no; got {row.get('success')!r}")
            seen[trial] = line
            trials.append(RealTrial(trial, success, (row.get("note") or "").strip()))
    if not trials:
        raise UsageError(f"{path}: no trials (expected one row per trial under the header)")
    return sorted(trials, key=lambda t: t.trial)


def write_results_csv(path: Path | str, trials: Iterable[RealTrial]) -> Path:
    """Write outcomes in the CSV format :func:`read_results_csv` reads."""
    path = Path(path)
    with open(path, "w", newline="") as fh:
        writer = csv.writer(fh)
        writer.writerow(CSV_COLUMNS)
        for t in sorted(trials, key=lambda t: t.trial):
            writer.writerow([t.trial, "s" if t.success else "f", t.note])
    return path


def prompt_results(input_fn: Callable[[str], str], print_fn: Callable[[str], Any], *,
                   set_name: str = REAL_WORLD_SET, start: int = 0) -> list[RealTrial]:
    """Ask an operator for each trial's outcome, one line per trial.

    A line is ``s`` or ``f`` (or another success/failure word) followed by an optional note;
    ``q`` stops early, as does the end of input. An unreadable line is reported and asked again.

    Args:
        input_fn: reads one line given a prompt (``input``).
        print_fn: shows one line of text (``print``).
        set_name: the set of initial conditions the trials follow: a named set (``real20``)
            or a CSV file of a lab's own (:func:`read_initial_conditions`).
        start: the first trial to ask for (to continue an interrupted round of trials).

    Returns:
        The trials answered, in order.
    """
    label, ics = initial_condition_set(set_name)
    print_fn(f"{len(ics) - start} trials of set {label}, {REAL_TIME_LIMIT_S:.0f} s each. "
             "Answer s (success) or f (failure), optionally followed by a note; q to stop.")
    trials: list[RealTrial] = []
    for index in range(start, len(ics)):
        x, y, theta = ics[index].slider_pose
        print_fn(f"trial {index}: slider at x={x:.3f} m, y={y:.3f} m, θ={theta:.3f} rad")
        answer = _ask(input_fn, print_fn, f"trial {index} [s/f note]> ")
        if answer is None:
            break
        trials.append(RealTrial(index, *answer))
    return trials


def _ask(input_fn: Callable[[str], str], print_fn: Callable[[str], Any],
         prompt: str) -> tuple[bool, str] | None:
    while True:
        try:
            line = input_fn(prompt)
        except EOFError:
            return None
        word, _, note = line.strip().partition(" ")
        if word.lower() in QUIT_WORDS:
            return None
        success = parse_success(word)
        if success is not None:
            return success, note.strip()
        print_fn(f"  could not read {line.strip()!r}: start with s or f (e.g. 'f slid off'), "
                 "or q to stop")


def summarize(trials: Sequence[RealTrial]) -> dict[str, Any]:
    """Success rate and standard error of a set of real trials."""
    successes = sum(t.success for t in trials)
    n = len(trials)
    return {"n_trials": n, "successes": successes, "success_rate": successes / n if n else 0.0,
            "se": standard_error(successes, n), "real": True}


def trial_records(trials: Sequence[RealTrial], *, set_name: str = REAL_WORLD_SET,
                  ) -> list[dict[str, Any]]:
    """Records shaped like simulated trial records (``real: True``), ready for the store."""
    label, ics = initial_condition_set(set_name)
    return [{"trial": t.trial, "success": t.success,
             "failure_reason": None if t.success else "operator_judged_failure",
             "note": t.note, "real": True, "initial_condition_set": label,
             "initial_condition": {"slider_pose": list(ics[t.trial].slider_pose),
                                   "pusher_xy": list(ics[t.trial].pusher_xy)},
             "time_limit_s": REAL_TIME_LIMIT_S} for t in trials]


def _set_size(set_name: str) -> int:
    return len(initial_condition_set(set_name)[1])


def _parse_trial(value: str, n_trials: int, where: str) -> int:
    try:
        trial = int(value.strip())
    except ValueError:
        raise UsageError(f"{where}: trial must be an integer in 0..{n_trials - 1}, "
                         f"got {value!r}") from None
    if not 0 <= trial < n_trials:
        raise UsageError(f"{where}: trial must be in 0..{n_trials - 1}, got {trial}")
    return trial
