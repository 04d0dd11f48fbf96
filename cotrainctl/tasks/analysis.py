"""The ``probe`` and ``knn`` kinds: analyses that need a trained policy.

Both take the latest checkpoint of a ``train`` (or ``finetune``) output as input role
``policy`` and the datasets it was trained on as roles ``target`` and ``sim``.

``probe`` (the paper's Table II) draws ``samples_per_domain`` training windows from each dataset,
computes the policy's observation embedding and the U-Net's final activation (at the last DDIM
step, target domain code) for each, and fits a logistic-regression probe of sim vs target on
each feature; the held-out accuracy says how separable the two domains are at that location.

``knn`` (the paper's Fig. 12) rolls the policy out in the target and the sim environment and
records, at every inference, the predicted action chunk and the observation embedding g(O).
For each chunk it finds the k nearest training windows of D_T ∪ D_S under
‖A₁−A₂‖ + τ‖g(O₁)−g(O₂)‖ and reports the share that comes from D_T. Actions are compared in the
policy's normalized action space ([-1, 1] per axis), the space it denoises in, so that τ weighs
two quantities of the same order; the chunks are reported in world units. Without a ``sim``
input (a policy trained on target data only) the training set is D_T alone.

Rollouts of each environment are cached in the workdir, so a resumed ``knn`` task does not roll
out again; both kinds are deterministic for their params.
"""

from __future__ import annotations

import json
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from typing import Annotated, Any

import numpy as np
from pydantic import Field

from cotrainctl.errors import TaskError
from cotrainctl.settings.evaluation import DEFAULT_TIME_LIMIT_S
from cotrainctl.tasks.base import (
    ANALYSIS,
    Resources,
    TaskContext,
    TaskKind,
    TaskParams,
    TaskResult,
    device_gpus,
)
from cotrainctl.tasks.dataset_view import open_dataset

PROBES_FILE = "probes.json"
KNN_FILE = "knn.json"
#: label of a target example in the probes (sim examples are 0), as in ``analysis.probes``
TARGET_LABEL = 1
DATASET_ROLES: tuple[str, ...] = ("target", "sim")
#: environments the ``knn`` kind rolls out in, in order
ROLLOUT_ENVS: tuple[str, ...] = ("target", "sim")
#: query × training distances computed at once (bounds the memory of large D_S to ≈1 GB)
DISTANCE_BLOCK = 20_000_000
#: decimals of the action chunks in the summary (10 µm; keeps knn.json modest)
CHUNK_DECIMALS = 5


class ProbeParams(TaskParams):
    """Params of the sim-vs-target probes of one policy."""

    seed: int = Field(0, ge=0, le=2**31 - 1)
    samples_per_domain: int = Field(512, ge=2, le=10_000_000)
    test_fraction: float = Field(0.25, gt=0.0, lt=1.0, allow_inf_nan=False)
    l2: float = Field(1e-3, ge=0.0, le=1e6, allow_inf_nan=False)
    batch_size: int = Field(64, ge=1, le=65_536)
    device: str = "cpu"


class KnnParams(TaskParams):
    """Params of the kNN attribution of one policy's rollouts."""

    k: int = Field(3, ge=1, le=10_000)
    tau: float = Field(1.0, ge=0.0, le=1e6, allow_inf_nan=False)
    rollouts: int = Field(10, ge=1, le=1_000_000)
    time_limit_s: float = Field(DEFAULT_TIME_LIMIT_S, gt=0.0, le=86_400.0, allow_inf_nan=False)
    image_size: int = Field(96, ge=8, le=1024)
    seed: int = Field(0, ge=0, le=2**31 - 1)
    #: chunks kept per environment (evenly spaced over the rollouts)
    max_chunks: int = Field(200, ge=1, le=1_000_000)
    #: training windows used (evenly spaced over D_T ∪ D_S, keeping their ratio); None: all
    max_train_windows: int | None = Field(None, ge=1, le=10**9)
    batch_size: int = Field(64, ge=1, le=65_536)
    device: str = "cpu"
    #: where the rollouts run: the scenarios the target and sim datasets were generated in
    target_env: str = "target"
    target_shifts: dict[str, Annotated[float, Field(ge=-1e6, le=1e6, allow_inf_nan=False)]
                             | str] = Field(default_factory=dict)
    sim_env: str = "sim"
    sim_shifts: dict[str, Annotated[float, Field(ge=-1e6, le=1e6, allow_inf_nan=False)]
                          | str] = Field(default_factory=dict)

    def scene(self, domain: str) -> tuple[str, dict[str, float | str]]:
        """(scenario, shifts) of the ``target`` or ``sim`` rollouts."""
        if domain == "target":
            return self.target_env, dict(self.target_shifts)
        return self.sim_env, dict(self.sim_shifts)


