"""The α search as tasks: ``alpha_ask`` batches, ``train`` with ``alpha_from``, ``alpha_search``.

The fast tests run the two search kinds in process (``run_inline``) on a real folder store
whose study they open, with the evaluated policies they read written as the ``train`` and
``eval`` kinds publish them (``policy.json``, ``results.json``). The slow test runs a tiny
state-observation search through ``cotrainctl run`` with the local runner and two workers,
interrupts it in its first batch and resumes it.
"""

from __future__ import annotations

import json
import math
import os
import signal
import sqlite3
import subprocess
import sys
import time
from pathlib import Path

import optuna
import pytest
from optuna.trial import TrialState

from cotrainctl.plan.builder import build_plan
from cotrainctl.recipe.grid import expand
from cotrainctl.recipe.loader import load_recipe_text
from cotrainctl.recipe.models import AlphaSearch
from cotrainctl.store.studies import study_storage_url
from cotrainctl.tasks.alpha_search import (
    SLOT_ATTR,
    AlphaSearchParams,
    AskParams,
    TrialOutcome,
    ask,
    asked_alpha,
    best_outcome,
    tell,
)
from cotrainctl.tasks.execute import input_ref, run_inline
from cotrainctl.tasks.train import TrainParams

REPO = Path(__file__).resolve().parents[2]
ASK = {"study": "alpha-test", "seed": 0, "trials": 3}


@pytest.fixture
def folder_store(tmp_path: Path) -> Path:
    """A real, empty folder store (``<dir>/cotrain.db``); tasks run inline in its folders."""
    from cotrainctl.store.db import Store

    Store.open(tmp_path / "store").dispose()
    return tmp_path / "store"


def _store_url(root: Path) -> str:
    return f"sqlite:///{root / 'cotrain.db'}"


def _evaluated(root: Path, name: str, success: float, mse: float) -> dict[str, dict]:
    """An evaluated policy as its train and eval tasks publish it: inputs policy_/eval_."""
    policy, evaluation = root / "made" / "train" / name, root / "made" / "eval" / name
    policy.mkdir(parents=True)
    evaluation.mkdir(parents=True)
    (policy / "policy.json").write_text(json.dumps(
        {"checkpoints": [2], "latest": 2, "metrics": {"2": {"action_mse": mse}}}))
    (evaluation / "results.json").write_text(json.dumps(
        {"best_checkpoint": 2, "success_rate": success, "n_trials": 4}))
    return {"policy": input_ref("train", f"{name}-train", policy),
            "eval": input_ref("eval", f"{name}-eval", evaluation)}


def _inputs(root: Path, slots: dict[str, tuple[float, float]]) -> dict[str, dict]:
    refs = {}
    for slot, (success, mse) in slots.items():
        made = _evaluated(root, slot, success, mse)
        refs[f"policy_{slot}"], refs[f"eval_{slot}"] = made["policy"], made["eval"]
    return refs


BASELINES = {"alpha0": (0.25, 0.05), "alpha1": (0.5, 0.02)}


def _study(root: Path, name: str = "alpha-test") -> optuna.Study:
    return optuna.load_study(study_name=name, storage=study_storage_url(_store_url(root)))


def _slots(study: optuna.Study) -> list[tuple[str | None, str, float | None]]:
    return [(t.user_attrs.get(SLOT_ATTR), t.state.name, t.params.get("alpha"))
            for t in study.get_trials()]


def _json(path: Path) -> dict | list:
    return json.loads(path.read_text())


