"""A synthetic sweep for previewing the report's layout (``python -m cotrainctl.testing.sweeps``).

Nothing here is a measurement: success rates are binomial draws from a planted model of
cotraining (a target-only curve, a ceiling that grows with |D_T|, a saturating gain in |D_S|
and a bump in α), losses follow planted power laws (at the natural α; other α values scale
them by a planted dip around the same best α), and the probe and kNN numbers come from
the real analysis functions run on synthetic embeddings. The report generated from it is
titled as synthetic. Tests use it to check that every section and figure renders.
"""

from __future__ import annotations

import argparse
import math
from pathlib import Path

import numpy as np

from cotrainctl.analysis.knn import knn_target_shares
from cotrainctl.analysis.probes import fit_probe
from cotrainctl.analysis.results import (
    AlphaSearchResult,
    AlphaSearchTrial,
    KnnResult,
    PolicyResult,
    ProbeResult,
    SweepResults,
)
from cotrainctl.settings.coords import CellCoords

TARGET_SIZES = (10, 50, 150)
EXTRA_TARGET_ONLY_SIZES = (300, 600)
SIM_SIZES = (100, 250, 500, 2000, 4000)
ALPHAS = (0.0, 0.1, 0.25, 0.5, 0.75, 1.0)
LOSS_EXPONENTS = (-0.332, -0.397)
MSE_EXPONENTS = (-0.285, -0.587)
CHECKPOINT_STEPS = (10000, 20000, 30000, 40000)
#: steps between the synthetic train_loss points
TRAIN_LOG_EVERY = 1000
#: A target-only policy's offline metrics equal a cotrained one's at this many sim demos.
TARGET_ONLY_SIM_EQUIVALENT = 60.0
#: Window SE of the offline metrics relative to their value (the SE over the test windows).
WINDOW_RELATIVE_SE = 0.03
#: The stand-still baseline's action MSE and its window SE (every policy shares the test set).
STAND_STILL_MSE = (0.08, 0.004)


def target_only_success(target_demos: float) -> float:
    """Planted success of a target-only policy."""
    return 0.92 * (1.0 - math.exp(-target_demos / 90.0))


def planted_success(alpha: float, target_demos: int, sim_demos: int, gain: float = 1.0) -> float:
    """Planted success of a cotrained policy: saturating in |D_S|, a bump in α."""
    if alpha >= 1.0 or not sim_demos:
        return target_only_success(target_demos)
    if alpha <= 0.0 or not target_demos:
        return 0.04
    ceiling = min(0.95, target_only_success(2.5 * target_demos) * gain)
    saturation = 1.0 - math.exp(-sim_demos / 400.0)
    best_alpha = 0.2 + 0.4 * target_demos / 150.0
    bump = math.exp(-(((alpha - best_alpha) / 0.45) ** 2))
    floor = target_only_success(target_demos)
    return float(np.clip(floor + (ceiling - floor) * saturation * bump, 0.0, 1.0))


def _cell(
    target: int | None, sim: int | None, alpha: float, label: str | None = None,
    finetune: str | None = None, variant: str | None = None, **extra: object
) -> dict[str, object]:
    """A policy's cell and what the policy adds to it, as :class:`PolicyResult` fields."""
    natural = target / (target + sim) if target and sim else None
    coords = CellCoords(target_demos=target, sim_demos=sim, alpha=alpha,
                        alpha_label=label or f"{alpha:g}", natural_alpha=natural,
                        axes={"target_demos": target, "sim_demos": sim, "alpha": label or alpha},
                        **extra)  # type: ignore[arg-type]
    return {"coords": coords, "finetune": finetune, "variant": variant}


