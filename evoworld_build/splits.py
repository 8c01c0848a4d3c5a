"""Split assignment: chronological by day, held-out homes for N5, groups kept indivisible.

Days 0-79 train, 80-84 val, 85-89 test (``manifests/build/default.json``). Paired
variants share one query, so they share its split; near-duplicate queries and queries
that look at the same hidden transition form groups that are assigned as one unit (the
group goes where its earliest member's day puts it), so no event is seen in training and
asked about in test.
"""

from __future__ import annotations

from collections.abc import Hashable, Iterable

import numpy as np

from . import params
from .errors import ConfigError

SPLITS = ("train", "val", "test")


def day_ranges() -> dict[str, tuple[int, int]]:
    ranges = {k: tuple(v) for k, v in params.value("build/default", "splits").items()}
    if set(ranges) != set(SPLITS):
        msg = f"manifests/build/default.json 'splits' must name {SPLITS}, found {sorted(ranges)}"
        raise ConfigError(msg)
    return ranges


def split_of_day(day: int | np.ndarray) -> np.ndarray:
    """Split name for each day index (raises for a day outside every range)."""
    days = np.atleast_1d(np.asarray(day))
    out = np.full(days.shape, "", dtype=object)
    for name, (lo, hi) in day_ranges().items():
        out[(days >= lo) & (days <= hi)] = name
    if (out == "").any():
        bad = days[out == ""][:5].tolist()
        msg = f"days {bad} fall outside every split range {day_ranges()}"
        raise ConfigError(msg)
    return out


def group_components(n: int, links: Iterable[tuple[int, int]]) -> np.ndarray:
    """Connected-component label per item given pairwise links (union-find, vectorised by scipy)."""
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import connected_components

    pairs = np.asarray(list(links), dtype=np.int64).reshape(-1, 2)
    graph = coo_matrix((np.ones(len(pairs)), (pairs[:, 0], pairs[:, 1])), shape=(n, n))
    return connected_components(graph, directed=False)[1]


def assign_groups(days: np.ndarray, group_keys: Iterable[Iterable[Hashable]]) -> np.ndarray:
    """Split per item such that items sharing any group key land in the same split.

    ``group_keys[i]`` lists the keys of item i (its pair group, its transition group,
    its near-duplicate cluster). A group goes to the split of its earliest day.
    """
    days = np.asarray(days)
    first_item: dict[Hashable, int] = {}
    links = []
    for i, keys in enumerate(group_keys):
        for key in keys:
            j = first_item.setdefault(key, i)
            if j != i:
                links.append((j, i))
    labels = group_components(len(days), links)
    earliest = np.full(labels.max() + 1 if len(labels) else 0, np.iinfo(np.int64).max)
    np.minimum.at(earliest, labels, days)
    return split_of_day(earliest[labels])
