"""The raw-log validator refuses each kind of bad log, naming the column and the row."""

from __future__ import annotations

import numpy as np
import pytest

from dbnlab import rawlog
from dbnlab.errors import DataError
from dbnlab.navigation import StaticSchedule, simulate_run
from dbnlab.navigation.params import HAND_TUNED


@pytest.fixture(name="log")
def log_fixture(tiny_map):
    log, _ = simulate_run(tiny_map, StaticSchedule(HAND_TUNED), rng=np.random.default_rng(0), max_time_s=2.0)
    return log


def test_a_simulated_log_round_trips_through_parquet(log, tmp_path):
    rawlog.validate_raw_log(log)
    rawlog.write_raw_log(log, tmp_path / "r.parquet")
    back = rawlog.read_raw_log(tmp_path / "r.parquet")
    np.testing.assert_array_equal(back["t"], log["t"])
    np.testing.assert_array_equal(rawlog.scan_array(back), rawlog.scan_array(log))


def _set(log, col, row, value):
    out = log.copy()
    out.loc[row, col] = value
    return out


@pytest.mark.parametrize(
    ("col", "row", "value", "match"),
    [
        ("t", 3, 0.9, r"column 't': step 0.1 s at row 3, expected 0.4 s"),  # a tick 0.1 s short
        ("t", 0, 0.4, r"starts at t=0.4 at row 0, expected 0"),
        ("nd_valleys", 2, -1, r"'nd_valleys': negative value at row 2"),
        ("range_007", 4, 8.5, r"'range_007': range 8.5 outside \[0, 8.0\] at row 4"),
        ("range_007", 4, -0.5, r"'range_007': range -0.5 outside"),
        # parameters hold their levels only (within 1e-6 of one)
        ("max_v", 5, 0.7, r"'max_v': 0.7 at row 5 is not one of its levels \[0.3, 0.55, 0.9, 1.2\]"),
        ("security_distance", 1, -0.15, r"'security_distance': -0.15 at row 1 is not one of its levels"),
        ("size_growing", 2, 1e9, r"'size_growing': 1e\+09 at row 2 is not one of its levels"),
    ],
)
def test_bad_rows_are_refused_naming_column_and_row(log, col, row, value, match):
    with pytest.raises(DataError, match=match):
        rawlog.validate_raw_log(_set(log, col, row, value), "run.parquet")


def test_a_parameter_within_rounding_of_its_level_is_accepted(log):
    rawlog.validate_raw_log(_set(log, "max_v", 5, 0.55 + 5e-7), "run.parquet")