class _Builder:
    """Draws evaluations from the planted model with one generator."""

    def __init__(self, seed: int, trials: int) -> None:
        self.rng = np.random.default_rng(seed)
        # a generator of its own, so that the offline metrics leave every other draw as it was
        self.offline_rng = np.random.default_rng(seed + 2)
        self.trials = trials
        self.count = 0

    def policy(
        self, cell: dict, success: float, real: bool = False, metrics: bool = False
    ) -> PolicyResult:
        self.count += 1
        trials = 20 if real else self.trials
        n_success = int(self.rng.binomial(trials, success))
        failures = trials - n_success
        timeout = int(self.rng.binomial(failures, 0.6)) if failures else 0
        policy = PolicyResult(
            policy_id=f"train-{self.count:04d}",
            eval_id=f"eval-{self.count:04d}",
            **cell,  # type: ignore[arg-type]
            n_trials=trials,
            n_success=n_success,
            real=real,
            best_checkpoint=40000,
            failure_reasons={"timeout": timeout, "missed_goal": failures - timeout}
            if failures
            else {},
        )
        if metrics and policy.target_demos and policy.sim_demos:
            self._add_metrics(policy)
        return policy

    def _add_metrics(self, policy: PolicyResult) -> None:
        sim, target = float(policy.sim_demos), float(policy.target_demos)
        noise = np.exp(self.rng.normal(0.0, 0.03, size=2))
        loss = 0.8 * sim ** LOSS_EXPONENTS[0] * target ** LOSS_EXPONENTS[1] * noise[0]
        mse = 0.3 * sim ** MSE_EXPONENTS[0] * target ** MSE_EXPONENTS[1] * noise[1]
        self._set_metrics(policy, float(loss), float(mse))

    @staticmethod
    def _set_metrics(policy: PolicyResult, loss: float, mse: float) -> None:
        steps = CHECKPOINT_STEPS
        policy.test_loss, policy.action_mse = loss, mse
        # success at every checkpoint, rising to the chosen (last) one's; no random draw
        policy.per_checkpoint = {
            str(s): {"n": policy.n_trials,
                     "successes": round(policy.n_success * (i + 1) / len(steps))}
            for i, s in enumerate(steps)}
        policy.test_loss_curve = {s: loss * (1 + 0.4 * (3 - i) / 4) for i, s in enumerate(steps)}
        policy.action_mse_curve = {s: mse * (1 + 0.6 * (3 - i) / 4) for i, s in enumerate(steps)}
        # window SEs and the stand-still baseline, as training records them; no random draw, so
        # every other number of the synthetic sweep stays as it was
        for name in ("test_loss", "action_mse"):
            curve = getattr(policy, f"{name}_curve")
            se_curve = {s: WINDOW_RELATIVE_SE * v for s, v in curve.items()}
            setattr(policy, f"{name}_se_curve", se_curve)
            setattr(policy, f"{name}_se", se_curve[steps[-1]])
        policy.stand_still_mse, policy.stand_still_mse_se = STAND_STILL_MSE
        policy.stand_still_mse_curve = {s: STAND_STILL_MSE[0] for s in steps}
        policy.stand_still_mse_se_curve = {s: STAND_STILL_MSE[1] for s in steps}
        # the training loss, logged every TRAIN_LOG_EVERY steps, falls below the test loss
        policy.train_loss_curve = {
            s: 0.7 * loss * (1 + 3 * math.exp(-s / 6000))
            for s in range(TRAIN_LOG_EVERY, steps[-1] + 1, TRAIN_LOG_EVERY)
        }

    def add_offline_metrics(self, policy: PolicyResult) -> None:
        """Offline metrics of a grid policy at any α (the natural one follows the power laws)."""
        sim, target = float(policy.sim_demos), float(policy.target_demos)
        alpha = float(policy.alpha)
        noise = np.exp(self.offline_rng.normal(0.0, 0.03, size=2))
        if alpha >= 1.0:
            sim, factor = TARGET_ONLY_SIM_EQUIVALENT, (1.0, 1.0)
        elif alpha <= 0.0:
            sim, factor = TARGET_ONLY_SIM_EQUIVALENT, (2.0, 4.0)
        else:
            best = 0.2 + 0.4 * target / 150.0
            natural = target / (target + sim)
            loss_width, mse_width = 0.5, 2.0
            factor = (
                (1 + loss_width * (alpha - best) ** 2) / (1 + loss_width * (natural - best) ** 2),
                (1 + mse_width * (alpha - best) ** 2) / (1 + mse_width * (natural - best) ** 2),
            )
        loss = 0.8 * sim ** LOSS_EXPONENTS[0] * target ** LOSS_EXPONENTS[1] * factor[0]
        mse = 0.3 * sim ** MSE_EXPONENTS[0] * target ** MSE_EXPONENTS[1] * factor[1]
        self._set_metrics(policy, float(loss * noise[0]), float(mse * noise[1]))


def _grid(builder: _Builder) -> list[PolicyResult]:
    policies = []
    for target in TARGET_SIZES:
        for sim in SIM_SIZES:
            natural = target / (target + sim)
            for alpha, label in [(a, None) for a in ALPHAS] + [(natural, "natural")]:
                success = planted_success(alpha, target, sim)
                policy = builder.policy(
                    _cell(target, sim, alpha, label), success, metrics=label == "natural"
                )
                if label != "natural":
                    builder.add_offline_metrics(policy)
                policies.append(policy)
    for target in EXTRA_TARGET_ONLY_SIZES:
        policies.append(builder.policy(_cell(target, None, 1.0), target_only_success(target)))
    return policies


