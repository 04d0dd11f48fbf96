"""Receding-horizon rollouts, one trial at a time or K environments in parallel.

A policy predicts a chunk of actions from the last ``n_obs_steps`` observations; the
environment executes ``n_action_steps`` of them, starting at index ``n_obs_steps − 1`` (the
action aligned with the newest observation, as in diffusion_policy), then the policy predicts
again. A trial ends at success, at an environment failure (e.g. the slider left the table) or at
the time limit.

With ``n_envs = K > 1`` the environments live in K worker processes (spawned, so Drake and
rendering state never cross a fork) that step in parallel, and the policy runs one batched
inference per chunk for all running trials. Sequential and vectorized runs share the per-trial
logic (:class:`TrialRunner`), so deterministic controllers give the same outcomes with any K;
stochastic policies get sampling noise seeded per trial (see :meth:`RolloutEngine._generator_for`).
"""

from __future__ import annotations

import math
import multiprocessing as mp
import traceback
from collections import deque
from collections.abc import Callable, Sequence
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


class RolloutWorkerError(RuntimeError):
    """An environment worker process failed; the message carries its traceback."""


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
        for action in np.asarray(actions, dtype=np.float64).reshape(-1, 2):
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


def _worker_main(conn: Any, env_factory: EnvFactory, config: RolloutConfig,
                 n_obs_steps: int) -> None:
    """Entry point of an environment worker: serve start/execute commands until 'close'."""
    env = None
    try:
        env = env_factory()
        runner = TrialRunner(env, config, n_obs_steps)
        conn.send(("ready", None))
        while True:
            command, payload = conn.recv()
            if command == "close":
                break
            conn.send(("ok", getattr(runner, command)(payload)))
    except (EOFError, KeyboardInterrupt):
        pass
    except Exception:  # noqa: BLE001 - the parent re-raises it with the traceback
        conn.send(("error", traceback.format_exc()))
    finally:
        if env is not None:
            env.close()
        conn.close()


class _RemoteSlot:
    """A TrialRunner in a spawned worker process."""

    def __init__(self, context: Any, env_factory: EnvFactory, config: RolloutConfig,
                 n_obs_steps: int) -> None:
        self._conn, child = context.Pipe()
        self._process = context.Process(target=_worker_main,
                                        args=(child, env_factory, config, n_obs_steps),
                                        daemon=True)
        self._process.start()
        child.close()

    def wait_ready(self) -> None:
        self.receive()

    def send(self, command: str, payload: Any) -> None:
        self._conn.send((command, payload))

    def receive(self) -> Any:
        try:
            status, reply = self._conn.recv()
        except EOFError:
            raise RolloutWorkerError(
                f"environment worker (pid {self._process.pid}) exited unexpectedly "
                f"with code {self._process.exitcode}") from None
        if status == "error":
            raise RolloutWorkerError(f"environment worker failed:\n{reply}")
        return reply

    def close(self) -> None:
        try:
            self._conn.send(("close", None))
        except (BrokenPipeError, OSError):
            pass
        self._process.join(timeout=10)
        if self._process.is_alive():
            self._process.terminate()
            self._process.join()
        self._conn.close()


# -- the rollout loop -----------------------------------------------------------------------------

