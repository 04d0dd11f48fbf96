"""K environments in worker processes: same trials as a sequential run, clear failures, no orphans.

The policy is a tiny, randomly initialised diffusion policy (stochastic: every trial draws its
noise from its own generator), so equal trajectories with K = 1, 2, 3 show that neither the
batching nor the timing of the workers leaks into a trial.
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import textwrap
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pytest
from eval_toy_env import ToyEnvFactory, ToyPushEnv

from cotrainctl.evaluate.protocol import RolloutConfig
from cotrainctl.evaluate.rollout import (
    RolloutEngine,
    RolloutWorkerError,
    TrialSpec,
    run_trials,
)
from cotrainctl.evaluate.scripted import HoldPolicy
from cotrainctl.evaluate.vector import WORKER_THREAD_ENV

IMAGE = 40
TOY_ICS = [(0.45, -0.05, 0.0), (0.70, -0.12, 0.0), (0.55, -0.20, 0.0), (0.66, 0.02, 0.0)]


pytestmark = pytest.mark.usefixtures("one_torch_thread")


@pytest.fixture(scope="module")
def tiny_policy():  # noqa: ANN201 (torch module)
    import torch

    from cotrainctl.data.normalizer import Normalizer
    from cotrainctl.policy.config import PolicyConfig
    from cotrainctl.policy.model import DiffusionPolicy

    rng = np.random.default_rng(0)
    normalizer = Normalizer.fit([{"state": rng.uniform(0.3, 0.8, (50, 3)),
                                  "target": rng.uniform(-0.1, 0.1, (50, 3)),
                                  "action": rng.uniform(0.3, 0.8, (50, 2))}],
                                ("state", "target", "action"))
    torch.manual_seed(0)
    return DiffusionPolicy(PolicyConfig.from_preset("tiny", image_size=IMAGE), normalizer).eval()


class RowwisePolicy:
    """Batches rows the way a batching policy must: each row's noise from its own generator.

    The first call sleeps, so that the other workers' first observations queue up meanwhile and
    the next call is a real batch; ``batch_sizes`` records every call.
    """

    accepts_generator_list = True

    def __init__(self, inner, first_call_sleep_s: float = 0.5) -> None:  # noqa: ANN001
        self.inner = inner
        self.n_obs_steps = inner.n_obs_steps
        self.n_action_steps = inner.n_action_steps
        self.batch_sizes: list[int] = []
        self._sleep = first_call_sleep_s

    def predict_action(self, obs, *, cfg_weight=None, generator=None):  # noqa: ANN001, ANN201
        if not self.batch_sizes:
            time.sleep(self._sleep)
        batch = len(generator)
        self.batch_sizes.append(batch)
        return np.concatenate([
            self.inner.predict_action({key: value[i:i + 1] for key, value in obs.items()},
                                      cfg_weight=cfg_weight, generator=generator[i])
            for i in range(batch)])


def toy_specs(n: int = 3) -> list[TrialSpec]:
    return [TrialSpec(i, ic) for i, ic in enumerate(TOY_ICS[:n])]


def filmed(n: int, time_limit_s: float) -> RolloutConfig:
    """A config that keeps every trial's frames: the per-step poses are the trajectory."""
    return RolloutConfig(time_limit_s=time_limit_s, seed=5, video_trials=frozenset(range(n)))


def assert_same_trials(results, reference) -> None:  # noqa: ANN001
    assert [r.trial for r in results] == [r.trial for r in reference]
    for got, want in zip(results, reference, strict=True):
        assert got.outcome() == want.outcome()
        assert got.position_error_m == pytest.approx(want.position_error_m, abs=1e-6)
        assert got.behaviour == pytest.approx(want.behaviour, abs=1e-6)
        assert len(got.frames) == len(want.frames) == got.steps
        for a, b in zip(got.frames, want.frames, strict=True):
            assert a.pusher_xy == pytest.approx(b.pusher_xy, abs=1e-6)
            assert a.slider_pose == pytest.approx(b.slider_pose, abs=1e-6)
            assert np.array_equal(a.overhead, b.overhead)


