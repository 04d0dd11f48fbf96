"""The α search kinds: an Optuna study over the mixing ratio α of one (|D_T|, |D_S|) cell,
planned as batches of parallel tasks.

The planner (``plan.builder.PlanBuilder._alpha_search``) lays the search out as a static DAG:

* the cell's α = 0 and α = 1 ``train`` → ``eval`` tasks, the very tasks an α grid plans (same
  ids), whose evaluations are told to the study as fixed trials;
* per batch b, one ``alpha_ask`` task: it opens the study, tells it what finished since the
  previous ask (the baselines for b = 0, batch b − 1 otherwise) and asks ``size`` new α values
  from a TPE sampler, written to ``asked.json``;
* per asked α (slot k), a ``train`` task with ``alpha_from: "ask:<j>"`` (α from slot j of its
  ``ask`` input) and an ``eval`` of it; the trials of one batch run in parallel;
* one ``alpha_search`` task after the last batch: it tells the last results, picks the best
  trial and writes ``alpha_search.json`` and ``best_policy.json`` (the cell's ``alpha_search``
  role, read by reports).

The objective is the evaluation success rate of a policy's best checkpoint. Ties between trials
go to the lower target test action MSE of that checkpoint, then to the earlier trial (the
baselines, α = 0 then α = 1, are trials 1 and 2; searched slot k is trial k + 3).

Where the study lives: in the store's database, next to (not inside) the store's own tables
(:mod:`cotrainctl.store.studies`: the PostgreSQL schema ``optuna``, or the SQLite file
``<db>.optuna.db`` beside the store's). A task finds the store from ``$COTRAINCTL_STORE_URL``
or, for a folder store, from its own workdir. The Optuna rows are the study's, not task state:
the coordinator stays the only writer of tasks.

Determinism and resume: every trial carries the user attribute ``cotrainctl_slot`` (``alpha0``,
``alpha1`` or the searched slot number). An ask re-run after an interruption reuses the trials
its slots already have, fails a trial it created but could not label, tells a result at most
once and re-creates a told trial the study lost from the history its inputs carry; the sampler
is re-seeded before every proposal from ``seed`` and the slot (:func:`trial_seed`), so an
interrupted search proposes the same α values as an uninterrupted one. Trials asked in one
batch see each other as running (TPE's constant liar), so a batch spreads out.

Outputs::

    alpha_ask     asked.json      {"study", "batch", "slots", "alphas"}
                  history.json    every trial told so far (the outcomes below)
    alpha_search  alpha_search.json   {"study_name", "storage", "trials", "best"}
                  best_policy.json    {"task_id", "kind", "path", "eval_task_id", "alpha", ...}
"""

from __future__ import annotations

import json
import math
import warnings
from collections.abc import Mapping
from dataclasses import asdict, dataclass, fields
from pathlib import Path
from typing import Any

from pydantic import Field

from cotrainctl.errors import TaskError
from cotrainctl.fsutil import atomic_write_json
from cotrainctl.settings.sweep import SearchSettings
from cotrainctl.store.studies import (
    STORE_URL_ENV,
    display_url,
    open_study,
    store_url_of,
    study_storage_url,
)
from cotrainctl.tasks.base import (
    ANALYSIS,
    Resources,
    TaskContext,
    TaskKind,
    TaskParams,
    TaskResult,
    WorkEstimate,
)

ASKED_FILE = "asked.json"
HISTORY_FILE = "history.json"
SUMMARY_FILE = "alpha_search.json"
BEST_POLICY_FILE = "best_policy.json"
#: the results and policy files of the ``eval`` and ``train`` kinds (read, not imported: the
#: kinds' modules import torch)
EVAL_RESULTS_FILE = "results.json"
POLICY_FILE = "policy.json"
#: the trial user attribute naming its slot (``alpha0``, ``alpha1``, ``0``, ``1``, …)
SLOT_ATTR = "cotrainctl_slot"
#: the two baselines, as (slot, α, number)
BASELINES = (("alpha0", 0.0, 1), ("alpha1", 1.0, 2))
#: random proposals before TPE models the history; a search is a handful of trials, so TPE
#: must take over early (Optuna's default of 10 would make a 6-trial search purely random)
STARTUP_TRIALS = 3
ALPHA_RANGE = (0.0, 1.0)
STUDY_PATTERN = r"^[A-Za-z0-9][A-Za-z0-9_.-]*$"


