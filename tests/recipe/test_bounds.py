"""Every number of a recipe has a finite range, checked when the recipe is loaded.

Infinite, NaN and huge values used to get past ``cotrainctl validate`` and fail later: a
traceback ("Out of range float values are not JSON compliant"), a SQLite overflow, a datagen
plan that ate gigabytes, a retry that slept forever; a long sweep name broke ``report``
(ENAMETOOLONG). Now ``validate`` refuses each with exit code 2 and one located line
(``file:line: dotted.field: what is allowed, got value``), quickly and without a traceback.
"""

from __future__ import annotations

import contextlib
import io
import math
import re
import subprocess
import sys
import time
from pathlib import Path

import pytest
import yaml
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from cotrainctl.cli.app import build_app
from cotrainctl.cli.common import handle_errors
from cotrainctl.recipe import models
from cotrainctl.settings import common as limits

HEAD = "name: x\ndatasets: {target: {env: sim, demos: 4}}\n"
HUGE = 10**25
#: generous: a refused recipe takes well under a second; this only catches a blow-up
SLOW_S = 30.0


def _validate(path: Path) -> tuple[int, str, float]:
    """Run ``cotrainctl validate path`` in this process, as the console script does."""
    argv, sys.argv = sys.argv, ["cotrainctl", "validate", str(path)]
    out, err = io.StringIO(), io.StringIO()
    started = time.perf_counter()
    try:
        with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
            code = handle_errors(build_app())
    finally:
        sys.argv = argv
    return code, out.getvalue() + err.getvalue(), time.perf_counter() - started


def _refused(folder: Path, text: str, where: str) -> str:
    """Validate ``text`` as ``r.yaml``: exit 2, fast, no traceback, ``file:where`` reported
    (``where`` is ``"line: dotted.field"``; empty: any location)."""
    path = folder / "r.yaml"
    path.write_text(text)
    code, output, elapsed = _validate(path)
    assert code == 2, output
    assert "Traceback" not in output
    assert f"{path}:{where}" in output, output
    assert elapsed < SLOW_S
    return output


