"""Named slots of the flat float64 arrays that the numba kernels take (no ROS import).

A kernel (the plant's ``advance``, the law's ``law_step``) works on plain float64 vectors for
speed; each vector's layout is declared once, as an ordered tuple of names::

    STATE = FieldLayout('theta_m_prev_rad', 'omega_m_hat_radps', ...)
    X_THM = STATE['theta_m_prev_rad']        # a plain int: numba folds it as a constant

Sizes (``STATE.size``), packing (``STATE.pack({...})``, which requires exactly the declared
names) and unpacking (``STATE.unpack(x)``) come from that one tuple, so names, sizes and packing
cannot drift apart.
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping, Sequence

import numpy as np

__all__ = ['FieldLayout']


class FieldLayout:
    """An ordered set of slot names; ``layout[name]`` is the slot's index (an int)."""

    def __init__(self, *names: str) -> None:
        if len(set(names)) != len(names):
            dup = sorted({n for n in names if names.count(n) > 1})
            raise ValueError(f'slot names listed twice: {", ".join(dup)}')
        self.names: tuple[str, ...] = tuple(names)
        self._index = {name: i for i, name in enumerate(self.names)}

    @property
    def size(self) -> int:
        """Number of slots (the array length)."""
        return len(self.names)

    def __getitem__(self, name: str) -> int:
        try:
            return self._index[name]
        except KeyError:
            raise KeyError(f'no slot {name!r} (slots: {", ".join(self.names)})') from None

    def __contains__(self, name: object) -> bool:
        return name in self._index

    def __len__(self) -> int:
        return len(self.names)

    def indices(self, names: Iterable[str]) -> tuple[int, ...]:
        """The indices of ``names``, in their order."""
        return tuple(self[name] for name in names)

    def zeros(self) -> np.ndarray:
        """A zeroed float64 vector of this layout."""
        return np.zeros(self.size)

    def pack(self, values: Mapping[str, float]) -> np.ndarray:
        """A float64 vector from ``values``, which must name every slot and nothing else."""
        missing = [n for n in self.names if n not in values]
        extra = sorted(set(values) - set(self.names))
        if missing or extra:
            raise ValueError(f'pack: missing slots {missing}, unknown slots {extra}')
        return np.array([float(values[n]) for n in self.names], dtype=np.float64)

    def unpack(self, array: Sequence[float] | np.ndarray) -> dict[str, float]:
        """``{name: value}`` of a vector of this layout."""
        if len(array) != self.size:
            raise ValueError(f'unpack: {len(array)} values for {self.size} slots')
        return {name: float(array[i]) for i, name in enumerate(self.names)}
