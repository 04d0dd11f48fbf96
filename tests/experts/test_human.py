import numpy as np
import pytest
from typer.testing import CliRunner

from cotrainctl.data.episodes import EpisodeDataset
from cotrainctl.experts.human import TeleopSession, direction_from_keys
from cotrainctl.sim.env import PushTEnv
from cotrainctl.sim.initial_conditions import InitialCondition


@pytest.fixture(scope="module")
def env() -> PushTEnv:
    return PushTEnv("sim", image_size=16, render=True)


def test_keys_move_the_pusher(env, tmp_path) -> None:
    session = TeleopSession(env, tmp_path / "human.zarr", speed_m_s=0.1)
    start = env.pusher_xy.copy()
    session.step(direction_from_keys({"right"}))
    session.step(direction_from_keys({"right", "up"}))
    diagonal = 0.01 / np.sqrt(2)  # same speed in every direction
    np.testing.assert_allclose(env.pusher_xy - start, [0.01 + diagonal, diagonal], atol=1e-9)


def test_successful_episodes_are_saved_and_failures_dropped(env, tmp_path) -> None:
    store = tmp_path / "human.zarr"
    session = TeleopSession(env, store)
    at_goal = InitialCondition(tuple(env.goal), (0.587, 0.15))
    session.new_episode(at_goal)
    info = session.step((0.0, 0.0))
    assert info.success and session.saved == 1
    session.finish(keep=False)
    assert session.dropped == 1
    data = EpisodeDataset.open(store)
    assert data.n_episodes == 1 and data.attrs["expert"] == "human"
    assert data.episode(0)["overhead_camera"].shape == (1, 16, 16, 3)
    resumed = TeleopSession(env, store)
    assert resumed.saved == 1


def test_teleop_command_needs_a_terminal(tmp_path) -> None:
    import typer

    from cotrainctl.cli import teleop

    app = typer.Typer()
    teleop.register(app)
    app.command("noop")(lambda: None)
    result = CliRunner().invoke(app, ["teleop", "-o", str(tmp_path / "x.zarr"),
                                      "--frontend", "terminal"])
    assert result.exit_code != 0
    assert "interactive terminal" in str(result.exception)
