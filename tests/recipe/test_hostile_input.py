"""Hostile and broken recipe files: always a located exit-2 error, fast, nothing written.

Hand-written cases for each known way to break a YAML loader (alias bombs, recursive aliases,
deep nesting, binary bytes, non-scalar keys, markup), then property-based tests that feed the
loader generated documents and random bytes: the only outcomes allowed are a loaded recipe or a
:class:`RecipeError` whose every line starts with a location, each within a second.
"""

from __future__ import annotations

import re
import subprocess
import sys
import time
from pathlib import Path

import pytest
import yaml
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from cotrainctl.errors import RecipeError
from cotrainctl.recipe.loader import MAX_DEPTH, load_recipe, load_recipe_text

ROOT = Path(__file__).resolve().parents[2]
LOCATED = re.compile(r"^(\S+:\d+|<command line>(:\d+)?): ")
MINIMAL = "name: x\ndatasets: {target: {env: sim, demos: 4}}\n"


def _problems(text: str, file: str = "r.yaml") -> list[str]:
    with pytest.raises(RecipeError) as info:
        load_recipe_text(text, file)
    return info.value.problems


def _bomb(levels: int) -> str:
    lines = ['a0: &a0 ["x", "x", "x", "x", "x", "x", "x", "x", "x"]']
    for i in range(1, levels):
        refs = ", ".join([f"*a{i - 1}"] * 9)
        lines.append(f"a{i}: &a{i} [{refs}]")
    return "\n".join(lines) + "\nname: x\n"


def test_an_alias_bomb_is_refused_in_well_under_a_second() -> None:
    started = time.perf_counter()
    (problem,) = _problems(_bomb(9))  # 9 ** 9 strings once expanded
    assert time.perf_counter() - started < 1.0
    assert problem.startswith("r.yaml:") and "expands to more than" in problem


def test_moderate_aliases_still_load_quickly() -> None:
    text = ("defaults: &d {env: sim, demos: 4}\n"
            "name: x\ndatasets: {target: *d, sim: *d}\n")
    started = time.perf_counter()
    with pytest.raises(RecipeError) as info:  # 'defaults' is not a recipe field
        load_recipe_text(text, "r.yaml")
    assert time.perf_counter() - started < 0.5
    assert info.value.problems == ["r.yaml:1: defaults: unknown field; allowed: analysis, "
                                   "datasets, description, eval, finetune, name, policy, "
                                   "report, retries, retry_backoff_s, sweep, tasks, train"]


def test_deep_nesting_is_refused_with_its_line() -> None:
    text = "name: x\ndatasets: " + "[" * 5000 + "]" * 5000 + "\n"
    (problem,) = _problems(text)
    assert problem == f"r.yaml:2: nested deeper than {MAX_DEPTH} levels"


def test_a_list_used_as_a_key_is_refused() -> None:
    (problem,) = _problems("name: x\n? [a, b]\n: 1\n")
    assert problem == "r.yaml:2: a key must be a plain name, got a list"


def test_a_recursive_alias_is_refused() -> None:
    problems = _problems("name: x\ndatasets: &d {target: *d}\n")
    assert all(LOCATED.match(p) for p in problems)


def test_binary_and_non_utf8_files_are_refused_with_a_location(tmp_path) -> None:
    latin = tmp_path / "latin.yaml"
    latin.write_bytes(b"name: x\ndescription: caf\xe9\n")
    with pytest.raises(RecipeError) as info:
        load_recipe(latin)
    assert info.value.problems == [f"{latin}:2: not UTF-8 text (byte 0xe9 at offset 24); a "
                                   "recipe is a YAML text file"]
    binary = tmp_path / "binary.yaml"
    binary.write_bytes(b"name: x\n\x00\x01\x02")
    with pytest.raises(RecipeError) as info:
        load_recipe(binary)
    assert info.value.problems[0].startswith(f"{binary}:2: a NUL byte")
    with pytest.raises(RecipeError) as info:
        load_recipe(tmp_path)
    assert "is a folder" in info.value.problems[0]


