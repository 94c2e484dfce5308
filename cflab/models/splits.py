"""The thesis's split of 2000 samples: 1280 train, 320 validation, 400 test (seeded)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

__all__ = ["Split", "make_split"]

THESIS_SIZES = (1280, 320, 400)


@dataclass(frozen=True)
class Split:
    """Row positions of the train/validation/test parts, and the seed that drew them."""

    train: np.ndarray
    val: np.ndarray
    test: np.ndarray
    seed: int

    def to_dict(self) -> dict:
        return {"seed": self.seed, "train": self.train.tolist(), "val": self.val.tolist(),
                "test": self.test.tolist()}

    @classmethod
    def from_dict(cls, d: dict) -> "Split":
        return cls(np.asarray(d["train"], int), np.asarray(d["val"], int),
                   np.asarray(d["test"], int), int(d["seed"]))


def make_split(n: int, seed: int = 0, sizes: tuple[int, int, int] = THESIS_SIZES) -> Split:
    """Shuffle ``n`` rows into train/validation/test.

    With ``n == sum(sizes)`` (2000) the parts have exactly the thesis's sizes; for other ``n``
    (quick runs, other data sets) the same proportions (64 % / 16 % / 20 %) are used.
    """
    if n < 5:
        raise ValueError(f"need at least 5 samples to split, got {n}")
    total = sum(sizes)
    n_train = round(n * sizes[0] / total)
    n_val = max(1, round(n * sizes[1] / total))
    n_train = min(n_train, n - n_val - 1)
    perm = np.random.default_rng(seed).permutation(n)
    return Split(np.sort(perm[:n_train]), np.sort(perm[n_train:n_train + n_val]),
                 np.sort(perm[n_train + n_val:]), int(seed))
