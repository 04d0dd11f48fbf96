"""bench/bench_lerobot.py: a clean skip without LeRobot, a matching LeRobot policy with it.

LeRobot lives in its own environment (``scripts/lerobot-venv.sh``), so one of the two groups
below runs and the other skips: the main environment checks that the bench stays out of the
way of ``make bench``; LeRobot's environment checks that the bench builds LeRobot's policy at
cotrainctl's sizes and runs LeRobot's training step and action selection on a batch drawn by
cotrainctl's trainer.
"""

from __future__ import annotations

import importlib.util
import math
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]
BENCH = ROOT / "bench" / "bench_lerobot.py"
HAS_LEROBOT = importlib.util.find_spec("lerobot") is not None


def _bench():  # type: ignore[no-untyped-def]
    spec = importlib.util.spec_from_file_location("bench_lerobot", BENCH)
    assert spec is not None and spec.loader is not None
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


@pytest.mark.skipif(HAS_LEROBOT, reason="LeRobot is installed: the bench runs instead")
def test_without_lerobot_the_bench_says_how_to_set_it_up_and_exits_0(tmp_path) -> None:
    result = ROOT / "bench" / "results" / "lerobot.json"
    before = result.stat().st_mtime_ns if result.exists() else None
    done = subprocess.run([sys.executable, str(BENCH), "--rounds", "1"], cwd=tmp_path,
                          capture_output=True, text=True, timeout=120)
    assert done.returncode == 0, done.stderr
    lines = done.stdout.strip().splitlines()
    assert len(lines) == 1 and "skipped" in lines[0]
    assert "scripts/lerobot-venv.sh" in lines[0] and "No module named 'lerobot'" in lines[0]
    assert (result.stat().st_mtime_ns if result.exists() else None) == before


def test_a_bad_configuration_is_a_usage_error() -> None:
    done = subprocess.run([sys.executable, str(BENCH), "--configs", "paper96,huge"],
                          capture_output=True, text=True, timeout=120)
    assert done.returncode == 2
    assert "--configs: unknown configuration 'huge'; known: paper96, paper64" in done.stderr


@pytest.mark.skipif(not HAS_LEROBOT, reason="needs LeRobot (scripts/lerobot-venv.sh)")
def test_lerobot_policy_matches_cotrainctl_sizes_and_trains(tmp_path) -> None:
    import torch

    sys.path.insert(0, str(ROOT / "bench"))
    bench = _bench()
    from bench_train import Setup, build_trainer

    from cotrainctl.policy.config import PolicyConfig

    torch.set_num_threads(1)
    # the paper's trunk (width 64, 32 keypoints) at a small image and U-Net, to stay fast
    config = PolicyConfig.from_preset("paper", image_size=48, down_dims=(32, 64, 128))
    trainer, _ = build_trainer(Setup("small", config, 4), tmp_path)
    batch, _ = trainer.next_batch()
    raw = bench.lerobot_batch(batch, config)
    assert raw["observation.images.cam0"].shape == (4, 2, 3, 48, 48)
    assert raw["observation.state"].shape == (4, 2, 6)
    run = bench.LeRobotRun(config, raw)
    model = run.accelerator.unwrap_model(run.policy).diffusion
    # LeRobot conditions its U-Net on as many numbers per step as cotrainctl
    cond_dim = model.unet.down_modules[0][0].cond_encoder[-1].in_features
    assert cond_dim == config.diffusion_step_embed_dim + config.global_cond_dim
    assert len(model.rgb_encoder) == len(config.cameras)  # one ResNet18 per camera
    ours = sum(p.numel() for p in trainer.policy.parameters())
    theirs = sum(p.numel() for p in run.policy.parameters())
    assert abs(theirs - ours) / ours < 0.01
    run.train_step()  # the first step of the warm-up runs at learning rate 0
    assert math.isfinite(run.last_loss) and run.last_loss > 0
    assert run.optimizer.param_groups[0]["lr"] > 0
    before = [p.detach().clone() for p in run.policy.parameters()]
    run.train_step()
    assert any(not torch.equal(a, p) for a, p in zip(before, run.policy.parameters(),
                                                       strict=True))
    action = run.predict()
    assert action.shape == (1, config.action_dim) and torch.isfinite(action).all()