# -- params ---------------------------------------------------------------------------------------
class SearchParams(TaskParams, SearchSettings):
    """What both kinds share: the search's trials and sampler seed (re-seeded per slot,
    :func:`trial_seed`), and ``study``, the Optuna study's name (one per searched cell; the
    planner derives it)."""

    study: str = Field(pattern=STUDY_PATTERN, max_length=200)


class AskParams(SearchParams):
    """One batch: propose slots ``first`` … ``first + size − 1``."""

    batch: int = Field(ge=0, le=1_000)
    first: int = Field(ge=0, le=1_000)
    size: int = Field(ge=1, le=1_000)


class AlphaSearchParams(SearchParams):
    """The search's end: tell the last batch, pick the best trial."""


# -- outcomes -------------------------------------------------------------------------------------
@dataclass(frozen=True)
class TrialOutcome:
    """One finished trial of a search, as ``history.json`` and ``alpha_search.json`` list it."""

    number: int
    alpha: float
    objective: float
    n_trials: int
    action_mse: float | None
    best_checkpoint: int | str
    slot: str = ""
    fixed: bool = False
    policy_task: str = ""
    eval_task: str = ""
    #: the published folder of the trial's policy (the ``train`` task's output)
    policy_path: str = ""

    def summary(self) -> dict[str, Any]:
        """The trial as the task summary lists it."""
        return {"alpha": self.alpha, "objective": self.objective, "n_trials": self.n_trials,
                "fixed": self.fixed}

    @classmethod
    def from_dict(cls, data: Mapping[str, Any]) -> TrialOutcome:
        names = {f.name for f in fields(cls)}
        return cls(**{k: v for k, v in data.items() if k in names})


def best_outcome(outcomes: list[TrialOutcome]) -> TrialOutcome:
    """The trial with the highest objective; ties go to the lower action MSE, then the earlier.

    Raises:
        ValueError: if ``outcomes`` is empty.
    """
    if not outcomes:
        raise ValueError("best_outcome needs at least one finished trial, got none")

    def key(outcome: TrialOutcome) -> tuple[float, float, int]:
        mse = outcome.action_mse if outcome.action_mse is not None else math.inf
        return (-outcome.objective, mse, outcome.number)

    return min(outcomes, key=key)


def trial_seed(seed: int, slot: int) -> int:
    """The sampler seed used to propose searched slot ``slot`` of a search seeded with ``seed``."""
    return (seed * 1_000_003 + slot) % (2**32)


def slot_number(slot: str) -> int:
    """The trial number of a slot: baselines 1 and 2, searched slot k is k + 3."""
    for name, _, number in BASELINES:
        if slot == name:
            return number
    return int(slot) + len(BASELINES) + 1


def asked_alpha(ask_dir: Path, index: int) -> float:
    """α of slot ``index`` (0-based, within the batch) of a published ``alpha_ask`` output;
    what a ``train`` task with ``alpha_from: "ask:<index>"`` trains at."""
    path = Path(ask_dir) / ASKED_FILE
    try:
        alphas = json.loads(path.read_text())["alphas"]
    except (OSError, ValueError, KeyError, TypeError):
        raise TaskError(f"{path}: no alphas (is it an alpha_ask task's output?)") from None
    if not 0 <= index < len(alphas):
        raise TaskError(f"{path}: slot {index} asked, the batch has {len(alphas)} "
                        f"(slots 0–{len(alphas) - 1})")
    return float(alphas[index])


def _outcome(ctx: TaskContext, slot: str, alpha: float, fixed: bool) -> TrialOutcome:
    """A trial's outcome from its ``eval`` (``eval_<slot>``) and ``train`` (``policy_<slot>``)
    inputs."""
    evaluation, policy = ctx.input(f"eval_{slot}"), ctx.input(f"policy_{slot}")
    try:
        results = json.loads((evaluation.path / EVAL_RESULTS_FILE).read_text())
        trained = json.loads((policy.path / POLICY_FILE).read_text())
        best = results["best_checkpoint"]
        objective = float(results["success_rate"])
        n_trials = int(results["n_trials"])
    except (OSError, ValueError, KeyError, TypeError) as error:
        raise TaskError(f"input 'eval_{slot}' / 'policy_{slot}' of task {ctx.task_id}: "
                        f"not an evaluated policy ({error})") from None
    mse = trained.get("metrics", {}).get(str(best), {}).get("action_mse")
    return TrialOutcome(number=slot_number(slot), alpha=alpha, objective=objective,
                        n_trials=n_trials, action_mse=float(mse) if mse is not None else None,
                        best_checkpoint=best, slot=slot, fixed=fixed,
                        policy_task=policy.task_id, eval_task=evaluation.task_id,
                        policy_path=str(policy.path))