def test_first_ask_tells_the_baselines_as_fixed_trials_and_asks_a_batch(folder_store) -> None:
    params = {**ASK, "batch": 0, "first": 0, "size": 2}
    out = run_inline("alpha_ask", params, folder_store, task_id="ask0",
                     inputs=_inputs(folder_store, BASELINES))
    asked = _json(out / "asked.json")
    assert asked["slots"] == [0, 1] and len(set(asked["alphas"])) == 2
    assert all(0.0 <= a <= 1.0 for a in asked["alphas"])
    history = _json(out / "history.json")
    assert [(t["slot"], t["alpha"], t["objective"], t["fixed"]) for t in history] == [
        ("alpha0", 0.0, 0.25, True), ("alpha1", 1.0, 0.5, True)]
    # the study is the store's: its trials are the told baselines and the two asked slots
    study = _study(folder_store)
    assert _slots(study) == [("alpha0", "COMPLETE", 0.0), ("alpha1", "COMPLETE", 1.0),
                             ("0", "RUNNING", asked["alphas"][0]),
                             ("1", "RUNNING", asked["alphas"][1])]
    assert [t.value for t in study.get_trials()[:2]] == [0.25, 0.5]
    assert study.get_trials()[1].user_attrs["action_mse"] == 0.02
    # deterministic given the history: a fresh study told the same trials asks the same α
    fresh = optuna.create_study(direction="maximize")
    tell(fresh, [TrialOutcome.from_dict(t) for t in history])
    assert ask(fresh, AskParams(**params)) == asked["alphas"]


def test_an_ask_killed_in_its_batch_resumes_with_the_same_alphas_and_no_duplicates(
        tmp_path, folder_store, monkeypatch) -> None:
    from cotrainctl.store.db import Store

    params = {**ASK, "batch": 0, "first": 0, "size": 3}
    clean_root = tmp_path / "clean"
    Store.open(clean_root).dispose()
    clean = _json(run_inline("alpha_ask", params, clean_root, task_id="ask0",
                             inputs=_inputs(clean_root, BASELINES)) / "asked.json")
    inputs = _inputs(folder_store, BASELINES)
    real = optuna.trial.Trial.set_user_attr

    def killed_labelling_slot_1(self, key, value):  # the ask dies between asking and labelling
        if key == SLOT_ATTR and value == "1":
            raise RuntimeError("killed while asking slot 1")
        return real(self, key, value)

    monkeypatch.setattr(optuna.trial.Trial, "set_user_attr", killed_labelling_slot_1)
    with pytest.raises(RuntimeError, match="killed while asking slot 1"):
        run_inline("alpha_ask", params, folder_store, task_id="ask0", inputs=inputs)
    assert [s[:2] for s in _slots(_study(folder_store))] == [
        ("alpha0", "COMPLETE"), ("alpha1", "COMPLETE"), ("0", "RUNNING"), (None, "RUNNING")]
    monkeypatch.setattr(optuna.trial.Trial, "set_user_attr", real)
    resumed = _json(run_inline("alpha_ask", params, folder_store, task_id="ask0",
                               inputs=inputs) / "asked.json")
    assert resumed["alphas"] == clean["alphas"]
    slots = _slots(_study(folder_store))
    # the unlabelled trial is failed and left out; every slot has exactly one trial
    assert [s[:2] for s in slots] == [("alpha0", "COMPLETE"), ("alpha1", "COMPLETE"),
                                      ("0", "RUNNING"), (None, "FAIL"), ("1", "RUNNING"),
                                      ("2", "RUNNING")]
    # and running it again (its output lost before publication) adds nothing
    (folder_store / "artifacts" / "alpha_ask" / "ask0" / "MANIFEST.json").unlink()
    again = _json(run_inline("alpha_ask", params, folder_store, task_id="ask0",
                             inputs=inputs) / "asked.json")
    assert again["alphas"] == clean["alphas"] and _slots(_study(folder_store)) == slots


