"""The policy registry: built-in classes, unknown names, and a policy class from a user's package
that trains through ``cotrainctl run`` exactly as the built-in ones do."""

from __future__ import annotations

import json
import os
import sqlite3
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from cotrainctl.errors import UsageError
from cotrainctl.policy.registry import POLICIES, PolicyClass, _adapt, policy_class

try:
    from cotrainctl.testing.datasets import write_synthetic_dataset
except ImportError:  # the module's former home
    from cotrainctl.train.synthetic import write_synthetic_dataset  # type: ignore[no-redef]

CLI = str(Path(sys.executable).with_name("cotrainctl"))


def test_builtin_classes_and_an_unknown_name() -> None:
    assert {"act", "diffusion"} <= set(POLICIES.names())
    assert policy_class("diffusion").config_class().__name__ == "PolicyConfig"
    assert policy_class("act").strategies == ("vanilla", "one_hot")
    with pytest.raises(UsageError, match="unknown policy class 'nope'; known: act, diffusion"):
        policy_class("nope")
    with pytest.raises(ValueError, match="strategy 'mmd' is not available for policy class "
                                         "'act'"):
        policy_class("act").check("mmd", "state")


def test_checking_a_recipe_class_imports_no_torch() -> None:
    code = ("import sys\nfrom cotrainctl.recipe.loader import load_recipe_text\n"
            "r = load_recipe_text('name: x\\npolicy: {class: act, preset: tiny}\\n"
            "datasets:\\n  target: {demos: 4}\\n', 'r.yaml')\n"
            "assert r.recipe.policy.policy_class == 'act'\n"
            "assert 'torch' not in sys.modules\n")
    subprocess.run([sys.executable, "-c", code], check=True, timeout=120)


def test_a_model_class_with_name_and_config_class_is_adapted() -> None:
    class Toy:
        """A toy policy."""

        name = "toy"
        config_class = dict
        strategies = ("vanilla",)

    entry = _adapt(Toy)
    assert entry == PolicyClass("toy", dict, Toy, ("vanilla",), ("pixels", "state"),
                                "A toy policy.")
    with pytest.raises(UsageError, match="neither a PolicyClass nor a class"):
        _adapt(object())


PLUGIN = '''
"""A user's policy class: an MLP regressing the action chunk from the state (L2)."""
from __future__ import annotations

from dataclasses import asdict, dataclass, field, replace
from typing import Any, ClassVar

import numpy as np
import torch
from torch import nn

from cotrainctl.policy.base import observation_tensors
from cotrainctl.policy.config import StrategyConfig
from cotrainctl.policy.model import TensorNormalizer, normalized_fields


@dataclass(frozen=True)
class MlpConfig:
    policy_class: ClassVar[str] = "mlp"
    preset: str = "tiny"
    observations: str = "state"
    hidden: int = 32
    n_obs_steps: int = 1
    horizon: int = 8
    n_action_steps: int = 4
    action_dim: int = 2
    image_size: int = 0
    cameras: tuple[str, ...] = ()
    strategy: StrategyConfig = field(default_factory=StrategyConfig)

    uses_state = property(lambda self: True)
    lowdim_obs_keys = property(lambda self: ("state", "target", "slider_state"))
    domain_code_dim = property(lambda self: 0)
    embedding_dim = property(lambda self: 9 * self.n_obs_steps)

    @classmethod
    def from_preset(cls, preset, *, image_size=None, strategy=None, observations="state",
                    **overrides):
        return cls(preset=preset, strategy=strategy or StrategyConfig(), **overrides)

    def validate(self):
        if self.observations != "state":
            raise ValueError("the mlp policy observes state only")
        return self

    def to_dict(self):
        return asdict(self)

    @classmethod
    def from_dict(cls, data):
        data = dict(data)
        return cls(strategy=StrategyConfig(**data.pop("strategy")), **data)


class MlpPolicy(nn.Module):
    """An MLP behaviour-cloning policy."""

    name = "mlp"
    config_class = MlpConfig
    strategies = ("vanilla",)
    observations = ("state",)

    def __init__(self, config, normalizer):
        super().__init__()
        self.config, self.normalizer = config, normalizer
        self.n_obs_steps, self.n_action_steps = config.n_obs_steps, config.n_action_steps
        self.horizon = config.horizon
        self.norm = TensorNormalizer(normalizer, normalized_fields(config))
        self.net = nn.Sequential(nn.Linear(config.embedding_dim, config.hidden), nn.ReLU(),
                                 nn.Linear(config.hidden, config.horizon * 2))

    def embed(self, obs, generator=None):
        parts = [self.norm.normalize(k, obs[k][:, : self.n_obs_steps].float())
                 for k in self.config.lowdim_obs_keys]
        return torch.cat(parts, -1).reshape(obs["state"].shape[0], -1)

    def domain_code(self, domains, drop=None):
        return None

    def conditioning(self, embedding, code):
        return embedding

    def sample(self, cond, *, uncond=None, cfg_weight=0.0, generator=None):
        return self.net(cond).reshape(-1, self.horizon, 2)

    def training_loss(self, batch, cond, generator):
        target = self.norm.normalize("action", batch["action"].float())
        return ((self.sample(cond) - target) ** 2).mean(dim=(1, 2))

    def _inference_conditioning(self, obs):
        return self.embed(observation_tensors(self.config, obs, "cpu")), None

    @torch.no_grad()
    def encode_observations(self, obs):
        return self._inference_conditioning(obs)[0]

    @torch.no_grad()
    def predict_action(self, obs, *, cfg_weight=None, generator=None):
        cond, _ = self._inference_conditioning(obs)
        return self.norm.unnormalize("action", self.sample(cond)).numpy().astype(np.float32)
'''


