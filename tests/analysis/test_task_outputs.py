import numpy as np
import pytest

from cotrainctl.analysis.task_outputs import policy_result_from_eval
from cotrainctl.settings.coords import CellCoords

SUMMARY = {
    "best_checkpoint": 40000,
    "per_checkpoint": {
        "20000": {"n": 50, "successes": 10, "rate": 0.2, "se": 0.06},
        "40000": {"n": 4, "successes": 2, "rate": 0.5, "se": 0.25},
    },
}
TRIALS = [
    {
        "checkpoint": "40000",
        "trial": 0,
        "success": True,
        "failure_reason": None,
        "behaviour": [1.0, 0.1],
    },
    {
        "checkpoint": "40000",
        "trial": 1,
        "success": False,
        "failure_reason": "timeout",
        "behaviour": [1.0, 0.9],
    },
    {
        "checkpoint": "40000",
        "trial": 2,
        "success": False,
        "failure_reason": "off_table",
        "behaviour": [],
    },
    {
        "checkpoint": "40000",
        "trial": 3,
        "success": True,
        "failure_reason": None,
        "behaviour": [1.0, 0.0],
    },
    {
        "checkpoint": "20000",
        "trial": 0,
        "success": False,
        "failure_reason": "timeout",
        "behaviour": [1.0],
    },
]


def test_policy_result_from_eval_uses_best_checkpoint():
    result = policy_result_from_eval(
        "train-1",
        "eval-1",
        CellCoords(alpha=0.5, target_demos=10, sim_demos=500),
        SUMMARY,
        TRIALS,
        metrics={"test_loss": {20000: 0.3, 40000: 0.2}, "train_loss": {1: 9.0}},
    )
    assert (result.n_trials, result.n_success, result.best_checkpoint) == (4, 2, 40000)
    assert result.failure_reasons == {"timeout": 1, "off_table": 1}
    assert result.test_loss == 0.2 and result.action_mse is None
    assert result.test_loss_curve == {20000: 0.3, 40000: 0.2}
    assert len(result.behaviour_curves) == 3
    np.testing.assert_allclose(result.behaviour_curves[1], [1.0, 0.9])


def test_policy_result_from_eval_rejects_unknown_best_checkpoint():
    with pytest.raises(ValueError, match="best_checkpoint among per_checkpoint"):
        policy_result_from_eval(
            "t", "e", CellCoords(alpha=0.5), {"best_checkpoint": 7, "per_checkpoint": {}}
        )


def test_window_se_and_stand_still_metrics_reach_the_record_and_its_json():
    import json

    from cotrainctl.analysis.results import PolicyResult

    metrics = {
        "action_mse": {20000: 0.3, 40000: 0.2},
        "action_mse_se": {20000: 0.02, 40000: 0.01},
        "test_loss_se": {40000: 0.004},
        "stand_still_mse": {20000: 0.5, 40000: 0.5},
        "stand_still_mse_se": {20000: 0.03, 40000: 0.03},
    }
    result = policy_result_from_eval("t", "e", CellCoords(alpha=0.5), SUMMARY, TRIALS, metrics=metrics)
    assert (result.action_mse, result.action_mse_se, result.test_loss_se) == (0.2, 0.01, 0.004)
    assert (result.stand_still_mse, result.stand_still_mse_se) == (0.5, 0.03)
    assert result.action_mse_se_curve == {20000: 0.02, 40000: 0.01}
    assert result.stand_still_mse_curve == {20000: 0.5, 40000: 0.5}
    assert result.test_loss is None and result.test_loss_se_curve == {40000: 0.004}
    again = PolicyResult.from_dict(json.loads(json.dumps(result.to_dict())))
    for name in ("action_mse_se", "test_loss_se", "stand_still_mse", "stand_still_mse_se"):
        assert getattr(again, name) == getattr(result, name)
        assert getattr(again, f"{name}_curve") == getattr(result, f"{name}_curve")
    # a record written before these metrics existed
    old = result.to_dict()
    for name in ("action_mse_se", "test_loss_se", "stand_still_mse", "stand_still_mse_se"):
        del old[name], old[f"{name}_curve"]
    legacy = PolicyResult.from_dict(old)
    assert legacy.action_mse_se is None and legacy.stand_still_mse_curve == {}
    plain = policy_result_from_eval("t", "e", CellCoords(alpha=0.5), SUMMARY, TRIALS)
    assert plain.stand_still_mse is None and plain.action_mse_se_curve == {}