def test_later_asks_tell_each_batch_once_and_the_summary_picks_the_best(folder_store) -> None:
    first = run_inline("alpha_ask", {**ASK, "batch": 0, "first": 0, "size": 2}, folder_store,
                       task_id="ask0", inputs=_inputs(folder_store, BASELINES))
    alphas = _json(first / "asked.json")["alphas"]
    # slot 0 and 1 tie on success with the best baseline... slot 1 has the lowest action MSE
    batch0 = _inputs(folder_store, {"0": (0.5, 0.03), "1": (0.5, 0.01)})
    second_inputs = {"prev": input_ref("alpha_ask", "ask0", first), **batch0}
    second = run_inline("alpha_ask", {**ASK, "batch": 1, "first": 2, "size": 1}, folder_store,
                        task_id="ask1", inputs=second_inputs)
    assert [s[:2] for s in _slots(_study(folder_store))] == [
        ("alpha0", "COMPLETE"), ("alpha1", "COMPLETE"), ("0", "COMPLETE"), ("1", "COMPLETE"),
        ("2", "RUNNING")]
    assert [t.value for t in _study(folder_store).get_trials()[2:4]] == [0.5, 0.5]
    before = _slots(_study(folder_store))
    (second / "MANIFEST.json").unlink()  # as if the ask had stopped before publishing
    again = run_inline("alpha_ask", {**ASK, "batch": 1, "first": 2, "size": 1}, folder_store,
                       task_id="ask1", inputs=second_inputs)
    assert _json(again / "asked.json") == _json(second / "asked.json")
    assert _slots(_study(folder_store)) == before
    last = _inputs(folder_store, {"2": (0.25, 0.001)})
    summary_dir = run_inline("alpha_search", ASK, folder_store, task_id="search",
                             inputs={"prev": input_ref("alpha_ask", "ask1", second), **last})
    details = _json(summary_dir / "alpha_search.json")
    assert [t["number"] for t in details["trials"]] == [1, 2, 3, 4, 5]
    assert [t["alpha"] for t in details["trials"][2:4]] == alphas
    assert details["best"]["slot"] == "1" and details["best"]["number"] == 4
    reference = _json(summary_dir / "best_policy.json")
    assert reference["task_id"] == "1-train" and reference["alpha"] == alphas[1]
    assert Path(reference["path"]) == folder_store / "made" / "train" / "1"
    summary = _json(summary_dir / "MANIFEST.json")["summary"]
    assert summary["best_alpha"] == alphas[1] and summary["best_objective"] == 0.5
    assert [t["fixed"] for t in summary["trials"]] == [True, True, False, False, False]
    assert [s[1] for s in _slots(_study(folder_store))] == ["COMPLETE"] * 5


def test_a_study_that_lost_told_trials_gets_them_back_from_the_history(folder_store) -> None:
    first = run_inline("alpha_ask", {**ASK, "batch": 0, "first": 0, "size": 1}, folder_store,
                       task_id="ask0", inputs=_inputs(folder_store, BASELINES))
    optuna.delete_study(study_name="alpha-test",
                        storage=study_storage_url(_store_url(folder_store)))
    run_inline("alpha_ask", {**ASK, "batch": 1, "first": 1, "size": 1}, folder_store,
               task_id="ask1", inputs={"prev": input_ref("alpha_ask", "ask0", first),
                                       **_inputs(folder_store, {"0": (0.75, 0.01)})})
    slots = _slots(_study(folder_store))
    alpha0 = _json(first / "asked.json")["alphas"][0]
    assert slots[:3] == [("alpha0", "COMPLETE", 0.0), ("alpha1", "COMPLETE", 1.0),
                         ("0", "COMPLETE", alpha0)]
    assert [s[:2] for s in slots[3:]] == [("1", "RUNNING")]


def test_the_study_is_beside_the_store_tables_not_in_them(folder_store) -> None:
    from alembic.autogenerate import compare_metadata
    from alembic.migration import MigrationContext
    from sqlalchemy import create_engine

    from cotrainctl.store.models import Base

    run_inline("alpha_ask", {**ASK, "batch": 0, "first": 0, "size": 1}, folder_store,
               task_id="ask0", inputs=_inputs(folder_store, BASELINES))
    engine = create_engine(_store_url(folder_store))
    with engine.connect() as conn:
        assert compare_metadata(MigrationContext.configure(conn), Base.metadata) == []
    engine.dispose()
    with sqlite3.connect(folder_store / "cotrain.db") as db:
        tables = {r[0] for r in db.execute("SELECT name FROM sqlite_master WHERE type='table'")}
    assert "studies" not in tables and "trial_values" not in tables
    assert (folder_store / "cotrain.optuna.db").is_file()


