"""Evaluation: rollouts (vectorized), success criteria, initial-condition sets, checkpoint pruning.

The public API, re-exported here; importing this package imports neither torch nor Drake:

* rollouts — :class:`RolloutEngine`, :func:`run_trials`, :class:`TrialSpec`,
  :class:`RolloutConfig`, :class:`TrialResult`, the :class:`Policy` and :class:`Env` protocols,
  scripted controllers (:class:`HoldPolicy`, :class:`ReplayPolicy`, :class:`WaypointPolicy`);
* environments — :class:`SimEnvFactory`;
* initial conditions — :func:`evaluation_initial_conditions`, :func:`named_initial_conditions`;
* checkpoint selection — :func:`evaluate_checkpoints`, :func:`discover_checkpoints`,
  :func:`prune`, :func:`round_boundaries`, :func:`prob_greater`, :func:`standard_error`;
* real-world results — :mod:`cotrainctl.evaluate.real`; bundles — :mod:`cotrainctl.evaluate.export`.
"""

from cotrainctl.evaluate.envs import SimEnvFactory
from cotrainctl.evaluate.initial_conditions import (
    evaluation_initial_conditions,
    evaluation_seed,
    named_initial_conditions,
)
from cotrainctl.evaluate.protocol import Env, Policy, RolloutConfig, TrialResult
from cotrainctl.evaluate.pruning import (
    CheckpointStats,
    PruneDecision,
    best_checkpoint,
    prob_greater,
    prune,
    round_boundaries,
    standard_error,
)
from cotrainctl.evaluate.rollout import RolloutEngine, TrialSpec, run_trials
from cotrainctl.evaluate.scripted import HoldPolicy, ReplayPolicy, WaypointPolicy
from cotrainctl.evaluate.selection import (
    SelectionResult,
    TrialLog,
    discover_checkpoints,
    evaluate_checkpoints,
)

__all__ = [
    "CheckpointStats",
    "Env",
    "HoldPolicy",
    "Policy",
    "PruneDecision",
    "ReplayPolicy",
    "RolloutConfig",
    "RolloutEngine",
    "SelectionResult",
    "SimEnvFactory",
    "TrialLog",
    "TrialResult",
    "TrialSpec",
    "WaypointPolicy",
    "best_checkpoint",
    "discover_checkpoints",
    "evaluate_checkpoints",
    "evaluation_initial_conditions",
    "evaluation_seed",
    "named_initial_conditions",
    "prob_greater",
    "prune",
    "round_boundaries",
    "run_trials",
    "standard_error",
]