@pytest.mark.parametrize("text, expected", [
    ("name: x\ndatasets: {target: {env: mars, demos: 4}}\n",
     "r.yaml:2: datasets.target.env: unknown scenario 'mars'"),
    ("name: x\ndatasets:\n  target: {env: target, demos: 4}\n"
     "  sim: {env: sim, demos: 4, shifts: {colour: 1}}\n",
     "r.yaml:4: datasets.sim.shifts.colour: unknown shift"),
    ("name: x\ndatasets:\n  target: {env: target, demos: 4}\n  sim: {env: sim, demos: 4}\n"
     "sweep:\n  datasets.sim.env: [sim, venus]\n",
     "r.yaml:6: datasets.sim.env: unknown scenario 'venus'"),
])
def test_unknown_scenarios_and_shifts_are_found_at_plan_time(text, expected) -> None:
    from cotrainctl.recipe.grid import expand
    from cotrainctl.recipe.references import check_references

    loaded = load_recipe_text(text, "r.yaml")
    with pytest.raises(RecipeError) as info:
        check_references(expand(loaded.recipe, loaded.source), loaded.source)
    (problem,) = info.value.problems
    assert problem.startswith(expected)


def test_a_sweep_override_error_points_at_the_command_line() -> None:
    from cotrainctl.recipe.grid import expand

    loaded = load_recipe(ROOT / "recipes" / "quickstart.yaml", ["sweep.alpha=[2]"])
    with pytest.raises(RecipeError) as info:
        expand(loaded.recipe, loaded.source)
    assert info.value.problems[0].startswith("<command line>: sweep.alpha: ")


def _cli(*args: str, cwd: Path) -> subprocess.CompletedProcess[str]:
    return subprocess.run([sys.executable, "-m", "cotrainctl.cli.app", *args], cwd=cwd,
                          capture_output=True, text=True, timeout=60)


def test_the_cli_prints_markup_and_hostile_names_as_plain_text(tmp_path) -> None:
    (tmp_path / "markup.yaml").write_text('name: "[/oops]"\n'
                                          "datasets: {target: {env: sim, demos: 4}}\n")
    result = _cli("validate", "markup.yaml", cwd=tmp_path)
    assert result.returncode == 2, result.stderr
    assert "Traceback" not in result.stderr
    assert "got '[/oops]'" in result.stderr
    assert list(tmp_path.iterdir()) == [tmp_path / "markup.yaml"]  # nothing written


def test_the_cli_refuses_an_imported_dataset_that_does_not_exist_only_when_running(
        tmp_path) -> None:
    (tmp_path / "r.yaml").write_text("name: x\ndatasets: {target: {path: nope.zarr, demos: 4}}\n"
                                     "eval: {trials: 1}\n")
    checked = _cli("validate", "r.yaml", cwd=tmp_path)
    assert checked.returncode == 0, checked.stderr
    assert "warning: r.yaml:2: datasets.target.path: no such dataset folder" in checked.stderr
    ran = _cli("run", "r.yaml", "--store", "store", cwd=tmp_path)
    assert ran.returncode == 2
    assert "r.yaml:2: datasets.target.path: no such dataset folder 'nope.zarr'" in ran.stderr
    assert not (tmp_path / "store").exists()


def test_validate_checks_every_file_given(tmp_path) -> None:
    (tmp_path / "good.yaml").write_text(MINIMAL)
    (tmp_path / "bad.yaml").write_text("name: x\ndatasets: {target: {env: mars, demos: 4}}\n")
    result = _cli("validate", "good.yaml", "bad.yaml", "train.steps=10", cwd=tmp_path)
    assert result.returncode == 2
    assert "ok good.yaml: sweep x" in result.stdout
    assert "bad.yaml:2: datasets.target.env: unknown scenario 'mars'" in result.stderr
    assert "1 of 2 recipes have problems: bad.yaml" in result.stderr


# -- property-based: generated documents and random bytes --------------------------------------

_scalars = st.one_of(st.none(), st.booleans(), st.integers(-10**6, 10**6),
                     st.floats(allow_nan=True), st.text(max_size=12))
