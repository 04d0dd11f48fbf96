"""The rollouts' sampler (``DiffusionPolicy.sample``: :class:`FastSampler`) gives the reference's
actions: ``denoise``, the U-Net module and diffusers' DDIM step called once per step.

Same noise (same generator seed) → the same action chunks within 1e-5, for every strategy, pixel
and state policies, batch 1 (what a rollout asks) and larger batches (both convolution kernels),
and after the weights change under it.
"""

from __future__ import annotations

import numpy as np
import pytest
import torch
from eval_toy_env import ToyEnvFactory

from cotrainctl.data.normalizer import Normalizer
from cotrainctl.evaluate.protocol import RolloutConfig
from cotrainctl.evaluate.rollout import TrialSpec, run_trials
from cotrainctl.evaluate.scripted import HoldPolicy
from cotrainctl.policy.config import PolicyConfig, StrategyConfig
from cotrainctl.policy.model import (
    GEMM_MAX_ROWS,
    TRACE_AFTER,
    DiffusionPolicy,
    FastSampler,
    _Conv,
)

IMAGE = 40
#: world units; the normalized chunks are compared at the same tolerance
TOLERANCE = 1e-5


pytestmark = pytest.mark.usefixtures("one_torch_thread")


def _normalizer(observations: str) -> Normalizer:
    rng = np.random.default_rng(0)
    arrays = {"state": rng.uniform(0.3, 0.8, (50, 3)), "target": rng.uniform(-0.1, 0.1, (50, 3)),
              "action": rng.uniform(0.3, 0.8, (50, 2))}
    fields = ["state", "target", "action"]
    if observations == "state":
        arrays["slider_state"] = rng.uniform(0.3, 0.8, (50, 3))
        fields.append("slider_state")
    return Normalizer.fit([arrays], tuple(fields))


def _policy(strategy: str = "vanilla", observations: str = "pixels", seed: int = 0,
            **options: float) -> DiffusionPolicy:
    torch.manual_seed(seed)
    config = PolicyConfig.from_preset("tiny", image_size=IMAGE, observations=observations,
                                      strategy=StrategyConfig(name=strategy, **options))
    return DiffusionPolicy(config, _normalizer(observations)).eval()


def _observations(policy: DiffusionPolicy, batch: int, seed: int = 1) -> dict[str, np.ndarray]:
    rng = np.random.default_rng(seed)
    obs = {"state": rng.uniform(0.3, 0.8, (batch, 2, 3)).astype(np.float32),
           "target": rng.uniform(-0.1, 0.1, (batch, 2, 3)).astype(np.float32)}
    if policy.config.uses_state:
        obs["slider_state"] = rng.uniform(0.3, 0.8, (batch, 2, 3)).astype(np.float32)
    for camera in policy.config.cameras:
        obs[camera] = rng.integers(0, 256, (batch, 2, IMAGE, IMAGE, 3), dtype=np.uint8)
    return obs


def _reference_actions(policy: DiffusionPolicy, obs: dict[str, np.ndarray], seed: int,
                       cfg_weight: float | None = None) -> np.ndarray:
    """``predict_action`` as it was: the reference sampler ``denoise``."""
    with torch.no_grad(), policy.evaluating():
        cond, uncond = policy._inference_conditioning(obs)
        weight = policy.config.strategy.cfg_weight if cfg_weight is None else cfg_weight
        normalized = policy.denoise(cond, uncond=uncond, cfg_weight=weight,
                                    generator=torch.Generator().manual_seed(seed))[0]
        return policy.norm.unnormalize("action", normalized).numpy()


@pytest.mark.parametrize(("strategy", "options"), [
    ("vanilla", {}), ("one_hot", {}), ("cfg", {"cfg_weight": 2.0})])
@pytest.mark.parametrize("batch", [1, 3])
def test_fast_actions_equal_the_reference_actions(strategy: str, options: dict, batch: int
                                                  ) -> None:
    policy = _policy(strategy, **options)
    obs = _observations(policy, batch)
    for seed in (0, 7):
        fast = policy.predict_action(obs, generator=torch.Generator().manual_seed(seed))
        reference = _reference_actions(policy, obs, seed)
        assert fast.shape == reference.shape == (batch, policy.horizon, 2)
        np.testing.assert_allclose(fast, reference, rtol=0, atol=TOLERANCE)
    other = policy.predict_action(obs, generator=torch.Generator().manual_seed(1))
    assert np.abs(other - reference).max() > 100 * TOLERANCE  # the noise matters: not vacuous


def test_state_policies_and_the_normalized_chunks_match_too() -> None:
    policy = _policy(observations="state")
    obs = _observations(policy, 2)
    np.testing.assert_allclose(policy.predict_action(obs, generator=torch.Generator().manual_seed(3)),
                               _reference_actions(policy, obs, 3), rtol=0, atol=TOLERANCE)
    cond = torch.randn(2, policy.config.global_cond_dim, generator=torch.Generator().manual_seed(4))
    fast = policy.sample(cond, generator=torch.Generator().manual_seed(5))
    reference = policy.denoise(cond, generator=torch.Generator().manual_seed(5))[0]
    torch.testing.assert_close(fast, reference, rtol=0, atol=TOLERANCE)


