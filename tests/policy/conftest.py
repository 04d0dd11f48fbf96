import numpy as np
import pytest
import torch

from cotrainctl.data.normalizer import Normalizer
from cotrainctl.policy.config import PolicyConfig, StrategyConfig

IMAGE = 40


@pytest.fixture(autouse=True)
def _one_thread():
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(threads)


@pytest.fixture(scope="session")
def normalizer() -> Normalizer:
    rng = np.random.default_rng(0)
    return Normalizer.fit([{"state": rng.uniform(0.3, 0.8, (64, 3)),
                            "target": rng.uniform(-0.1, 0.1, (64, 3)),
                            "action": rng.uniform(0.3, 0.8, (64, 2))}],
                          ["state", "target", "action"])


@pytest.fixture
def micro_config():
    return _micro_config


@pytest.fixture
def observations():
    return _observations


def _micro_config(strategy: str = "vanilla", **options) -> PolicyConfig:
    """The tiny preset shrunk further so that tests run in seconds."""
    return PolicyConfig.from_preset("tiny", image_size=IMAGE, down_dims=(32, 64), keypoints=8,
                                    diffusion_step_embed_dim=32,
                                    strategy=StrategyConfig(name=strategy, **options))


def _observations(batch: int, image: int = IMAGE, seed: int = 0) -> dict[str, np.ndarray]:
    rng = np.random.default_rng(seed)
    return {"state": rng.uniform(0.3, 0.8, (batch, 2, 3)).astype(np.float32),
            "target": rng.uniform(-0.1, 0.1, (batch, 2, 3)).astype(np.float32),
            "overhead_camera": rng.integers(0, 256, (batch, 2, image, image, 3), dtype=np.uint8),
            "wrist_camera": rng.integers(0, 256, (batch, 2, image, image, 3), dtype=np.uint8)}