@pytest.mark.postgres
def test_on_postgresql_the_study_is_a_schema_of_the_store_database(tmp_path, monkeypatch) -> None:
    """Needs ``COTRAINCTL_TEST_POSTGRES_URL`` (``.ci/postgres/start.sh``)."""
    import uuid

    from alembic.autogenerate import compare_metadata
    from alembic.migration import MigrationContext
    from sqlalchemy import create_engine, inspect, text
    from sqlalchemy.engine import make_url

    from cotrainctl.store.db import Store
    from cotrainctl.store.models import Base

    server = os.environ.get("COTRAINCTL_TEST_POSTGRES_URL", "")
    if not server:
        pytest.skip("COTRAINCTL_TEST_POSTGRES_URL is not set (start .ci/postgres/start.sh)")
    name = f"cotrainctl_test_{uuid.uuid4().hex[:12]}"
    admin = create_engine(server, isolation_level="AUTOCOMMIT")
    with admin.connect() as conn:
        conn.execute(text(f'CREATE DATABASE "{name}"'))
    url = make_url(server).set(database=name).render_as_string(hide_password=False)
    try:
        Store.open(url, artifacts=tmp_path / "files").dispose()
        monkeypatch.setenv("COTRAINCTL_STORE_URL", url)
        out = run_inline("alpha_ask", {**ASK, "batch": 0, "first": 0, "size": 2}, tmp_path,
                         task_id="ask0", inputs=_inputs(tmp_path, BASELINES))
        alphas = _json(out / "asked.json")["alphas"]
        study = optuna.load_study(study_name="alpha-test", storage=study_storage_url(url))
        assert [t.params["alpha"] for t in study.get_trials()] == [0.0, 1.0, *alphas]
        engine = create_engine(url)
        try:
            tables = inspect(engine)
            assert "studies" in tables.get_table_names(schema="optuna")
            assert "studies" not in tables.get_table_names()  # the store's schema
            with engine.connect() as conn:
                assert compare_metadata(MigrationContext.configure(conn), Base.metadata) == []
                # the store's own migration revision is untouched by Optuna's
                store_rev = conn.execute(text("SELECT version_num FROM public.alembic_version"))
                assert store_rev.scalar_one().startswith("000")
        finally:
            engine.dispose()
        Store.open(url, artifacts=tmp_path / "files").dispose()  # the schema check passes
    finally:
        with admin.connect() as conn:
            conn.execute(text(f'DROP DATABASE IF EXISTS "{name}" WITH (FORCE)'))
        admin.dispose()


def test_store_urls_map_to_study_storage() -> None:
    from cotrainctl.errors import TaskError

    assert study_storage_url("sqlite:////s/cotrain.db") == "sqlite:////s/cotrain.optuna.db"
    pg = study_storage_url("postgresql+psycopg://u:pw@h:5/db?sslmode=require")
    assert pg.startswith("postgresql+psycopg://u:pw@h:5/db?")
    assert "options=-csearch_path%3Doptuna" in pg and "sslmode=require" in pg
    with pytest.raises(TaskError, match="SQLite or PostgreSQL"):
        study_storage_url("mysql://u@h/db")
    with pytest.raises(TaskError, match="not memory"):
        study_storage_url("sqlite://")


def test_best_outcome_breaks_ties_by_action_mse_then_trial_order() -> None:
    outcomes = [
        TrialOutcome(1, 0.2, 0.5, 4, 0.03, 2),
        TrialOutcome(2, 0.6, 0.5, 4, 0.01, 2),
        TrialOutcome(3, 0.9, 0.25, 4, 0.001, 2),
        TrialOutcome(4, 0.4, 0.5, 4, 0.01, 2),
    ]
    assert best_outcome(outcomes).number == 2
    assert best_outcome([TrialOutcome(1, 0.2, 0.5, 4, None, 2),
                         TrialOutcome(2, 0.3, 0.5, 4, 0.2, 2)]).number == 2
    with pytest.raises(ValueError, match="at least one finished trial"):
        best_outcome([])