def _real(builder: _Builder) -> list[PolicyResult]:
    policies = []
    for target in (10, 50):
        for alpha in (0.0, 0.25, 0.5, 0.75, 1.0):
            success = 0.9 * planted_success(alpha, target, 2000)
            policies.append(builder.policy(_cell(target, 2000, alpha), success, real=True))
    return policies


def _finetune(builder: _Builder) -> list[PolicyResult]:
    policies = []
    for target in (10, 50):
        for sim in (500, 2000):
            policies.append(
                builder.policy(
                    _cell(target, sim, 0.0, finetune="sim_only"),
                    0.8 * planted_success(0.5, target, sim),
                )
            )
            for alpha in (0.25, 0.5):
                policies.append(
                    builder.policy(
                        _cell(target, sim, alpha, finetune="cotrain"),
                        0.95 * planted_success(alpha, target, sim),
                    )
                )
    return policies


def _shifts(builder: _Builder) -> list[PolicyResult]:
    shifts = {
        "color_mean": (0.05, 0.2, 0.5),
        "camera_yaw": ("-pi/16", "-pi/8", "-pi/4"),
        "com_y": (3, -3, -6),
        "goal_y": (-2.5, -5, -10),
    }
    penalty = {"color_mean": 0.97, "camera_yaw": 0.9, "com_y": 0.75, "goal_y": 0.6}
    policies = []
    for name, levels in shifts.items():
        for rank, level in enumerate(levels, start=1):
            for alpha in (0.25, 0.5):
                gain = penalty[name] ** rank
                success = planted_success(alpha, 50, 2000, gain=gain)
                policies.append(
                    builder.policy(_cell(50, 2000, alpha, sim_shifts={name: level}), success)
                )
    for variant, gain in (("no_visual_gap", 0.97), ("no_physics_gap", 1.05)):
        for alpha in (0.25, 0.5):
            policies.append(
                builder.policy(
                    _cell(50, 2000, alpha, variant=variant),
                    planted_success(alpha, 50, 2000, gain=gain),
                )
            )
    return policies


def _ablations(builder: _Builder) -> list[PolicyResult]:
    policies = []
    for target in (10, 50):
        for alpha in (0.25, 0.5, 0.75):
            policies.append(
                builder.policy(
                    _cell(target, 2000, alpha, strategy="one_hot"),
                    planted_success(alpha, target, 2000, gain=1.05),
                )
            )
            for weight in (0.0, 0.25, 0.5, 1.0, 2.0):
                success = planted_success(alpha, target, 2000, gain=1.05 - 0.08 * weight)
                policies.append(
                    builder.policy(
                        _cell(target, 2000, alpha, strategy="cfg", cfg_weight=weight), success
                    )
                )
            for strategy in ("mmd", "adversarial"):
                for weight in (1e-4, 1e-2, 1.0):
                    penalty = 1.0 - 0.1 * (math.log10(weight) + 4) / 4
                    policies.append(
                        builder.policy(
                            _cell(target, 2000, alpha, strategy=strategy, loss_weight=weight),
                            planted_success(alpha, target, 2000, gain=penalty),
                        )
                    )
    return policies


def _probes(rng: np.random.Generator, policies: list[PolicyResult]) -> list[ProbeResult]:
    chosen = [
        p for p in policies if p.alpha_label == "natural" and p.sim_demos == 2000
    ]
    results = []
    for policy in chosen:
        for location, separation in (("obs_embedding", 3.0), ("final_activation", 1.2)):
            labels = np.repeat([0, 1], 200)
            features = rng.normal(size=(400, 16))
            features[labels == 1, 0] += separation
            fit = fit_probe(features, labels, seed=0)
            results.append(
                ProbeResult(policy.policy_id, location, fit.accuracy, fit.n_train, fit.n_test)
            )
    return results


def _rollout(rng: np.random.Generator, n_chunks: int, horizon: int = 8) -> np.ndarray:
    """Chunks along a path from home around the T to behind the goal."""
    t = np.linspace(0.0, 1.0, n_chunks * horizon)
    x = 0.587 + 0.12 * np.sin(2.5 * np.pi * t) * (1 - t)
    y = 0.15 - 0.12 * t + 0.04 * np.sin(4 * np.pi * t)
    path = np.stack([x, y], axis=1) + rng.normal(0, 0.002, size=(len(t), 2))
    return path.reshape(n_chunks, horizon, 2)


