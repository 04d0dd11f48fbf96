import json
import math

import numpy as np
import pytest
import torch

from cotrainctl.train.checkpoint import (
    LATEST_POINTER,
    PUBLISHED_FILES,
    latest_checkpoint,
    load_policy,
    read_checkpoint,
)
from cotrainctl.train.config import TrainerConfig
from cotrainctl.train.ema import EMA
from cotrainctl.train.trainer import TrainData, Trainer, cosine_with_warmup


class Interrupt(Exception):
    pass


def _config(**overrides) -> TrainerConfig:
    values = {"steps": 8, "batch_size": 4, "lr": 1e-3, "alpha": 0.5, "warmup_steps": 3,
              "checkpoints": 2, "save_every": 3, "log_every": 3, "test_samples": 4,
              "device": "cpu"}
    values.update(overrides)
    return TrainerConfig(**values)


def _interrupt_at(step: int):
    def callback(progress) -> None:
        if progress.step == step:
            raise Interrupt
    return callback


def _weights(trainer: Trainer) -> dict[str, torch.Tensor]:
    out = {f"model.{k}": v for k, v in trainer.policy.state_dict().items()}
    out.update({f"ema.{k}": v for k, v in trainer.ema.averaged.state_dict().items()})
    return out


@pytest.mark.parametrize(("strategy", "interrupt"), [
    ("adversarial", 7),  # resumes from a between-checkpoints state (step 6)
    pytest.param("vanilla", 5, marks=pytest.mark.slow),  # resumes from checkpoint step 4
    pytest.param("cfg", 4, marks=pytest.mark.slow),  # from step 3, interrupted before saving 4
])
def test_resume_after_interruption_is_bit_exact(tmp_path, micro_config, train_data, strategy,
                                                interrupt) -> None:
    config = micro_config(strategy)
    straight = Trainer(config, _config(), train_data, tmp_path / "a")
    straight.run()
    interrupted = Trainer(config, _config(), train_data, tmp_path / "b",
                          on_progress=_interrupt_at(interrupt))
    with pytest.raises(Interrupt):
        interrupted.run()
    saved = latest_checkpoint(tmp_path / "b" / "checkpoints")
    assert saved is not None and int(saved.name) < interrupt
    resumed = Trainer(config, _config(), train_data, tmp_path / "b")
    result = resumed.run()
    assert resumed.step == 8 and result.checkpoint_steps == [4, 8]
    want, got = _weights(straight), _weights(resumed)
    assert want.keys() == got.keys()
    for key in want:
        assert torch.equal(want[key], got[key]), key
    assert result.metrics == straight.metrics
    if strategy == "adversarial":
        for a, b in zip(straight.strategy.discriminator.parameters(),
                        resumed.strategy.discriminator.parameters(), strict=True):
            assert torch.equal(a, b)


def test_checkpoints_on_disk(tmp_path, micro_config, train_data) -> None:
    metrics: list[tuple[str, float, int]] = []
    trainer = Trainer(micro_config(), _config(), train_data, tmp_path,
                      data_ids={"target": "t1", "sim": "s1", "test": "x1"},
                      on_metric=lambda name, value, step: metrics.append((name, value, step)))
    result = trainer.run()
    root = tmp_path / "checkpoints"
    assert sorted(p.name for p in root.iterdir() if p.is_dir()) == ["4", "8"]
    assert (root / LATEST_POINTER).read_text() == "8"
    for step in (4, 8):
        info = json.loads((root / str(step) / "checkpoint.json").read_text())
        assert info["step"] == step and info["data"] == {"target": "t1", "sim": "s1", "test": "x1"}
        assert info["code_version"].startswith("0.")
        assert set(info["metrics"]) == {"test_loss", "action_mse", "stand_still_mse",
                                        "test_loss_se", "action_mse_se", "stand_still_mse_se"}
        assert all((root / str(step) / name).exists() for name in PUBLISHED_FILES)
    # only the newest folder keeps the training state
    assert sorted(p.name for p in (root / "4").iterdir()) == sorted(PUBLISHED_FILES)
    assert (root / "8" / "state.json").exists() and (root / "8" / "model.safetensors").exists()
    names = [(name, step) for name, _, step in metrics if not name.endswith("_se")]
    assert names == [("train_loss", 3), ("test_loss", 4), ("action_mse", 4),
                     ("stand_still_mse", 4), ("train_loss", 6), ("train_loss", 8),
                     ("test_loss", 8), ("action_mse", 8), ("stand_still_mse", 8)]
    final = result.metrics[8]
    assert final["test_loss"] > 0 and final["action_mse"] > 0
    # standard errors over the test windows: positive and well below the means they qualify
    for name in ("test_loss", "action_mse", "stand_still_mse"):
        assert 0 < final[f"{name}_se"] < final[name]
    # the stand-still baseline does not depend on the policy: equal at every checkpoint
    assert result.metrics[4]["stand_still_mse"] == final["stand_still_mse"]