# (recipe text, "line: dotted field", what the message says is allowed)
CASES = [
    # int counts and seeds
    (HEAD + f"train: {{steps: {HUGE}}}\n", "3: train.steps", "less than or equal to 10000000"),
    (HEAD + "train: {batch_size: 1000000}\n", "3: train.batch_size",
     "less than or equal to 65536"),
    (HEAD + f"train: {{warmup_steps: {HUGE}}}\n", "3: train.warmup_steps", "less than or equal"),
    (HEAD + f"train: {{checkpoints: {HUGE}}}\n", "3: train.checkpoints", "less than or equal"),
    (HEAD + f"train: {{seed: {2**31}}}\n", "3: train.seed", "less than or equal to 2147483647"),
    (HEAD + "train: {seed: -1}\n", "3: train.seed", "greater than or equal to 0"),
    (f"name: x\ndatasets: {{target: {{env: sim, demos: {HUGE}}}}}\n", "2: datasets.target.demos",
     "less than or equal to 1000000"),
    ("name: x\ndatasets: {target: {env: sim, demos: [10, 2000000]}}\n",
     "2: datasets.target.demos", "less than or equal to 1000000"),
    ("name: x\ndatasets:\n  target: {env: sim, demos: 4}\n  test: {demos: 10000000}\n",
     "4: datasets.test.demos", "less than or equal to 1000000"),
    ("name: x\ndatasets: {target: {env: sim, demos: 4, shard_size: 10000000}}\n",
     "2: datasets.target.shard_size", "less than or equal to 1000000"),
    ("name: x\ndatasets: {target: {env: sim, demos: 1000000, shard_size: 1}}\n",
     "2: datasets.target", "more than 100,000; raise shard_size"),
    ("name: x\ndatasets: {target: {env: sim, demos: 4, image_size: 100000}}\n",
     "2: datasets.target.image_size", "less than or equal to 1024"),
    (HEAD + "policy: {image_size: 4096}\n", "3: policy.image_size", "less than or equal to 1024"),
    (HEAD + "policy: {down_dims: [8, 100000]}\n", "3: policy.down_dims.1", "less than or equal"),
    (HEAD + f"eval: {{trials: {HUGE}}}\n", "3: eval.trials", "less than or equal to 1000000"),
    (HEAD + f"eval: {{rounds: [50, {HUGE}]}}\n", "3: eval.rounds.1", "less than or equal"),
    (HEAD + "eval: {n_envs: 100000}\n", "3: eval.n_envs", "less than or equal to 1024"),
    (HEAD + f"eval: {{video_trials: {HUGE}}}\n", "3: eval.video_trials", "less than or equal"),
    (HEAD + f"analysis: {{knn_k: {HUGE}}}\n", "3: analysis.knn_k", "less than or equal"),
    (HEAD + f"retries: {HUGE}\n", "3: retries", "less than or equal to 100"),
    (HEAD + "sweep: {alpha: {search: optuna, trials: 100000000}}\n", "3: sweep.alpha.trials",
     "less than or equal to 1000"),
    # sweep axes: every value gets its field's range
    (HEAD + f"sweep: {{target_demos: [10, {HUGE}]}}\n", "3: sweep.target_demos",
     "less than or equal to 1000000"),
    (HEAD + "sweep: {train.seed: [0, -5]}\n", "3: sweep.train.seed", "greater than or equal"),
    (HEAD + "sweep:\n  zip:\n    - {train.steps: [10, 100000000000]}\n", "5: sweep.zip.0",
     "less than or equal to 10000000"),
    # floats: infinite, NaN, huge
    (HEAD + "train: {lr: .inf}\n", "3: train.lr", "finite number"),
    (HEAD + "train: {lr: .nan}\n", "3: train.lr", "finite number"),
    (HEAD + "train: {lr: 1.0e+308}\n", "3: train.lr", "less than or equal to 10"),
    (HEAD + "train: {lr: -.inf}\n", "3: train.lr", "finite number"),
    (HEAD + "train: {weight_decay: .inf}\n", "3: train.weight_decay", "finite number"),
    (HEAD + "eval: {time_limit_s: .inf}\n", "3: eval.time_limit_s", "finite number"),
    (HEAD + "eval: {time_limit_s: 1.0e+308}\n", "3: eval.time_limit_s",
     "less than or equal to 86400"),
    (HEAD + "eval: {cfg_weight: .nan}\n", "3: eval.cfg_weight", "finite number"),
    (HEAD + "retry_backoff_s: .inf\n", "3: retry_backoff_s", "finite number"),
    (HEAD + "retry_backoff_s: 1.0e+308\n", "3: retry_backoff_s", "less than or equal to 86400"),
    (HEAD + "policy: {strategy: mmd, loss_weight: .inf}\n", "3: policy.loss_weight",
     "finite number"),
    (HEAD + "finetune: {lr_scale: 1.0e+308}\n", "3: finetune.lr_scale", "less than or equal"),
    (HEAD + "analysis: {knn_tau: .nan}\n", "3: analysis.knn_tau", "finite number"),
    ("name: x\ndatasets: {target: {env: sim, demos: 4, shifts: {color_mean: .inf}}}\n",
     "2: datasets.target.shifts.color_mean", "finite number"),
    (HEAD + "sweep: {train.lr: [0.001, .inf]}\n", "3: sweep.train.lr", "finite number"),
    (HEAD + "sweep: {adaptive: {rungs: [0.5, .inf]}}\n", "3: sweep.adaptive.rungs.1",
     "finite number"),
    # an extra task's params are checked by its kind's params model, with the same ranges
    (HEAD + "tasks:\n  - kind: train\n    as: again\n"
            "    params: {lr: .inf, steps: 1, batch_size: 1, alpha: 1}\n",
     "6: tasks.0.params.lr", "finite number"),
    # names
    ("name: " + "a" * 300 + "\ndatasets: {target: {env: sim, demos: 4}}\n", "1: name",
     "at most 100 characters"),
]