def test_both_convolution_kernels_are_used_and_a_large_batch_matches() -> None:
    """Batch 1 runs the wide convolutions as prepared matrix products; a batch with more than
    ``GEMM_MAX_ROWS`` output positions runs PyTorch's kernel everywhere."""
    policy = _policy()
    obs = _observations(policy, 1)
    policy.predict_action(obs)
    sampler = policy._fast_sampler
    assert isinstance(sampler, FastSampler)
    convs = [conv for res1, res2, down in sampler.down for block in (res1, res2)
             for conv in (block.block1.conv, block.block2.conv)] + [sampler.final_conv]
    assert all(isinstance(conv, _Conv) for conv in convs)
    assert any(conv.matrix is not None for conv in convs)
    assert any(conv.matrix is None for conv in convs)
    large = GEMM_MAX_ROWS // 4 + 1  # the bottom of the U-Net has 4 time steps
    obs = _observations(policy, large)
    np.testing.assert_allclose(policy.predict_action(obs, generator=torch.Generator().manual_seed(2)),
                               _reference_actions(policy, obs, 2), rtol=0, atol=TOLERANCE)


def test_new_weights_reach_the_fast_sampler() -> None:
    """The prepared matrices follow ``load_state_dict`` and in-place updates of the weights."""
    policy = _policy(seed=0)
    obs = _observations(policy, 1)
    before = policy.predict_action(obs, generator=torch.Generator().manual_seed(0))
    policy.load_state_dict(_policy(seed=1).state_dict())
    after = policy.predict_action(obs, generator=torch.Generator().manual_seed(0))
    assert np.abs(after - before).max() > 100 * TOLERANCE
    np.testing.assert_allclose(after, _reference_actions(policy, obs, 0), rtol=0, atol=TOLERANCE)
    with torch.no_grad():
        policy.unet.mid[0].block1[0].weight.mul_(1.5)
        policy.unet.down[0][0].film[1].bias.add_(0.1)
    np.testing.assert_allclose(policy.predict_action(obs, generator=torch.Generator().manual_seed(0)),
                               _reference_actions(policy, obs, 0), rtol=0, atol=TOLERANCE)


@pytest.mark.parametrize("batch", [1, 2 * GEMM_MAX_ROWS])
def test_every_denoising_step_predicts_the_unets_noise(batch: int) -> None:
    """The noise prediction of each step equals the U-Net module's (the DDIM update damps errors
    of ε in the final chunk, so ε itself is compared: 1e-5 of its unit scale)."""
    policy = _policy("one_hot")
    generator = torch.Generator().manual_seed(6)
    cond = torch.randn(batch, policy.config.global_cond_dim, generator=generator)
    x = torch.randn(batch, policy.horizon, 2, generator=generator)
    sampler = FastSampler(policy)
    policy.sample(cond[:1])  # prepares policy's own sampler; this one prepares below
    sampler.sample(cond[:1])
    with torch.no_grad():
        for t, films in zip(sampler.timesteps, sampler._films(cond), strict=True):
            steps = torch.full((batch,), t, dtype=torch.long)
            reference = policy.unet(x, steps, cond)
            torch.testing.assert_close(sampler._epsilon(x, films), reference, rtol=0, atol=1e-5)
            assert reference.abs().mean() > 0.1


@pytest.mark.parametrize(("strategy", "options", "batch"), [
    ("vanilla", {}, 1), ("cfg", {"cfg_weight": 2.0}, 1), ("one_hot", {}, 3)])
def test_the_traced_step_gives_the_python_walks_bits(strategy: str, options: dict, batch: int
                                                     ) -> None:
    """Which calls run the trace depends on how many came before (on K, in a rollout), so the
    trace must not change a single bit: the same seed gives equal arrays before and after."""
    policy = _policy(strategy, **options)
    obs = _observations(policy, batch)
    chunks = [policy.predict_action(obs, generator=torch.Generator().manual_seed(4))
              for _ in range(TRACE_AFTER + 2)]
    sampler = policy._fast_sampler
    assert isinstance(sampler, FastSampler)
    assert list(sampler._traced) == [(batch * (2 if strategy == "cfg" else 1), policy.horizon, 2)]
    assert sampler._traced[next(iter(sampler._traced))] != sampler._epsilon  # a real trace
    for chunk in chunks[1:]:
        np.testing.assert_array_equal(chunk, chunks[0])
    np.testing.assert_allclose(chunks[-1], _reference_actions(policy, obs, 4), rtol=0,
                               atol=TOLERANCE)


@pytest.mark.parametrize("n_envs", [1, 2])
def test_rollouts_call_the_policy_in_inference_mode(n_envs: int) -> None:
    modes: list[bool] = []

    class RecordingHold(HoldPolicy):
        def predict_action(self, obs, **kwargs):  # noqa: ANN001, ANN003, ANN201
            modes.append(torch.is_inference_mode_enabled())
            return super().predict_action(obs, **kwargs)

    specs = [TrialSpec(0, (0.45, -0.05, 0.0)), TrialSpec(1, (0.70, -0.12, 0.0))]
    results = run_trials(RecordingHold(), ToyEnvFactory(), specs, RolloutConfig(time_limit_s=1.6),
                         n_envs=n_envs)
    assert len(results) == 2 and modes == [True] * 4  # two chunks per trial, each inferred so
    assert not torch.is_inference_mode_enabled()
