"""Evaluate every checkpoint of a policy on the same trials, prune in rounds, pick the best.

:func:`evaluate_checkpoints` is the loop the ``eval`` task runs, usable on its own: checkpoints
face the trials of the evaluation set in rounds; after each round but the last, Bayesian pruning
(:mod:`cotrainctl.evaluate.pruning`) drops the checkpoints that are unlikely to be the best.
Trials already finished (``done``, e.g. read back from a trial log after an interruption) are
not run again, and since pruning is a pure function of the counts, a resumed evaluation takes
the same decisions as an uninterrupted one.
"""

from __future__ import annotations

import json
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from cotrainctl.evaluate.protocol import EnvFactory, Policy, RolloutConfig, TrialResult
from cotrainctl.evaluate.pruning import (
    CheckpointStats,
    PruneDecision,
    best_checkpoint,
    prune,
)
from cotrainctl.evaluate.rollout import RolloutEngine, TrialSpec

CHECKPOINTS_DIR = "checkpoints"
LATEST_NAMES = ("latest",)


@dataclass
class SelectionResult:
    """What an evaluation of several checkpoints found."""

    #: checkpoint → trial index → the trial's JSON record
    trials: dict[str, dict[int, dict[str, Any]]]
    pruning: list[PruneDecision]
    #: checkpoints that took part in the last round
    finalists: list[str]
    best: str = field(init=False)

    def __post_init__(self) -> None:
        self.best = best_checkpoint({name: self.stats(name) for name in self.finalists})

    def stats(self, checkpoint: str) -> CheckpointStats:
        """Successes and trials of one checkpoint."""
        rows = self.trials.get(checkpoint, {}).values()
        return CheckpointStats(sum(bool(r["success"]) for r in rows), len(rows))

    def per_checkpoint(self) -> dict[str, dict[str, Any]]:
        """n, successes, rate, se and whether it was pruned, for every checkpoint."""
        dropped = {name: d.round_index for d in self.pruning for name in d.dropped}
        table = {}
        for name in self.trials:
            stats = self.stats(name)
            table[name] = {"n": stats.trials, "successes": stats.successes,
                           "rate": stats.rate, "se": stats.se,
                           "pruned_after_round": dropped.get(name)}
        return table


class TrialLog:
    """Per-trial results in a JSON-lines file, appended as trials finish (the resume point)."""

    def __init__(self, path: Path | str) -> None:
        self.path = Path(path)

    def load(self) -> dict[str, dict[int, dict[str, Any]]]:
        """Finished trials by checkpoint and trial index; a torn last line is ignored."""
        done: dict[str, dict[int, dict[str, Any]]] = {}
        if not self.path.exists():
            return done
        for line in self.path.read_text().splitlines():
            try:
                row = json.loads(line)
            except json.JSONDecodeError:
                continue  # the line being written when the process was killed
            done.setdefault(str(row["checkpoint"]), {})[int(row["trial"])] = row
        return done

    def append(self, row: Mapping[str, Any]) -> None:
        """Add one finished trial (flushed and fsynced before returning)."""
        import os

        self.path.parent.mkdir(parents=True, exist_ok=True)
        with open(self.path, "a") as fh:
            fh.write(json.dumps(dict(row), separators=(",", ":")) + "\n")
            fh.flush()
            os.fsync(fh.fileno())


