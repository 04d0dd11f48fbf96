"""The start-up tuning's cost rules, on a fake clock: racing, untimed small shapes, the budget,
the modes (``defaults`` and ``off`` never time), the guesses and the cache's key."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
import torch
from torch import nn

from cotrainctl.errors import UsageError
from cotrainctl.policy import tuning


class FakeClock:
    """A clock that advances only by the cost of the option being run."""

    def __init__(self, costs: dict[str, float]) -> None:
        self.costs = costs
        self.t = 0.0
        self.option = ""
        self.runs: dict[str, int] = {option: 0 for option in costs}

    def now(self) -> float:
        return self.t

    def select(self, option: str) -> None:
        self.option = option

    def run(self) -> None:
        self.runs[self.option] += 1
        self.t += self.costs[self.option]


def _race(monkeypatch: pytest.MonkeyPatch, costs: dict[str, float], **options: float
          ) -> tuple[dict[str, float], FakeClock]:
    clock = FakeClock(costs)
    monkeypatch.setattr(tuning, "now", clock.now)
    best = tuning.race(tuple(costs), clock.run, clock.select, **options)  # type: ignore[arg-type]
    return best, clock


def test_a_clearly_slower_option_leaves_the_race_after_one_round(monkeypatch) -> None:  # type: ignore[no-untyped-def]
    best, clock = _race(monkeypatch, {"native": 1.0, "gemm": 1.5})  # 50 % > DROP (25 %)
    assert best == {"native": 1.0, "gemm": 1.5}
    assert clock.runs == {"native": 2, "gemm": 2}  # one warm-up and one timed run each


def test_close_options_run_every_round(monkeypatch) -> None:  # type: ignore[no-untyped-def]
    best, clock = _race(monkeypatch, {"native": 1.0, "gemm": 1.1}, rounds=3)
    assert best == pytest.approx({"native": 1.0, "gemm": 1.1})
    assert clock.runs == {"native": 4, "gemm": 4}


def test_without_dropping_the_race_is_the_tuner_before(monkeypatch) -> None:  # type: ignore[no-untyped-def]
    _, clock = _race(monkeypatch, {"native": 1.0, "gemm": 5.0}, rounds=3, drop=float("inf"))
    assert clock.runs == {"native": 4, "gemm": 4}


def test_a_race_ends_with_the_first_round_past_its_deadline(monkeypatch) -> None:  # type: ignore[no-untyped-def]
    # warm-ups end at t = 2.1, the first round at 4.2: past the deadline of 3
    best, clock = _race(monkeypatch, {"native": 1.0, "gemm": 1.1}, rounds=3, deadline=3.0)
    assert clock.runs == {"native": 2, "gemm": 2}
    assert best == pytest.approx({"native": 1.0, "gemm": 1.1})


def test_pick_keeps_the_default_unless_beaten_by_the_margin() -> None:
    assert tuning.pick({"native": 1.0, "gemm": 0.97}, "native") == "native"  # 3 % < 5 %
    assert tuning.pick({"native": 1.0, "gemm": 0.90}, "native") == "gemm"
    assert tuning.pick({"native": 1.0, "gemm": float("inf")}, "native") == "native"
    assert tuning.pick({"native": float("inf"), "gemm": float("inf")}, "native") == "native"


# -- tune -----------------------------------------------------------------------------------
def _model() -> nn.Module:
    """A big convolution (timed), a small one and a 1×1 projection onto 2 channels (both
    guessed): inputs (64, 256, 8), (64, 16, 8), (64, 16, 8)."""
    return nn.Sequential(tuning.TunedConv1d(256, 256, 5, padding=2),
                         tuning.TunedConv1d(256, 16, 1), tuning.TunedConv1d(16, 16, 3, padding=1),
                         tuning.TunedConv1d(16, 2, 1))


def _tune(model: nn.Module, **options: object) -> dict[str, str]:
    x = torch.zeros(64, 256, 8)
    return tuning.tune(model, lambda: model(x), device=torch.device("cpu"), **options)  # type: ignore[arg-type]


@pytest.fixture
def timed(monkeypatch: pytest.MonkeyPatch) -> list[tuple[int, ...]]:
    """The shapes timed; every timing says ``gemm`` is twice as fast."""
    shapes: list[tuple[int, ...]] = []

    def fake(layer, shape, device, backward, **options):  # type: ignore[no-untyped-def]
        shapes.append(shape)
        return {"native": 2.0, "gemm": 1.0}

    monkeypatch.setattr(tuning, "_time_options", fake)
    return shapes


def test_small_shapes_are_guessed_untimed(fresh_tuning: Path, timed: list) -> None:  # type: ignore[type-arg]
    chosen = _tune(_model(), mode="measure")
    assert timed == [(64, 256, 8)]  # 64·8·256·256·5 = 168 M multiply-adds; the rest < 20 M
    assert chosen == {"0": "gemm", "1": "native", "2": "native", "3": "gemm"}
    assert list(json.loads(fresh_tuning.read_text()).values()) == ["gemm"]  # only measured ones


def test_the_budget_goes_to_the_costliest_shapes_first(fresh_tuning: Path, timed: list,  # type: ignore[type-arg]
                                                       monkeypatch: pytest.MonkeyPatch) -> None:
    ticks = iter(range(100))
    monkeypatch.setattr(tuning, "now", lambda: float(next(ticks)))  # 1 s per reading
    chosen = _tune(_model(), mode="measure", min_work=0, budget_s=1.5)
    # the 256→256 convolution first; after it the budget is spent and the rest are guessed
    assert timed == [(64, 256, 8)]
    assert chosen == {"0": "gemm", "1": "native", "2": "native", "3": "gemm"}
    assert len(tuning._CACHE) == 4


def test_defaults_mode_never_times(fresh_tuning: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    def boom(*args: object, **kwargs: object) -> float:
        raise AssertionError("the defaults mode read the clock")

    monkeypatch.setattr(tuning, "now", boom)
    monkeypatch.setattr(tuning, "_time_options", boom)
    monkeypatch.setenv(tuning.MODE_ENV, "defaults")
    model = _model()
    assert _tune(model, min_work=0) == {"0": "native", "1": "native", "2": "native",
                                        "3": "gemm"}
    assert not fresh_tuning.exists()  # guesses are not written
    # a measured choice on disk (what `cotrainctl tune` writes) wins over the guess
    key = (model[0].signature(), (64, 256, 8), torch.get_num_threads(), "cpu", True)
    fresh_tuning.write_text(json.dumps({tuning._disk_key(key): "gemm"}))
    tuning.reset_caches()
    assert _tune(_model())["0"] == "gemm"


def test_off_mode_keeps_the_defaults_and_reads_no_cache(fresh_tuning: Path,
                                                        monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr(tuning, "_time_options", None)  # calling it would fail
    model = _model()
    for layer in model:
        layer.set_choice("gemm")
    key = (model[0].signature(), (64, 256, 8), torch.get_num_threads(), "cpu", True)
    fresh_tuning.write_text(json.dumps({tuning._disk_key(key): "gemm"}))
    assert set(_tune(model, mode="off").values()) == {"native"}


def test_an_unknown_mode_is_refused(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv(tuning.MODE_ENV, "fast")
    with pytest.raises(UsageError, match=r"COTRAINCTL_TUNING must be one of measure, "
                                         r"defaults, off; got 'fast'"):
        tuning.tuning_mode()
    monkeypatch.setenv(tuning.MODE_ENV, "")
    assert tuning.tuning_mode() == "measure"
    with pytest.raises(ValueError, match="tuning mode must be one of measure, defaults, off"):
        _tune(_model(), mode="fast")


def test_the_disk_key_holds_the_cpu_torch_and_threads(fresh_tuning: Path, timed: list,  # type: ignore[type-arg]
                                                      monkeypatch: pytest.MonkeyPatch) -> None:
    _tune(_model(), mode="measure")
    saved = json.loads(fresh_tuning.read_text())
    (key,) = saved
    shape_key, torch_version, cpu = json.loads(key)
    assert torch_version == torch.__version__ and cpu == tuning.cpu_model()
    assert f", {torch.get_num_threads()}, 'cpu', True)" in shape_key
    # another CPU model: the entry is not its, so the shape is measured again
    tuning.reset_caches()
    monkeypatch.setattr(tuning, "cpu_model", lambda: "Another CPU 9000")
    _tune(_model(), mode="measure")
    assert len(timed) == 2 and len(json.loads(fresh_tuning.read_text())) == 2


def test_the_guesses() -> None:
    assert tuning.TunedConv1d(64, 2, 1).guess((8, 64, 16)) == "gemm"
    assert tuning.TunedConv1d(64, 8, 1).guess((8, 64, 16)) == "native"
    assert tuning.TunedConv1d(64, 2, 3).guess((8, 64, 16)) == "native"
    assert tuning.TunedConv1d(64, 2, 1, groups=2).guess((8, 64, 16)) == "native"  # no gemm
    stage = tuning.MemoryFormatted(nn.Conv2d(3, 8, 3))
    assert stage.guess((8, 3, 16, 16)) == "channels_last"
    assert stage.work((8, 3, 16, 16)) == 8 * 16 * 16 * 3 * 8 * 9
    assert tuning.TunedConv1d(4, 6, 3, stride=2, padding=1).work((2, 4, 9)) == 2 * 5 * 6 * 4 * 3
