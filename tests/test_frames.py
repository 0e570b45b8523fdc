"""Frame specs in the farm FrameSet syntax (farm.md §1)."""

import pytest

from volskin_cli.frames import FrameSpecError, parse_frames


@pytest.mark.parametrize("spec,expected", [
    ("1001", (1001,)),
    ("1001-1004", (1001, 1002, 1003, 1004)),
    ("1-10x3", (1, 4, 7, 10)),
    ("1-10y3", (2, 3, 5, 6, 8, 9)),
    ("1-5:2", (1, 2, 3, 4, 5)),
    ("9,1,5,1", (1, 5, 9)),
    ("1-3,10-11", (1, 2, 3, 10, 11)),
    ("-2-2x2", (-2, 0, 2)),
    ("1-2x0.25", (1, 1.25, 1.5, 1.75, 2)),
])
def test_parse(spec, expected):
    assert parse_frames(spec) == tuple(float(f) for f in expected)


def test_order_of_terms_does_not_matter():
    assert parse_frames("20-30,1-10x2") == parse_frames("1-10x2,20-30")


@pytest.mark.parametrize("spec", ["", " ", "x", "1-", "5-1", "1-10x0", "1,,2", "1-10z2"])
def test_malformed(spec):
    with pytest.raises(FrameSpecError):
        parse_frames(spec)