def test_load_policy_gives_the_ema_policy(tmp_path, micro_config, train_data) -> None:
    trainer = Trainer(micro_config("one_hot"), _config(steps=4, checkpoints=1), train_data,
                      tmp_path)
    trainer.run()
    policy = load_policy(tmp_path / "checkpoints" / "4")
    batch = trainer.test_windows.sample(np.arange(3), ["state", "target", "overhead_camera",
                                                       "wrist_camera"])
    obs = {k: v for k, v in batch.items()}
    a = policy.predict_action(obs, generator=torch.Generator().manual_seed(0))
    trainer.ema.averaged.eval()
    b = trainer.ema.averaged.predict_action(obs, generator=torch.Generator().manual_seed(0))
    np.testing.assert_array_equal(a, b)
    assert policy.config == trainer.policy_config


def test_a_few_steps_reduce_the_test_loss(tmp_path, micro_config, train_data) -> None:
    data = TrainData(test=train_data.target, target=train_data.target)
    config = _config(steps=50, batch_size=16, lr=3e-3, alpha=1.0, warmup_steps=5,
                     checkpoints=1, save_every=1000, ema_max_decay=0.9)
    trainer = Trainer(micro_config(), config, data, tmp_path)
    before = trainer.evaluate()
    after = trainer.run().metrics[50]
    assert after["test_loss"] < before["test_loss"] / 2
    assert after["action_mse"] < before["action_mse"]


@pytest.mark.slow
def test_tiny_policy_overfits_two_episodes(tmp_path, micro_config, train_data) -> None:
    data = TrainData(test=train_data.target, target=train_data.target)
    config = _config(steps=1500, batch_size=32, lr=1e-3, alpha=1.0, warmup_steps=50,
                     checkpoints=1, save_every=10_000, ema_max_decay=0.999, test_samples=64)
    trainer = Trainer(micro_config(), config, data, tmp_path)
    before = trainer.evaluate()["action_mse"]
    after = trainer.run().metrics[1500]["action_mse"]
    assert after <= before / 10


def test_finetune_starts_from_the_parent_weights(tmp_path, micro_config, train_data) -> None:
    parent = Trainer(micro_config("one_hot"), _config(steps=4, checkpoints=1), train_data,
                     tmp_path / "parent")
    parent.run()
    parent_ckpt = tmp_path / "parent" / "checkpoints" / "4"
    target_only = TrainData(test=train_data.test, target=train_data.target)
    child = Trainer(micro_config(), _config(steps=3, alpha=1.0, checkpoints=1, lr=1e-4),
                    target_only, tmp_path / "child", init_from=parent_ckpt)
    parent_ema = read_checkpoint(parent_ckpt).ema_weights
    for name, value in child.policy.state_dict().items():
        assert torch.equal(value, parent_ema[name]), name
    assert child.policy_config.strategy.name == "one_hot"  # the parent's config wins
    np.testing.assert_array_equal(child.normalizer.stats["action"].min,
                                  parent.normalizer.stats["action"].min)
    child.run()
    changed = any(not torch.equal(v, parent_ema[k]) for k, v in child.policy.state_dict().items())
    assert changed


