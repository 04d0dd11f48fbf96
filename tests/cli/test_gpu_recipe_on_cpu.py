"""A recipe that asks for a GPU on a runner without GPU slots is refused loudly by cost,
run --dry-run and run, before anything is made (the paper recipes train with device: cuda)."""

from __future__ import annotations

from pathlib import Path

from tests.cli.test_cli_core import RECIPE, cli

LOCAL = "type: local\ncpus: 2\ngpus: 0\n"


def test_gpu_tasks_on_a_cpu_runner_are_refused_before_work(monkeypatch, capsys,  # type: ignore[no-untyped-def]
                                                           tmp_path: Path) -> None:
    recipe = tmp_path / "r.yaml"
    recipe.write_text(RECIPE.replace("train: {steps: 10}", "train: {steps: 10, device: cuda}"))
    runner = tmp_path / "cpu.yaml"
    runner.write_text(LOCAL)
    store = tmp_path / "store"
    for command in (["cost", str(recipe)], ["run", str(recipe), "--dry-run"],
                    ["run", str(recipe)]):
        code, _, err = cli(monkeypatch, capsys, *command, "--runner", str(runner),
                           "--store", str(store))
        assert code == 2 and "ask for a GPU" in err and "train.device=cpu" in err, (command, err)
        assert "Traceback" not in err
    assert not store.exists()
    # the same recipe on the CPU plans and forecasts as usual
    code, _, err = cli(monkeypatch, capsys, "cost", str(recipe), "train.device=cpu", "--runner",
                       str(runner), "--store", str(store))
    assert code == 0, err
