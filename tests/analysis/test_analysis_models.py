"""Power laws, probes, kNN attribution and behaviour curves on constructed data."""

import numpy as np
import pytest

from cotrainctl.analysis.behaviour import mean_behaviour_curve
from cotrainctl.analysis.knn import knn_target_shares, pair_distances
from cotrainctl.analysis.power_laws import fit_line_loglog, fit_power_law
from cotrainctl.analysis.probes import fit_probe

PLANTED_A, PLANTED_B = -0.332, -0.397


def _grid() -> tuple[np.ndarray, np.ndarray]:
    sim, target = np.meshgrid([100, 250, 500, 2000, 4000], [10, 50, 150])
    return sim.ravel().astype(float), target.ravel().astype(float)


def test_power_law_recovers_planted_exponents_exactly_without_noise():
    sim, target = _grid()
    loss = 0.7 * sim**PLANTED_A * target**PLANTED_B
    fit = fit_power_law(sim, target, loss, n_bootstrap=0)
    assert fit.a == pytest.approx(PLANTED_A, abs=1e-9)
    assert fit.b == pytest.approx(PLANTED_B, abs=1e-9)
    assert fit.c == pytest.approx(0.7, rel=1e-9)
    assert fit.r2 == pytest.approx(1.0)
    assert np.isnan(fit.a_ci[0])


def test_power_law_with_noise_within_tolerance_and_ci_covers_truth():
    rng = np.random.default_rng(3)
    sim, target = _grid()
    sim, target = np.tile(sim, 4), np.tile(target, 4)
    loss = 0.7 * sim**PLANTED_A * target**PLANTED_B * np.exp(rng.normal(0, 0.03, sim.size))
    fit = fit_power_law(sim, target, loss, n_bootstrap=500, seed=1)
    assert abs(fit.a - PLANTED_A) < 0.02
    assert abs(fit.b - PLANTED_B) < 0.02
    assert fit.r2 > 0.95
    assert fit.a_ci[0] < PLANTED_A < fit.a_ci[1]
    assert fit.b_ci[0] < PLANTED_B < fit.b_ci[1]
    assert fit.a_ci[1] - fit.a_ci[0] < 0.05


def test_power_law_r2_drops_with_heavy_noise():
    rng = np.random.default_rng(0)
    sim, target = _grid()
    loss = sim**PLANTED_A * target**PLANTED_B * np.exp(rng.normal(0, 1.0, sim.size))
    assert fit_power_law(sim, target, loss, n_bootstrap=0).r2 < 0.8


def test_power_law_needs_two_target_sizes():
    with pytest.raises(ValueError, match="two distinct"):
        fit_power_law([100, 250, 500, 2000], [50] * 4, [0.1, 0.09, 0.08, 0.07], n_bootstrap=0)


def test_power_law_rejects_non_positive_values():
    sim, target = _grid()
    values = np.ones_like(sim)
    values[3] = 0.0
    with pytest.raises(ValueError, match="values must be finite and > 0"):
        fit_power_law(sim, target, values)


def test_line_fit_slope():
    fit = fit_line_loglog([10, 100, 1000], [1.0, 0.5, 0.25])
    assert fit.slope == pytest.approx(np.log10(0.5))
    assert fit.r2 == pytest.approx(1.0)


def test_probe_reaches_full_accuracy_on_separable_embeddings():
    rng = np.random.default_rng(0)
    labels = np.repeat([0, 1], 300)
    features = rng.normal(size=(600, 32))
    features[labels == 1] += 4.0 / np.sqrt(32) * 3
    fit = fit_probe(features, labels, seed=0)
    assert fit.accuracy >= 0.99
    assert fit.n_test == 150 and fit.n_train == 450


def test_probe_is_at_chance_on_identically_distributed_embeddings():
    rng = np.random.default_rng(1)
    labels = np.repeat([0, 1], 1000)
    features = rng.normal(size=(2000, 16))
    fit = fit_probe(features, labels, seed=0)
    assert abs(fit.accuracy - 0.5) < 0.06


def test_probe_rejects_non_binary_labels():
    with pytest.raises(ValueError, match="labels must be 0"):
        fit_probe(np.zeros((6, 2)), np.array([0, 1, 2, 0, 1, 2]))


def test_pair_distance_is_action_norm_plus_tau_embedding_norm():
    distances = pair_distances(
        np.array([[0.0, 0.0]]),
        np.array([[0.0, 0.0]]),
        np.array([[3.0, 4.0]]),
        np.array([[0.0, 2.0]]),
        tau=0.5,
    )
    assert distances[0, 0] == pytest.approx(5.0 + 0.5 * 2.0)