def _plugin_package(root: Path) -> Path:
    package = root / "site"
    (package / "mlp_policy").mkdir(parents=True)
    (package / "mlp_policy" / "__init__.py").write_text("")
    (package / "mlp_policy" / "policy.py").write_text(PLUGIN)
    info = package / "mlp_policy-0.1.dist-info"
    info.mkdir()
    (info / "METADATA").write_text("Metadata-Version: 2.1\nName: mlp-policy\nVersion: 0.1\n")
    (info / "entry_points.txt").write_text(
        "[cotrainctl.policies]\nmlp = mlp_policy.policy:MlpPolicy\n")
    return package


def _run(args: list[str], cwd: Path, pythonpath: Path) -> subprocess.CompletedProcess[str]:
    env = {**os.environ, "PYTHONPATH": str(pythonpath)}
    return subprocess.run([CLI, *args], cwd=cwd, env=env, capture_output=True, text=True,
                          timeout=600)


def _datasets(root: Path) -> None:
    for role, seed in (("target", 0), ("sim", 1), ("test", 2)):
        write_synthetic_dataset(root / f"{role}.zarr", 2, image_size=8, seed=seed)


RECIPE = """\
name: plugin
policy: {class: mlp, preset: tiny, observations: state}
train: {steps: 40, batch_size: 16, lr: 3.0e-3, warmup_steps: 2, checkpoints: 2, device: cpu}
datasets:
  target: {path: target.zarr}
  sim: {path: sim.zarr}
  test: {path: test.zarr}
sweep:
  alpha: [0.5]
eval: null
"""


@pytest.fixture
def plugin_on_path(tmp_path):  # type: ignore[no-untyped-def]
    """The user's package importable in this process, its entry point visible."""
    site = _plugin_package(tmp_path)
    sys.path.insert(0, str(site))
    POLICIES.refresh()
    yield site
    sys.path.remove(str(site))
    for name in [m for m in sys.modules if m.startswith("mlp_policy")]:
        del sys.modules[name]
    POLICIES.refresh()
    POLICIES._loaded.pop("mlp", None)


