"""Splits: chronological days; linked items never straddle splits."""

from __future__ import annotations

import numpy as np
import pytest

from evoworld_build import splits
from evoworld_build.errors import ConfigError


def test_paper_day_ranges():
    got = splits.split_of_day(np.array([0, 79, 80, 84, 85, 89]))
    assert got.tolist() == ["train", "train", "val", "val", "test", "test"]
    with pytest.raises(ConfigError, match="outside every split"):
        splits.split_of_day(90)


def test_groups_are_indivisible():
    days = np.array([78, 81, 86, 86, 84])
    keys = [["g1"], ["g1", "t7"], ["t7"], ["solo"], ["g9"]]
    got = splits.assign_groups(days, keys)
    # items 0,1,2 are linked through g1 and t7: all go where day 78 goes.
    assert got.tolist() == ["train", "train", "train", "test", "val"]
