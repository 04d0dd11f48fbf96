"""The input of every analysis and of the report: plain records of one sweep's finished work.

These dataclasses are the contract between whoever reads the store and the analyses. They hold
plain Python values and numpy arrays only, so a notebook can build them by hand, and they
round-trip through JSON with :meth:`SweepResults.to_dict` / :meth:`SweepResults.from_dict`.

A policy's cell is a :class:`~cotrainctl.settings.coords.CellCoords` (α, |D_T|, |D_S|, the
strategy, the seed, the shifts, the sweep's axes…); the policy itself adds whether it is a
finetuned one (``finetune``: None, ``"sim_only"`` or ``"cotrain"``) and its shift variant
(``variant``, e.g. ``"no_visual_gap"``).
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from cotrainctl.settings.coords import CellCoords

FINETUNE_MODES = (None, "sim_only", "cotrain")
STRATEGY_ALIASES = {
    "vanilla": "vanilla",
    "onehot": "one_hot",
    "one_hot": "one_hot",
    "one-hot": "one_hot",
    "cfg": "cfg",
    "mmd": "mmd",
    "adversarial": "adversarial",
    "adv": "adversarial",
}


#: Offline metrics recorded beside ``test_loss`` and ``action_mse`` (window SEs and the
#: stand-still baseline); each has a scalar field and a ``<name>_curve`` field on
#: :class:`PolicyResult`, absent (None / empty) in stores written before they were recorded.
EXTRA_OFFLINE_METRICS = ("test_loss_se", "action_mse_se", "stand_still_mse", "stand_still_mse_se")


def normalize_strategy(name: str | None) -> str:
    """The canonical strategy name (``one-hot`` → ``one_hot``); unknown names pass through."""
    if name is None:
        return "vanilla"
    return STRATEGY_ALIASES.get(str(name).lower(), str(name).lower())


def _float_or_none(value: Any) -> float | None:
    return None if value is None else float(value)


def _int_or_none(value: Any) -> int | None:
    return None if value is None else int(value)


def _curve(value: Mapping[Any, Any] | None) -> dict[int, float]:
    """A per-checkpoint curve keyed by step (JSON turns the keys into strings)."""
    return {int(step): float(v) for step, v in (value or {}).items()}


@dataclass
class RolloutVideo:
    """One recorded trial of an evaluation: its outcome and the video file the eval wrote.

    Attributes:
        checkpoint: The checkpoint as the eval names it (a step, or ``latest``).
        trial: Trial index within the evaluation set.
        success: Whether the trial succeeded.
        path: The video file (a GIF: both cameras and a top-down panel, one frame per step).
        failure_reason: Why it failed (``timeout``, ``missed_goal``, ``off_table``), None on success.
        position_error_m: Slider position error to the goal when the trial ended.
        angle_error_rad: Slider orientation error to the goal when the trial ended.
        track: Per-frame success-criteria distances, where the eval recorded them:
            ``position_error_m``, ``angle_error_rad`` and ``home_error_m`` (pusher to its home),
            one value per video frame; empty otherwise.
    """

    checkpoint: str
    trial: int
    success: bool
    path: str
    failure_reason: str | None = None
    position_error_m: float | None = None
    angle_error_rad: float | None = None
    track: dict[str, list[float]] = field(default_factory=dict)

    def to_dict(self) -> dict[str, Any]:
        return dict(vars(self))

    @classmethod
    def from_dict(cls, data: Mapping[str, Any]) -> RolloutVideo:
        return cls(
            checkpoint=str(data["checkpoint"]),
            trial=int(data["trial"]),
            success=bool(data["success"]),
            path=str(data["path"]),
            failure_reason=data.get("failure_reason"),
            position_error_m=_float_or_none(data.get("position_error_m")),
            angle_error_rad=_float_or_none(data.get("angle_error_rad")),
            track={str(k): [float(x) for x in v] for k, v in (data.get("track") or {}).items()},
        )


@dataclass
class PolicyResult:
    """One evaluated policy (a train or finetune task and one eval task of it).

    Attributes:
        policy_id: Id of the train/finetune task.
        eval_id: Id of the eval task.
        coords: The cell the policy was trained in (:class:`CellCoords`).
        n_trials: Trials evaluated at the best checkpoint.
        n_success: Successful trials among them.
        real: True when the trials are operator-judged real-world trials.
        best_checkpoint: Training step of the checkpoint the numbers refer to.
        failure_reasons: Reason → count over the failed trials.
        test_loss: Denoising loss on the held-out target data at the chosen checkpoint.
        action_mse: MSE of fully denoised actions on the held-out target data.
        test_loss_curve: Step → test loss for every checkpoint.
        action_mse_curve: Step → action MSE for every checkpoint.
        test_loss_se: Standard error of the test loss's mean over the held-out target test
            windows (the window SE), at the chosen checkpoint; None when not recorded (older
            stores). It ignores the variance between training seeds.
        action_mse_se: The window SE of the action MSE at the chosen checkpoint.
        stand_still_mse: Action MSE (m², whole chunk) of the trivial baseline "the pusher stays
            where it is" on the same test windows (the same for every policy sharing a test
            set), at the chosen checkpoint; None when not recorded.
        stand_still_mse_se: Its window SE.
        test_loss_se_curve: Step → window SE of the test loss, for every checkpoint.
        action_mse_se_curve: Step → window SE of the action MSE.
        stand_still_mse_curve: Step → stand-still action MSE.
        stand_still_mse_se_curve: Step → window SE of the stand-still action MSE.
        behaviour_curves: Per-trial arrays of the normalized slider error over time.
        training: Where the policy was trained, as its training task recorded it: ``device``
            (``"cpu"``, ``"cuda:0"``) and ``torch_threads``; empty when not recorded.
        train_loss_curve: Step → training loss (the mean over the ``log_every`` steps up to
            it); empty when not recorded.
        per_checkpoint: Checkpoint → ``{"n": trials, "successes": …}`` for every checkpoint the
            evaluation ran (checkpoint names as :attr:`best_checkpoint`'s, ``"latest"`` as its
            step); empty when only the best checkpoint is known.
        train_params: The training task's parameters (preset, steps, batch size, …); empty
            when not known.
        eval_params: The evaluation task's parameters (trials, pruning, environment, …).
        videos: Recorded trials of the best checkpoint whose video is on disk.
    """

    policy_id: str
    eval_id: str
    coords: CellCoords
    n_trials: int
    n_success: int
    real: bool = False
    best_checkpoint: int | None = None
    failure_reasons: dict[str, int] = field(default_factory=dict)
    test_loss: float | None = None
    action_mse: float | None = None
    test_loss_curve: dict[int, float] = field(default_factory=dict)
    action_mse_curve: dict[int, float] = field(default_factory=dict)
    behaviour_curves: list[np.ndarray] = field(default_factory=list)
    training: dict[str, Any] = field(default_factory=dict)
    test_loss_se: float | None = None
    action_mse_se: float | None = None
    stand_still_mse: float | None = None
    stand_still_mse_se: float | None = None
    test_loss_se_curve: dict[int, float] = field(default_factory=dict)
    action_mse_se_curve: dict[int, float] = field(default_factory=dict)
    stand_still_mse_curve: dict[int, float] = field(default_factory=dict)
    stand_still_mse_se_curve: dict[int, float] = field(default_factory=dict)
    train_loss_curve: dict[int, float] = field(default_factory=dict)
    per_checkpoint: dict[str, dict[str, int]] = field(default_factory=dict)
    train_params: dict[str, Any] = field(default_factory=dict)
    eval_params: dict[str, Any] = field(default_factory=dict)
    videos: list[RolloutVideo] = field(default_factory=list)
    #: None for a trained policy; ``"sim_only"`` or ``"cotrain"`` for a finetuned one
    finetune: str | None = None
    #: the shift variant of the cell's sim data (``"no_visual_gap"``…), None without one
    variant: str | None = None

    def __post_init__(self) -> None:
        if self.n_trials < 0 or not 0 <= self.n_success <= max(self.n_trials, 0):
            raise ValueError(
                f"policy {self.policy_id}: n_success must be in [0, n_trials], got "
                f"n_success={self.n_success}, n_trials={self.n_trials}"
            )
        if self.finetune not in FINETUNE_MODES:
            raise ValueError(
                f"policy {self.policy_id}: finetune must be one of "
                f"{FINETUNE_MODES}, got {self.finetune!r}"
            )

    # -- cell accessors -------------------------------------------------------------------------
    @property
    def success_rate(self) -> float:
        """Fraction of successful trials (NaN without trials)."""
        return self.n_success / self.n_trials if self.n_trials else math.nan

    @property
    def se(self) -> float:
        """Standard error sqrt(p(1-p)/n) of the success rate (NaN without trials)."""
        if not self.n_trials:
            return math.nan
        p = self.success_rate
        return math.sqrt(p * (1.0 - p) / self.n_trials)

    @property
    def alpha(self) -> float:
        return self.coords.alpha

    @property
    def alpha_label(self) -> str:
        return self.coords.alpha_text

    @property
    def natural_alpha(self) -> float | None:
        return self.coords.natural_alpha

    @property
    def target_demos(self) -> int | None:
        return self.coords.target_demos

    @property
    def sim_demos(self) -> int | None:
        return self.coords.sim_demos

    @property
    def strategy(self) -> str:
        return normalize_strategy(self.coords.strategy)

    @property
    def policy_class(self) -> str:
        """The policy class trained (``diffusion`` unless the train params name another)."""
        return str(self.train_params.get("policy_class") or "diffusion")

    @property
    def seed(self) -> int:
        return self.coords.seed

    @property
    def cfg_weight(self) -> float | None:
        return self.coords.cfg_weight

    @property
    def loss_weight(self) -> float | None:
        return self.coords.loss_weight

    @property
    def sim_shifts(self) -> dict[str, Any]:
        return dict(self.coords.sim_shifts)

    @property
    def target_shifts(self) -> dict[str, Any]:
        return dict(self.coords.target_shifts)

    @property
    def is_target_only(self) -> bool:
        """Trained on target data alone (α = 1 or no sim data)."""
        return self.alpha >= 1.0 or not self.sim_demos

    @property
    def is_sim_only(self) -> bool:
        """Trained on sim data alone (α = 0 or no target data)."""
        return self.alpha <= 0.0 or not self.target_demos

    def to_dict(self) -> dict[str, Any]:
        """A JSON-serialisable dict (arrays become lists)."""
        return {
            "policy_id": self.policy_id,
            "eval_id": self.eval_id,
            "coords": self.coords.to_json(),
            "finetune": self.finetune,
            "variant": self.variant,
            "n_trials": self.n_trials,
            "n_success": self.n_success,
            "real": self.real,
            "best_checkpoint": self.best_checkpoint,
            "failure_reasons": self.failure_reasons,
            "test_loss": self.test_loss,
            "action_mse": self.action_mse,
            "test_loss_curve": self.test_loss_curve,
            "action_mse_curve": self.action_mse_curve,
            "behaviour_curves": [np.asarray(c).tolist() for c in self.behaviour_curves],
            "training": dict(self.training),
            **{name: getattr(self, name) for name in EXTRA_OFFLINE_METRICS},
            **{f"{name}_curve": getattr(self, f"{name}_curve") for name in EXTRA_OFFLINE_METRICS},
            "train_loss_curve": self.train_loss_curve,
            "per_checkpoint": self.per_checkpoint,
            "train_params": dict(self.train_params),
            "eval_params": dict(self.eval_params),
            "videos": [v.to_dict() for v in self.videos],
        }

    @classmethod
    def from_dict(cls, data: Mapping[str, Any]) -> PolicyResult:
        """The inverse of :meth:`to_dict`."""
        return cls(
            policy_id=str(data["policy_id"]),
            eval_id=str(data["eval_id"]),
            coords=CellCoords.from_json(data["coords"]),
            finetune=data.get("finetune"),
            variant=data.get("variant"),
            n_trials=int(data["n_trials"]),
            n_success=int(data["n_success"]),
            real=bool(data.get("real", False)),
            best_checkpoint=_int_or_none(data.get("best_checkpoint")),
            failure_reasons={
                str(k): int(v) for k, v in (data.get("failure_reasons") or {}).items()
            },
            test_loss=_float_or_none(data.get("test_loss")),
            action_mse=_float_or_none(data.get("action_mse")),
            test_loss_curve=_curve(data.get("test_loss_curve")),
            action_mse_curve=_curve(data.get("action_mse_curve")),
            behaviour_curves=[np.asarray(c, dtype=float) for c in data.get("behaviour_curves", [])],
            training=dict(data.get("training") or {}),
            test_loss_se=_float_or_none(data.get("test_loss_se")),
            action_mse_se=_float_or_none(data.get("action_mse_se")),
            stand_still_mse=_float_or_none(data.get("stand_still_mse")),
            stand_still_mse_se=_float_or_none(data.get("stand_still_mse_se")),
            test_loss_se_curve=_curve(data.get("test_loss_se_curve")),
            action_mse_se_curve=_curve(data.get("action_mse_se_curve")),
            stand_still_mse_curve=_curve(data.get("stand_still_mse_curve")),
            stand_still_mse_se_curve=_curve(data.get("stand_still_mse_se_curve")),
            train_loss_curve=_curve(data.get("train_loss_curve")),
            per_checkpoint={
                str(k): {"n": int(v["n"]), "successes": int(v["successes"])}
                for k, v in (data.get("per_checkpoint") or {}).items()
            },
            train_params=dict(data.get("train_params") or {}),
            eval_params=dict(data.get("eval_params") or {}),
            videos=[RolloutVideo.from_dict(v) for v in data.get("videos", [])],
        )


@dataclass
class ProbeResult:
    """Held-out accuracy of one binary sim-vs-target probe on one policy's features.

    Attributes:
        policy_id: The probed policy.
        location: Where the features come from: ``"obs_embedding"`` or ``"final_activation"``.
        accuracy: Held-out classification accuracy in [0, 1].
        n_train: Training examples of the probe.
        n_test: Held-out examples.
    """

    policy_id: str
    location: str
    accuracy: float
    n_train: int
    n_test: int

    def to_dict(self) -> dict[str, Any]:
        return dict(vars(self))

    @classmethod
    def from_dict(cls, data: Mapping[str, Any]) -> ProbeResult:
        return cls(
            policy_id=str(data["policy_id"]),
            location=str(data["location"]),
            accuracy=float(data["accuracy"]),
            n_train=int(data["n_train"]),
            n_test=int(data["n_test"]),
        )


@dataclass
class KnnResult:
    """kNN attribution of one rollout's predicted action chunks to D_T vs D_S.

    Attributes:
        policy_id: The policy rolled out.
        env: Where it was rolled out: ``"target"`` (or ``"real"``) or ``"sim"``.
        k: Neighbours per chunk.
        tau: Weight of the observation-embedding distance.
        action_chunks: (n_chunks, horizon, 2) predicted pusher positions, world frame.
        target_share: (n_chunks,) fraction of each chunk's k neighbours that come from D_T.
    """

    policy_id: str
    env: str
    k: int
    tau: float
    action_chunks: np.ndarray
    target_share: np.ndarray

    def __post_init__(self) -> None:
        self.action_chunks = np.asarray(self.action_chunks, dtype=float)
        self.target_share = np.asarray(self.target_share, dtype=float)
        if self.action_chunks.ndim != 3 or self.action_chunks.shape[-1] != 2:
            raise ValueError(
                f"knn {self.policy_id}: action_chunks must have shape (n, horizon, 2), "
                f"got {self.action_chunks.shape}"
            )
        if self.target_share.shape != self.action_chunks.shape[:1]:
            raise ValueError(
                f"knn {self.policy_id}: target_share must have shape ({len(self.action_chunks)},), "
                f"got {self.target_share.shape}"
            )

    def to_dict(self) -> dict[str, Any]:
        return {
            "policy_id": self.policy_id,
            "env": self.env,
            "k": self.k,
            "tau": self.tau,
            "action_chunks": self.action_chunks.tolist(),
            "target_share": self.target_share.tolist(),
        }

    @classmethod
    def from_dict(cls, data: Mapping[str, Any]) -> KnnResult:
        return cls(
            policy_id=str(data["policy_id"]),
            env=str(data["env"]),
            k=int(data["k"]),
            tau=float(data["tau"]),
            action_chunks=np.asarray(data["action_chunks"], dtype=float),
            target_share=np.asarray(data["target_share"], dtype=float),
        )


@dataclass
class AlphaSearchTrial:
    """One trial of an α search: the α tried and the objective (success rate) it reached."""

    alpha: float
    objective: float
    n_trials: int | None = None


@dataclass
class AlphaSearchResult:
    """An Optuna α search for one (|D_T|, |D_S|) cell.

    Attributes:
        target_demos: |D_T| of the cell (None for an imported dataset of unknown size).
        sim_demos: |D_S| of the cell (the same).
        trials: The finished trials, in the order they ran.
        study_name: Name of the Optuna study, for reference.
    """

    target_demos: int | None
    sim_demos: int | None
    trials: list[AlphaSearchTrial]
    study_name: str = ""

    @property
    def best(self) -> AlphaSearchTrial | None:
        """The trial with the highest objective (the first one on ties), None without trials."""
        if not self.trials:
            return None
        return max(self.trials, key=lambda t: t.objective)

    def to_dict(self) -> dict[str, Any]:
        return {
            "target_demos": self.target_demos,
            "sim_demos": self.sim_demos,
            "study_name": self.study_name,
            "trials": [vars(t) for t in self.trials],
        }

    @classmethod
    def from_dict(cls, data: Mapping[str, Any]) -> AlphaSearchResult:
        return cls(
            target_demos=_int_or_none(data.get("target_demos")),
            sim_demos=_int_or_none(data.get("sim_demos")),
            study_name=str(data.get("study_name", "")),
            trials=[
                AlphaSearchTrial(
                    alpha=float(t["alpha"]),
                    objective=float(t["objective"]),
                    n_trials=_int_or_none(t.get("n_trials")),
                )
                for t in data.get("trials", [])
            ],
        )


@dataclass
class SweepResults:
    """Everything the report shows for one sweep.

    Attributes:
        name: The sweep's name.
        recipe: The recipe as a plain dict (shown in the report's appendix).
        policies: Evaluated policies.
        probes: Binary probe results.
        knn: kNN attribution results.
        alpha_searches: Optuna α searches, one per cell searched.
        dataset_behaviour: Dataset label (e.g. ``"D_T"``, ``"D_S"``) → per-episode arrays of
            the normalized slider error over time, for the behaviour-curve figure.
        behaviour_hz: Samples per second of simulated time of every behaviour curve (dataset
            and rollout curves must share it); None draws the x axis in samples.
        missing: Human-readable notes on unfinished work (``"3 eval tasks not finished"``).
        compute: The sweep's tasks with their attempt seconds (the Compute section).
        tags: The sweep's labels (``cotrainctl tag``).
        note: The sweep's free-text note (plain text, shown escaped).
    """

    name: str
    recipe: dict[str, Any] = field(default_factory=dict)
    policies: list[PolicyResult] = field(default_factory=list)
    probes: list[ProbeResult] = field(default_factory=list)
    knn: list[KnnResult] = field(default_factory=list)
    alpha_searches: list[AlphaSearchResult] = field(default_factory=list)
    dataset_behaviour: dict[str, list[np.ndarray]] = field(default_factory=dict)
    behaviour_hz: float | None = None
    missing: list[str] = field(default_factory=list)
    tags: list[str] = field(default_factory=list)
    note: str = ""
    #: every task of the sweep: id, kind, state, label, params, summary, attempt seconds
    compute: list[dict[str, Any]] = field(default_factory=list)

    def policy(self, policy_id: str) -> PolicyResult | None:
        """The first evaluated policy with this id, or None."""
        return next((p for p in self.policies if p.policy_id == policy_id), None)

    def to_dict(self) -> dict[str, Any]:
        """A JSON-serialisable dict."""
        return {
            "name": self.name,
            "recipe": self.recipe,
            "policies": [p.to_dict() for p in self.policies],
            "probes": [p.to_dict() for p in self.probes],
            "knn": [k.to_dict() for k in self.knn],
            "alpha_searches": [a.to_dict() for a in self.alpha_searches],
            "dataset_behaviour": {
                label: [np.asarray(c).tolist() for c in curves]
                for label, curves in self.dataset_behaviour.items()
            },
            "behaviour_hz": self.behaviour_hz,
            "missing": list(self.missing),
        }

    @classmethod
    def from_dict(cls, data: Mapping[str, Any]) -> SweepResults:
        """The inverse of :meth:`to_dict`."""
        return cls(
            name=str(data["name"]),
            recipe=dict(data.get("recipe") or {}),
            policies=[PolicyResult.from_dict(p) for p in data.get("policies", [])],
            probes=[ProbeResult.from_dict(p) for p in data.get("probes", [])],
            knn=[KnnResult.from_dict(k) for k in data.get("knn", [])],
            alpha_searches=[AlphaSearchResult.from_dict(a) for a in data.get("alpha_searches", [])],
            dataset_behaviour={
                str(label): [np.asarray(c, dtype=float) for c in curves]
                for label, curves in (data.get("dataset_behaviour") or {}).items()
            },
            behaviour_hz=_float_or_none(data.get("behaviour_hz")),
            missing=[str(m) for m in data.get("missing", [])],
        )


# -- flat rows ------------------------------------------------------------------------------------
#: The leading columns of :func:`results_rows`: identity, the cell's coordinates, metrics.
RESULT_ID_COLUMNS = ("sweep", "policy_id", "eval_id", "eval", "checkpoint", "step", "is_best")
RESULT_CELL_COLUMNS = (
    "target_demos",
    "sim_demos",
    "alpha",
    "alpha_label",
    "natural_alpha",
    "strategy",
    "seed",
    "finetune",
    "cfg_weight",
    "loss_weight",
    "variant",
    "preset",
    "steps",
    "observations",
    "eval_env",
)
RESULT_METRIC_COLUMNS = (
    "n_success",
    "n_trials",
    "success_rate",
    "se",
    "action_mse",
    "action_mse_se",
    "test_loss",
    "test_loss_se",
)
#: Prefixes of the columns flattened from a cell's dicts and its tasks' parameters.
NESTED_PREFIXES = {
    "axes": "axis.",
    "sim_shifts": "sim_shift.",
    "target_shifts": "target_shift.",
    "eval_shifts": "eval_shift.",
}


def _plain(value: Any) -> Any:
    """A scalar for a table cell: lists, tuples and dicts become compact JSON text."""
    if isinstance(value, (list, tuple, dict)):
        import json

        return json.dumps(value, sort_keys=True, separators=(",", ":"))
    if isinstance(value, float) and math.isnan(value):
        return None
    return value


def _checkpoint_order(name: str) -> tuple[int, int, str]:
    return (0, int(name), "") if name.isdigit() else (1, 0, name)


def _rate_and_se(successes: int, n: int) -> tuple[float | None, float | None]:
    if not n:
        return None, None
    p = successes / n
    return p, math.sqrt(p * (1.0 - p) / n)


def _policy_rows(sweep: str, policy: PolicyResult) -> list[dict[str, Any]]:
    """The rows of one evaluated policy: one per checkpoint the evaluation ran."""
    coords = policy.coords
    base: dict[str, Any] = {
        "target_demos": policy.target_demos,
        "sim_demos": policy.sim_demos,
        "alpha": policy.alpha,
        "alpha_label": policy.alpha_label,
        "natural_alpha": policy.natural_alpha,
        "strategy": policy.strategy,
        "seed": policy.seed,
        "finetune": policy.finetune,
        "cfg_weight": policy.cfg_weight,
        "loss_weight": policy.loss_weight,
        "variant": policy.variant,
        "preset": policy.train_params.get("preset"),
        "steps": policy.train_params.get("steps"),
        "observations": policy.train_params.get("observations"),
        "eval_env": coords.eval_env or policy.eval_params.get("env"),
    }
    for key, prefix in NESTED_PREFIXES.items():
        for name, value in sorted(getattr(coords, key).items()):
            base[f"{prefix}{name}"] = _plain(value)
    for prefix, params in (("train.", policy.train_params), ("eval.", policy.eval_params)):
        for name, value in sorted(params.items()):
            base[f"{prefix}{name}"] = _plain(value)
    best = None if policy.best_checkpoint is None else str(policy.best_checkpoint)
    table = dict(policy.per_checkpoint)
    if not table:
        table = {best or "none": {"n": policy.n_trials, "successes": policy.n_success}}
    rows = []
    for checkpoint in sorted(table, key=_checkpoint_order):
        entry = table[checkpoint]
        step = int(checkpoint) if checkpoint.isdigit() else None
        rate, se = _rate_and_se(int(entry["successes"]), int(entry["n"]))

        def at(curve: dict[int, float], step: int | None = step) -> float | None:
            return None if step is None else curve.get(step)

        rows.append(
            {
                "sweep": sweep,
                "policy_id": policy.policy_id,
                "eval_id": policy.eval_id,
                "eval": "real" if policy.real else "sim",
                "checkpoint": checkpoint,
                "step": step,
                "is_best": checkpoint == best if best is not None else len(table) == 1,
                **base,
                "n_success": int(entry["successes"]),
                "n_trials": int(entry["n"]),
                "success_rate": rate,
                "se": se,
                "action_mse": at(policy.action_mse_curve),
                "action_mse_se": at(policy.action_mse_se_curve),
                "test_loss": at(policy.test_loss_curve),
                "test_loss_se": at(policy.test_loss_se_curve),
            }
        )
    return rows


def results_columns(rows: list[dict[str, Any]]) -> list[str]:
    """Every column of ``rows`` in a stable order: identity, cell, metrics, then the flattened
    dicts and task parameters sorted by name."""
    leading = [*RESULT_ID_COLUMNS, *RESULT_CELL_COLUMNS, *RESULT_METRIC_COLUMNS]
    rest = sorted({key for row in rows for key in row} - set(leading))
    return leading + rest


def results_rows(results: SweepResults) -> list[dict[str, Any]]:
    """A study as one flat table: a row per (policy, checkpoint, evaluation).

    Each row holds the cell's parameters (α, |D_T|, |D_S|, strategy, seed, preset, steps, …;
    the sweep's axes as ``axis.<name>``, shifts as ``sim_shift.<name>`` …, every training and
    evaluation parameter as ``train.<name>`` / ``eval.<name>``) and the metrics of that
    checkpoint: successes, trials, success rate and its SE, and the training task's offline
    metrics at the checkpoint's step (action MSE, test loss, their window SEs). Lists and dicts
    are JSON text, absent values None; every row has every column of :func:`results_columns`.

    Args:
        results: The sweep's results.

    Returns:
        The rows, in the order of ``results.policies`` and by checkpoint step.
    """
    rows = [row for policy in results.policies for row in _policy_rows(results.name, policy)]
    columns = results_columns(rows)
    return [{column: row.get(column) for column in columns} for row in rows]