def evaluate_checkpoints(
    policies: Mapping[str, Callable[[], Policy]],
    env_factory: EnvFactory,
    specs: Sequence[TrialSpec],
    config: RolloutConfig,
    *,
    boundaries: Sequence[int],
    bayesian: bool = True,
    n_envs: int = 1,
    done: Mapping[str, Mapping[int, Mapping[str, Any]]] | None = None,
    on_result: Callable[[str, TrialResult], None] | None = None,
    on_prune: Callable[[PruneDecision], None] | None = None,
) -> SelectionResult:
    """Run the trials of every checkpoint round by round, pruning between rounds.

    Args:
        policies: checkpoint name → a function that loads its policy (called only when the
            checkpoint still has trials to run).
        env_factory: builds one environment (sent to worker processes when ``n_envs`` > 1).
        specs: the evaluation set, trial ``i`` at index ``i``.
        config: rollout settings.
        boundaries: cumulative trial counts at the end of each round (the last is the total).
        bayesian: prune between rounds; without it every checkpoint runs every trial.
        n_envs: environments stepping in parallel.
        done: trials finished earlier, as ``TrialResult.to_json()`` dicts (they are not rerun).
        on_result: called with (checkpoint, result) when a trial finishes.
        on_prune: called with each pruning decision.

    Returns:
        Every trial record, the pruning log, the finalists and the best checkpoint.
    """
    if not policies:
        raise ValueError("evaluate_checkpoints needs at least one checkpoint, got none")
    if not boundaries or boundaries[-1] > len(specs) or list(boundaries) != sorted(set(boundaries)):
        raise ValueError(f"boundaries must increase and end at most at {len(specs)} trials, got "
                         f"{list(boundaries)}")
    trials: dict[str, dict[int, dict[str, Any]]] = {
        name: {int(k): dict(v) for k, v in (done or {}).get(name, {}).items()} for name in policies}
    active = list(policies)
    pruning: list[PruneDecision] = []
    engine: RolloutEngine | None = None
    try:
        for round_index, end in enumerate(boundaries):
            for name in active:
                todo = [spec for spec in specs[:end] if spec.trial not in trials[name]]
                if not todo:
                    continue
                policy = policies[name]()
                if engine is None:
                    engine = RolloutEngine(env_factory, config, n_envs=n_envs,
                                           n_obs_steps=policy.n_obs_steps)

                def record(result: TrialResult, name: str = name) -> None:
                    trials[name][result.trial] = result.to_json()
                    if on_result is not None:
                        on_result(name, result)

                engine.run(policy, todo, on_result=record)
            if bayesian and round_index < len(boundaries) - 1 and len(active) > 1:
                counts = {name: _stats(trials[name], end) for name in active}
                decision = prune(counts, round_index=round_index)
                pruning.append(decision)
                if on_prune is not None:
                    on_prune(decision)
                active = decision.kept
    finally:
        if engine is not None:
            engine.close()
    return SelectionResult(trials=trials, pruning=pruning, finalists=active)


def _stats(rows: Mapping[int, Mapping[str, Any]], end: int) -> CheckpointStats:
    within = [bool(row["success"]) for trial, row in rows.items() if trial < end]
    return CheckpointStats(sum(within), len(within))


def discover_checkpoints(path: Path | str, which: str = "all") -> dict[str, Path]:
    """The checkpoint folders of a training output (or a single checkpoint folder).

    A training output holds ``checkpoints/<step>/`` folders (and ``checkpoints/latest/`` or a
    ``LATEST`` pointer); a checkpoint folder holds ``config.json`` and ``policy.safetensors``.

    Args:
        path: a train/finetune output folder, its ``checkpoints`` folder, or one checkpoint.
        which: ``all`` (every step, in step order) or ``latest`` (the last step only).

    Returns:
        Checkpoint name (the step, as a string) → folder.

    Raises:
        ValueError: when ``which`` is unknown or no checkpoint is found.
    """
    if which not in ("all", "latest"):
        raise ValueError(f"checkpoints must be 'all' or 'latest', got {which!r}")
    path = Path(path)
    if _is_checkpoint(path):
        return {_checkpoint_name(path): path}
    root = path / CHECKPOINTS_DIR if (path / CHECKPOINTS_DIR).is_dir() else path
    steps = sorted((p for p in root.iterdir() if p.is_dir() and p.name.isdigit()
                    and _is_checkpoint(p)), key=lambda p: int(p.name)) if root.is_dir() else []
    if not steps:
        latest = [root / name for name in LATEST_NAMES if _is_checkpoint(root / name)]
        if latest:
            return {_checkpoint_name(latest[0]): latest[0]}
        raise ValueError(f"no checkpoints under {path}: expected checkpoints/<step>/ folders "
                         f"with config.json and policy.safetensors")
    if which == "latest":
        return {steps[-1].name: steps[-1]}
    return {p.name: p for p in steps}


def _is_checkpoint(path: Path) -> bool:
    return (path / "config.json").is_file() and (path / "policy.safetensors").is_file()


def _checkpoint_name(path: Path) -> str:
    info = path / "checkpoint.json"
    if info.is_file():
        step = json.loads(info.read_text()).get("step")
        if step is not None:
            return str(int(step))
    return path.name
