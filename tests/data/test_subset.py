"""select_frames: the one rule for which frames a quick run, an evaluation or a check reads."""

import pytest

from uni6d.data import select_frames

IDS = [f"{i:06d}" for i in range(10)]


def test_even_spacing_keeps_the_first_and_the_last_frame():
    assert select_frames(IDS, 3) == ["000000", "000004", "000009"]  # round(linspace(0, 9, 3)) = 0, 4, 9 (4.5 -> 4)
    assert select_frames(IDS, 1) == ["000000"]
    assert select_frames(range(5), 4) == [0, 1, 3, 4]


def test_first_and_stride_spacing():
    assert select_frames(IDS, 3, "first") == ["000000", "000001", "000002"]
    assert select_frames(IDS, 3, "stride") == ["000000", "000003", "000006"]  # every 10 // 3 = 3rd frame
    assert select_frames(IDS, 4, "stride") == ["000000", "000002", "000004", "000006"]


def test_none_or_more_than_there_are_keeps_all_in_order():
    for spacing in ("even", "first", "stride"):
        assert select_frames(IDS, None, spacing) == IDS
        assert select_frames(IDS, 10, spacing) == IDS and select_frames(IDS, 99, spacing) == IDS
    assert select_frames([], 3) == []


def test_an_unknown_spacing_is_refused():
    with pytest.raises(ValueError, match="spacing must be one of"):
        select_frames(IDS, 3, "random")
