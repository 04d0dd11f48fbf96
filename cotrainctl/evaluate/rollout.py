"""Receding-horizon rollouts, one trial at a time or K environments in parallel.

A policy predicts a chunk of actions from the last ``n_obs_steps`` observations; the
environment executes ``n_action_steps`` of them, starting at index ``n_obs_steps − 1`` (the
action aligned with the newest observation, as in diffusion_policy), then the policy predicts
again. A trial ends at success, at an environment failure (e.g. the slider left the table) or at
the time limit.

With ``n_envs = K > 1`` the environments live in K worker processes
(:mod:`cotrainctl.evaluate.vector`: spawned, single-threaded, images through shared memory)
that step while this process runs the policy for the trials whose observation is already back:
simulation and inference overlap. Sequential and vectorized runs share the per-trial logic
(:class:`TrialRunner`) and each trial draws its sampling noise from its own generator (seeded
by the evaluation seed and the trial), so the outcomes do not depend on K or on timing. An
environment whose ``step`` takes ``render=`` (``PushTEnv``) renders only the steps whose
observation the policy will see (the last ``n_obs_steps`` of a chunk; every step of a video
trial).
"""

from __future__ import annotations

import math
import sys
from collections import deque
from collections.abc import Callable, Iterator, Sequence
from contextlib import contextmanager
from dataclasses import dataclass
from typing import Any

import numpy as np

from cotrainctl.evaluate.criteria import normalized_error, timeout_reason
from cotrainctl.evaluate.protocol import (
    OBS_KEYS,
    Env,
    EnvFactory,
    Policy,
    RolloutConfig,
    TrialAwarePolicy,
    TrialResult,
    VideoFrame,
)
from cotrainctl.evaluate.vector import (
    EnvWorker,
    RolloutWorkerError,
    available_cores,
    start_workers,
    wait_any,
)

__all__ = ["RolloutEngine", "RolloutWorkerError", "TrialRunner", "TrialSpec",
           "initial_condition_values", "run_trials", "trials_per_hour"]


@dataclass(frozen=True)
class TrialSpec:
    """One trial to run: its index in the evaluation set and its initial condition."""

    trial: int
    initial_condition: Any


