"""The per-split entropy of test-time work: one stream per (run seed, suite, split), whatever the spelling."""

import zlib

import pytest

from baselines.agent import split_seed


def test_a_split_stream_is_fixed_by_seed_suite_and_split_and_ignores_the_version_spelling():
    expected = [3, zlib.crc32(b"PointNav-OOS/test-3")]  # as before suites had versions: their records reproduce
    spellings = ("PointNav-OOS", "PointNav-OOS-v0", "ShiftBench/PointNav-OOS-v0")
    assert all(split_seed(3, suite, "test-3") == expected for suite in spellings)
    assert split_seed(3, "PointNav-OOS", "test-4") != expected and split_seed(4, "PointNav-OOS", "test-3") != expected
    assert split_seed(0, "WindNav-OOS-v1", "train") == [0, zlib.crc32(b"WindNav-OOS/train")]
    with pytest.raises(ValueError, match="NoSuch"):
        split_seed(0, "NoSuch-OOS", "train")
