"""Seeded, reproducible train/validation split, episode order and shards.

The split is made over *source items* (trajectory folders, bags, episodes) before anything is
converted, so all segments of one bag land in the same split (no near-duplicate frames across
train and validation), and every machine of a sharded run computes the same assignment.

* With ViNT's ``data_splits/<name>/{train,test}/traj_names.txt`` the lists are honoured
  ("test" becomes "val"); items listed in neither are reported and skipped.
* Otherwise an item is in "val" when it is among the ``round(val_fraction * N)`` items with the
  smallest ``sha256(f"{seed}:{name}")``: reproducible for a seed, and adding items changes the
  assignment of few others (unlike a shuffled list).

Episodes are ordered train items first, then validation items, each by name, so the written
dataset's ``meta/info.json`` can state the split as LeRobot's ``{"train": "0:N", "val": "N:M"}``
ranges, and ``lerobot-train --dataset.eval_split=<value from meta/splits.json>`` holds out exactly
the validation episodes (it holds out the last ``ceil(n * eval_split)`` episodes of each task).
Shards are contiguous blocks of that order, so merging shards 0..n-1 restores it.
"""

from __future__ import annotations

import hashlib
import math
from collections.abc import Sequence

from dataset_conversion.sources import Issue, SourceItem

TRAIN, VAL = "train", "val"


def _rank_key(seed: int, name: str) -> str:
    return hashlib.sha256(f"{seed}:{name}".encode()).hexdigest()


def seeded_split(names: Sequence[str], val_fraction: float, seed: int) -> dict[str, str]:
    """{name: "train" | "val"} with ``round(val_fraction * len(names))`` validation items."""
    if not 0.0 <= val_fraction < 1.0:
        raise ValueError(f"val_fraction must be in [0, 1), got {val_fraction}")
    num_val = int(round(val_fraction * len(names)))
    if val_fraction > 0 and num_val == 0 and len(names) > 1:
        num_val = 1  # a requested validation split is never silently empty
    ranked = sorted(names, key=lambda n: _rank_key(seed, n))
    val = set(ranked[:num_val])
    return {name: (VAL if name in val else TRAIN) for name in names}


def assign_splits(
    items: Sequence[SourceItem], predefined: dict[str, str] | None, val_fraction: float, seed: int
) -> tuple[dict[str, str], list[Issue]]:
    """Split of every item (items missing from predefined lists are left out, with an Issue)."""
    names = [it.name for it in items]
    if predefined is None:
        return seeded_split(names, val_fraction, seed), []
    assignment, issues = {}, []
    for it in items:
        if it.name in predefined:
            assignment[it.name] = predefined[it.name]
        else:
            issues.append(
                Issue(it.name, it.path, "not listed in data_splits train/ or test/traj_names.txt; skipped")
            )
    known = set(names)
    for name in sorted(set(predefined) - known):
        issues.append(Issue(name, name, "listed in data_splits but no such trajectory folder exists"))
    return assignment, issues


def episode_order(items: Sequence[SourceItem], assignment: dict[str, str]) -> list[SourceItem]:
    """Train items by name, then validation items by name (items without a split are dropped)."""
    kept = [it for it in items if it.name in assignment]
    by_name = lambda it: it.name  # noqa: E731
    return sorted((it for it in kept if assignment[it.name] == TRAIN), key=by_name) + sorted(
        (it for it in kept if assignment[it.name] == VAL), key=by_name
    )


def parse_shard(spec: str) -> tuple[int, int]:
    """``"i/n"`` -> (i, n) with 0 <= i < n."""
    try:
        index_text, count_text = spec.split("/")
        index, count = int(index_text), int(count_text)
    except ValueError as err:
        raise ValueError(f"shard '{spec}' must be 'i/n', e.g. '0/4'") from err
    if count < 1 or not 0 <= index < count:
        raise ValueError(f"shard '{spec}': need 0 <= i < n")
    return index, count


def shard_slice(ordered: Sequence[SourceItem], index: int, count: int) -> list[SourceItem]:
    """The ``index``-th of ``count`` contiguous, near-equal blocks of ``ordered``."""
    total = len(ordered)
    return list(ordered[index * total // count : (index + 1) * total // count])


def lerobot_eval_split(num_episodes: int, num_val: int) -> float:
    """The ``--dataset.eval_split`` value for which LeRobot's ``ceil(n * eval_split)`` is ``num_val``."""
    if num_val == 0:
        return 0.0
    value = num_val / num_episodes
    while math.ceil(num_episodes * value) > num_val:  # float rounding can push n*v just above num_val
        value = math.nextafter(value, 0.0)
    if math.ceil(num_episodes * value) != num_val:
        raise ArithmeticError(f"no eval_split gives {num_val} of {num_episodes} episodes")
    return value


def split_ranges(episode_splits: Sequence[str]) -> dict[str, str]:
    """LeRobot ``info.json`` ``splits`` for episodes ordered train-then-val."""
    num_train = sum(1 for s in episode_splits if s == TRAIN)
    if any(s == TRAIN for s in episode_splits[num_train:]):
        raise ValueError("episodes are not ordered train-first; split ranges would be wrong")
    ranges = {TRAIN: f"0:{num_train}"}
    if num_train < len(episode_splits):
        ranges[VAL] = f"{num_train}:{len(episode_splits)}"
    return ranges