def test_parallel_trials_match_the_sequential_run(tiny_policy) -> None:  # noqa: ANN001
    config = filmed(3, time_limit_s=1.6)
    factory = ToyEnvFactory(image_size=IMAGE)
    sequential = run_trials(tiny_policy, factory, toy_specs(), config, n_envs=1)
    assert all(r.steps == 16 for r in sequential)  # a random policy runs to the limit
    moved = [np.ptp([f.pusher_xy for f in r.frames], axis=0).max() for r in sequential]
    assert min(moved) > 0.01  # the policy's actions, not a standstill, are compared
    for n_envs in (2, 3):
        assert_same_trials(run_trials(tiny_policy, factory, toy_specs(), config,
                                      n_envs=n_envs), sequential)


def test_a_batching_policy_gets_several_trials_per_call_and_the_same_trials(
        tiny_policy) -> None:  # noqa: ANN001
    config = filmed(3, time_limit_s=1.6)
    factory = ToyEnvFactory(image_size=IMAGE)
    sequential = run_trials(tiny_policy, factory, toy_specs(), config, n_envs=1)
    batching = RowwisePolicy(tiny_policy)
    assert_same_trials(run_trials(batching, factory, toy_specs(), config, n_envs=3), sequential)
    assert max(batching.batch_sizes) >= 2
    assert sum(batching.batch_sizes) == sum(-(-r.steps // 8) for r in sequential)


def test_a_policy_without_generator_lists_is_called_one_trial_at_a_time() -> None:
    calls: list[int] = []

    class CountingHold(HoldPolicy):
        def predict_action(self, obs, **kwargs):  # noqa: ANN001, ANN003, ANN201
            calls.append(len(obs["state"]))
            return super().predict_action(obs, **kwargs)

    run_trials(CountingHold(), ToyEnvFactory(), toy_specs(4), RolloutConfig(time_limit_s=1.6),
               n_envs=2)
    assert calls == [1] * (4 * 2)  # 16 steps: two chunks per trial, one row each


def test_drake_rollouts_in_workers_match_the_sequential_run(tiny_policy) -> None:  # noqa: ANN001
    from cotrainctl.evaluate.envs import SimEnvFactory
    from cotrainctl.evaluate.initial_conditions import evaluation_initial_conditions

    factory = SimEnvFactory("target", image_size=IMAGE, time_limit_s=1.6)
    specs = [TrialSpec(i, ic) for i, ic in
             enumerate(evaluation_initial_conditions("target", 0, 2))]
    config = filmed(2, time_limit_s=1.6)
    sequential = run_trials(tiny_policy, factory, specs, config, n_envs=1)
    with RolloutEngine(factory, config, n_envs=2, n_obs_steps=2) as engine:
        parallel = engine.run(tiny_policy, specs)
        images = 2 * 2 * IMAGE * IMAGE * 3  # two cameras, two observations
        assert all(slot._shm is not None and slot._shm.size == images for slot in engine._slots)
    assert_same_trials(parallel, sequential)
    assert sequential[0].frames[0].overhead.shape == (IMAGE, IMAGE, 3)
    assert sequential[0].frames[0].overhead.std() > 0  # a rendered scene, not a blank image


def test_workers_run_single_threaded_and_inference_threads_are_restored() -> None:
    import torch

    before_env = {key: os.environ.get(key) for key in WORKER_THREAD_ENV}
    before_threads = torch.get_num_threads()
    with RolloutEngine(ToyEnvFactory(), RolloutConfig(time_limit_s=1), n_envs=2,
                       inference_threads=1) as engine:
        for pid in engine.worker_pids:
            environ = Path(f"/proc/{pid}/environ").read_bytes().split(b"\0")
            assert b"OMP_NUM_THREADS=1" in environ
            assert b"DRAKE_NUM_THREADS=1" in environ
        engine.run(HoldPolicy(), toy_specs(2))
    assert torch.get_num_threads() == before_threads
    assert {key: os.environ.get(key) for key in WORKER_THREAD_ENV} == before_env


@dataclass(frozen=True)
class DyingEnvFactory:
    """Toy envs whose process ends abruptly (``os._exit`` or a signal) at ``after_s``."""

    after_s: float = 0.3
    how: str = "exit"

    def __call__(self) -> ToyPushEnv:
        env = ToyPushEnv()
        step = env.step

        def dying_step(action):  # noqa: ANN001, ANN202
            if env.time_s >= self.after_s and env.slider[0] < 0.5:  # only trial 0's env
                if self.how == "exit":
                    os._exit(3)
                os.kill(os.getpid(), signal.SIGKILL)
            return step(action)

        env.step = dying_step
        return env


@pytest.mark.parametrize(("how", "message"), [("exit", "exited with code 3"),
                                              ("kill", "killed by signal 9")])
def test_a_crashed_worker_fails_the_run_and_the_others_stop(how: str, message: str) -> None:
    engine = RolloutEngine(DyingEnvFactory(how=how), RolloutConfig(time_limit_s=20), n_envs=2)
    processes = [slot._process for slot in engine._slots]
    start = time.monotonic()
    with pytest.raises(RolloutWorkerError, match=message):
        with engine:
            engine.run(HoldPolicy(), toy_specs(2))
    assert time.monotonic() - start < 30
    assert all(not p.is_alive() for p in processes)


def test_an_interrupt_in_the_parent_stops_the_workers() -> None:
    class Interrupting(HoldPolicy):
        calls = 0

        def predict_action(self, obs, **kwargs):  # noqa: ANN001, ANN003, ANN201
            Interrupting.calls += 1
            if Interrupting.calls == 3:
                raise KeyboardInterrupt
            return super().predict_action(obs, **kwargs)

    engine = RolloutEngine(ToyEnvFactory(), RolloutConfig(time_limit_s=20), n_envs=2)
    processes = [slot._process for slot in engine._slots]
    with pytest.raises(KeyboardInterrupt):
        with engine:
            engine.run(Interrupting(), toy_specs(2))
    assert all(not p.is_alive() for p in processes)


_PARENT = textwrap.dedent("""
    import json, sys
    sys.path.insert(0, {tests!r})
    from cotrainctl.evaluate.protocol import RolloutConfig
    from cotrainctl.evaluate.rollout import RolloutEngine, TrialSpec
    from cotrainctl.evaluate.scripted import HoldPolicy
    from test_parallel_envs import SlowEnvFactory

    if __name__ == "__main__":
        with RolloutEngine(SlowEnvFactory(sys.argv[1]), RolloutConfig(time_limit_s=600),
                           n_envs=2) as engine:
            print(json.dumps(engine.worker_pids), flush=True)
            engine.run(HoldPolicy(), [TrialSpec(i, (0.45 + 0.1 * i, -0.05, 0.0))
                                      for i in range(2)])
""")


@dataclass(frozen=True)
class SlowEnvFactory:
    """Toy envs that take 3 s per step and leave a file named by their pid in ``marker_dir``
    when they start stepping: a worker is caught in the middle of an action chunk (24 s of
    work), so only its watch on the parent, not its next pipe read or write, can end it."""

    marker_dir: str

    def __call__(self) -> ToyPushEnv:
        env = ToyPushEnv()
        step = env.step
        marker = Path(self.marker_dir) / str(os.getpid())

        def slow_step(action):  # noqa: ANN001, ANN202
            marker.touch()
            time.sleep(3.0)
            return step(action)

        env.step = slow_step
        return env


def _running(pid: int) -> bool:
    """Whether ``pid`` is a live process (a zombie waiting for its reaper is not)."""
    try:
        status = Path(f"/proc/{pid}/status").read_text()
    except FileNotFoundError:
        return False
    return "\nState:\tZ" not in status


@pytest.mark.parametrize("sig", [signal.SIGTERM, signal.SIGKILL])
def test_no_worker_outlives_a_killed_parent(tmp_path: Path, sig: signal.Signals) -> None:
    script = tmp_path / "parent.py"
    script.write_text(_PARENT.format(tests=str(Path(__file__).parent)))
    repo = Path(__file__).resolve().parents[2]
    markers = tmp_path / "stepping"
    markers.mkdir()
    parent = subprocess.Popen([sys.executable, str(script), str(markers)], stdout=subprocess.PIPE,
                              text=True, cwd=repo, env={**os.environ, "PYTHONPATH": str(repo)})
    try:
        pids = json.loads(parent.stdout.readline())
        assert len(pids) == 2 and all(_running(pid) for pid in pids)
        deadline = time.monotonic() + 120
        while len(list(markers.iterdir())) < 2 and time.monotonic() < deadline:
            time.sleep(0.05)
        assert sorted(int(p.name) for p in markers.iterdir()) == sorted(pids)  # both stepping
        assert parent.poll() is None
        parent.send_signal(sig)
        parent.wait(timeout=30)
        deadline = time.monotonic() + 10
        while any(_running(pid) for pid in pids) and time.monotonic() < deadline:
            time.sleep(0.05)
        assert not any(_running(pid) for pid in pids)
    finally:
        parent.kill()
        parent.wait()
        parent.stdout.close()


@dataclass(frozen=True)
class SleepyEnvFactory:
    """Toy envs whose steps take 10 ms of sleep: a cost that needs no CPU, so the timing below
    shows the loop's overlap whatever else the machine is doing."""

    def __call__(self) -> ToyPushEnv:
        env = ToyPushEnv()
        step = env.step

        def sleepy_step(action):  # noqa: ANN001, ANN202
            time.sleep(0.01)
            return step(action)

        env.step = sleepy_step
        return env


class SleepyHold(HoldPolicy):
    """A hold policy whose every call takes 60 ms, like a small denoiser."""

    def predict_action(self, obs, **kwargs):  # noqa: ANN001, ANN003, ANN201
        time.sleep(0.06)
        return super().predict_action(obs, **kwargs)


def test_inference_overlaps_the_other_workers_stepping() -> None:
    """Per chunk: 80 ms of stepping, 60 ms of inference. One env: 140 ms. Two envs in lockstep
    (both step, then both infer): 200 ms per two chunks, × 1.4; overlapped, one env steps while
    the other's chunk is inferred: 140 ms per two chunks, × 2."""
    specs = toy_specs(4)
    config = RolloutConfig(time_limit_s=2.4)  # 24 steps: 3 chunks per trial

    def best_wall(n_envs: int) -> float:
        with RolloutEngine(SleepyEnvFactory(), config, n_envs=n_envs) as engine:
            engine.run(SleepyHold(), specs[:n_envs])  # warm-up (torch import, first resets)
            walls = []
            for _ in range(2):
                start = time.perf_counter()
                engine.run(SleepyHold(), specs)
                walls.append(time.perf_counter() - start)
        return min(walls)

    speedup = best_wall(1) / best_wall(2)
    assert speedup > 1.6, f"two envs are only × {speedup:.2f} faster than one (lockstep: × 1.4)"


class FullRender:
    """Hides ``step``'s ``render`` flag, so the runner renders every step (the old way)."""

    def __init__(self, env) -> None:  # noqa: ANN001
        self.env = env
        self.goal = env.goal
        self.time_limit_s = env.time_limit_s

    def reset(self, initial_condition):  # noqa: ANN001, ANN201
        return self.env.reset(initial_condition)

    def step(self, action):  # noqa: ANN001, ANN201
        return self.env.step(action)

    def close(self) -> None:
        self.env.close()


def test_only_the_observed_steps_are_rendered_and_nothing_else_changes(monkeypatch) -> None:  # noqa: ANN001
    from cotrainctl.evaluate.envs import SimEnvFactory
    from cotrainctl.evaluate.initial_conditions import evaluation_initial_conditions
    from cotrainctl.evaluate.rollout import TrialRunner
    from cotrainctl.sim.scene import Scene

    renders = {"n": 0}
    render = Scene.render

    def counting_render(self, camera):  # noqa: ANN001, ANN202
        renders["n"] += 1
        return render(self, camera)

    monkeypatch.setattr(Scene, "render", counting_render)
    factory = SimEnvFactory("target", image_size=IMAGE, time_limit_s=5)
    ic = evaluation_initial_conditions("target", 0, 1)[0]
    chunk = np.array(ic.pusher_xy) + np.linspace(0.0, 0.03, 8)[:, None] * [1.0, -0.5]
    config = RolloutConfig(time_limit_s=5)
    observations, counts = [], []
    for env in (factory(), FullRender(factory())):
        runner = TrialRunner(env, config, n_obs_steps=2)
        renders["n"] = 0
        runner.start(TrialSpec(0, ic))
        observations.append([runner.execute(chunk), runner.execute(chunk[::-1])])
        counts.append(renders["n"])
    assert counts == [2 * (1 + 2 + 2), 2 * (1 + 8 + 8)]  # two cameras: reset, then 2 (or 8) per chunk
    for lazy, full in zip(*observations, strict=True):
        assert lazy.keys() == full.keys() and "overhead_camera" in lazy
        for key in lazy:
            assert np.array_equal(lazy[key], full[key]), key
