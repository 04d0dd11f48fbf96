import json
import subprocess
import sys

import pytest

from cotrainctl.policy.config import PolicyConfig, StrategyConfig, crop_for


def test_presets_have_the_documented_sizes() -> None:
    paper = PolicyConfig.from_preset("paper")
    assert (paper.image_size, paper.crop_size, paper.resnet_width) == (128, 112, 64)
    assert paper.down_dims == (256, 512, 1024) and paper.diffusion_step_embed_dim == 128
    assert (paper.kernel_size, paper.n_groups) == (5, 8)
    assert (paper.n_obs_steps, paper.n_action_steps, paper.horizon) == (2, 8, 16)
    assert (paper.num_train_timesteps, paper.num_inference_steps) == (100, 10)
    assert PolicyConfig.from_preset("small").down_dims == (128, 256, 512)
    assert PolicyConfig.from_preset("tiny").down_dims == (64, 128, 256)


def test_image_size_derives_the_crop() -> None:
    assert crop_for(128) == 112
    config = PolicyConfig.from_preset("tiny", image_size=96)
    assert (config.image_size, config.crop_size) == (96, 84)


def test_domain_code_only_for_one_hot_and_cfg() -> None:
    dims = {name: PolicyConfig.from_preset("tiny", strategy=StrategyConfig(name=name))
            .domain_code_dim for name in ("vanilla", "one_hot", "cfg", "mmd", "adversarial")}
    assert dims == {"vanilla": 0, "one_hot": 2, "cfg": 2, "mmd": 0, "adversarial": 0}


def test_json_round_trip() -> None:
    config = PolicyConfig.from_preset("small", image_size=64,
                                      strategy=StrategyConfig(name="cfg", cfg_weight=0.5))
    assert PolicyConfig.from_dict(json.loads(json.dumps(config.to_dict()))) == config


@pytest.mark.parametrize(("kwargs", "message"), [
    ({"preset": "huge"}, "policy.preset must be one of paper, small, tiny; got 'huge'"),
    ({"preset": "tiny", "image_size": 32}, "crop_size 28 leaves a 1x1"),
    ({"preset": "tiny", "horizon": 10}, "horizon .10. must be divisible by"),
    ({"preset": "tiny", "down_dims": (60, 128)}, "multiples of n_groups"),
    ({"preset": "tiny", "unknown_field": 1}, "unknown policy config field.s.: unknown_field"),
])
def test_bad_configs_name_the_field(kwargs, message) -> None:
    preset = kwargs.pop("preset")
    with pytest.raises(ValueError, match=message):
        PolicyConfig.from_preset(preset, **kwargs)


@pytest.mark.parametrize(("kwargs", "message"), [
    ({"name": "dann"}, "strategy.name must be one of"),
    ({"cfg_drop_prob": 1.0}, r"cfg_drop_prob must be in \[0, 1\)"),
    ({"mmd_lambda": -1.0}, "mmd_lambda must be >= 0"),
    ({"mmd_bandwidths": ()}, "mmd_bandwidths must be a non-empty"),
])
def test_bad_strategies_name_the_field(kwargs, message) -> None:
    with pytest.raises(ValueError, match=message):
        StrategyConfig(**kwargs).validate()


def test_config_module_imports_no_torch() -> None:
    code = "import sys, cotrainctl.policy.config, cotrainctl.train.config; print('torch' in sys.modules)"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "False"
