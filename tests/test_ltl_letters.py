"""Labels as integers of every kind (`dfa.table`, `dfa.step`, `ltl.alphabet`, `check_labels`):
values are checked in their own type before any cast, so a uint64 label of 2 ** 63 or a
Python int beyond int64 is refused by its real value, never read as a negative or wrapped
number; booleans and floats are refused, not coerced. (tasks/ltl/dfa.py, product.py)"""

import re

import numpy as np
import pytest

from bcirl import InputError
from bcirl.tasks import ltl

ATOMS = [f"a{i:02d}" for i in range(62)]


@pytest.fixture(scope="module")
def wide():
    """A 62-atom automaton (labels up to 2 ** 62 - 1, the uint64 / int64 range's top)."""
    return ltl.to_dfa("F a61 & F a00", atoms=ATOMS)


def test_every_integer_type_gives_the_same_table(wide):
    top = (1 << 61) | 1  # a61 and a00: accepted
    expected = wide.table(np.array([0, 1, top], np.int64))
    for letters in (np.array([0, 1, top], np.uint64), [0, 1, top],
                    [np.uint64(0), np.int8(1), np.uint64(top)]):
        np.testing.assert_array_equal(wide.table(letters), expected)
    assert wide.table(np.uint64(top)).shape == (wide.num_states, 1)  # a lone NumPy scalar
    small = np.array([0, 1], np.uint8)  # a dtype whose max is below 2 ** 62: still compared
    np.testing.assert_array_equal(wide.table(small), expected[:, :2])
    assert wide.step(wide.initial, np.uint64(top)) == wide.step(wide.initial, top)


@pytest.mark.parametrize("letters, shown", [
    (np.array([1, 2**63], np.uint64), "letters[1] = 9223372036854775808 lies outside"),
    (np.array([2**64 - 1], np.uint64), "letters[0] = 18446744073709551615 lies outside"),
    ([2**63], "letters[0] = 9223372036854775808 lies outside"),   # a float64 array in NumPy
    ([2**64], "letters[0] = 18446744073709551616 lies outside"),  # an object array
    ([5, -1, 2**63], "letters[1] = -1 lies outside"),
    (np.array([[3], [-2]], np.int8), "letters[1, 0] = -2 lies outside"),
    ([1 << 62], "letters[0] = 4611686018427387904 lies outside [0, 4611686018427387904)"),
])
def test_out_of_range_letters_are_named_by_their_real_value(wide, letters, shown):
    with pytest.raises(InputError, match=re.escape(shown)):
        wide.table(letters)


@pytest.mark.parametrize("letters, what", [
    ([1.0, 2.0], "got dtype float64"),       # whole floats too: no 62-bit pattern in a float
    (np.array([1.5]), "got dtype float64"),
    ([True, False], "not booleans"),
    (np.array(["3"]), "got dtype <U1"),
    (np.array([1, None], object), "got Python objects"),
    ([1, 2.5], "got dtype float64"),
])
def test_non_integer_letters_are_refused(wide, letters, what):
    with pytest.raises(InputError, match=f"letters must be integers .*{what}"):
        wide.table(letters)


@pytest.mark.parametrize("labels, match", [
    (np.array([1, 2**63], np.uint64), r"labels\[1\] = 9223372036854775808 lies outside"),
    ([3, 2**63], r"labels\[1\] = 9223372036854775808 lies outside"),
    ([-1, 1], r"labels\[0\] = -1 lies outside"),
    ([1.0, 2.0], "must be integers"),
    (np.array([True]), "not booleans"),
    (np.array([[1]]), r"non-empty \(S,\) array"),
    ([], r"non-empty \(S,\) array"),
])
def test_alphabet_checks_labels_in_their_own_type(labels, match):
    with pytest.raises(InputError, match=match):
        ltl.alphabet(labels)


def test_alphabet_keeps_the_largest_valuations_exact():
    top = (1 << 62) - 1  # every one of 62 atoms
    for labels in (np.array([top, 5, top], np.uint64), [top, 5, top]):
        letters, ids = ltl.alphabet(labels)
        assert letters.dtype == np.int64 and letters.tolist() == [5, top]
        assert ids.tolist() == [1, 0, 1]


def test_check_labels_reads_uint64_exactly():
    dfa = ltl.to_dfa("F a & G !b")
    with pytest.raises(InputError, match=r"labels\[1\] = 9223372036854775808 lies outside"):
        ltl.check_labels(np.array([1, 2**63], np.uint64), 2, dfa)
    assert ltl.check_labels(np.array([1, 2], np.uint16), 2, dfa).tolist() == [1, 2]


@pytest.mark.parametrize("q, label, match", [
    (0, 2.5, "label must be an integer, got 2.5"),
    (0, True, "label must be an integer, got True"),
    (0, "1", "label must be an integer, got '1'"),
    (0.0, 1, "state must be an integer, got 0.0"),
    (0, 2**63, "label 9223372036854775808 lies outside"),
    (0, -1, "label -1 lies outside"),
    (99, 1, r"state 99 lies outside \[0, "),
])
def test_step_refuses_non_integers_and_out_of_range(wide, q, label, match):
    with pytest.raises(InputError, match=match):
        wide.step(q, label)
