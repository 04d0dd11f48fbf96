import pytest
import torch

from cotrainctl.data.episodes import EpisodeDataset
from cotrainctl.data.sequence import WindowData
from cotrainctl.policy.config import PolicyConfig, StrategyConfig
from cotrainctl.testing.datasets import write_synthetic_dataset
from cotrainctl.train.trainer import TrainData, data_keys

IMAGE = 40


@pytest.fixture(autouse=True)
def _one_thread():
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(threads)


def _config(strategy: str = "vanilla", **options) -> PolicyConfig:
    return PolicyConfig.from_preset("tiny", image_size=IMAGE, down_dims=(32, 64), keypoints=8,
                                    diffusion_step_embed_dim=32,
                                    strategy=StrategyConfig(name=strategy, **options))


@pytest.fixture
def micro_config():
    return _config


@pytest.fixture(scope="session")
def stores(tmp_path_factory):
    root = tmp_path_factory.mktemp("stores")
    return {"target": write_synthetic_dataset(root / "target.zarr", 2, image_size=IMAGE, seed=0),
            "sim": write_synthetic_dataset(root / "sim.zarr", 3, image_size=IMAGE, seed=1,
                                           domain_shift=0.2),
            "test": write_synthetic_dataset(root / "test.zarr", 1, image_size=IMAGE, seed=2)}


@pytest.fixture(scope="session")
def train_data(stores) -> TrainData:
    keys = data_keys(_config())

    def load(role: str) -> WindowData:
        return WindowData.from_dataset(EpisodeDataset.open(stores[role]), keys)

    return TrainData(test=load("test"), target=load("target"), sim=load("sim"))