def test_params_and_asked_alpha_are_checked(tmp_path) -> None:
    from pydantic import ValidationError

    from cotrainctl.errors import TaskError

    train = {"preset": "tiny", "steps": 2, "batch_size": 4, "lr": 1e-3}
    assert TrainParams(**train, alpha_from="ask:1").alpha is None
    with pytest.raises(ValidationError, match="exactly one"):
        TrainParams(**train, alpha=0.5, alpha_from="ask:1")
    with pytest.raises(ValidationError, match="exactly one"):
        TrainParams(**train)
    with pytest.raises(ValidationError, match="alpha_from"):
        TrainParams(**train, alpha_from="sim:1")
    with pytest.raises(ValidationError, match="size"):
        AskParams(**ASK, batch=0, first=0, size=0)
    with pytest.raises(ValidationError, match="study"):
        AlphaSearchParams(study="no spaces", trials=2)
    assert AlphaSearch(search="optuna", trials=5, parallel=2).batches() == [(0, 2), (2, 2),
                                                                           (4, 1)]
    (tmp_path / "asked.json").write_text(json.dumps({"alphas": [0.25, 0.75]}))
    assert asked_alpha(tmp_path, 1) == 0.75
    with pytest.raises(TaskError, match="slot 2 asked, the batch has 2"):
        asked_alpha(tmp_path, 2)
    with pytest.raises(TaskError, match="no alphas"):
        asked_alpha(tmp_path / "nowhere", 0)


def test_an_ask_outside_a_store_names_the_variable(tmp_path, monkeypatch) -> None:
    from cotrainctl.errors import TaskError

    monkeypatch.delenv("COTRAINCTL_STORE_URL", raising=False)
    with pytest.raises(TaskError, match="set COTRAINCTL_STORE_URL"):
        run_inline("alpha_ask", {**ASK, "batch": 0, "first": 0, "size": 1}, tmp_path,
                   task_id="ask0", inputs=_inputs(tmp_path, BASELINES))


SEARCH_RECIPE = """\
name: {name}
policy: {{preset: tiny, observations: state, down_dims: [8, 16]}}
train: {{steps: 2, batch_size: 4, lr: 1.0e-3, warmup_steps: 1, checkpoints: 1, device: cpu}}
datasets:
  target: {{env: target, expert: planner, demos: 1, shard_size: 1}}
  sim: {{env: sim, expert: planner, demos: 1, shard_size: 1}}
  test: {{demos: 1}}
sweep:
  alpha: {alpha}
eval: {{env: target, trials: 1, time_limit_s: 1, checkpoints: latest, prune: none}}
"""


def _plan(alpha: str):
    loaded = load_recipe_text(SEARCH_RECIPE.format(name="s", alpha=alpha), "s.yaml")
    return build_plan(loaded.recipe, expand(loaded.recipe, loaded.source))


def test_a_bad_search_section_is_located() -> None:
    from cotrainctl.errors import RecipeError

    text = SEARCH_RECIPE.format(name="s", alpha="{search: optuna, trials: 2, parallel: 0}")
    with pytest.raises(RecipeError, match=r"s\.yaml:9: sweep\.alpha\.parallel: must be greater"):
        loaded = load_recipe_text(text, "s.yaml")
        expand(loaded.recipe, loaded.source)