def test_knn_shares_on_constructed_case():
    # training actions: 3 target chunks near (0, 0), 3 sim chunks near (10, 0), one shape (1, 2)
    train_actions = np.array(
        [[[0, 0]], [[0.1, 0]], [[0, 0.1]], [[10, 0]], [[10.1, 0]], [[10, 0.1]]]
    )
    train_embeddings = np.zeros((6, 4))
    is_target = np.array([True, True, True, False, False, False])
    queries = np.array([[[0.05, 0.0]], [[10.05, 0.0]], [[3.0, 0.0]]])
    shares = knn_target_shares(
        queries, np.zeros((3, 4)), train_actions, train_embeddings, is_target, k=3, tau=1.0
    )
    np.testing.assert_allclose(shares, [1.0, 0.0, 1.0])
    # k = 4 always reaches across: 3 of 4 from the near side
    shares4 = knn_target_shares(
        queries, np.zeros((3, 4)), train_actions, train_embeddings, is_target, k=4
    )
    np.testing.assert_allclose(shares4, [0.75, 0.25, 0.75])


def test_knn_embedding_term_decides_when_actions_tie():
    train_actions = np.zeros((4, 1, 2))
    train_embeddings = np.array([[0.0], [0.1], [5.0], [5.1]])
    is_target = np.array([False, False, True, True])
    query = np.zeros((1, 1, 2))
    near_target = knn_target_shares(
        query, np.array([[5.0]]), train_actions, train_embeddings, is_target, k=2, tau=1.0
    )
    near_sim = knn_target_shares(
        query, np.array([[0.0]]), train_actions, train_embeddings, is_target, k=2, tau=1.0
    )
    assert near_target[0] == 1.0 and near_sim[0] == 0.0


def test_knn_rejects_k_larger_than_training_set():
    with pytest.raises(ValueError, match="k must be in"):
        knn_target_shares(
            np.zeros((1, 2)),
            np.zeros((1, 1)),
            np.zeros((2, 2)),
            np.zeros((2, 1)),
            np.array([1, 0]),
            k=3,
        )


def test_behaviour_mean_holds_last_value():
    curve = mean_behaviour_curve([np.array([1.0, 0.5, 0.2]), np.array([1.0, 0.8, 0.6, 0.4, 0.3])])
    np.testing.assert_allclose(curve.mean, [1.0, 0.65, 0.4, 0.3, 0.25])
    assert curve.count == 2
    assert curve.se[0] == pytest.approx(0.0)


def test_behaviour_normalize_divides_by_start():
    curve = mean_behaviour_curve([np.array([2.0, 1.0]), np.array([4.0, 1.0])], normalize=True)
    np.testing.assert_allclose(curve.mean, [1.0, 0.375])


def test_grouped_probe_holds_out_whole_episodes_and_is_not_fooled_by_episode_identity():
    from cotrainctl.analysis.probes import grouped_split

    rng = np.random.default_rng(3)
    # 12 episodes per class, 20 windows each; the feature identifies the episode, not the class
    episodes = np.repeat(np.arange(24), 20)
    labels = (episodes % 2).astype(int)
    codes = rng.normal(size=(24, 64))  # more dimensions than episodes: any labelling fits
    features = codes[episodes] + 0.01 * rng.normal(size=(len(episodes), 64))
    train, test = grouped_split(labels, episodes, 0.25, seed=0)
    assert not set(episodes[train]) & set(episodes[test])
    for value in (0, 1):
        held = np.isin(episodes[labels == value], episodes[test]).mean()
        assert 0.25 <= held < 0.5
    by_window = fit_probe(features, labels, seed=0)
    by_episode = fit_probe(features, labels, seed=0, groups=episodes)
    # windows of seen episodes are easy to label; unseen episodes are near chance
    assert by_window.accuracy > 0.95
    assert by_episode.accuracy < 0.8


def test_sequence_sampler_knows_the_episode_of_each_window():
    from cotrainctl.data.sequence import SequenceSampler, WindowData

    data = WindowData(arrays={"action": np.zeros((30, 2), np.float32)},
                      episode_ends=np.array([10, 18, 30]))
    sampler = SequenceSampler(data, 4, pad_before=1, pad_after=3, episodes=np.array([0, 2]))
    episodes = sampler.episode_of(np.arange(len(sampler)))
    assert set(episodes) == {0, 2}
    assert (np.diff(episodes) >= 0).all()
    frames = sampler.frame_indices(np.arange(len(sampler)))
    ends = {0: (0, 9), 2: (18, 29)}
    for window, episode in enumerate(episodes):
        low, high = ends[int(episode)]
        assert low <= frames[window].min() and frames[window].max() <= high


def test_demo_behaviour_curve_samples_like_the_rollouts():
    from cotrainctl.evaluate.criteria import demo_behaviour_curve

    # 4.5 s at 10 Hz: the slider moves straight to the goal, error 0.2 m → 0
    frames = 46
    x = np.linspace(0.2, 0.0, frames)
    states = np.stack([x, np.zeros(frames), np.zeros(frames)], axis=1)
    curve = demo_behaviour_curve(states, np.zeros(3), frame_hz=10.0, sample_hz=1.0)
    assert len(curve) == 5  # t = 0, 1, 2, 3, 4 s
    np.testing.assert_allclose(curve, [1.0, 7 / 9, 5 / 9, 3 / 9, 1 / 9], atol=1e-9)
    with pytest.raises(ValueError, match="shape"):
        demo_behaviour_curve(np.zeros((3, 2)), np.zeros(3), 10.0)