class TrialRunner:
    """Runs trials in one environment: keeps the observation history, clock and results."""

    def __init__(self, env: Env, config: RolloutConfig, n_obs_steps: int) -> None:
        if n_obs_steps < 1:
            raise ValueError(f"n_obs_steps must be >= 1, got {n_obs_steps}")
        self.env = env
        self.config = config
        self.n_obs_steps = n_obs_steps
        self._spec: TrialSpec | None = None
        #: the env can leave a step's images out (``step(action, render=False)``): only the
        #: observations the policy will see next are rendered
        self._render_on_demand = _accepts_render_flag(env)

    def start(self, spec: TrialSpec) -> dict[str, np.ndarray]:
        """Reset the environment to the trial's initial condition; the stacked first observation."""
        record_video = spec.trial in self.config.video_trials
        self._goal_overhead = self._render_goal(spec.initial_condition) if record_video else None
        obs = self.env.reset(spec.initial_condition)
        self._spec = spec
        self._history: deque[dict[str, np.ndarray]] = deque([obs] * self.n_obs_steps,
                                                            maxlen=self.n_obs_steps)
        self._steps = 0
        self._behaviour: list[float] = []
        self._initial_errors: tuple[float, float] | None = None
        self._frames: list[VideoFrame] = []
        self._record_video = record_video
        return self.stacked_obs()

    def _render_goal(self, initial_condition: Any) -> np.ndarray | None:
        """The overhead view with the slider at the goal and the pusher at its start.

        Rendered by resetting the environment to that pose before the trial's own reset, which
        re-randomizes everything from the trial's initial condition, so the trial is unchanged.
        Needs an initial condition with a ``slider_pose`` field (``cotrainctl.sim``'s).
        """
        if not hasattr(initial_condition, "slider_pose"):
            return None
        from dataclasses import replace

        goal = tuple(float(v) for v in np.ravel(self.env.goal))
        obs = self.env.reset(replace(initial_condition, slider_pose=goal))
        image = obs.get("overhead_camera")
        return None if image is None else np.asarray(image).copy()

    def stacked_obs(self) -> dict[str, np.ndarray]:
        """The last ``n_obs_steps`` observations, stacked along a new first axis."""
        keys = [key for key in OBS_KEYS if key in self._history[0]]  # no images when not rendering
        return {key: np.stack([np.asarray(o[key]) for o in self._history]) for key in keys}

    def execute(self, actions: np.ndarray) -> TrialResult | dict[str, np.ndarray]:
        """Execute a chunk of actions; the result if the trial ended, else the new stacked obs."""
        if self._spec is None:
            raise RuntimeError("execute() called before start()")
        actions = np.asarray(actions, dtype=np.float64).reshape(-1, 2)
        observed_from = len(actions) - self.n_obs_steps  # these steps end up in the history
        for index, action in enumerate(actions):
            if self._render_on_demand:
                obs, info = self.env.step(action,
                                          render=self._record_video or index >= observed_from)
            else:
                obs, info = self.env.step(action)
            self._steps += 1
            self._history.append(obs)
            self._sample_behaviour(info)
            if self._record_video:
                self._frames.append(_video_frame(obs, info))
            ended = self._ended(info)
            if ended is not None:
                return ended
        return self.stacked_obs()

    def _sample_behaviour(self, info: Any) -> None:
        position_error, angle_error = float(info.position_error_m), float(info.angle_error_rad)
        if self._initial_errors is None:
            self._initial_errors = (position_error, angle_error)
        while len(self._behaviour) / self.config.behaviour_hz <= float(info.time_s) + 1e-9:
            self._behaviour.append(normalized_error(position_error, angle_error,
                                                    *self._initial_errors))

    def _ended(self, info: Any) -> TrialResult | None:
        if info.success:
            return self._result(info, success=True, reason=None)
        if info.done and info.failure_reason:
            return self._result(info, success=False, reason=str(info.failure_reason))
        if float(info.time_s) >= self.config.time_limit_s - 1e-9 or info.done:
            reason = timeout_reason(float(info.position_error_m), float(info.angle_error_rad))
            return self._result(info, success=False, reason=reason)
        return None

    def _result(self, info: Any, *, success: bool, reason: str | None) -> TrialResult:
        assert self._spec is not None  # set by start(); execute() checks it
        result = TrialResult(
            trial=self._spec.trial,
            initial_condition=initial_condition_values(self._spec.initial_condition),
            success=success, failure_reason=reason,
            position_error_m=float(info.position_error_m),
            angle_error_rad=float(info.angle_error_rad),
            duration_s=float(info.time_s), steps=self._steps,
            behaviour=list(self._behaviour), frames=self._frames,
            goal_overhead=self._goal_overhead)
        self._spec = None
        return result


def _accepts_render_flag(env: Any) -> bool:
    """Whether ``env.step`` takes ``render=`` (``cotrainctl.sim.PushTEnv`` does)."""
    import inspect

    try:
        return "render" in inspect.signature(env.step).parameters
    except (TypeError, ValueError):  # a builtin or an object without a signature
        return False


def initial_condition_values(initial_condition: Any) -> Any:
    """A JSON-ready description of an initial condition (for records and results).

    A :class:`cotrainctl.sim.InitialCondition` (any dataclass) becomes a dict of its fields with
    lists for tuples; an array-like becomes a flat list of floats.
    """
    if hasattr(initial_condition, "__dataclass_fields__"):
        from dataclasses import asdict

        return {key: (list(value) if isinstance(value, tuple | list | np.ndarray) else value)
                for key, value in asdict(initial_condition).items()}
    return [float(v) for v in np.ravel(np.asarray(initial_condition, dtype=float))]