def test_the_plan_reuses_the_grid_baselines_and_batches_the_trials() -> None:
    plan = _plan("{search: optuna, trials: 3, parallel: 2, seed: 1}")
    grid = _plan("[0, 1]")
    (cell,) = plan.cells
    roles = cell.tasks
    grid_ids = {t for c in grid.cells for r, t in c.tasks.items() if r in ("train", "eval")}
    assert {roles[f"alpha{a}_{k}"] for a in (0, 1) for k in ("train", "eval")} == grid_ids
    asks = [plan.tasks[roles[f"alpha_ask_{b}"]] for b in (0, 1)]
    assert [(a.params["first"], a.params["size"]) for a in asks] == [(0, 2), (2, 1)]
    assert set(asks[0].inputs) == {"eval_alpha0", "eval_alpha1", "policy_alpha0",
                                   "policy_alpha1"}
    assert set(asks[1].inputs) == {"prev", "eval_0", "eval_1", "policy_0", "policy_1"}
    trains = [plan.tasks[roles[f"trial{k}_train"]] for k in range(3)]
    assert [t.params["alpha_from"] for t in trains] == ["ask:0", "ask:1", "ask:0"]
    assert [t.inputs["ask"] for t in trains] == [asks[0].id, asks[0].id, asks[1].id]
    assert all("alpha" not in t.params for t in trains)
    for t in trains:
        TrainParams.model_validate(t.params)
    search = plan.tasks[roles["alpha_search"]]
    assert set(search.inputs) == {"prev", "eval_2", "policy_2"}
    assert search.inputs["prev"] == asks[1].id and search.version == 2
    assert plan.tasks[roles["trial2_eval"]].inputs == {"policy": trains[2].id}


# -- through `cotrainctl run`: two workers, an interruption, a resume --------------------------
RUNNER = """\
type: local
cpus: 2
gpus: 0
memory_gb: 8
lease_s: 60
overrides:
  train: {cpus: 1}
"""
CLI = "import sys; from cotrainctl.cli.app import main; sys.argv[0] = 'cotrainctl'; main()"


def _cli(*args: str, **kwargs) -> subprocess.Popen:
    env = {**os.environ, "PYTHONPATH": str(REPO), "COTRAINCTL_FSYNC": "0"}
    env.pop("COTRAINCTL_STORE_URL", None)
    return subprocess.Popen([sys.executable, "-c", CLI, *args], cwd=REPO, env=env,
                            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
                            **kwargs)


def _rows(store: Path, sql: str) -> list[tuple]:
    with sqlite3.connect(store / "cotrain.db") as db:
        return db.execute(sql).fetchall()


@pytest.fixture(scope="module")
def searched(tmp_path_factory):
    """A 2-trial, 1-batch search run with 2 workers, interrupted (SIGINT) once both trial
    trainings had started, then resumed to the end."""
    root = tmp_path_factory.mktemp("cli-search")
    recipe, runner, store = root / "r.yaml", root / "runner.yaml", root / "store"
    recipe.write_text(SEARCH_RECIPE.format(
        name="asearch", alpha="{search: optuna, trials: 2, parallel: 2, seed: 0}"))
    runner.write_text(RUNNER)
    args = ("run", str(recipe), "--runner", str(runner), "--store", str(store))
    first = _cli(*args)
    deadline, interrupted = time.monotonic() + 400, False
    while first.poll() is None and time.monotonic() < deadline:
        time.sleep(0.5)
        if not (store / "cotrain.db").exists():
            continue
        started = _rows(store, "SELECT COUNT(*) FROM attempts a JOIN tasks t ON t.id = a.task_id"
                               " WHERE t.kind = 'train' AND t.params LIKE '%alpha_from%'")
        if started and started[0][0] >= 2:
            first.send_signal(signal.SIGINT)
            interrupted = True
            break
    first_out = first.communicate(timeout=120)[0]
    second = _cli(*args)
    second_out = second.communicate(timeout=400)[0]
    return {"store": store, "interrupted": interrupted, "first": (first.returncode, first_out),
            "second": (second.returncode, second_out), "args": args}


