"""The CPU-sized pixel policy: the convnet encoder, the auxiliary slider-pose loss, and a smoke
test on real planner demos rendered in the sim scenario (the loss falls, a rollout runs)."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from cotrainctl.data.episodes import EpisodeDataset, EpisodeWriter
from cotrainctl.data.normalizer import Normalizer
from cotrainctl.data.sequence import WindowData
from cotrainctl.policy.config import PolicyConfig, feature_map_side
from cotrainctl.policy.model import DiffusionPolicy, normalized_fields
from cotrainctl.policy.vision import CameraEncoder, ConvNetTrunk
from cotrainctl.train.checkpoint import load_policy
from cotrainctl.train.config import TrainerConfig
from cotrainctl.train.trainer import TrainData, Trainer, data_keys

IMAGE = 32


def convnet(**overrides) -> PolicyConfig:
    values = {"encoder": "convnet", "image_size": IMAGE, "crop_size": IMAGE,
              "down_dims": (16, 32), "diffusion_step_embed_dim": 16, "keypoints": 8,
              "slider_aux_weight": 1.0, **overrides}
    return PolicyConfig.from_preset("tiny", **values)


def test_the_convnet_keeps_a_map_the_keypoints_can_resolve() -> None:
    trunk = ConvNetTrunk(16)
    out = trunk(torch.zeros(3, 3, 56, 56))
    assert out.shape == (3, 32, 14, 14) and trunk.out_channels == 32
    assert feature_map_side(56, "convnet") == 14 and feature_map_side(56) == 2
    assert CameraEncoder(16, 8, "convnet")(torch.zeros(2, 3, 56, 56)).shape == (2, 16)
    with pytest.raises(ValueError, match="encoder must be one of"):
        CameraEncoder(16, 8, "vit")


def test_config_refuses_bad_encoder_settings_and_round_trips() -> None:
    config = convnet()
    assert PolicyConfig.from_dict(config.to_dict()) == config
    assert config.uses_slider_aux and "slider_state" in data_keys(config)
    assert "slider_state" in normalized_fields(config)
    with pytest.raises(ValueError, match="policy.encoder must be one of"):
        convnet(encoder="vit")
    with pytest.raises(ValueError, match="slider_aux_weight must be in"):
        convnet(slider_aux_weight=-1.0)
    with pytest.raises(ValueError, match="is for pixel policies"):
        PolicyConfig.from_preset("tiny", observations="state", slider_aux_weight=1.0)
    # a checkpoint written before the fields existed reads as the ResNet18 without the loss
    old = {k: v for k, v in PolicyConfig.from_preset("tiny").to_dict().items()
           if k not in ("encoder", "slider_aux_weight")}
    assert PolicyConfig.from_dict(old).encoder == "resnet18"
    assert not PolicyConfig.from_dict(old).uses_slider_aux


def test_the_auxiliary_loss_is_zero_without_the_head_and_reaches_the_encoder() -> None:
    rng = np.random.default_rng(0)
    fields = normalized_fields(convnet())
    normalizer = Normalizer.fit([{k: rng.uniform(0.3, 0.8, (64, 2 if k == "action" else 3))
                                  for k in fields}], fields)
    batch = {"state": torch.rand(4, 2, 3), "target": torch.rand(4, 2, 3),
             "slider_state": torch.rand(4, 2, 3), "action": torch.rand(4, 16, 2)}
    for camera in convnet().cameras:
        batch[camera] = torch.randint(0, 256, (4, 2, IMAGE, IMAGE, 3), dtype=torch.uint8)
    off = DiffusionPolicy(convnet(slider_aux_weight=0.0), normalizer)
    assert off.slider_head is None
    assert torch.equal(off.auxiliary_loss(off.embed(batch), batch), torch.zeros(4))
    on = DiffusionPolicy(convnet(slider_aux_weight=2.0), normalizer)
    loss = on.auxiliary_loss(on.embed(batch), batch)
    assert loss.shape == (4,) and bool((loss > 0).all())
    loss.mean().backward()
    stem = on.cameras["overhead_camera"].trunk.layers[0].weight
    assert stem.grad is not None and float(stem.grad.abs().sum()) > 0


@pytest.fixture(scope="module")
def planner_demos(tmp_path_factory) -> dict[str, object]:
    """Three planner demos rendered in the sim scenario at 32 px (two train, one test)."""
    from cotrainctl.experts.generate import generate_episode
    from cotrainctl.sim.env import PushTEnv
    from cotrainctl.sim.scenario import load_scenario

    root = tmp_path_factory.mktemp("pixel-demos")
    env = PushTEnv(load_scenario("sim"), image_size=IMAGE, render=True)
    paths = {}
    seeds = {"target": (0, 1), "test": (2,)}
    for role, episode_seeds in seeds.items():
        writer = EpisodeWriter(root / f"{role}.zarr", attrs={"env": "sim", "expert": "planner"})
        for seed in episode_seeds:
            episode = generate_episode("sim", "planner", seed, image_size=IMAGE, env=env)
            assert episode is not None, f"the planner failed on seed {seed}"
            writer.add(episode)
        paths[role] = root / f"{role}.zarr"
    return paths


def test_a_convnet_pixel_policy_learns_on_planner_demos_and_rolls_out(tmp_path,
                                                                      planner_demos) -> None:
    from cotrainctl.evaluate.envs import SimEnvFactory
    from cotrainctl.evaluate.initial_conditions import evaluation_initial_conditions
    from cotrainctl.evaluate.protocol import RolloutConfig
    from cotrainctl.evaluate.rollout import TrialSpec, run_trials

    config = convnet()

    def load(role: str) -> WindowData:
        return WindowData.from_dataset(EpisodeDataset.open(planner_demos[role]),
                                       data_keys(config))

    trainer_config = TrainerConfig(steps=60, batch_size=16, lr=1e-3, warmup_steps=5,
                                   checkpoints=1, log_every=10, test_samples=16)
    losses: list[float] = []
    trainer = Trainer(config, trainer_config, TrainData(test=load("test"), target=load("target")),
                      tmp_path, on_metric=lambda name, value, step: losses.append(value)
                      if name == "train_loss" else None)
    trainer.run()
    assert len(losses) == 6 and losses[-1] < 0.8 * losses[0], losses
    policy = load_policy(tmp_path / "checkpoints" / "60")
    assert isinstance(policy, DiffusionPolicy) and policy.config.encoder == "convnet"
    ic = evaluation_initial_conditions("sim", 0, 1)[0]
    factory = SimEnvFactory(env="sim", image_size=IMAGE, time_limit_s=2.0)
    (result,) = run_trials(policy, factory, [TrialSpec(trial=0, initial_condition=ic)],
                           RolloutConfig(time_limit_s=2.0))
    assert result.steps >= 8 and result.duration_s == pytest.approx(2.0, abs=0.2)
    assert np.isfinite(result.position_error_m)