def test_a_users_policy_class_trains_and_reloads_in_process(tmp_path, plugin_on_path) -> None:
    from cotrainctl.data.episodes import EpisodeDataset
    from cotrainctl.data.sequence import WindowData
    from cotrainctl.train.checkpoint import load_policy
    from cotrainctl.train.config import TrainerConfig
    from cotrainctl.train.trainer import TrainData, Trainer, data_keys

    assert "mlp" in POLICIES.names()
    entry = policy_class("mlp")
    assert (entry.name, entry.strategies, entry.observations) == ("mlp", ("vanilla",),
                                                                  ("state",))
    config = entry.config_from_preset("tiny", observations="state")
    _datasets(tmp_path)

    def load(role: str) -> WindowData:
        return WindowData.from_dataset(EpisodeDataset.open(tmp_path / f"{role}.zarr"),
                                       data_keys(config))

    data = TrainData(test=load("test"), target=load("target"), sim=load("sim"))
    trainer = Trainer(config, TrainerConfig(steps=30, batch_size=16, lr=3e-3, warmup_steps=2,
                                            checkpoints=1, device="cpu", alpha=0.5,
                                            test_samples=16), data, tmp_path / "work")
    before = trainer.evaluate()["test_loss"]
    after = trainer.run().metrics[30]["test_loss"]
    assert after < before
    policy = load_policy(tmp_path / "work" / "checkpoints" / "30")
    assert type(policy).__name__ == "MlpPolicy"
    obs = trainer.test_windows.sample(np.arange(2), list(config.lowdim_obs_keys))
    trainer.ema.averaged.eval()
    np.testing.assert_array_equal(policy.predict_action(obs),
                                  trainer.ema.averaged.predict_action(obs))


@pytest.mark.slow  # three fresh processes import torch: minutes on a loaded machine
def test_a_users_policy_class_is_checked_by_validate_in_a_fresh_process(tmp_path) -> None:
    site = _plugin_package(tmp_path)
    recipe = tmp_path / "r.yaml"
    recipe.write_text(RECIPE)
    validated = _run(["validate", str(recipe)], tmp_path, site)
    assert validated.returncode == 0, validated.stderr
    # what the class supports is checked before anything runs
    bad = tmp_path / "bad.yaml"
    bad.write_text(RECIPE.replace("observations: state", "observations: pixels"))
    refused = _run(["validate", str(bad)], tmp_path, site)
    assert refused.returncode == 2
    assert "bad.yaml:2" in refused.stderr and "observations 'pixels' are not available for " \
        "policy class 'mlp'; use one of state" in refused.stderr
    assert "Traceback" not in refused.stderr
    # without the package on the path the name is unknown
    missing = _run(["validate", str(recipe)], tmp_path, tmp_path / "nowhere")
    assert missing.returncode == 2 and "unknown policy class 'mlp'" in missing.stderr


@pytest.mark.slow
def test_a_users_policy_class_trains_through_cotrainctl_run_in_a_subprocess(tmp_path) -> None:
    site = _plugin_package(tmp_path)
    _datasets(tmp_path)
    recipe = tmp_path / "r.yaml"
    recipe.write_text(RECIPE)
    ran = _run(["run", str(recipe), "--store", "store"], tmp_path, site)
    assert ran.returncode == 0, ran.stdout + ran.stderr
    with sqlite3.connect(tmp_path / "store" / "cotrain.db") as conn:
        train_id, state, params = conn.execute(
            "SELECT id, state, params FROM tasks WHERE kind = 'train'").fetchone()
        losses = dict(conn.execute("SELECT step, value FROM metrics WHERE task_id = ? AND "
                                   "name = 'test_loss' ORDER BY step", (train_id,)).fetchall())
    assert state == "succeeded" and json.loads(params)["policy_class"] == "mlp"
    assert sorted(losses) == [20, 40] and losses[40] < losses[20]
    latest = tmp_path / "store" / "artifacts" / "train" / train_id / "checkpoints" / "latest"
    stored = json.loads((latest / "config.json").read_text())
    assert stored["class"] == "mlp" and stored["policy"]["hidden"] == 32
    from safetensors.torch import load_file

    assert sorted(load_file(str(latest / "policy.safetensors"))) == [
        "net.0.bias", "net.0.weight", "net.2.bias", "net.2.weight", "norm.action_offset",
        "norm.action_scale", "norm.slider_state_offset", "norm.slider_state_scale",
        "norm.state_offset", "norm.state_scale", "norm.target_offset", "norm.target_scale"]
