"""State-observation policies: no cameras, the slider pose in the embedding, same denoiser."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from cotrainctl.data.normalizer import Normalizer
from cotrainctl.policy.config import PolicyConfig
from cotrainctl.policy.model import DiffusionPolicy


@pytest.fixture(scope="module")
def state_normalizer() -> Normalizer:
    rng = np.random.default_rng(0)
    return Normalizer.fit([{"state": rng.uniform(0.3, 0.8, (64, 3)),
                            "target": rng.uniform(-0.1, 0.1, (64, 3)),
                            "slider_state": rng.uniform(-0.3, 0.8, (64, 3)),
                            "action": rng.uniform(0.3, 0.8, (64, 2))}],
                          ["state", "target", "slider_state", "action"])


def _state_config() -> PolicyConfig:
    return PolicyConfig.from_preset("tiny", observations="state", down_dims=(32, 64),
                                    diffusion_step_embed_dim=32)


def _state_obs(batch: int, seed: int = 0) -> dict[str, np.ndarray]:
    rng = np.random.default_rng(seed)
    return {"state": rng.uniform(0.3, 0.8, (batch, 2, 3)).astype(np.float32),
            "target": rng.uniform(-0.1, 0.1, (batch, 2, 3)).astype(np.float32),
            "slider_state": rng.uniform(-0.3, 0.8, (batch, 2, 3)).astype(np.float32)}


def test_state_presets_have_no_cameras_and_an_eleven_number_step() -> None:
    for preset, widths in (("tiny", (64, 128, 256)), ("small", (128, 256, 512)),
                           ("paper", (256, 512, 1024))):
        config = PolicyConfig.from_preset(preset, observations="state")
        assert config.cameras == () and config.uses_state
        assert config.down_dims == widths
        # pusher (3) + goal (3) + slider x, y, cos θ, sin θ (4) per observation step
        assert config.feature_dim_per_step == 3 + 3 + 4
        assert config.embedding_dim == 2 * 10
    pixels = PolicyConfig.from_preset("tiny")
    assert not pixels.uses_state and pixels.cameras


def test_state_config_round_trips_and_refuses_cameras() -> None:
    config = _state_config()
    assert PolicyConfig.from_dict(config.to_dict()) == config
    data = config.to_dict()
    data["cameras"] = ["overhead_camera"]
    with pytest.raises(ValueError, match="cameras must be empty with observations 'state'"):
        PolicyConfig.from_dict(data)
    with pytest.raises(ValueError, match="policy.observations must be one of pixels, state"):
        PolicyConfig.from_preset("tiny", observations="depth")


def test_old_checkpoint_configs_load_as_pixel_policies() -> None:
    data = PolicyConfig.from_preset("tiny", image_size=40).to_dict()
    del data["observations"], data["slider_dim"]  # written before state policies existed
    assert PolicyConfig.from_dict(data).observations == "pixels"


def test_state_policy_predicts_world_actions_without_images(state_normalizer) -> None:
    torch.manual_seed(0)
    policy = DiffusionPolicy(_state_config(), state_normalizer)
    assert len(policy.cameras) == 0
    actions = policy.predict_action(_state_obs(3), generator=torch.Generator().manual_seed(0))
    assert actions.shape == (3, 16, 2)
    low, high = state_normalizer.stats["action"].min, state_normalizer.stats["action"].max
    assert np.all(actions >= low - 1e-5) and np.all(actions <= high + 1e-5)  # clipped samples
    with pytest.raises(ValueError, match="observation lacks 'slider_state'"):
        policy.predict_action({k: v for k, v in _state_obs(1).items() if k != "slider_state"})


def test_slider_angle_enters_as_cos_and_sin(state_normalizer) -> None:
    policy = DiffusionPolicy(_state_config(), state_normalizer).eval()
    obs = _state_obs(2)
    obs["slider_state"][0, :, 2] = math.pi
    obs["slider_state"][1] = obs["slider_state"][0]
    obs["slider_state"][1, :, 2] = -math.pi  # the same pose
    for key in ("state", "target"):
        obs[key][1] = obs[key][0]
    embedding = policy.encode_observations(obs)
    assert embedding.shape == (2, 20)
    torch.testing.assert_close(embedding[0], embedding[1])
    turned = dict(obs, slider_state=obs["slider_state"].copy())
    turned["slider_state"][0, :, 2] = 0.0
    assert not torch.allclose(policy.encode_observations(turned)[0], embedding[0])


def test_evaluating_restores_each_mode_and_leaves_an_evaluating_policy_alone(
        state_normalizer: Normalizer, monkeypatch: pytest.MonkeyPatch) -> None:
    torch.manual_seed(0)
    policy = DiffusionPolicy(_state_config(), state_normalizer)
    modes = lambda: [m.training for m in policy.modules()]  # noqa: E731
    policy.train()
    with policy.evaluating():
        assert not any(modes())
    assert all(modes())
    # a policy already evaluating: no module's flag is written, by train() or directly, so a
    # rollout pays nothing per call
    policy.eval()
    written: list[str] = []
    setattr_ = torch.nn.Module.__setattr__

    def spy(module: torch.nn.Module, name: str, value: object) -> None:
        if name == "training":
            written.append(type(module).__name__)
        setattr_(module, name, value)

    monkeypatch.setattr(torch.nn.Module, "__setattr__", spy)
    with policy.evaluating():
        assert not any(modes())
    assert written == [] and not any(modes())
    policy.train()
    assert written  # the spy sees writes
    monkeypatch.undo()
    # one submodule left training (a half-switched policy) is switched, then restored
    policy.eval()
    policy.unet.train()
    with policy.evaluating():
        assert not any(modes())
    assert policy.unet.training and not policy.training
    assert all(m.training for m in policy.unet.modules())
    # an exception inside restores the modes too
    policy.train()
    with pytest.raises(RuntimeError), policy.evaluating():
        raise RuntimeError("inside")
    assert all(modes())