def _video_frame(obs: dict[str, np.ndarray], info: Any) -> VideoFrame:
    if "overhead_camera" not in obs:
        raise ValueError("video trials need camera images: build the environment with render=True")
    return VideoFrame(overhead=np.asarray(obs["overhead_camera"]).copy(),
                      wrist=np.asarray(obs["wrist_camera"]).copy(),
                      slider_pose=_floats3(info.slider_pose), pusher_xy=_floats2(info.pusher_xy))


def _floats3(values: Any) -> tuple[float, float, float]:
    x, y, theta = (float(v) for v in np.ravel(values)[:3])
    return x, y, theta


def _floats2(values: Any) -> tuple[float, float]:
    x, y = (float(v) for v in np.ravel(values)[:2])
    return x, y


# -- slots: where a trial runs (this process or a worker process) ---------------------------------

class _LocalSlot:
    """A TrialRunner in this process; ``send`` does the work, ``receive`` returns it."""

    def __init__(self, runner: TrialRunner) -> None:
        self.runner = runner
        self._reply: Any = None

    def send(self, command: str, payload: Any) -> None:
        self._reply = getattr(self.runner, command)(payload)

    def receive(self) -> Any:
        reply, self._reply = self._reply, None
        return reply

    def close(self) -> None:
        self.runner.env.close()


# -- the rollout loop -----------------------------------------------------------------------------

class RolloutEngine:
    """Runs trials of one policy in ``n_envs`` environments, overlapping simulation and inference.

    With ``n_envs = 1`` the environment lives in this process. With more, each lives in a worker
    process (:mod:`cotrainctl.evaluate.vector`); the loop here infers for whichever trials have a
    new observation while the other workers are still stepping, so the policy's denoiser and the
    simulation run at the same time. A policy that sets ``accepts_generator_list`` gets every
    waiting trial in one batched call (one noise generator per row); any other policy is called
    once per trial with that trial's generator, which is exactly what a sequential run does.
    Either way a trial's outcome does not depend on ``n_envs`` or on timing.

    The environments are created once and reused for every :meth:`run`; close the engine (or use
    it as a context manager) to stop the worker processes.

    Args:
        env_factory: builds one environment (picklable: it is sent to the workers).
        config: how trials are run.
        n_envs: environments stepping in parallel.
        n_obs_steps: the observation horizon of the policies to be run.
        inference_threads: torch threads of this process during :meth:`run` when ``n_envs`` >
            1 (default: the cores left over by the workers, at least 1); with one environment
            torch's setting is left alone.
    """

    def __init__(self, env_factory: EnvFactory, config: RolloutConfig, *, n_envs: int = 1,
                 n_obs_steps: int = 2, inference_threads: int | None = None) -> None:
        if n_envs < 1:
            raise ValueError(f"n_envs must be >= 1, got {n_envs}")
        if inference_threads is not None and inference_threads < 1:
            raise ValueError(f"inference_threads must be >= 1, got {inference_threads}")
        if n_obs_steps < 1:
            raise ValueError(f"n_obs_steps must be >= 1, got {n_obs_steps}")
        self.config = config
        self.n_obs_steps = n_obs_steps
        self.inference_threads = (None if n_envs == 1 else inference_threads
                                  or max(1, available_cores() - n_envs))
        self._slots: list[_LocalSlot | EnvWorker] = []
        if n_envs == 1:
            self._slots.append(_LocalSlot(TrialRunner(env_factory(), config, n_obs_steps)))
        else:
            self._slots.extend(start_workers(n_envs, env_factory, config, n_obs_steps))

    def __enter__(self) -> RolloutEngine:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    @property
    def n_envs(self) -> int:
        """How many environments step in parallel."""
        return len(self._slots)

    @property
    def worker_pids(self) -> list[int]:
        """The process ids of the environment workers (none with one environment)."""
        return [slot.pid for slot in self._slots
                if isinstance(slot, EnvWorker) and slot.pid is not None]

    def run(self, policy: Policy, trials: Sequence[TrialSpec],
            on_result: Callable[[TrialResult], None] | None = None) -> list[TrialResult]:
        """Run ``trials`` with ``policy``; results in the order of ``trials``.

        ``on_result`` is called as trials finish (with several environments, not necessarily
        in trial order). A run that fails (a worker died, the policy or ``on_result`` raised, an
        interrupt) closes the engine: its workers may be in the middle of a command.
        """
        if policy.n_obs_steps != self.n_obs_steps:
            raise ValueError(f"policy.n_obs_steps is {policy.n_obs_steps} but the engine was "
                             f"built for {self.n_obs_steps}")
        if not self._slots:
            raise RuntimeError("the rollout engine is closed")
        loop = _Loop(self, policy, trials, on_result)
        try:
            with _torch_threads(self.inference_threads):
                loop.run()
        except BaseException:
            self.close()
            raise
        return [loop.results[spec.trial] for spec in trials]

    def _infer(self, policy: Policy, rows: Sequence[_Row]) -> list[np.ndarray]:
        """One policy call for ``rows``; the action chunk each of them executes next."""
        batch = {key: np.stack([row.obs[key] for row in rows]) for key in rows[0].obs}
        if isinstance(policy, TrialAwarePolicy):
            policy.assign_rows([row.trial for row in rows], [row.steps for row in rows])
        with _inference_mode():
            actions = policy.predict_action(batch, cfg_weight=self.config.cfg_weight,
                                            generator=self._generator_for(policy, rows))
        actions = _to_numpy(actions)
        expected = (len(rows), self.n_obs_steps - 1 + policy.n_action_steps)
        if actions.ndim != 3 or actions.shape[0] != expected[0] or actions.shape[1] < expected[1]:
            raise ValueError(f"predict_action returned shape {tuple(actions.shape)}; expected "
                             f"({expected[0]}, >= {expected[1]}, 2)")
        start = self.n_obs_steps - 1
        chunk = actions[:, start:start + policy.n_action_steps]
        return [chunk[i] for i in range(len(rows))]

    @staticmethod
    def _generator_for(policy: Policy, rows: Sequence[_Row]) -> Any:
        """The sampling generator(s) of one call: each trial's own, seeded by eval seed and trial.

        A policy that sets ``accepts_generator_list`` gets one per row; any other policy is only
        ever called with one row (see :func:`_batch_size`).
        """
        if getattr(policy, "accepts_generator_list", False):
            return [row.generator for row in rows]
        if len(rows) != 1:
            raise AssertionError("a policy without accepts_generator_list got a batch")
        return rows[0].generator

    def close(self) -> None:
        """Stop the worker processes and close the environments."""
        slots, self._slots = self._slots, []
        for slot in slots:
            slot.close()