class RolloutEngine:
    """Runs trials of one policy in ``n_envs`` environments with batched inference.

    The environments are created once and reused for every :meth:`run`; close the engine (or use
    it as a context manager) to stop the worker processes.
    """

    def __init__(self, env_factory: EnvFactory, config: RolloutConfig, *, n_envs: int = 1,
                 n_obs_steps: int = 2) -> None:
        if n_envs < 1:
            raise ValueError(f"n_envs must be >= 1, got {n_envs}")
        self.config = config
        self.n_obs_steps = n_obs_steps
        self._slots: list[_LocalSlot | _RemoteSlot] = []
        if n_envs == 1:
            self._slots.append(_LocalSlot(TrialRunner(env_factory(), config, n_obs_steps)))
        else:
            context = mp.get_context("spawn")
            remote = [_RemoteSlot(context, env_factory, config, n_obs_steps)
                      for _ in range(n_envs)]
            self._slots.extend(remote)
            try:
                for slot in remote:
                    slot.wait_ready()
            except BaseException:
                self.close()
                raise

    def __enter__(self) -> RolloutEngine:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    @property
    def n_envs(self) -> int:
        """How many environments step in parallel."""
        return len(self._slots)

    def run(self, policy: Policy, trials: Sequence[TrialSpec],
            on_result: Callable[[TrialResult], None] | None = None) -> list[TrialResult]:
        """Run ``trials`` with ``policy``; results in the order of ``trials``."""
        if policy.n_obs_steps != self.n_obs_steps:
            raise ValueError(f"policy.n_obs_steps is {policy.n_obs_steps} but the engine was "
                             f"built for {self.n_obs_steps}")
        pending = deque(trials)
        active: dict[int, _Row] = {}
        results: dict[int, TrialResult] = {}
        self._start_free(pending, active, range(len(self._slots)))
        while active:
            chunks = self._infer(policy, active)
            for index, chunk in chunks.items():
                self._slots[index].send("execute", chunk)
            freed = []
            for index in chunks:
                reply = self._slots[index].receive()
                if isinstance(reply, TrialResult):
                    results[reply.trial] = reply
                    del active[index]
                    freed.append(index)
                    if on_result is not None:
                        on_result(reply)
                else:
                    active[index].obs = reply
                    active[index].steps += policy.n_action_steps
            self._start_free(pending, active, freed)
        return [results[spec.trial] for spec in trials]

    def _start_free(self, pending: deque[TrialSpec], active: dict[int, _Row],
                    free: Sequence[int] | range) -> None:
        started = []
        for index in free:
            if not pending:
                break
            spec = pending.popleft()
            self._slots[index].send("start", spec)
            started.append((index, spec))
        for index, spec in started:
            active[index] = _Row(spec.trial, self._slots[index].receive(),
                                 _trial_generator(self.config.seed, spec.trial))

    def _infer(self, policy: Policy, active: dict[int, _Row]) -> dict[int, np.ndarray]:
        indices = sorted(active)
        rows = [active[i] for i in indices]
        batch = {key: np.stack([row.obs[key] for row in rows]) for key in rows[0].obs}
        if isinstance(policy, TrialAwarePolicy):
            policy.assign_rows([row.trial for row in rows], [row.steps for row in rows])
        actions = policy.predict_action(batch, cfg_weight=self.config.cfg_weight,
                                        generator=self._generator_for(policy, rows))
        actions = _to_numpy(actions)
        expected = (len(rows), self.n_obs_steps - 1 + policy.n_action_steps)
        if actions.ndim != 3 or actions.shape[0] != expected[0] or actions.shape[1] < expected[1]:
            raise ValueError(f"predict_action returned shape {tuple(actions.shape)}; expected "
                             f"({expected[0]}, >= {expected[1]}, 2)")
        start = self.n_obs_steps - 1
        chunk = actions[:, start:start + policy.n_action_steps]
        return {index: chunk[i] for i, index in enumerate(indices)}

    def _generator_for(self, policy: Policy, rows: Sequence[_Row]) -> Any:
        """The sampling generator(s) of one batched inference.

        A policy that sets ``accepts_generator_list`` gets one generator per row, seeded per
        trial, so its samples do not depend on which trials share the batch. Otherwise one
        batch of one uses its trial's generator (sequential runs are reproducible per trial) and
        a larger batch uses a generator seeded from its rows' trials and steps (reproducible for
        the same ``n_envs``).
        """
        if getattr(policy, "accepts_generator_list", False):
            return [row.generator for row in rows]
        if len(rows) == 1:
            return rows[0].generator
        key = [int(self.config.seed)] + [v for row in rows for v in (row.trial, row.steps)]
        return _seeded_generator(key)

    def close(self) -> None:
        """Stop the worker processes and close the environments."""
        slots, self._slots = self._slots, []
        for slot in slots:
            slot.close()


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
