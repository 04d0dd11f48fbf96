import json

import numpy as np
import pytest

from cotrainctl.data.mixture import MixtureSampler, natural_alpha
from cotrainctl.policy.config import SIM_DOMAIN, TARGET_DOMAIN


@pytest.mark.parametrize("alpha", [0.1, 0.25, 0.5, 0.75])
def test_empirical_alpha_within_binomial_tolerance(alpha: float) -> None:
    sampler = MixtureSampler(n_target=50, n_sim=2000, alpha=alpha, seed=3)
    draws = np.concatenate([sampler.draw(128).domains for _ in range(400)])
    n = len(draws)
    share = float(np.mean(draws == TARGET_DOMAIN))
    assert abs(share - alpha) < 4 * np.sqrt(alpha * (1 - alpha) / n)


def test_indices_stay_inside_each_dataset_and_cover_it() -> None:
    sampler = MixtureSampler(n_target=7, n_sim=11, alpha=0.5, seed=0)
    draws = [sampler.draw(256) for _ in range(20)]
    target = np.concatenate([d.indices[d.domains == TARGET_DOMAIN] for d in draws])
    sim = np.concatenate([d.indices[d.domains == SIM_DOMAIN] for d in draws])
    assert set(target.tolist()) == set(range(7))
    assert set(sim.tolist()) == set(range(11))


@pytest.mark.parametrize(("alpha", "domain"), [(0.0, SIM_DOMAIN), (1.0, TARGET_DOMAIN)])
def test_alpha_zero_and_one_use_one_dataset(alpha: float, domain: int) -> None:
    sampler = MixtureSampler(n_target=5 if alpha else 0, n_sim=0 if alpha else 5, alpha=alpha)
    assert np.all(sampler.draw(1000).domains == domain)


def test_natural_alpha_is_exact() -> None:
    assert natural_alpha(10, 2000) == 10 / 2010
    assert natural_alpha(50, 0) == 1.0
    assert natural_alpha(0, 500) == 0.0
    with pytest.raises(ValueError, match="both 0"):
        natural_alpha(0, 0)


def test_state_round_trip_continues_the_same_draws() -> None:
    sampler = MixtureSampler(20, 30, 0.3, seed=9)
    sampler.draw(10)
    state = json.loads(json.dumps(sampler.state_dict()))
    expected = [sampler.draw(16) for _ in range(3)]
    restored = MixtureSampler(20, 30, 0.3, seed=123)
    restored.load_state_dict(state)
    for want in expected:
        got = restored.draw(16)
        np.testing.assert_array_equal(got.domains, want.domains)
        np.testing.assert_array_equal(got.indices, want.indices)


def test_state_with_other_alpha_is_rejected() -> None:
    state = MixtureSampler(20, 30, 0.3).state_dict()
    with pytest.raises(ValueError, match="alpha=0.3"):
        MixtureSampler(20, 30, 0.5).load_state_dict(state)


def test_alpha_needing_a_missing_dataset_is_an_error() -> None:
    with pytest.raises(ValueError, match="target dataset has 0 windows"):
        MixtureSampler(0, 10, 0.25)
    with pytest.raises(ValueError, match=r"alpha must be in \[0, 1\]"):
        MixtureSampler(10, 10, 1.5)
