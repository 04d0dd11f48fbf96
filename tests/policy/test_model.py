import numpy as np
import pytest
import torch

from cotrainctl.policy.config import PolicyConfig, StrategyConfig
from cotrainctl.policy.model import DiffusionPolicy
from cotrainctl.policy.vision import ResNet18Trunk

IMAGE = 40

#: regression values: parameters of each preset's policy (vanilla strategy)
PRESET_PARAMETERS = {"tiny": 5_998_274, "small": 23_854_466, "paper": 89_208_898}


def _count(module: torch.nn.Module) -> int:
    return sum(p.numel() for p in module.parameters())


def test_resnet18_trunk_has_the_standard_parameter_count() -> None:
    # torchvision's resnet18 has 11,689,512 parameters, 513,000 of them in the classifier;
    # GroupNorm has as many affine parameters as BatchNorm.
    assert _count(ResNet18Trunk(64)) == 11_689_512 - 513_000


@pytest.mark.parametrize("preset", ["tiny", "small", "paper"])
def test_preset_parameter_counts(preset: str, normalizer) -> None:
    policy = DiffusionPolicy(PolicyConfig.from_preset(preset), normalizer)
    assert _count(policy) == PRESET_PARAMETERS[preset]
    assert len(policy.cameras) == 2


def test_domain_code_widens_only_the_film_inputs(normalizer, micro_config) -> None:
    vanilla = DiffusionPolicy(micro_config("vanilla"), normalizer)
    one_hot = DiffusionPolicy(micro_config("one_hot"), normalizer)
    film_layers = [m for m in vanilla.unet.modules() if isinstance(m, torch.nn.Linear)
                   and m.in_features == vanilla.config.diffusion_step_embed_dim
                   + vanilla.config.global_cond_dim]
    assert _count(one_hot) - _count(vanilla) == 2 * sum(m.out_features for m in film_layers)


def test_output_shapes(normalizer, micro_config, observations) -> None:
    config = micro_config()
    policy = DiffusionPolicy(config, normalizer)
    obs = observations(3)
    actions = policy.predict_action(obs, generator=torch.Generator().manual_seed(0))
    assert actions.shape == (3, 16, 2) and actions.dtype == np.float32
    assert policy.encode_observations(obs).shape == (3, config.embedding_dim)
    assert config.embedding_dim == 2 * (2 * 2 * 8 + 6)
    activation = policy.final_activation(obs, generator=torch.Generator().manual_seed(0))
    assert activation.shape == (3, config.down_dims[0] * 16)
    assert (policy.n_obs_steps, policy.n_action_steps) == (2, 8)


def test_actions_are_in_world_units_within_the_action_range(normalizer, micro_config, observations) -> None:
    policy = DiffusionPolicy(micro_config(), normalizer)
    actions = policy.predict_action(observations(4), generator=torch.Generator().manual_seed(1))
    low, high = normalizer.stats["action"].min, normalizer.stats["action"].max
    assert np.all(actions >= low - 1e-5) and np.all(actions <= high + 1e-5)  # clipped samples


def test_sampling_is_reproducible_with_a_generator(normalizer, micro_config, observations) -> None:
    policy = DiffusionPolicy(micro_config(), normalizer)
    obs = observations(2)
    a = policy.predict_action(obs, generator=torch.Generator().manual_seed(5))
    b = policy.predict_action(obs, generator=torch.Generator().manual_seed(5))
    c = policy.predict_action(obs, generator=torch.Generator().manual_seed(6))
    np.testing.assert_array_equal(a, b)
    assert not np.allclose(a, c)


def test_eval_embedding_uses_the_centre_crop(normalizer, micro_config, observations) -> None:
    policy = DiffusionPolicy(micro_config(), normalizer)
    obs = observations(2)
    torch.testing.assert_close(policy.encode_observations(obs), policy.encode_observations(obs))
    tensors = policy.to_tensors(obs)
    policy.train()
    random_a = policy.embed(tensors, torch.Generator().manual_seed(0))
    random_b = policy.embed(tensors, torch.Generator().manual_seed(1))
    assert not torch.allclose(random_a, random_b)  # random crops differ in training


def test_cfg_weight_zero_equals_plain_conditional_sampling(normalizer, micro_config, observations) -> None:
    policy = DiffusionPolicy(micro_config("cfg"), normalizer).eval()
    obs = observations(3)
    guided = policy.predict_action(obs, cfg_weight=0.0, generator=torch.Generator().manual_seed(2))
    embedding = policy.embed(policy.to_tensors(obs))
    target_code = policy.domain_code(torch.zeros(3, dtype=torch.long))
    cond = policy.conditioning(embedding, target_code)
    plain = policy.norm.unnormalize("action", policy.sample(
        cond, generator=torch.Generator().manual_seed(2))).numpy()
    np.testing.assert_array_equal(guided, plain)
    strong = policy.predict_action(obs, cfg_weight=2.0, generator=torch.Generator().manual_seed(2))
    assert not np.allclose(strong, plain)


def test_one_hot_inference_uses_the_target_code(normalizer, micro_config, observations) -> None:
    policy = DiffusionPolicy(micro_config("one_hot"), normalizer).eval()
    obs = observations(2)
    embedding = policy.embed(policy.to_tensors(obs))

    def sample(domain: int) -> np.ndarray:
        code = policy.domain_code(torch.full((2,), domain, dtype=torch.long))
        x = policy.sample(policy.conditioning(embedding, code),
                          generator=torch.Generator().manual_seed(3))
        return policy.norm.unnormalize("action", x).numpy()

    predicted = policy.predict_action(obs, generator=torch.Generator().manual_seed(3))
    np.testing.assert_array_equal(predicted, sample(0))
    assert not np.allclose(predicted, sample(1))


def test_bad_observations_are_named(normalizer, micro_config, observations) -> None:
    policy = DiffusionPolicy(micro_config(), normalizer)
    obs = observations(1)
    del obs["wrist_camera"]
    with pytest.raises(ValueError, match="observation lacks 'wrist_camera'"):
        policy.predict_action(obs)
    obs = observations(1, image=IMAGE + 8)
    with pytest.raises(ValueError, match=f"must be uint8 \\(B, 2, {IMAGE}, {IMAGE}, 3\\)"):
        policy.predict_action(obs)


def test_strategy_config_reaches_the_policy(normalizer, micro_config) -> None:
    config = micro_config("cfg", cfg_weight=0.5)
    assert DiffusionPolicy(config, normalizer).config.strategy == StrategyConfig(
        name="cfg", cfg_weight=0.5)