@pytest.mark.parametrize(("text", "where", "allowed"), CASES,
                         ids=[f"{where.split(': ')[1]}-{i}" for i, (_, where, _) in
                              enumerate(CASES)])
def test_an_out_of_range_number_is_a_located_exit_2_error(tmp_path: Path, text: str,
                                                          where: str, allowed: str) -> None:
    output = _refused(tmp_path, text, where)
    assert allowed in output, output


def test_the_longest_name_fits_every_folder_the_store_makes_from_it(tmp_path: Path) -> None:
    # reports/<name> and, for a comparison, reports/<a>-vs-<b>: one file name of <= 255 bytes
    assert 2 * models.MAX_NAME_LENGTH + len("-vs-") <= 255
    path = tmp_path / "r.yaml"
    path.write_text("name: " + "a" * models.MAX_NAME_LENGTH + "\n"
                    "datasets: {target: {env: sim, demos: 4}}\n")
    code, output, _ = _validate(path)
    assert code == 0, output
    output = _refused(tmp_path, "name: " + "a" * (models.MAX_NAME_LENGTH + 1) + "\n"
                      "datasets: {target: {env: sim, demos: 4}}\n", "1: name")
    assert "got 101 characters" in output
    assert "a" * 101 not in output  # the message says how long, not the whole name


def test_values_at_the_caps_still_validate(tmp_path: Path) -> None:
    path = tmp_path / "r.yaml"
    path.write_text(
        "name: x\n"
        "datasets: {target: {env: sim, demos: 4, seed: 2147483647, image_size: 1024}}\n"
        "policy: {image_size: 1024}\n"
        "train: {steps: 10000000, batch_size: 65536, lr: 10, seed: 2147483647}\n"
        "eval: {trials: 1000000, time_limit_s: 86400, seed: 2147483647}\n"
        "retries: 100\nretry_backoff_s: 86400\n")
    code, output, _ = _validate(path)
    assert code == 0, output


def test_the_original_reports_exit_2_from_the_console_script(tmp_path: Path) -> None:
    """The real entry point (a fresh process): lr .inf and a 300-character name."""
    for text, where in ((HEAD + "train: {lr: .inf}\n", "r.yaml:3: train.lr"),
                        ("name: " + "b" * 300 + "\ndatasets: {target: {env: sim, demos: 4}}\n",
                         "r.yaml:1: name")):
        (tmp_path / "r.yaml").write_text(text)
        result = subprocess.run([sys.executable, "-m", "cotrainctl.cli.app", "validate",
                                 "r.yaml"], cwd=tmp_path, capture_output=True, text=True,
                                timeout=120)
        assert result.returncode == 2, result.stderr
        assert "Traceback" not in result.stderr + result.stdout
        assert where in result.stderr


# -- property-based: random huge or non-finite numbers into chosen fields ----------------------
INT_FIELDS = {  # field → (YAML template with {v} for the value, dotted field, cap)
    "demos": ("name: x\ndatasets: {target: {env: sim, demos: {v}}}\n",
              "datasets.target.demos", limits.MAX_DEMOS),
    "steps": (HEAD + "train: {steps: {v}}\n", "train.steps", limits.MAX_STEPS),
    "trials": (HEAD + "eval: {trials: {v}}\n", "eval.trials", limits.MAX_TRIALS),
    "retries": (HEAD + "retries: {v}\n", "retries", models.MAX_RETRIES),
    "seed": (HEAD + "train: {seed: {v}}\n", "train.seed", limits.MAX_SEED),
}
FLOAT_FIELDS = {
    "lr": (HEAD + "train: {lr: {v}}\n", "train.lr", limits.MAX_LR),
    "time_limit_s": (HEAD + "eval: {time_limit_s: {v}}\n", "eval.time_limit_s",
                     limits.MAX_SECONDS),
    "retry_backoff_s": (HEAD + "retry_backoff_s: {v}\n", "retry_backoff_s", limits.MAX_SECONDS),
}


