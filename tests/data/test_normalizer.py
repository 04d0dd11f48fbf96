import json

import numpy as np
import pytest

from cotrainctl.data.normalizer import Normalizer


def _sources() -> list[dict[str, np.ndarray]]:
    rng = np.random.default_rng(0)
    a = {"action": rng.uniform(0.2, 0.6, (50, 2)), "state": np.ones((50, 3))}
    b = {"action": rng.uniform(-0.1, 0.4, (30, 2)), "state": np.ones((30, 3))}
    return [a, b]


def test_fit_spans_every_source_and_maps_to_unit_range() -> None:
    sources = _sources()
    norm = Normalizer.fit(sources, ["action"])
    both = np.concatenate([s["action"] for s in sources])
    np.testing.assert_allclose(norm.stats["action"].min, both.min(axis=0))
    np.testing.assert_allclose(norm.stats["action"].max, both.max(axis=0))
    scaled = norm.normalize("action", both)
    np.testing.assert_allclose(scaled.min(axis=0), -1.0, atol=1e-6)
    np.testing.assert_allclose(scaled.max(axis=0), 1.0, atol=1e-6)
    np.testing.assert_allclose(norm.unnormalize("action", scaled), both, atol=1e-6)


def test_constant_field_maps_to_zero_and_back() -> None:
    norm = Normalizer.fit(_sources(), ["state"])
    np.testing.assert_allclose(norm.normalize("state", np.ones((4, 3))), 0.0)
    np.testing.assert_allclose(norm.unnormalize("state", np.zeros((4, 3))), 1.0)


def test_json_round_trip(tmp_path) -> None:
    norm = Normalizer.fit(_sources(), ["action", "state"])
    norm.to_json(tmp_path / "n.json")
    again = Normalizer.from_json(tmp_path / "n.json")
    x = np.array([[0.3, 0.1]])
    np.testing.assert_array_equal(norm.normalize("action", x), again.normalize("action", x))
    assert set(json.loads((tmp_path / "n.json").read_text())) == {"action", "state"}


def test_missing_field_is_named() -> None:
    with pytest.raises(ValueError, match="source 1 has no field 'target'"):
        Normalizer.fit([{"target": np.zeros((2, 3))}, {"action": np.zeros((2, 2))}], ["target"])


def test_from_bounds_fixes_the_range_whatever_the_data() -> None:
    norm = Normalizer.from_bounds({"action": ((0.0, -1.0), (2.0, 1.0)), "state": ((0,), (1,))},
                                  ["action"])
    assert list(norm.stats) == ["action"]
    np.testing.assert_allclose(norm.normalize("action", np.array([[0.0, -1.0], [2.0, 1.0],
                                                                  [1.0, 0.5], [3.0, 2.0]])),  # extrapolates
                               [[-1.0, -1.0], [1.0, 1.0], [0.0, 0.5], [2.0, 2.0]])
    again = Normalizer.from_dict(json.loads(json.dumps(norm.to_dict())))
    assert again.to_dict() == norm.to_dict()


def test_from_bounds_refuses_missing_or_unordered_bounds() -> None:
    with pytest.raises(ValueError, match="no bounds for field 'target'"):
        Normalizer.from_bounds({"action": ((0.0,), (1.0,))}, ["action", "target"])
    with pytest.raises(ValueError, match="min <= max"):
        Normalizer.from_bounds({"action": ((1.0, 0.0), (0.0, 1.0))}, ["action"])
    with pytest.raises(ValueError, match="min <= max"):
        Normalizer.from_bounds({"action": ((0.0,), (1.0, 2.0))}, ["action"])