# -- shared: the policy and its training windows ------------------------------------------------


def _analysis_resources(device: str, time_min: int) -> Resources:
    return Resources(cpus=2, gpus=device_gpus(device), memory_gb=8.0, time_min=time_min)


def load_latest_policy(ctx: TaskContext, device: str) -> Any:
    """The latest checkpoint of the ``policy`` input, in evaluation mode."""
    from cotrainctl.evaluate.selection import discover_checkpoints
    from cotrainctl.train.checkpoint import load_policy

    folders = discover_checkpoints(ctx.input("policy").path, "latest")
    policy = load_policy(next(iter(folders.values())), device)
    return policy.eval()


@dataclass
class DomainWindows:
    """All training windows of one dataset, shaped as the policy's trainer shapes them."""

    role: str
    sampler: Any

    def __len__(self) -> int:
        return len(self.sampler)


def domain_windows(ctx: TaskContext, role: str, policy: Any) -> DomainWindows:
    """The windows of dataset input ``role`` (padding and horizons of the policy's config)."""
    from cotrainctl.data.sequence import SequenceSampler, WindowData
    from cotrainctl.train.trainer import data_keys

    config = policy.config
    data = WindowData.from_dataset(open_dataset(ctx.input(role)), data_keys(config))
    first_k = {key: config.n_obs_steps for key in (*config.cameras, "state", "target")}
    sampler = SequenceSampler(
        data,
        config.horizon,
        pad_before=config.n_obs_steps - 1,
        pad_after=config.n_action_steps - 1,
        first_k=first_k,
    )
    if len(sampler) == 0:
        raise TaskError(f"input '{role}' has no windows of {config.horizon} frames")
    return DomainWindows(role, sampler)


#: called with the number of examples (windows, trials) finished since the last call
Advance = Callable[[int], None]


def window_features(
    policy: Any,
    windows: DomainWindows,
    indices: np.ndarray,
    location: str,
    batch_size: int,
    seed: int = 0,
    on_batch: Advance | None = None,
) -> np.ndarray:
    """Features of the chosen windows at ``location``, ``(len(indices), dim)``.

    Args:
        policy: a :class:`cotrainctl.policy.model.DiffusionPolicy`.
        windows: the dataset's windows.
        indices: which windows.
        location: ``obs_embedding`` (g(O)) or ``final_activation`` (U-Net, last DDIM step).
        batch_size: windows per forward pass.
        seed: seed of the sampling noise behind the final activation.
        on_batch: called with the batch size after each batch (progress).
    """
    import torch

    if location not in ("obs_embedding", "final_activation"):
        raise ValueError(
            f"location must be 'obs_embedding' or 'final_activation', got {location!r}"
        )
    generator = torch.Generator().manual_seed(seed)
    keys = ["state", "target", *policy.config.cameras]
    parts = []
    for start in range(0, len(indices), batch_size):
        obs = windows.sampler.sample(indices[start : start + batch_size], keys)
        if location == "obs_embedding":
            features = policy.encode_observations(obs)
        else:
            features = policy.final_activation(obs, generator=generator)
        parts.append(features.float().cpu().numpy())
        if on_batch is not None:
            on_batch(len(parts[-1]))
    return np.concatenate(parts) if parts else np.zeros((0, 0), np.float32)


def choose_windows(n: int, count: int, seed: int) -> np.ndarray:
    """``min(n, count)`` distinct window indices drawn with ``seed``, sorted."""
    rng = np.random.default_rng(seed)
    return np.sort(rng.choice(n, size=min(n, count), replace=False))