class _Loop:
    """One :meth:`RolloutEngine.run`: which slot holds which trial, and who waits for what.

    A slot is *busy* while its environment works on a command (a reset or an action chunk) and
    *ready* once its new observation waits for the policy. Replies are taken as they come; each
    round infers for the ready slots (all of them for a batching policy, the longest-waiting one
    otherwise) and hands the chunks out, so workers never wait for a batch to fill up.
    """

    def __init__(self, engine: RolloutEngine, policy: Policy, trials: Sequence[TrialSpec],
                 on_result: Callable[[TrialResult], None] | None) -> None:
        self.engine = engine
        self.policy = policy
        self.slots = engine._slots
        self.pending = deque(trials)
        self.on_result = on_result
        self.results: dict[int, TrialResult] = {}
        self.rows: dict[int, _Row] = {}
        self.busy: set[int] = set()
        self.ready: deque[int] = deque()
        self.batch = _batch_size(policy, len(self.slots))

    def run(self) -> None:
        for index in range(len(self.slots)):
            self._start_next(index)
        while self.busy or self.ready:
            for index in self._replies(block=not self.ready):
                self._take_reply(index)
            if self.ready:
                self._infer_and_send()

    def _start_next(self, index: int) -> None:
        if not self.pending:
            return
        spec = self.pending.popleft()
        self.rows[index] = _Row(spec.trial, {}, _trial_generator(self.engine.config.seed,
                                                                 spec.trial))
        self.slots[index].send("start", spec)
        self.busy.add(index)

    def _replies(self, *, block: bool) -> list[int]:
        """Busy slots whose reply can be read now (waiting for one when ``block``)."""
        local = [i for i in sorted(self.busy) if isinstance(self.slots[i], _LocalSlot)]
        if local:
            return local
        remote = {i: self.slots[i] for i in self.busy}
        if not remote:
            return []
        return wait_any(remote, timeout=None if block else 0)  # type: ignore[arg-type]

    def _take_reply(self, index: int) -> None:
        self.busy.discard(index)
        reply = self.slots[index].receive()
        if isinstance(reply, TrialResult):
            self.results[reply.trial] = reply
            del self.rows[index]
            if self.on_result is not None:
                self.on_result(reply)
            self._start_next(index)
        else:
            self.rows[index].obs = reply
            self.ready.append(index)

    def _infer_and_send(self) -> None:
        indices = [self.ready.popleft() for _ in range(min(self.batch, len(self.ready)))]
        rows = [self.rows[i] for i in indices]
        chunks = self.engine._infer(self.policy, rows)
        for index, row, chunk in zip(indices, rows, chunks, strict=True):
            row.steps += self.policy.n_action_steps
            self.slots[index].send("execute", chunk)
            self.busy.add(index)


