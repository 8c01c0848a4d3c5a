"""The seed tree: keyed streams, opaque ids, a commitment that hides the seed."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from evoworld_build import seeding
from evoworld_build.errors import ConfigError


def test_streams_are_keyed_not_ordered():
    a = seeding.rng(7, "scene", "routine", 3).random(4)
    seeding.rng(7, "other").random(100)  # drawing elsewhere changes nothing
    b = seeding.rng(7, "scene", "routine", 3).random(4)
    assert np.array_equal(a, b)


def test_int_and_string_keys_differ():
    assert seeding.rng(1, 5).integers(1 << 62) != seeding.rng(1, "5").integers(1 << 62)


def test_key_boundaries_do_not_collide():
    # ("ab", "c") and ("a", "bc") must be different streams.
    assert seeding.rng(1, "ab", "c").integers(1 << 62) != seeding.rng(1, "a", "bc").integers(1 << 62)


@given(st.integers(0, 2**64), st.lists(st.one_of(st.integers(0, 2**40), st.text(max_size=8)), max_size=4))
def test_rng_is_a_pure_function_of_seed_and_keys(seed, keys):
    assert seeding.rng(seed, *keys).integers(1 << 62) == seeding.rng(seed, *keys).integers(1 << 62)


def test_bad_keys_are_refused():
    with pytest.raises(ConfigError, match="found float"):
        seeding.rng(1, 2.5)
    with pytest.raises(ConfigError, match=">= 0"):
        seeding.rng(1, -1)


def test_opaque_ids_depend_on_the_secret_and_reveal_nothing():
    s1, s2 = seeding.id_secret(11111111), seeding.id_secret(22222222)
    a = seeding.opaque_id(s1, "scene-0", "routine", 3, prefix="ep_")
    assert a == seeding.opaque_id(s1, "scene-0", "routine", 3, prefix="ep_")
    assert a != seeding.opaque_id(s2, "scene-0", "routine", 3, prefix="ep_")
    assert a != seeding.opaque_id(s1, "scene-0", "static", 3, prefix="ep_")
    assert "routine" not in a and "3" not in a[3:5]  # nothing readable
    assert len(a) == 3 + 16


def test_seed_commitment_hides_the_seed():
    c = seeding.seed_commitment(20260101, salt="0123456789abcdef0123")
    assert c.startswith("sha256:") and "20260101" not in c
    assert c != seeding.seed_commitment(20260102, salt="0123456789abcdef0123")
    with pytest.raises(ConfigError, match="salt"):
        seeding.seed_commitment(1, salt="short")


def test_secret_permutation_is_a_permutation_and_keyed():
    p = seeding.secret_permutation(5, 100, "train")
    assert sorted(p.tolist()) == list(range(100))
    assert not np.array_equal(p, seeding.secret_permutation(6, 100, "train"))