def _knn(rng: np.random.Generator, policy_id: str) -> list[KnnResult]:
    train_chunks = np.concatenate([_rollout(rng, 60) for _ in range(6)])
    is_target = rng.random(len(train_chunks)) < 0.25
    embeddings = rng.normal(size=(len(train_chunks), 8))
    embeddings[is_target, 0] += 2.0
    results = []
    for env, offset in (("target", 2.0), ("sim", 0.0)):
        chunks = _rollout(rng, 30)
        query_embeddings = rng.normal(size=(30, 8))
        query_embeddings[:, 0] += offset
        shares = knn_target_shares(
            chunks, query_embeddings, train_chunks, embeddings, is_target, k=3, tau=0.05
        )
        results.append(KnnResult(policy_id, env, 3, 0.05, chunks, shares))
    return results


def _behaviour(rng: np.random.Generator, rate: float, count: int) -> list[np.ndarray]:
    curves = []
    for _ in range(count):
        steps = int(rng.integers(300, 600))
        decay = np.exp(-rate * np.arange(steps) * rng.uniform(0.8, 1.2))
        curves.append(np.clip(decay + rng.normal(0, 0.02, steps), 0, None))
    return curves


def _alpha_search(rng: np.random.Generator) -> list[AlphaSearchResult]:
    searches = []
    for target, sim in ((10, 500), (50, 2000)):
        alphas = rng.uniform(0.02, 0.98, size=6)
        trials = [
            AlphaSearchTrial(
                float(a), float(rng.binomial(200, planted_success(a, target, sim)) / 200), 200
            )
            for a in alphas
        ]
        searches.append(AlphaSearchResult(target, sim, trials, study_name=f"alpha-{target}-{sim}"))
    return searches


def synthetic_sweep(seed: int = 0, trials: int = 200) -> SweepResults:
    """A sweep of fabricated results covering every report section (see the module docstring)."""
    builder = _Builder(seed, trials)
    grid = _grid(builder)
    policies = grid + _real(builder) + _finetune(builder) + _shifts(builder) + _ablations(builder)
    rng = np.random.default_rng(seed + 1)
    behaviour_policy = next(
        p
        for p in grid
        if p.alpha_label == "natural"
        and p.target_demos == 50
        and p.sim_demos == 2000
    )
    behaviour_policy.behaviour_curves = _behaviour(rng, 0.0075, 40)
    knn_policy = next(
        p
        for p in grid
        if p.target_demos == 50 and p.sim_demos == 500 and p.alpha == 0.75
    )
    return SweepResults(
        name="synthetic-preview",
        recipe={
            "name": "synthetic-preview",
            "note": "fabricated results for previewing the report",
        },
        policies=policies,
        probes=_probes(rng, grid),
        knn=_knn(rng, knn_policy.policy_id),
        alpha_searches=_alpha_search(rng),
        dataset_behaviour={"D_T": _behaviour(rng, 0.007, 50), "D_S": _behaviour(rng, 0.013, 200)},
        behaviour_hz=10.0,
        missing=["synthetic results: no store was read"],
    )


#: Figures copied into the documentation by ``--images-to``.
DOC_FIGURES = (
    "alpha_curves_vanilla_sim",
    "training_vanilla_1",
    "plateaus_vanilla_sim",
    "equivalent_vanilla_sim",
    "finetuning",
    "shifts",
    "onehot_vs_vanilla",
    "cfg",
    "loss_weights",
    "power_laws",
    "real_vs_sim",
    "probes",
    "knn",
    "behaviour",
    "alpha_search",
)


def main(argv: list[str] | None = None) -> None:
    """Write a preview report of :func:`synthetic_sweep` into the folder given."""
    from cotrainctl.report.build import build_report

    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("out_dir", type=Path)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument(
        "--images-to",
        type=Path,
        default=None,
        help="also copy the documentation's example figures here as report_<name>.png",
    )
    args = parser.parse_args(argv)
    files = build_report(synthetic_sweep(args.seed), args.out_dir)
    print(
        f"wrote {files.markdown} {files.html} ({len(files.figures)} figures, {len(files.csv)} CSVs)"
    )
    if args.images_to is not None:
        args.images_to.mkdir(parents=True, exist_ok=True)
        by_name = {path.stem: path for path in files.figures}
        for name in DOC_FIGURES:
            target = args.images_to / f"report_{name}.png"
            target.write_bytes(by_name[name].read_bytes())
            print(f"wrote {target}")


if __name__ == "__main__":
    main()