def _yaml_float(value: float) -> str:
    return yaml.safe_dump(value).split("\n")[0]  # .inf, -.inf, .nan, 1.0e+308


@settings(max_examples=25, deadline=None,
          suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(field=st.sampled_from(sorted(INT_FIELDS)), data=st.data())
def test_huge_ints_are_refused_with_a_location(tmp_path: Path, field: str,
                                               data: st.DataObject) -> None:
    template, dotted, cap = INT_FIELDS[field]
    value = data.draw(st.one_of(st.integers(min_value=cap + 1, max_value=10**40),
                                st.integers(min_value=-(10**40), max_value=-1)))
    output = _refused(tmp_path, template.replace("{v}", str(value)), "")
    assert re.search(rf"r\.yaml:\d+: {re.escape(dotted)}: ", output), output


@settings(max_examples=25, deadline=None,
          suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(field=st.sampled_from(sorted(FLOAT_FIELDS)),
       value=st.one_of(st.sampled_from([math.inf, -math.inf, math.nan, 1e308, -1e308]),
                       st.floats(min_value=1e5, max_value=1.7e308),
                       st.floats(max_value=-1e-300)))
def test_non_finite_and_huge_floats_are_refused_with_a_location(tmp_path: Path, field: str,
                                                                value: float) -> None:
    template, dotted, cap = FLOAT_FIELDS[field]
    assert not 0 <= value <= cap or math.isnan(value)
    output = _refused(tmp_path, template.replace("{v}", _yaml_float(value)), "")
    assert re.search(rf"r\.yaml:\d+: {re.escape(dotted)}: ", output), output


# -- the coordinator never sleeps unboundedly before a retry --------------------------------------
@pytest.mark.parametrize(("backoff", "expected"), [
    (math.inf, 86_400.0), (1e308, 86_400.0), (math.nan, 0.0), (-1.0, 0.0), (5.0, 5.0)])
def test_the_coordinator_clamps_the_retry_backoff(store, backoff: float,  # type: ignore[no-untyped-def]
                                                  expected: float) -> None:
    from cotrainctl.runners.coordinator import MAX_BACKOFF_S, Coordinator
    from cotrainctl.runners.local import LocalProfile, LocalRunner

    assert MAX_BACKOFF_S == limits.MAX_SECONDS  # the recipe's cap is the coordinator's
    runner = LocalRunner(LocalProfile(cpus=1, gpus=0))
    try:
        assert Coordinator(store, runner, [], backoff_s=backoff).backoff_s == expected
    finally:
        runner.close()


def test_a_retry_after_a_nan_backoff_runs_at_once(store) -> None:  # type: ignore[no-untyped-def]
    from cotrainctl.plan.builder import Plan
    from cotrainctl.plan.spec import TaskSpec
    from cotrainctl.runners.coordinator import Coordinator
    from cotrainctl.runners.local import LocalProfile, LocalRunner
    from cotrainctl.store.queries import sweep_task_ids
    from cotrainctl.store.writes import record_plan

    flaky = TaskSpec("steps", 1, {"steps": 1, "step_s": 0.0, "fail_attempts": 1}, {}, "flaky")
    sweep_id, _ = record_plan(store, Plan("nan-backoff", [], {flaky.id: flaky}))
    with store.session(readonly=True) as session:
        ids = sweep_task_ids(session, sweep_id)
    runner = LocalRunner(LocalProfile(cpus=1, gpus=0))
    started = time.perf_counter()
    try:
        outcome = Coordinator(store, runner, ids, retries=1, backoff_s=math.nan).run()
    finally:
        runner.close()
    assert outcome.exit_code == 0
    assert time.perf_counter() - started < 120
