"""Real-world results: CSV parsing with file:line errors, the prompt, round trips."""

from __future__ import annotations

from pathlib import Path

import pytest

from cotrainctl.errors import UsageError
from cotrainctl.evaluate.real import (
    RealTrial,
    prompt_results,
    read_results_csv,
    summarize,
    trial_records,
    write_results_csv,
)


def test_csv_round_trip(tmp_path: Path) -> None:
    trials = [RealTrial(i, i % 3 != 0, "rotated" if i % 3 == 0 else "") for i in range(20)]
    path = write_results_csv(tmp_path / "results.csv", reversed(trials))
    assert read_results_csv(path) == trials
    summary = summarize(trials)
    assert summary["successes"] == 13 and summary["n_trials"] == 20
    assert summary["se"] == pytest.approx((0.65 * 0.35 / 20) ** 0.5)


def test_csv_accepts_words_and_skips_blank_lines(tmp_path: Path) -> None:
    path = tmp_path / "r.csv"
    path.write_text("trial,success\n3,Success\n\n1,no\n0,1\n")
    assert read_results_csv(path) == [RealTrial(0, True), RealTrial(1, False), RealTrial(3, True)]


@pytest.mark.parametrize(("body", "message"), [
    ("trial,success,note\n0,s,\n1,maybe,\n", r"r\.csv:3: success must be one of"),
    ("trial,success,note\n0,s,\n20,f,\n", r"r\.csv:3: trial must be in 0\.\.19, got 20"),
    ("trial,success,note\nx,s,\n", r"r\.csv:2: trial must be an integer"),
    ("trial,success,note\n4,s,\n4,f,\n", r"r\.csv:3: trial 4 given twice \(first on line 2\)"),
    ("trial,outcome\n0,s\n", r"r\.csv:1: missing column\(s\) success"),
    ("trial,success,note\n", r"r\.csv: no trials"),
])
def test_csv_errors_name_file_and_line(tmp_path: Path, body: str, message: str) -> None:
    path = tmp_path / "r.csv"
    path.write_text(body)
    with pytest.raises(UsageError, match=message):
        read_results_csv(path)


def test_prompt_reads_one_line_per_trial_and_asks_again_on_bad_input() -> None:
    answers = iter(["s", "f pushed too far", "maybe", "S", "q"])
    shown: list[str] = []
    trials = prompt_results(lambda prompt: next(answers), shown.append)
    assert trials == [RealTrial(0, True), RealTrial(1, False, "pushed too far"),
                      RealTrial(2, True)]
    assert any("could not read 'maybe'" in line for line in shown)
    assert shown[1].startswith("trial 0: slider at x=0.592 m")


def test_prompt_stops_at_end_of_input_and_can_start_later() -> None:
    answers = iter(["f"])

    def read(prompt: str) -> str:
        try:
            return next(answers)
        except StopIteration:
            raise EOFError from None

    assert prompt_results(read, lambda line: None, start=18) == [RealTrial(18, False)]


def test_records_carry_the_initial_condition_and_the_real_flag() -> None:
    [record] = trial_records([RealTrial(5, False, "slipped")])
    assert record["real"] is True and record["failure_reason"] == "operator_judged_failure"
    assert record["initial_condition"]["slider_pose"] == [0.643, -0.175, -2.685]
    assert record["time_limit_s"] == 90.0