def _finished(ctx: TaskContext) -> tuple[list[TrialOutcome], list[TrialOutcome]]:
    """(told before, new): the previous ask's history and the batch it asked, or (first
    ask) nothing and the two baselines."""
    if "prev" not in ctx.inputs:
        missing = [r for s, _, _ in BASELINES for r in (f"eval_{s}", f"policy_{s}")
                   if r not in ctx.inputs]
        if missing:
            raise TaskError(f"task {ctx.task_id} needs input(s) {', '.join(missing)}; got "
                            f"{', '.join(sorted(ctx.inputs)) or 'none'}")
        return [], [_outcome(ctx, slot, alpha, True) for slot, alpha, _ in BASELINES]
    prev = ctx.input("prev").path
    try:
        history = [TrialOutcome.from_dict(t)
                   for t in json.loads((prev / HISTORY_FILE).read_text())]
        asked = json.loads((prev / ASKED_FILE).read_text())
    except (OSError, ValueError, KeyError, TypeError) as error:
        raise TaskError(f"input 'prev' {prev}: not an alpha_ask output ({error})") from None
    batch = [_outcome(ctx, str(slot), float(alpha), False)
             for slot, alpha in zip(asked["slots"], asked["alphas"], strict=True)]
    return history, batch


# -- the study ------------------------------------------------------------------------------------
def store_url(ctx: TaskContext) -> str:
    """The URL of the store the task runs for (:func:`cotrainctl.store.studies.store_url_of`)."""
    url = store_url_of(ctx.workdir)
    if url is None:
        raise TaskError(f"task {ctx.task_id}: cannot tell which store it runs for (its workdir "
                        f"{ctx.workdir} is not in a folder store); set {STORE_URL_ENV} to the "
                        "store's URL")
    return url


def _distribution() -> Any:
    import optuna

    return optuna.distributions.FloatDistribution(*ALPHA_RANGE)


def _by_slot(study: Any) -> dict[str, Any]:
    found: dict[str, Any] = {}
    for trial in study.get_trials(deepcopy=False):
        slot = trial.user_attrs.get(SLOT_ATTR)
        if slot is not None:
            found.setdefault(str(slot), trial)
    return found


def tell(study: Any, outcomes: list[TrialOutcome]) -> int:
    """Make the study hold every outcome as a complete trial, once; return how many it lacked.

    A running trial of the slot is told its value; a slot the study has no trial for (a fixed
    baseline, or a study that lost a trial) is added as a complete trial.
    """
    import optuna
    from optuna.trial import TrialState

    existing = _by_slot(study)
    added = 0
    for outcome in outcomes:
        attrs = {"number": outcome.number, "n_trials": outcome.n_trials,
                 "action_mse": outcome.action_mse, "fixed": outcome.fixed,
                 "policy_task": outcome.policy_task, "eval_task": outcome.eval_task}
        trial = existing.get(outcome.slot)
        if trial is not None and trial.state == TrialState.COMPLETE:
            continue
        if trial is not None and trial.state == TrialState.RUNNING:
            running = optuna.trial.Trial(study, trial._trial_id)  # the id FrozenTrial keeps
            for key, value in attrs.items():
                running.set_user_attr(key, value)
            study.tell(running, outcome.objective)
        else:
            study.add_trial(optuna.trial.create_trial(
                params={"alpha": outcome.alpha}, distributions={"alpha": _distribution()},
                value=outcome.objective, user_attrs={SLOT_ATTR: outcome.slot, **attrs}))
        added += 1
    return added


def ask(study: Any, params: AskParams) -> list[float]:
    """α of slots ``first`` … ``first + size − 1``: the trial a slot already has, else a new
    one proposed by a TPE sampler seeded from ``seed`` and the slot."""
    import optuna
    from optuna.trial import TrialState

    for trial in study.get_trials(deepcopy=False, states=(TrialState.RUNNING,)):
        if SLOT_ATTR not in trial.user_attrs:  # created, then the ask stopped: nothing to keep
            study.tell(trial.number, state=TrialState.FAIL)
    existing = _by_slot(study)
    alphas = []
    for slot in range(params.first, params.first + params.size):
        trial = existing.get(str(slot))
        if trial is not None and trial.state in (TrialState.RUNNING, TrialState.COMPLETE):
            alphas.append(float(trial.params["alpha"]))
            continue
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", optuna.exceptions.ExperimentalWarning)
            study.sampler = optuna.samplers.TPESampler(
                seed=trial_seed(params.seed, slot),
                n_startup_trials=min(STARTUP_TRIALS, params.trials + len(BASELINES)),
                constant_liar=True)
        new = study.ask({"alpha": _distribution()})
        new.set_user_attr(SLOT_ATTR, str(slot))
        alphas.append(float(new.params["alpha"]))
    return alphas


