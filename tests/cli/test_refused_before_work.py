"""Recipes a task would refuse are refused by validate, run --dry-run and run (exit 2, the
store untouched); overrides are reported at <command line>."""

from __future__ import annotations

from pathlib import Path

import pytest

from cotrainctl.testing.cli import run_cli as cli

RECIPE = """\
name: refused
policy: {preset: tiny, observations: state}
train: {steps: 10, checkpoints: 1, device: cpu}
datasets:
  target: {demos: 5, shard_size: 5}
  sim: {env: sim, demos: 10, shard_size: 10}
eval: {trials: 2, video_trials: 1}
"""


@pytest.mark.parametrize("command", [["validate"], ["run", "--dry-run"], ["run"]])
def test_video_trials_with_state_observations_refused_before_any_write(
        monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str], tmp_path: Path,
        command: list[str]) -> None:
    recipe = tmp_path / "r.yaml"
    recipe.write_text(RECIPE)
    store = tmp_path / "store"
    extra = ["--store", str(store)] if command[0] == "run" else []
    code, _, err = cli(monkeypatch, capsys, *command, str(recipe), *extra)
    assert code == 2
    text = " ".join(err.split())
    assert f"{recipe}:7: eval.video_trials: video trials record camera images" in text
    assert "got 1" in text
    assert not store.exists()
    # the same through an override, located at the command line
    recipe.write_text(RECIPE.replace(", video_trials: 1", ""))
    code, _, err = cli(monkeypatch, capsys, *command, str(recipe), "eval.video_trials=3",
                       *extra)
    assert code == 2
    assert "<command line>: eval.video_trials: video trials record" in " ".join(err.split())
    assert not store.exists()


def test_override_forms_on_the_command_line(monkeypatch: pytest.MonkeyPatch,
                                            capsys: pytest.CaptureFixture[str],
                                            tmp_path: Path) -> None:
    recipe = tmp_path / "r.yaml"
    recipe.write_text(RECIPE.replace(", video_trials: 1", ""))
    code, out, err = cli(monkeypatch, capsys, "run", "--dry-run", str(recipe), "+train.lr=1e-3",
                         "~train.checkpoints", "+sweep.alpha=[1e-3, 0.5, 1]")
    assert code == 0, err
    assert "3 cells" in out
    code, _, err = cli(monkeypatch, capsys, "run", "--dry-run", str(recipe), "+train.nope=1")
    assert code == 2
    text = " ".join(err.split())
    assert "<command line>: train.nope: unknown field; allowed: alpha," in text
    assert f"{recipe}:1" not in text
    for bad in ("a.b", "=v", "a..b=1"):
        code, _, err = cli(monkeypatch, capsys, "run", "--dry-run", str(recipe), bad)
        assert code == 2 and f"<command line>: override '{bad}'" in " ".join(err.split())