def evenly_spaced(n: int, count: int) -> np.ndarray:
    """``min(n, count)`` indices spread evenly over ``range(n)``, first and last included."""
    if n <= count:
        return np.arange(n)
    return np.unique(np.linspace(0, n - 1, count).round().astype(np.int64))


# -- probe --------------------------------------------------------------------------------------

PROBE_LOCATIONS: tuple[str, ...] = ("obs_embedding", "final_activation")


class ProbeTask(TaskKind):
    """Logistic-regression probes of sim vs target on a policy's features (Table II)."""

    name = "probe"
    version = 2  # 2: held-out episodes instead of held-out windows
    produces = frozenset({ANALYSIS})
    Params = ProbeParams

    def resources(self, params: TaskParams) -> Resources:
        p = self.params_of(params, ProbeParams)
        return _analysis_resources(p.device, time_min=30)

    def run(self, params: TaskParams, ctx: TaskContext) -> TaskResult:
        from cotrainctl.analysis.probes import fit_probe

        p = self.params_of(params, ProbeParams)
        policy = load_latest_policy(ctx, p.device)
        ctx.progress(0, 1, stage="loading datasets")
        windows = {role: domain_windows(ctx, role, policy) for role in DATASET_ROLES}
        chosen = {
            role: choose_windows(len(w), p.samples_per_domain, p.seed + i)
            for i, (role, w) in enumerate(windows.items())
        }
        labels = np.concatenate(
            [np.full(len(chosen[role]), _label(role)) for role in DATASET_ROLES]
        )
        # held-out accuracy on unseen episodes: one group per (dataset, episode)
        groups = np.concatenate(
            [
                i * 1_000_000_000 + windows[role].sampler.episode_of(chosen[role])
                for i, role in enumerate(DATASET_ROLES)
            ]
        )
        counter = ProgressCounter(ctx, len(PROBE_LOCATIONS) * len(labels))
        probes = []
        for location in PROBE_LOCATIONS:
            features = []
            for role in DATASET_ROLES:
                advance = counter.callback(location=location, domain=role)
                features.append(
                    window_features(
                        policy,
                        windows[role],
                        chosen[role],
                        location,
                        p.batch_size,
                        seed=p.seed,
                        on_batch=advance,
                    )
                )
            fit = fit_probe(
                np.concatenate(features),
                labels,
                test_fraction=p.test_fraction,
                l2=p.l2,
                seed=p.seed,
                groups=groups,
            )
            probes.append(
                {
                    "location": location,
                    "accuracy": fit.accuracy,
                    "n_train": fit.n_train,
                    "n_test": fit.n_test,
                }
            )
            ctx.metric(f"probe_accuracy_{location}", fit.accuracy)
        summary = {"probes": probes}
        (ctx.output_dir / PROBES_FILE).write_text(json.dumps(summary, indent=1))
        ctx.progress(counter.total, counter.total)
        return TaskResult(summary)


def _label(role: str) -> int:
    return TARGET_LABEL if role == "target" else 1 - TARGET_LABEL


class ProgressCounter:
    """Counts finished examples across stages and reports them through ``ctx.progress``."""

    def __init__(self, ctx: TaskContext, total: int) -> None:
        self.ctx = ctx
        self.total = total
        self.done = 0

    def advance(self, count: int, **info: Any) -> None:
        """Add ``count`` finished examples and report."""
        self.done += count
        self.ctx.progress(min(self.done, self.total), self.total, **info)

    def callback(self, **info: Any) -> Advance:
        """An :data:`Advance` that reports with ``info``."""
        return lambda count: self.advance(count, **info)


# -- knn ----------------------------------------------------------------------------------------


