import math

import numpy as np
import pytest

from cotrainctl.analysis.stats import (
    equivalent_target_data,
    plateau_test,
    standard_error,
    two_proportion_z,
)


def test_standard_error_matches_binomial_formula():
    assert standard_error(14, 20) == pytest.approx(math.sqrt(0.7 * 0.3 / 20))
    assert standard_error(100, 200) == pytest.approx(0.035355, abs=1e-6)
    assert standard_error(0, 50) == 0.0
    assert math.isnan(standard_error(0, 0))


def test_standard_error_rejects_impossible_counts():
    with pytest.raises(ValueError, match="n_success must be in"):
        standard_error(21, 20)


def test_policy_se_equals_standard_error(make_policy):
    policy = make_policy(10, 500, 0.5, n_success=37, n_trials=200)
    assert policy.success_rate == pytest.approx(0.185)
    assert policy.se == pytest.approx(standard_error(37, 200))


def test_plateau_detected_on_flat_tail():
    result = plateau_test([100, 250, 500, 2000, 4000], [60, 120, 160, 160, 160], [200] * 5)
    assert result.sizes == (500, 2000, 4000)
    assert result.slope == pytest.approx(0.0, abs=1e-9)
    assert result.plateau
    assert result.p_value == pytest.approx(1.0)


def test_no_plateau_on_rising_curve():
    result = plateau_test([250, 1000, 4000], [60, 100, 140], [200] * 3)
    # success rises 0.2 per factor 4 in |D_S|: slope = 0.2 / log10(4) per decade
    assert result.slope == pytest.approx(0.2 / math.log10(4), rel=1e-6)
    assert not result.plateau
    assert result.p_value < 1e-6


def test_plateau_test_is_weak_with_few_trials():
    # the same slope as the rising curve above, but from 10 trials a point: not significant
    rising_but_noisy = plateau_test([250, 1000, 4000], [3, 5, 7], [10] * 3)
    assert rising_but_noisy.slope == pytest.approx(0.2 / math.log10(4), rel=1e-6)
    assert rising_but_noisy.plateau
    assert rising_but_noisy.slope_se > 0.15


def test_plateau_test_rejects_mismatched_lengths():
    with pytest.raises(ValueError, match="same length"):
        plateau_test([1, 2, 3], [1, 2], [3, 3, 3])


def test_equivalent_target_data_interpolates_in_log_size():
    demos, success = [10, 50, 150, 300], [0.1, 0.4, 0.7, 0.85]
    result = equivalent_target_data(demos, success, target_demos=50, success=0.55)
    assert result.bound == "exact"
    assert result.equivalent_target_demos == pytest.approx(math.sqrt(50 * 150))
    assert result.multiplier == pytest.approx(math.sqrt(50 * 150) / 50)


def test_equivalent_target_data_on_exact_point_and_bounds():
    demos, success = [10, 50, 150], [0.1, 0.4, 0.7]
    assert equivalent_target_data(demos, success, 10, 0.7).multiplier == pytest.approx(15.0)
    above = equivalent_target_data(demos, success, 10, 0.9)
    assert above.bound == "lower" and above.multiplier == pytest.approx(15.0)
    below = equivalent_target_data(demos, success, 50, 0.05)
    assert below.bound == "upper" and below.multiplier == pytest.approx(0.2)


def test_equivalent_target_data_makes_curve_monotone():
    # the dip at 150 is noise: the curve is the running maximum (0.4 at 150 too), so 0.45
    # lies halfway between 150 and 300 in log size
    result = equivalent_target_data([10, 50, 150, 300], [0.1, 0.4, 0.35, 0.5], 10, 0.45)
    expected = np.exp(np.log(150) + 0.5 * (np.log(300) - np.log(150)))
    assert result.equivalent_target_demos == pytest.approx(expected)


def test_two_proportion_z():
    z, p = two_proportion_z(60, 100, 40, 100)
    assert z == pytest.approx(0.2 / math.sqrt(0.24 / 100 * 2))
    assert 0 < p < 0.01
    assert two_proportion_z(5, 10, 5, 10) == (0.0, 1.0)


def test_table_cells_format_for_people_and_csv():
    from cotrainctl.analysis.table import Measure, Table, format_cell

    assert (
        format_cell(0.0) == "0.000" and format_cell(1e-4) == "0.0001" and format_cell(None) == "—"
    )
    assert format_cell(math.inf) == "∞"
    assert str(Measure(0.7, 0.1025, "★")) == "0.700 ± 0.102 ★"
    table = Table("t", "T", ["cell", "success"], rows=[["a", Measure(0.5, 0.05)]])
    assert table.csv_table() == (["cell", "success", "success se"], [["a", "0.5", "0.05"]])
    with pytest.raises(ValueError, match="row 0 has 1 values, expected 2"):
        Table("t", "T", ["cell", "success"], rows=[["a"]])