def test_ema_decay_schedule() -> None:
    ema = EMA(torch.nn.Linear(2, 2), power=0.75, max_decay=0.9999)
    decays = []
    for _ in range(4):
        decays.append(ema.decay())
        ema.step_count += 1
    assert decays[:2] == [0.0, 0.0]
    assert decays[2] == pytest.approx(1 - 2 ** -0.75)
    ema.step_count = 10**9
    assert ema.decay() == 0.9999


def test_cosine_schedule_with_warmup() -> None:
    factor = cosine_with_warmup(10, 110)
    assert factor(0) == 0.0 and factor(5) == 0.5 and factor(10) == 1.0
    assert factor(60) == pytest.approx(0.5) and factor(110) == pytest.approx(0.0, abs=1e-12)
    assert math.isclose(factor(35), 0.5 * (1 + math.cos(math.pi * 0.25)))


def test_missing_data_and_wrong_images_are_errors(tmp_path, micro_config, train_data) -> None:
    with pytest.raises(ValueError, match="alpha=0.5 needs a sim dataset"):
        Trainer(micro_config(), _config(), TrainData(test=train_data.test,
                                                    target=train_data.target), tmp_path)
    from cotrainctl.policy.config import PolicyConfig

    wrong = PolicyConfig.from_preset("tiny", image_size=48)
    with pytest.raises(ValueError, match="expects image_size=48"):
        Trainer(wrong, _config(), train_data, tmp_path)
    with pytest.raises(ValueError, match=r"train.checkpoints \(20\) must be <= train.steps"):
        _config(checkpoints=20).validate()


def test_bf16_autocast_trains_float32_weights(tmp_path, micro_config, train_data) -> None:
    trainer = Trainer(micro_config("mmd"), _config(bf16=True), train_data, tmp_path)
    before = {k: v.clone() for k, v in trainer.policy.state_dict().items()}
    losses = [trainer.train_step() for _ in range(2)]
    assert all(math.isfinite(loss) for loss in losses)
    after = trainer.policy.state_dict()
    assert all(v.dtype == before[k].dtype for k, v in after.items())
    assert any(not torch.equal(v, before[k]) for k, v in after.items())


@pytest.mark.slow
def test_compiled_loss_matches_eager(tmp_path, micro_config, train_data) -> None:
    eager = Trainer(micro_config(), _config(), train_data, tmp_path / "eager")
    compiled = Trainer(micro_config(), _config(compile=True), train_data, tmp_path / "compiled")
    assert compiled.train_step() == pytest.approx(eager.train_step(), rel=1e-4)


def _gradient_norms_at_each_step(trainer: Trainer) -> list[float]:
    """Runs ``trainer`` and returns the global gradient norm its optimizer saw at each step."""
    from cotrainctl.train.trainer import grad_norm

    seen: list[float] = []
    step = trainer.optimizer.step

    def recording(*args, **kwargs):  # type: ignore[no-untyped-def]
        seen.append(float(grad_norm(trainer.policy.parameters())))
        return step(*args, **kwargs)

    trainer.optimizer.step = recording  # type: ignore[method-assign]
    trainer.run()
    return seen


# the spy wraps optimizer.step after the scheduler wrapped it, which torch warns of
@pytest.mark.filterwarnings("ignore:Seems like `optimizer.step\\(\\)` has been overridden")
def test_grad_clip_norm_bounds_every_gradient_the_optimizer_sees(tmp_path, micro_config,
                                                                  train_data) -> None:
    """``train.grad_clip_norm``: the optimizer steps on gradients of at most that global norm;
    unclipped, the same training's gradients are larger, so the bound is the clipping's."""
    free = _gradient_norms_at_each_step(
        Trainer(micro_config(), _config(), train_data, tmp_path / "free"))
    bound = 0.5 * min(free)
    clipped = _gradient_norms_at_each_step(
        Trainer(micro_config(), _config(grad_clip_norm=bound), train_data, tmp_path / "clip"))
    assert len(free) == len(clipped) == 8
    assert min(free) > bound
    assert max(clipped) <= bound * (1 + 1e-5)
    assert clipped[0] == pytest.approx(bound, rel=1e-5)  # the first step's gradients are the same