class RecordingPolicy:
    """Wraps a policy in a rollout: keeps every predicted chunk and its observation embedding."""

    def __init__(self, policy: Any) -> None:
        self.policy = policy
        self.n_obs_steps = policy.n_obs_steps
        self.n_action_steps = policy.n_action_steps
        self.chunks: list[np.ndarray] = []
        self.embeddings: list[np.ndarray] = []

    def predict_action(
        self,
        obs: Mapping[str, np.ndarray],
        *,
        cfg_weight: float | None = None,
        generator: Any = None,
    ) -> np.ndarray:
        """The wrapped policy's chunks ``(B, horizon, 2)``; records them and g(O)."""
        actions = self.policy.predict_action(obs, cfg_weight=cfg_weight, generator=generator)
        self.embeddings.append(self.policy.encode_observations(obs).float().cpu().numpy())
        self.chunks.append(np.asarray(actions, dtype=np.float32))
        return actions

    def recorded(self) -> tuple[np.ndarray, np.ndarray]:
        """(chunks ``(n, horizon, 2)`` in world units, embeddings ``(n, dim)``)."""
        if not self.chunks:
            raise TaskError("the rollouts made no inference; check time_limit_s")
        return np.concatenate(self.chunks), np.concatenate(self.embeddings)


def rollout_chunks(
    policy: Any, env: str, params: KnnParams, on_trial: Advance | None = None
) -> tuple[np.ndarray, np.ndarray]:
    """Roll ``policy`` out ``params.rollouts`` times in domain ``env`` (``target`` or ``sim``,
    in the scenario and shifts its dataset was generated with); its chunks and embeddings.

    The trials are the first ``rollouts`` of the environment's seeded evaluation set;
    ``on_trial`` is called with 1 after each finished trial.
    """
    from cotrainctl.evaluate.envs import SimEnvFactory
    from cotrainctl.evaluate.initial_conditions import evaluation_initial_conditions
    from cotrainctl.evaluate.protocol import RolloutConfig
    from cotrainctl.evaluate.rollout import TrialSpec, run_trials

    recorder = RecordingPolicy(policy)
    scenario, shifts = params.scene(env)
    factory = SimEnvFactory(scenario, shifts, params.image_size, params.time_limit_s)
    trials = [
        TrialSpec(i, ic)
        for i, ic in enumerate(
            evaluation_initial_conditions(scenario, params.seed, params.rollouts, shifts=shifts)
        )
    ]
    config = RolloutConfig(time_limit_s=params.time_limit_s, seed=params.seed)
    run_trials(
        recorder,
        factory,
        trials,
        config,
        on_result=None if on_trial is None else lambda _result: on_trial(1),
    )
    return recorder.recorded()


def _cached_rollout(
    ctx: TaskContext, policy: Any, env: str, params: KnnParams, on_trial: Advance
) -> tuple[np.ndarray, np.ndarray]:
    """Rollouts of ``env``, from the workdir cache when an earlier attempt finished them."""
    cache = ctx.workdir / f"rollouts_{env}.npz"
    if cache.exists():
        on_trial(params.rollouts)
        with np.load(cache) as saved:
            return saved["chunks"], saved["embeddings"]
    chunks, embeddings = rollout_chunks(policy, env, params, on_trial)
    partial = cache.with_suffix(".partial.npz")
    np.savez(partial, chunks=chunks, embeddings=embeddings)
    partial.replace(cache)
    return chunks, embeddings


@dataclass
class TrainingSet:
    """D_T ∪ D_S as the kNN sees it: normalized action windows, embeddings, domain flags."""

    actions: np.ndarray
    embeddings: np.ndarray
    is_target: np.ndarray


def training_indices(windows: list[DomainWindows], max_windows: int | None) -> np.ndarray:
    """Indices into the union of ``windows``: all, or ``max_windows`` evenly spaced."""
    total = sum(len(w) for w in windows)
    return evenly_spaced(total, max_windows or total)


def training_set(
    policy: Any,
    windows: list[DomainWindows],
    keep: np.ndarray,
    batch_size: int,
    on_batch: Advance | None = None,
) -> TrainingSet:
    """The chosen training windows (indices into the union, see :func:`training_indices`)."""
    sizes = [len(w) for w in windows]
    offsets = np.concatenate([[0], np.cumsum(sizes)])
    actions, embeddings, is_target = [], [], []
    for i, domain in enumerate(windows):
        local = keep[(keep >= offsets[i]) & (keep < offsets[i + 1])] - offsets[i]
        if len(local) == 0:
            continue
        raw = domain.sampler.sample(local, ["action"])["action"]
        actions.append(normalize_actions(policy, raw))
        embeddings.append(
            window_features(policy, domain, local, "obs_embedding", batch_size, on_batch=on_batch)
        )
        is_target.append(np.full(len(local), domain.role == "target"))
    return TrainingSet(
        np.concatenate(actions), np.concatenate(embeddings), np.concatenate(is_target)
    )