def _batch_size(policy: Policy, n_envs: int) -> int:
    """How many trials one policy call may serve: all for a batching policy, else one.

    Batching needs one noise generator per row (``accepts_generator_list``); a policy that draws
    a batch's noise from one generator would make a trial's samples depend on which other
    trials happen to share its call.
    """
    return n_envs if getattr(policy, "accepts_generator_list", False) else 1


@contextmanager
def _torch_threads(threads: int | None) -> Iterator[None]:
    """Set torch's thread count for the duration (if torch is in use and ``threads`` is set)."""
    torch = sys.modules.get("torch")
    if threads is None or torch is None:
        yield
        return
    previous = torch.get_num_threads()
    torch.set_num_threads(threads)
    try:
        yield
    finally:
        torch.set_num_threads(previous)


@contextmanager
def _inference_mode() -> Iterator[None]:
    """``torch.inference_mode`` for a policy call, if torch is in use: no autograd bookkeeping
    (version counters, views), the same numbers; about 4 % of a tiny policy's batch-1 call."""
    torch = sys.modules.get("torch")
    if torch is None:
        yield
        return
    with torch.inference_mode():
        yield


@dataclass
class _Row:
    trial: int
    obs: dict[str, np.ndarray]
    generator: Any
    steps: int = 0


def _trial_generator(seed: int, trial: int) -> Any:
    """A torch generator for the sampling noise of one trial, independent of the batch."""
    return _seeded_generator([int(seed), int(trial)])


def _seeded_generator(key: Sequence[int]) -> Any:
    import torch

    state = np.random.SeedSequence([int(v) for v in key]).generate_state(2, dtype=np.uint32)
    generator = torch.Generator()
    generator.manual_seed(int(state[0]) << 32 | int(state[1]))
    return generator


def _to_numpy(actions: Any) -> np.ndarray:
    if hasattr(actions, "detach"):
        actions = actions.detach().cpu().numpy()
    return np.asarray(actions, dtype=np.float64)


def run_trials(policy: Policy, env_factory: EnvFactory, trials: Sequence[TrialSpec],
               config: RolloutConfig, *, n_envs: int = 1,
               on_result: Callable[[TrialResult], None] | None = None) -> list[TrialResult]:
    """Run ``trials`` with ``policy`` in ``n_envs`` fresh environments; results in trial order."""
    with RolloutEngine(env_factory, config, n_envs=n_envs,
                       n_obs_steps=policy.n_obs_steps) as engine:
        return engine.run(policy, trials, on_result)


def trials_per_hour(results: Sequence[TrialResult], wall_s: float) -> float:
    """Throughput of a run: finished trials per hour of wall time."""
    return math.inf if wall_s <= 0 else 3600.0 * len(results) / wall_s
