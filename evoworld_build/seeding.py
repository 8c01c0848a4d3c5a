"""The seed tree: every random draw and every opaque id derives from one root seed.

Streams are keyed, not spawned in order: ``rng(seed, "scene-3", "routine", 12, "patrol")``
gives the same generator whatever else ran before it, so stages can run in any order or
in parallel and still produce identical bytes. Strings become integers through sha256,
never Python's salted ``hash()``.

The root seed of a release is the maintainer's secret (the generator is open source, so a
published seed regenerates every answer). Public files carry :func:`seed_commitment`
instead, and public ids are keyed hashes under :func:`id_secret`.
"""

from __future__ import annotations

import functools
import hashlib
import hmac
from collections.abc import Callable

import numpy as np

from .errors import ConfigError

Key = str | int


def key_to_words(key: Key) -> list[int]:
    """Map one key to 32-bit words for SeedSequence (strings through sha256).

    Examples
    --------
    >>> key_to_words(7)
    [0, 7]
    >>> len(key_to_words("routine"))
    9
    """
    if isinstance(key, bool) or not isinstance(key, int | str):
        msg = f"seed keys must be int or str, found {type(key).__name__} {key!r}"
        raise ConfigError(msg)
    if isinstance(key, int):
        if key < 0:
            msg = f"integer seed keys must be >= 0, found {key}"
            raise ConfigError(msg)
        # Tag 0 = int, so the int 5 and the string "5" give different streams.
        return [0, *_int_words(key)]
    return [1, *_str_words(key)]  # a fresh list: callers extend it


@functools.lru_cache(maxsize=65536)
def _str_words(key: str) -> tuple[int, ...]:
    """The eight 32-bit words of sha256(key); cached, since a build derives ~10k generators
    from a few hundred distinct string keys."""
    digest = hashlib.sha256(key.encode("utf-8")).digest()
    return tuple(int.from_bytes(digest[i:i + 4], "big") for i in range(0, 32, 4))


def _int_words(value: int) -> list[int]:
    """Split a non-negative int into big-endian 32-bit words (at least one)."""
    words = []
    while True:
        words.append(value & 0xFFFFFFFF)
        value >>= 32
        if not value:
            return words[::-1]


def seed_sequence(root_seed: int, *keys: Key) -> np.random.SeedSequence:
    """SeedSequence for the stream named by ``keys`` under ``root_seed``."""
    entropy = key_to_words(root_seed)
    for key in keys:
        entropy.extend(key_to_words(key))
    return np.random.SeedSequence(entropy)


def rng(root_seed: int, *keys: Key) -> np.random.Generator:
    """The generator for ``keys``; the only way library code may obtain randomness.

    Examples
    --------
    >>> a = rng(42, "scene", "routine", 3).integers(0, 1000, 3)
    >>> b = rng(42, "scene", "routine", 3).integers(0, 1000, 3)
    >>> bool((a == b).all())
    True
    """
    return np.random.Generator(np.random.PCG64(seed_sequence(root_seed, *keys)))


def rng_streams(root_seed: int) -> Callable[..., np.random.Generator]:
    """``keys -> rng(root_seed, *keys)`` with the root's seed words computed once: the patrol
    and the episode views draw one generator per view, tens of thousands per world."""
    root = key_to_words(root_seed)

    def streams(*keys: Key) -> np.random.Generator:
        entropy = list(root)
        for key in keys:
            entropy.extend(key_to_words(key))
        return np.random.Generator(np.random.PCG64(np.random.SeedSequence(entropy)))

    return streams


def derive_int(root_seed: int, *keys: Key, bits: int = 63) -> int:
    """A deterministic integer derived from the seed tree (e.g. a child root seed)."""
    words = seed_sequence(root_seed, *keys).generate_state(2, np.uint64)
    return int(words[0]) & ((1 << bits) - 1)


def _seed_bytes(root_seed: int) -> bytes:
    return b"evoworld-root-seed:" + str(int(root_seed)).encode()


def id_secret(root_seed: int, purpose: str = "public-ids") -> bytes:
    """Secret key for public ids, derived one-way from the root seed.

    Nobody without the root seed can recompute an id, and the key does not reveal the seed.
    """
    return hmac.new(_seed_bytes(root_seed), purpose.encode(), hashlib.sha256).digest()


def opaque_id(secret: bytes, *parts: Key, prefix: str = "", length: int = 16) -> str:
    """Keyed hash of ``parts``: reveals no index, variant or state without ``secret``.

    Examples
    --------
    >>> s = id_secret(1)
    >>> opaque_id(s, "scene-0", 3, prefix="ep_") == opaque_id(s, "scene-0", 3, prefix="ep_")
    True
    >>> opaque_id(s, "a", prefix="ep_")[:3]
    'ep_'
    """
    if not 8 <= length <= 64:
        msg = f"opaque id length must be within 8..64 hex characters, found {length}"
        raise ConfigError(msg)
    payload = "\x1f".join(f"{type(p).__name__}:{p}" for p in parts).encode()
    return prefix + hmac.new(secret, payload, hashlib.sha256).hexdigest()[:length]


def secret_permutation(root_seed: int, n: int, *keys: Key) -> np.ndarray:
    """A permutation of ``range(n)`` keyed by the root seed: the row order of public shards."""
    return rng(root_seed, "row-permutation", *keys).permutation(n)


def commitment_salt(root_seed: int) -> str:
    """The salt of a build's seed commitment: derived one-way from the seed, kept private.

    Deriving it (rather than drawing it) keeps builds byte-identical; publishing only the
    commitment reveals nothing, and revealing (seed, salt) later proves which seed was used.
    """
    return id_secret(root_seed, "seed-commitment-salt").hex()[:32]


def public_seed_commitment(root_seed: int) -> str:
    """The commitment stamped into public files: :func:`seed_commitment` with the derived salt."""
    return seed_commitment(root_seed, commitment_salt(root_seed))


def seed_commitment(root_seed: int, salt: str) -> str:
    """Salted sha256 commitment to the root seed, safe to publish.

    Revealing (seed, salt) later proves which seed built a release; the commitment alone
    cannot be inverted by trying small seeds because the salt is random and long.
    """
    if len(salt) < 16:
        msg = f"seed commitment salt must be at least 16 characters, found {len(salt)}"
        raise ConfigError(msg)
    return "sha256:" + hashlib.sha256(salt.encode() + b"\x00" + _seed_bytes(root_seed)).hexdigest()