def _write_json(path: Path, data: Any) -> None:
    atomic_write_json(path, data, indent=1)


def _record(ctx: TaskContext, outcomes: list[TrialOutcome]) -> None:
    for outcome in outcomes:
        ctx.metric("objective", outcome.objective, step=outcome.number)
        ctx.record("alpha_search", key=outcome.slot,
                   data={"alpha": outcome.alpha, "objective": outcome.objective,
                         "n_trials": outcome.n_trials, "fixed": outcome.fixed})


# -- the kinds ------------------------------------------------------------------------------------
class _StudyTask(TaskKind):
    """What the study's bookkeeping kinds share: one light slot, one unit of work."""

    slot = Resources(cpus=1, memory_gb=1.0, time_min=10)

    def estimate(self, params: TaskParams, inputs: Mapping[str, Mapping[str, Any]],
                 ) -> WorkEstimate:
        return WorkEstimate(units=1, prior_s=5.0)


class AlphaAskTask(_StudyTask):
    """Tell the study what finished, ask the next batch of α values."""

    name = "alpha_ask"
    version = 1
    Params = AskParams

    def run(self, params: TaskParams, ctx: TaskContext) -> TaskResult:
        p = self.params_of(params)
        earlier, new = _finished(ctx)
        finished = earlier + new
        ctx.progress(0, p.size, batch=p.batch, phase="tell")
        url = store_url(ctx)
        with open_study(url, p.study) as study:
            tell(study, finished)
            alphas = ask(study, p)
        slots = list(range(p.first, p.first + p.size))
        _write_json(ctx.output_dir / HISTORY_FILE, [asdict(o) for o in finished])
        _write_json(ctx.output_dir / ASKED_FILE,
                    {"study": p.study, "batch": p.batch, "slots": slots, "alphas": alphas})
        _record(ctx, new)
        ctx.progress(p.size, p.size, batch=p.batch, alphas=alphas)
        return TaskResult({"study_name": p.study, "batch": p.batch, "slots": slots,
                           "alphas": alphas, "told": len(finished)})


class AlphaSearchTask(_StudyTask):
    """Tell the study the last batch, pick the best trial, write the search's summary."""

    name = "alpha_search"
    #: 2: planned as ask / train / eval tasks (was one task training every trial itself)
    version = 2
    Params = AlphaSearchParams
    produces = frozenset({ANALYSIS})

    def run(self, params: TaskParams, ctx: TaskContext) -> TaskResult:
        p = self.params_of(params)
        if "prev" not in ctx.inputs:
            raise TaskError(f"alpha_search task {ctx.task_id} needs input 'prev' (the last "
                            f"alpha_ask); got {', '.join(sorted(ctx.inputs)) or 'none'}")
        earlier, new = _finished(ctx)
        outcomes = earlier + new
        url = store_url(ctx)
        with open_study(url, p.study) as study:
            tell(study, outcomes)
        best = best_outcome(outcomes)
        reference = {"task_id": best.policy_task, "kind": "train", "path": best.policy_path,
                     "eval_task_id": best.eval_task, "alpha": best.alpha,
                     "objective": best.objective, "number": best.number, "slot": best.slot}
        details = {"study_name": p.study, "storage": display_url(study_storage_url(url)),
                   "trials": [asdict(o) for o in outcomes], "best": asdict(best)}
        _write_json(ctx.output_dir / BEST_POLICY_FILE, reference)
        _write_json(ctx.output_dir / SUMMARY_FILE, details)
        _record(ctx, new)
        ctx.progress(len(outcomes), len(outcomes), alpha=best.alpha, best=best.objective)
        return TaskResult({"trials": [o.summary() for o in outcomes],
                           "best_alpha": best.alpha, "best_objective": best.objective,
                           "best_policy": best.policy_task, "study_name": p.study})