_keys = st.sampled_from(["name", "datasets", "target", "sim", "env", "demos", "sweep", "alpha",
                         "policy", "train", "steps", "eval", "trials", "shifts", "x", "[/b]"])
_documents = st.recursive(_scalars, lambda inner: st.one_of(
    st.lists(inner, max_size=4), st.dictionaries(_keys, inner, max_size=5)), max_leaves=30)


def _outcome_is_allowed(text: str) -> None:
    started = time.perf_counter()
    try:
        load_recipe_text(text, "gen.yaml")
    except RecipeError as exc:
        assert exc.problems, "an error with no problem listed"
        for line in exc.problems:
            assert LOCATED.match(line), line
    assert time.perf_counter() - started < 1.0


@settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(_documents)
def test_generated_documents_load_or_fail_with_a_location(document) -> None:
    _outcome_is_allowed(yaml.safe_dump(document, allow_unicode=True))


@settings(max_examples=150, deadline=None)
@given(st.lists(st.sampled_from(["name: x\n", "datasets:\n", "  target: ", "&a ", "*a ", "[",
                                 "]", "{", "}", "- ", ": ", "? ", "!!python/object ", "<<: *a\n",
                                 "'", '"', "\t", "\n", "sim", "4", "~", "%YAML 1.1\n", "---\n"]),
                max_size=40))
def test_token_soup_loads_or_fails_with_a_location(tokens) -> None:
    _outcome_is_allowed("".join(tokens))


@settings(max_examples=100, deadline=None)
@given(st.binary(max_size=200))
def test_random_bytes_load_or_fail_with_a_location(tmp_path_factory, data) -> None:
    path = tmp_path_factory.mktemp("bytes") / "r.yaml"
    path.write_bytes(data)
    started = time.perf_counter()
    try:
        load_recipe(path)
    except RecipeError as exc:
        for line in exc.problems:
            assert LOCATED.match(line), line
    assert time.perf_counter() - started < 1.0


def test_status_prints_markup_in_labels_and_logs_as_plain_text(tmp_path) -> None:
    from cotrainctl.plan.builder import Plan
    from cotrainctl.plan.spec import TaskSpec
    from cotrainctl.store.db import Store
    from tests.reliability.helpers import run_plan

    store = Store.open(tmp_path / "store")
    bad = TaskSpec("steps", 1, {"steps": 1, "step_s": 0.0, "fail_attempts": 9,
                                "tag": "[/x] [bold]"}, {}, "label [/oops]")
    _, code = run_plan(store, Plan("markup", [], {bad.id: bad}), retries=0)
    assert code == 1
    import os

    env = {**os.environ, "COTRAINCTL_PLUGINS": "cotrainctl.testing.kinds", "PYTHONPATH": str(ROOT),
           "COLUMNS": "200"}
    result = subprocess.run([sys.executable, "-m", "cotrainctl.cli.app", "status", "--store",
                             str(tmp_path / "store")], capture_output=True, text=True,
                            timeout=60, env=env)
    assert result.returncode == 0, result.stderr
    assert "label [/oops]" in result.stdout and "planned failure" in result.stdout


def test_an_imported_dataset_smaller_than_the_demos_asked_is_named(tmp_path) -> None:
    import numpy as np

    from cotrainctl.data.episodes import EpisodeWriter
    from cotrainctl.recipe.grid import expand
    from cotrainctl.recipe.references import missing_datasets

    store = tmp_path / "robot.zarr"
    writer = EpisodeWriter(store, {"source": "robot"})
    for _ in range(3):
        writer.add({"state": np.zeros((4, 3)), "action": np.zeros((4, 2))})
    text = (f"name: x\ndatasets:\n  target: {{path: {store}, demos: [2, 5]}}\n"
            "eval: {trials: 1}\n")
    loaded = load_recipe_text(text, "r.yaml")
    problems = missing_datasets(expand(loaded.recipe, loaded.source), loaded.source)
    assert problems == [f"r.yaml:3: datasets.target.demos: asks for 5 episodes, '{store}' "
                        "holds 3"]
