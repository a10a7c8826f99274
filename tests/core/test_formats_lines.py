"""Shared pieces of the readers (core.formats.lines)."""
from hypothesis import given
from hypothesis import strategies as st

from triplet_at.core.formats.lines import iter_lines

LINE_TEXT = st.text(alphabet=st.sampled_from("ab #\n\r\x0b\x0c\x1c\x85\u2028"), max_size=200)


@given(LINE_TEXT, st.integers(1, 8))
def test_iter_lines_numbers_the_lines_as_splitlines(text, chunk):
    assert list(iter_lines(text, chunk)) == list(enumerate(text.splitlines(), 1))
