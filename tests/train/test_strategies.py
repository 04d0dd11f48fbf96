import pytest
import torch

from cotrainctl.data.normalizer import Normalizer
from cotrainctl.policy.model import DiffusionPolicy
from cotrainctl.train.strategies import make_strategy, rbf_mmd2

BANDWIDTHS = (0.25, 0.5, 1.0, 2.0, 4.0)


@pytest.fixture
def normalizer(train_data) -> Normalizer:
    return Normalizer.fit([train_data.target.arrays], ["state", "target", "action"])


def _strategy(name: str, micro_config, normalizer, **options):
    return make_strategy(DiffusionPolicy(micro_config(name, **options), normalizer))


def test_mmd_of_identical_batches_is_zero_and_of_shifted_ones_positive() -> None:
    x = torch.randn(16, 12, generator=torch.Generator().manual_seed(0))
    assert float(rbf_mmd2(x, x.clone(), BANDWIDTHS)) == pytest.approx(0.0, abs=1e-6)
    assert float(rbf_mmd2(x, x + 1.0, BANDWIDTHS)) > 0.05


def test_mmd_grows_with_the_shift() -> None:
    x = torch.randn(32, 8, generator=torch.Generator().manual_seed(1))
    values = [float(rbf_mmd2(x, x + shift, BANDWIDTHS)) for shift in (0.1, 0.5, 2.0)]
    assert values == sorted(values) and values[0] > 0


def test_regularizers_are_zero_where_they_should_be(micro_config, normalizer) -> None:
    embedding = torch.randn(8, micro_config().embedding_dim)
    mixed = torch.tensor([0, 0, 0, 0, 1, 1, 1, 1])
    single = torch.zeros(8, dtype=torch.long)
    for name in ("vanilla", "one_hot", "cfg"):
        assert float(_strategy(name, micro_config, normalizer).regularizer(embedding, mixed)) == 0
    for name in ("mmd", "adversarial"):
        strategy = _strategy(name, micro_config, normalizer)
        assert float(strategy.regularizer(embedding, single)) == 0.0  # one domain only
        assert float(strategy.regularizer(embedding, mixed)) != 0.0


def test_mmd_term_is_lambda_times_mmd(micro_config, normalizer) -> None:
    strategy = _strategy("mmd", micro_config, normalizer, mmd_lambda=0.5)
    embedding = torch.randn(8, micro_config().embedding_dim)
    domains = torch.tensor([0, 1] * 4)
    expected = 0.5 * rbf_mmd2(embedding[domains == 0], embedding[domains == 1], BANDWIDTHS)
    torch.testing.assert_close(strategy.regularizer(embedding, domains), expected)
    same = torch.cat([embedding[:4], embedding[:4]])
    assert float(strategy.regularizer(same, torch.tensor([0] * 4 + [1] * 4))) == pytest.approx(
        0.0, abs=1e-6)


def test_adversarial_term_pushes_against_the_discriminator(micro_config, normalizer) -> None:
    strategy = _strategy("adversarial", micro_config, normalizer, adversarial_lambda=0.1)
    embedding = torch.randn(16, micro_config().embedding_dim, requires_grad=True)
    domains = torch.tensor([0, 1] * 8)
    term = strategy.regularizer(embedding, domains)
    torch.testing.assert_close(term, -0.1 * strategy.bce(embedding, domains))
    term.backward()
    assert embedding.grad is not None and embedding.grad.abs().sum() > 0
    assert all(p.grad is None for p in strategy.discriminator.parameters())
    before = [p.detach().clone() for p in strategy.discriminator.parameters()]
    logged = strategy.after_step(embedding.detach(), domains)
    assert "discriminator_bce" in logged
    assert any(not torch.equal(a, b) for a, b in zip(before, strategy.discriminator.parameters(),
                                                      strict=True))


def test_discriminator_learns_separable_domains(micro_config, normalizer) -> None:
    strategy = _strategy("adversarial", micro_config, normalizer)
    strategy.optimizer.param_groups[0]["lr"] = 1e-2
    dim = micro_config().embedding_dim
    embedding = torch.cat([torch.randn(32, dim) - 1, torch.randn(32, dim) + 1])
    domains = torch.tensor([0] * 32 + [1] * 32)
    first = strategy.after_step(embedding, domains)["discriminator_bce"]
    for _ in range(30):
        last = strategy.after_step(embedding, domains)["discriminator_bce"]
    assert last < 0.1 * first


def test_cfg_drops_the_code_with_its_probability(micro_config, normalizer) -> None:
    strategy = _strategy("cfg", micro_config, normalizer, cfg_drop_prob=0.1)
    domains = torch.randint(0, 2, (20000,), generator=torch.Generator().manual_seed(0))
    code = strategy.domain_code(domains, torch.Generator().manual_seed(1))
    dropped = float((code.sum(dim=1) == 0).float().mean())
    assert abs(dropped - 0.1) < 4 * (0.1 * 0.9 / 20000) ** 0.5
    kept = code.sum(dim=1) == 1
    torch.testing.assert_close(code[kept].argmax(dim=1), domains[kept])


def test_one_hot_codes_follow_the_domain(micro_config, normalizer) -> None:
    strategy = _strategy("one_hot", micro_config, normalizer)
    code = strategy.domain_code(torch.tensor([0, 1, 1]), None)
    torch.testing.assert_close(code, torch.tensor([[1.0, 0.0], [0.0, 1.0], [0.0, 1.0]]))
    assert _strategy("vanilla", micro_config, normalizer).domain_code(torch.tensor([0]), None) \
        is None
