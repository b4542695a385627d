"""FieldLayout: one declared name list gives indices, size, packing and unpacking."""

import numpy as np
import pytest

from rgiwm_common.layout import FieldLayout


def test_indices_follow_the_declared_order():
    lay = FieldLayout('a', 'b', 'c')
    assert (lay['a'], lay['b'], lay['c']) == (0, 1, 2)
    assert lay.size == len(lay) == 3
    assert lay.indices(['c', 'a']) == (2, 0)
    assert 'b' in lay and 'z' not in lay


def test_pack_needs_exactly_the_declared_names():
    lay = FieldLayout('a', 'b')
    assert np.array_equal(lay.pack({'b': 2.0, 'a': 1.0}), [1.0, 2.0])
    with pytest.raises(ValueError, match="missing slots \\['b'\\]"):
        lay.pack({'a': 1.0})
    with pytest.raises(ValueError, match="unknown slots \\['c'\\]"):
        lay.pack({'a': 1.0, 'b': 2.0, 'c': 3.0})


def test_unpack_is_the_inverse_of_pack():
    lay = FieldLayout('x', 'y', 'z')
    values = {'x': 1.5, 'y': -2.0, 'z': 0.25}
    assert lay.unpack(lay.pack(values)) == values
    with pytest.raises(ValueError, match='2 values for 3 slots'):
        lay.unpack([1.0, 2.0])


def test_a_name_twice_and_an_unknown_name_are_refused():
    with pytest.raises(ValueError, match='listed twice: a'):
        FieldLayout('a', 'b', 'a')
    with pytest.raises(KeyError, match="no slot 'q'"):
        FieldLayout('a')['q']
