import numpy as np
import pytest

from cotrainctl.sim.geometry import SHAPES, get_shape
from cotrainctl.sim.quasi_static import QuasiStaticModel

T = SHAPES["T"]
STEM_BOTTOM = min(b.cy - b.height / 2 for b in T.boxes)


def model(mu: float = 0.1, cof: tuple[float, float] = (0.0, 0.0)) -> QuasiStaticModel:
    return QuasiStaticModel(T, pusher_radius=0.015, mu_pusher=mu, center_of_friction=cof)


def test_no_motion_without_contact() -> None:
    slider = np.array([0.5, 0.0, 0.3])
    moved = model().step(slider, np.array([0.8, 0.3]), np.array([0.7, 0.3]))
    np.testing.assert_array_equal(moved, slider)


def test_pushing_away_from_the_slider_does_not_pull_it() -> None:
    slider = np.array([0.5, 0.0, 0.0])
    start = np.array([0.5, STEM_BOTTOM - 0.015])  # touching the stem's end
    moved = model().step(slider, start, start - [0.0, 0.05])
    np.testing.assert_allclose(moved, slider, atol=1e-9)


def test_push_through_the_centre_of_mass_translates_without_rotation() -> None:
    slider = np.array([0.5, 0.0, 0.0])
    start = np.array([0.5, STEM_BOTTOM - 0.015 - 0.01])  # 1 cm gap, then 9 cm of pushing
    moved = model().step(slider, start, start + [0.0, 0.10])
    assert moved[2] == pytest.approx(0.0, abs=1e-9)
    assert moved[0] == pytest.approx(0.5, abs=1e-9)
    assert moved[1] == pytest.approx(0.09, abs=1e-3)


def test_off_centre_push_rotates_toward_the_pusher_side() -> None:
    slider = np.array([0.5, 0.0, 0.0])
    bar_top = max(b.cy + b.height / 2 for b in T.boxes)
    start = np.array([0.56, bar_top + 0.016])  # right end of the bar, pushing down
    moved = model().step(slider, start, start - [0.0, 0.05])
    assert moved[2] < -0.1  # clockwise: the right side goes down
    assert moved[1] < 0.0


def test_com_offset_changes_the_motion_of_the_same_push() -> None:
    slider = np.array([0.5, 0.0, 0.0])
    start = np.array([0.5, STEM_BOTTOM - 0.016])
    straight = model().step(slider, start, start + [0.02, 0.08])
    shifted = model(cof=(0.0, 0.03)).step(slider, start, start + [0.02, 0.08])
    assert not np.allclose(straight, shifted, atol=1e-4)


def test_batched_step_matches_single_steps() -> None:
    m = model()
    sliders = np.array([[0.5, 0.0, 0.0], [0.5, 0.0, 0.5], [0.4, 0.1, -1.0]])
    starts = np.array([[0.5, -0.13], [0.45, -0.1], [0.9, 0.9]])
    ends = starts + [0.0, 0.06]
    batch = m.step(sliders, starts, ends)
    for i in range(3):
        np.testing.assert_allclose(batch[i], m.step(sliders[i], starts[i], ends[i]), atol=1e-9)


def test_signed_distance_of_the_t() -> None:
    bar_top = max(b.cy + b.height / 2 for b in T.boxes)
    dist, normal = T.signed_distance(np.array([[0.0, bar_top + 0.05], [0.0, 0.0]]))
    assert dist[0] == pytest.approx(0.05)
    np.testing.assert_allclose(normal[0], [0.0, 1.0])
    assert dist[1] < 0


def test_t_geometry_matches_the_paper() -> None:
    assert T.area == pytest.approx(0.1651 * 0.04064 + 0.04064 * 0.12446)
    centroid = sum(np.array([b.cx, b.cy]) * b.width * b.height for b in T.boxes) / T.area
    np.testing.assert_allclose(centroid, 0.0, atol=1e-12)
    bar, stem = T.boxes
    assert bar.cy - stem.cy == pytest.approx(0.08255)


def test_unknown_shape_lists_choices() -> None:
    with pytest.raises(ValueError, match="known: T, square"):
        get_shape("hexagon")