@pytest.mark.slow
def test_cli_search_runs_its_batch_as_parallel_tasks_and_resumes(searched) -> None:
    store = searched["store"]
    assert searched["interrupted"], searched["first"][1][-3000:]
    assert searched["first"][0] == 130, searched["first"][1][-3000:]
    assert searched["second"][0] == 0, searched["second"][1][-3000:]
    kinds = dict(_rows(store, "SELECT kind, COUNT(*) FROM tasks WHERE state = 'succeeded' "
                              "GROUP BY kind"))
    assert kinds["alpha_ask"] == 1 and kinds["alpha_search"] == 1
    assert kinds["train"] == 4 and kinds["eval"] == 4  # 2 baselines + 2 trials
    (ask_id, ask_summary), = _rows(store, "SELECT id, summary FROM tasks WHERE kind='alpha_ask'")
    alphas = json.loads(ask_summary)["alphas"]
    assert _rows(store, f"SELECT COUNT(*) FROM attempts WHERE task_id = '{ask_id}'") == [(1,)]
    trials = _rows(store, "SELECT t.id, t.params, MIN(a.started_at), MAX(a.ended_at) "
                          "FROM tasks t JOIN attempts a ON a.task_id = t.id "
                          "WHERE t.kind = 'train' AND t.params LIKE '%alpha_from%' "
                          "GROUP BY t.id ORDER BY t.params")
    assert [json.loads(p)["alpha_from"] for _, p, _, _ in trials] == ["ask:0", "ask:1"]
    # each trial trains at the α its ask slot holds (its checkpoint records it)
    for (task_id, _, _, _), alpha in zip(trials, alphas, strict=True):
        checkpoint = store / "artifacts" / "train" / task_id / "checkpoints" / "latest"
        recorded = _json(checkpoint / "checkpoint.json")["trainer"]["alpha"]
        assert recorded == pytest.approx(alpha)
    # the two trainings of the batch ran at the same time on the two workers
    (_, _, start_a, end_a), (_, _, start_b, end_b) = trials
    assert start_a < end_b and start_b < end_a
    # the study is in the store: baselines told as fixed, trials once each, all complete
    (search_id, search_summary), = _rows(
        store, "SELECT id, summary FROM tasks WHERE kind = 'alpha_search'")
    study = optuna.load_study(study_name=json.loads(search_summary)["study_name"],
                              storage=study_storage_url(_store_url(store)))
    assert [(t.user_attrs[SLOT_ATTR], t.state) for t in study.get_trials()] == [
        ("alpha0", TrialState.COMPLETE), ("alpha1", TrialState.COMPLETE),
        ("0", TrialState.COMPLETE), ("1", TrialState.COMPLETE)]
    assert [t.params["alpha"] for t in study.get_trials()] == [0.0, 1.0, *alphas]
    assert [t.user_attrs["fixed"] for t in study.get_trials()] == [True, True, False, False]
    # the summary's best follows the rule, computed here from the published files
    details = _json(store / "artifacts" / "alpha_search" / search_id / "alpha_search.json")
    by_rule = []
    for trial in details["trials"]:
        results = _json(store / "artifacts" / "eval" / trial["eval_task"] / "results.json")
        policy = _json(Path(trial["policy_path"]) / "policy.json")
        mse = policy["metrics"][str(results["best_checkpoint"])]["action_mse"]
        assert trial["objective"] == results["success_rate"]
        by_rule.append((-results["success_rate"], mse if mse is not None else math.inf,
                        trial["number"]))
    assert details["best"]["number"] == min(by_rule)[2]
    assert details["best"]["policy_task"] == _json(
        store / "artifacts" / "alpha_search" / search_id / "best_policy.json")["task_id"]
    # the store's own tables and commands are not confused by the study
    for command in (("verify", "--store", str(store)), ("store", "du", "--store", str(store)),
                    ("store", "gc", "--store", str(store))):
        done = _cli(*command)
        output = done.communicate(timeout=120)[0]
        assert done.returncode == 0, output
    assert (store / "cotrain.optuna.db").is_file()
    # running it again does nothing and adds no trial
    again = _cli(*searched["args"])
    assert again.communicate(timeout=200)[0] and again.returncode == 0
    assert len(optuna.load_study(study_name=study.study_name,
                                 storage=study_storage_url(_store_url(store))).trials) == 4
