"""Frame specs in the farm FrameSet syntax (farm.md §1)."""

import tracemalloc

import pytest

from volskin_cli.frames import MAX_FRAMES, FrameSpecError, frame_cap_problem, parse_frames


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


@pytest.mark.parametrize("spec,count", [
    ("1-100000", 100_000), ("1-50000,50001-100000", 100_000), ("0-199998x2", 100_000),
])
def test_specs_up_to_the_cap_parse(spec, count):
    assert len(parse_frames(spec)) == count


@pytest.mark.parametrize("spec", [
    "1-100001", "1-50000,50000-100000",  # counted before de-duplication
    "1-10x0.00001", "1-1000000y3", "1-5y0.0000001",  # the last selects nothing
    ",".join(["1-99999999x0.5"] * 21)[:299],  # 299 characters asking for billions
    "1-" + "9" * 400,  # past float range
])
def test_specs_over_the_cap_are_refused_without_building_them(spec):
    tracemalloc.start()
    try:
        with pytest.raises(FrameSpecError, match="frame"):
            parse_frames(spec)
        peak = tracemalloc.get_traced_memory()[1]
    finally:
        tracemalloc.stop()
    assert peak < 2**20, f"parsing allocated {peak:,} bytes"


def test_cap_is_a_parameter():
    assert len(parse_frames("1-200000", max_frames=200_000)) == 200_000
    with pytest.raises(FrameSpecError, match="limit of 10"):
        parse_frames("1-11", max_frames=10)


def test_frame_cap_problem_counts_arithmetically():
    assert frame_cap_problem(MAX_FRAMES) is None
    assert "1,000,000,000 frames exceed the limit of 100,000" in frame_cap_problem(1e9)
    assert "unbounded" in frame_cap_problem(float("inf"))


def test_library_callers_get_the_same_cap_before_any_read(tmp_path):
    from conftest import SAMPLES

    from volskin_cli.bake import BakeOptions, bake
    from volskin_cli.errors import InputError

    out = tmp_path / "out.usdc"
    for frames, message in (((1.0, 2.0, 3.0), "3 frames exceed the limit of 2"),
                            ((1.0, float("nan")), "some are not finite")):
        with pytest.raises(InputError, match=message):
            bake(SAMPLES / "elbow.usda", out, BakeOptions(frames=frames, max_frames=2))
    assert not out.exists()