def normalize_actions(policy: Any, actions: np.ndarray) -> np.ndarray:
    """World-unit actions → the policy's normalized action space."""
    import torch

    tensor = torch.as_tensor(np.asarray(actions, dtype=np.float32)).to(policy.device)
    return policy.norm.normalize("action", tensor).cpu().numpy()


class KnnTask(TaskKind):
    """kNN attribution of a policy's predicted chunks to D_T vs D_S (Fig. 12)."""

    name = "knn"
    version = 1
    produces = frozenset({ANALYSIS})
    Params = KnnParams

    def resources(self, params: TaskParams) -> Resources:
        p = self.params_of(params, KnnParams)
        rollout_min = len(ROLLOUT_ENVS) * p.rollouts * p.time_limit_s / 60.0
        return _analysis_resources(p.device, time_min=max(30, int(rollout_min * 3) + 15))

    def run(self, params: TaskParams, ctx: TaskContext) -> TaskResult:
        from cotrainctl.analysis.knn import knn_target_shares

        p = self.params_of(params, KnnParams)
        policy = load_latest_policy(ctx, p.device)
        if policy.config.image_size != p.image_size:
            raise ValueError(
                f"image_size is {p.image_size} but the policy was trained on "
                f"{policy.config.image_size}-px images; set image_size="
                f"{policy.config.image_size}"
            )
        roles = [role for role in DATASET_ROLES if role in ctx.inputs]
        if "target" not in roles:
            raise TaskError(
                f"task {ctx.task_id} needs input 'target'; got "
                f"{', '.join(sorted(ctx.inputs)) or 'none'}"
            )
        ctx.progress(0, 1, stage="loading datasets")
        windows = [domain_windows(ctx, role, policy) for role in roles]
        keep = training_indices(windows, p.max_train_windows)
        if not p.k <= len(keep):
            raise ValueError(
                f"k is {p.k} but the training set has only {len(keep)} windows; "
                f"choose k <= {len(keep)}"
            )
        # progress counts training windows embedded plus trials rolled out
        counter = ProgressCounter(ctx, len(keep) + len(ROLLOUT_ENVS) * p.rollouts)
        train = training_set(
            policy, windows, keep, p.batch_size, on_batch=counter.callback(stage="training windows")
        )
        rows = []
        for env in ROLLOUT_ENVS:
            chunks, embeddings = _cached_rollout(
                ctx, policy, env, p, counter.callback(stage="rollouts", env=env)
            )
            chosen = evenly_spaced(len(chunks), p.max_chunks)
            shares = knn_target_shares(
                normalize_actions(policy, chunks[chosen]),
                embeddings[chosen],
                train.actions,
                train.embeddings,
                train.is_target,
                k=p.k,
                tau=p.tau,
                batch=max(1, DISTANCE_BLOCK // len(train.is_target)),
            )
            rows.append(
                {
                    "env": env,
                    "k": p.k,
                    "tau": p.tau,
                    "action_chunks": np.round(
                        chunks[chosen].astype(float), CHUNK_DECIMALS
                    ).tolist(),
                    "target_share": [float(s) for s in shares],
                }
            )
            ctx.metric(f"knn_mean_target_share_{env}", float(np.mean(shares)))
        summary = {"knn": rows}
        (ctx.output_dir / KNN_FILE).write_text(json.dumps(summary))
        ctx.progress(counter.total, counter.total)
        return TaskResult(summary)


__all__ = [
    "KnnParams",
    "KnnTask",
    "ProbeParams",
    "ProbeTask",
    "ProgressCounter",
    "RecordingPolicy",
    "rollout_chunks",
    "training_indices",
    "training_set",
    "window_features",
]
