import math

import numpy as np
import pytest

from cotrainctl.errors import UsageError
from cotrainctl.sim.initial_conditions import sample_initial_conditions
from cotrainctl.sim.scenario import SHIFTS, load_scenario, preset_names


def test_presets_carry_the_sim2target_gap() -> None:
    sim, target = load_scenario("sim"), load_scenario("target")
    assert sim.physics.model == "quasi_static" and target.physics.model == "multibody"
    assert not sim.visual.shadows and target.visual.shadows
    assert len(target.visual.lights) == 2
    assert target.physics.hydroelastic_margin_m == pytest.approx(1e-3)
    assert {"sim", "target", "sim_no_visual_gap", "sim_no_physics_gap"} <= set(preset_names())


def test_no_gap_variants_swap_one_section() -> None:
    sim, target = load_scenario("sim"), load_scenario("target")
    no_visual = load_scenario("sim_no_visual_gap")
    assert no_visual.visual == target.visual and no_visual.physics == sim.physics
    no_physics = load_scenario("sim_no_physics_gap")
    assert no_physics.physics == target.physics and no_physics.visual == sim.visual


def test_shifts_set_their_field_and_nothing_else() -> None:
    base = load_scenario("target")
    shifted = load_scenario("target", shifts={"com_y_offset": -0.06})
    assert shifted.physics.com_y_offset_m == -0.06
    assert shifted.visual == base.visual and shifted.task == base.task
    goal = load_scenario("target", shifts={"goal_y_offset": -0.05})
    assert goal.goal[1] == pytest.approx(base.goal[1] - 0.05)
    assert goal.physics == base.physics
    assert base.shifts == {}  # the loaded preset is never mutated


def test_every_shift_has_four_paper_levels() -> None:
    for name in ("color_mean", "color_randomization", "camera_yaw", "com_y_offset",
                 "goal_y_offset"):
        assert len(SHIFTS[name][2]) == 4
    assert SHIFTS["color_randomization"][2][-1] == pytest.approx(math.sqrt(3))


def test_bad_shift_and_preset_errors_name_the_problem() -> None:
    with pytest.raises(UsageError, match="shifts.colour: unknown shift; known: color_mean"):
        load_scenario("sim", shifts={"colour": 0.1})
    with pytest.raises(UsageError, match="shifts.com_y_offset: must be a number"):
        load_scenario("sim", shifts={"com_y_offset": "big"})
    with pytest.raises(UsageError, match="unknown scenario 'moon'; presets: sim"):
        load_scenario("moon")


def test_scenario_file_errors_list_fields(tmp_path) -> None:
    path = tmp_path / "bad.yaml"
    path.write_text("extends: sim\nname: bad\nphysics: {model: magic}\n")
    with pytest.raises(UsageError, match=r"physics.model"):
        load_scenario(path)


def test_initial_conditions_are_seeded_prefixes_inside_the_box() -> None:
    a = sample_initial_conditions(3, 20)
    assert a[:5] == sample_initial_conditions(3, 5)
    assert a != sample_initial_conditions(4, 20)
    poses = np.array([ic.slider_pose for ic in a])
    assert np.all(np.abs(poses[:, 0] - 0.587) <= 0.175)
    assert np.all(np.abs(poses[:, 1] + 0.0355) <= 0.25)
    assert all(ic.pusher_xy == (0.587, 0.15) for ic in a)
