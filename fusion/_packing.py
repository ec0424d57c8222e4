"""The filters' state as the C core reads it: two packed buffers (one of numbers, one of
booleans) instead of a dozen arrays, so a step crosses into C with two buffer acquisitions.

:class:`Packing` lays a state dataclass's arrays out block by block — each field (n, width) in a
fixed order — and makes the dataclass's attributes views of the packs, so Python code reads and
writes the state as before. When any attribute is no longer its view (a restore, a Python step,
a caller's assignment) the state is packed again, values copied.
"""

from __future__ import annotations

import operator
from typing import Any

import numpy as np
import numpy.typing as npt

__all__ = ["Packing"]


class Packing:
    def __init__(self, numbers: tuple[tuple[str, int], ...], booleans: tuple[str, ...],
                 dtype: type[np.generic], n: int) -> None:
        self.numbers, self.booleans, self.dtype, self.n = numbers, booleans, dtype, n
        self._get = operator.attrgetter(*(name for name, _ in numbers), *booleans)
        self._views: tuple[Any, ...] = ()
        self._packs: tuple[npt.NDArray[Any], npt.NDArray[np.bool_]] | None = None

    def packs(self, state: object) -> tuple[npt.NDArray[Any], npt.NDArray[np.bool_]]:
        """The two buffers holding ``state``, packing it first if it is not packed."""
        if self._packs is not None and all(map(operator.is_, self._get(state), self._views)):
            return self._packs
        n = self.n
        nums = np.empty(sum(w for _, w in self.numbers) * n, self.dtype)
        bools = np.empty(len(self.booleans) * n, bool)
        at = 0
        for name, width in self.numbers:
            cur = np.asarray(getattr(state, name), self.dtype)
            view = nums[at:at + width * n].reshape(cur.shape)
            view[...] = cur
            setattr(state, name, view)
            at += width * n
        for k, name in enumerate(self.booleans):
            view = bools[k * n:(k + 1) * n]
            view[...] = np.asarray(getattr(state, name), bool)
            setattr(state, name, view)
        self._packs = (nums, bools)
        self._views = self._get(state)
        return self._packs
