"""Curriculum windows against the paper's formulas, parsing, and the refresh schedule."""

from __future__ import annotations

import math

import pytest

from dcur_ros.curriculum import Additive, Curriculum, CurriculumSchedule, Scale
from dcur_ros.errors import CurriculumError, DcurError


def add_window(t: int, n: int, p: int | None, f: int) -> tuple[int, int]:
    high = min(n, t + f)
    low = 0 if p is None else max(0, t - p)
    return min(low, high), high


def scale_window(t: int, n: int, c: float) -> tuple[int, int]:
    return 0, min(n, math.floor(c * t + 1e-9))


@pytest.mark.parametrize(
    ("spec", "kind", "p", "f", "c"),
    [
        ("add:f=50K", "add", None, 50_000, None),
        ("add:p=800K,f=0", "add", 800_000, 0, None),
        ("add:p=2K,f=1K", "add", 2_000, 1_000, None),
        ("add:f=1M", "add", None, 1_000_000, None),
        ("ADD:F=1m", "add", None, 1_000_000, None),
        ("add:f=1.5k", "add", None, 1_500, None),
        ("add:f=123", "add", None, 123, None),
        (" add: p = 0 , f = 7 ", "add", 0, 7, None),
        ("scale:c=1.1", "scale", None, None, 1.1),
        ("scale:c=0.5", "scale", None, None, 0.5),
        ("scale:c=2", "scale", None, None, 2.0),
        ("all", "all", None, None, None),
        ("ALL", "all", None, None, None),
    ],
)
def test_parse(spec: str, kind: str, p: int | None, f: int | None, c: float | None) -> None:
    cur = Curriculum.parse(spec)
    assert (cur.kind, *(getattr(cur, key, None) for key in ("p", "f", "c"))) == (kind, p, f, c)
    assert Curriculum.parse(cur.spec) == cur
    assert Curriculum.parse(str(cur)) == cur


def test_canonical_spec_and_label() -> None:
    assert Curriculum.parse("add:f=50000").spec == "add:f=50K"
    assert Curriculum.parse("add:f=50K").label == "C_add(t; f=50K)"
    assert Curriculum.parse("add:p=800000,f=0").spec == "add:p=800K,f=0"
    assert Curriculum.parse("add:p=800K,f=0").label == "C_add(t; p=800K, f=0)"
    assert Curriculum.parse("add:f=1500").spec == "add:f=1500"
    assert Curriculum.parse("scale:c=1.1").spec == "scale:c=1.1"
    assert Curriculum.parse("scale:c=1.1").label == "C_scale(t; c=1.10)"
    assert Curriculum.parse("scale:c=1").label == "C_scale(t; c=1.00)"
    assert Curriculum.parse("scale:c=1.125").label == "C_scale(t; c=1.125)"
    assert Curriculum.parse("all").spec == "all"
    assert Curriculum.parse("all").label == "C_add(t; f=N)"


@pytest.mark.parametrize(
    ("spec", "needle"),
    [
        ("", "empty"),
        ("   ", "empty"),
        ("mul:c=2", "unknown curriculum kind"),
        ("add", "missing f"),
        ("add:", "no parameters"),
        ("add:p=5", "missing f"),
        ("add:g=5", "unknown key 'g'"),
        ("add:f=5,c=1", "unknown key 'c'"),
        ("scale:f=5", "unknown key 'f'"),
        ("all:f=5", "unknown key 'f'"),
        ("scale:c=0", "c > 0"),
        ("scale:c=-1", "c > 0"),
        ("scale", "needs c"),
        ("add:p=-1,f=5", "p >= 0"),
        ("add:f=-5", "f >= 0"),
        ("add:f=abc", "not a number"),
        ("add:f=5X", "not a number"),
        ("add:f=", "not a number"),
        ("scale:c=nan", "not a number"),
        ("add:f=1.5", "whole count"),
        ("add:f=5,f=6", "duplicate key 'f'"),
        ("add:f", "key=value"),
    ],
)
def test_parse_errors(spec: str, needle: str) -> None:
    with pytest.raises(CurriculumError) as info:
        Curriculum.parse(spec)
    message = str(info.value)
    assert needle in message
    assert "\n" not in message
    assert isinstance(info.value, DcurError)


def test_direct_construction_is_validated() -> None:
    with pytest.raises(CurriculumError):
        Additive(f=-1)
    with pytest.raises(CurriculumError):
        Scale(c=0.0)
    assert Scale(c=1.1) == Curriculum.parse("scale:c=1.1")
    assert Additive(f=50_000, p=800_000) == Curriculum.parse("add:p=800K,f=50K")


@pytest.mark.parametrize("n", [0, 1, 7, 100, 1_000_000])
@pytest.mark.parametrize("p", [None, 0, 3, 80])
@pytest.mark.parametrize("f", [0, 1, 50, 2_000_000])
def test_add_window_formula(n: int, p: int | None, f: int) -> None:
    cur = Additive(f=f, p=p)
    for t in [0, 1, 2, 5, 50, 99, 100, 101, 999_999, 1_000_000, 3_000_000]:
        low, high = cur.window(t, n)
        assert (low, high) == add_window(t, n, p, f)
        assert 0 <= low <= high <= n


def test_add_window_examples() -> None:
    n = 1_000_000
    assert Curriculum.parse("add:f=50K").window(1000, n) == (0, 51_000)
    assert Curriculum.parse("add:f=50K").window(990_000, n) == (0, n)
    assert Curriculum.parse("add:p=800K,f=0").window(900_000, n) == (100_000, 900_000)
    assert Curriculum.parse("add:p=0,f=0").window(10, n) == (10, 10)  # empty: p = 0, f = 0
    assert Curriculum.parse("add:p=2K,f=1K").window(0, n) == (0, 1000)
    # Beyond N with finite p the window is empty at N rather than inverted.
    assert Curriculum.parse("add:p=5,f=0").window(20, 10) == (10, 10)


@pytest.mark.parametrize("c", [0.25, 0.29, 0.5, 0.75, 1.0, 1.1, 1.25, 3.0])
@pytest.mark.parametrize("n", [0, 1, 10, 1_000_000])
def test_scale_window_formula(c: float, n: int) -> None:
    cur = Scale(c=c)
    for t in [0, 1, 2, 3, 10, 100, 1000, 909_090, 909_091, 1_000_000, 5_000_000]:
        assert cur.window(t, n) == scale_window(t, n, c)


def test_scale_window_exact_decimal() -> None:
    # 0.29 * 100 == 28.999999999999996 in floating point; the curriculum uses the decimal.
    assert Curriculum.parse("scale:c=0.29").window(100, 1000) == (0, 29)
    assert Curriculum.parse("scale:c=1.1").window(1000, 10**6) == (0, 1100)
    assert Curriculum.parse("scale:c=0.5").window(1, 10) == (0, 0)  # empty early window
    assert Curriculum.parse("scale:c=1.1").window(10**6, 10**6) == (0, 10**6)


def test_add_f0_equals_scale_c1() -> None:
    a, s = Curriculum.parse("add:f=0"), Curriculum.parse("scale:c=1")
    for t in range(0, 300, 7):
        assert a.window(t, 250) == s.window(t, 250)


def test_all_window() -> None:
    cur = Curriculum.parse("all")
    assert cur.window(0, 123) == (0, 123)
    assert cur.window(10**9, 5) == (0, 5)


def test_negative_time_rejected() -> None:
    with pytest.raises(CurriculumError):
        Curriculum.parse("all").window(-1, 10)


def test_schedule_refreshes_in_blocks() -> None:
    sch = CurriculumSchedule(Curriculum.parse("scale:c=1"), n=10**6, start_step=1000, refresh_every=50)
    assert sch.window_at(1000) == (0, 1000)
    assert sch.window_at(1049) == (0, 1000)
    assert sch.window_at(1050) == (0, 1050)
    assert sch.window_at(1099) == (0, 1050)
    assert list(sch.refresh_steps(1200)) == [1000, 1050, 1100, 1150]
    assert sch.max_high(1200) == 1150
    exact = CurriculumSchedule(Curriculum.parse("scale:c=1"), n=10**6, start_step=1000, refresh_every=1)
    assert [exact.window_at(t) for t in (1000, 1001, 1049)] == [(0, 1000), (0, 1001), (0, 1049)]


def test_schedule_formula_random() -> None:
    cur = Curriculum.parse("add:p=20,f=10")
    for start, every in [(0, 1), (0, 7), (13, 5), (1000, 50)]:
        sch = CurriculumSchedule(cur, n=500, start_step=start, refresh_every=every)
        for t in range(start, start + 400):
            r = start + every * ((t - start) // every)
            assert sch.window_at(t) == cur.window(r, 500)


def test_schedule_validation() -> None:
    with pytest.raises(CurriculumError):
        CurriculumSchedule(Curriculum.parse("all"), n=10, start_step=0, refresh_every=0)
    with pytest.raises(CurriculumError):
        CurriculumSchedule(Curriculum.parse("all"), n=-1, start_step=0, refresh_every=1)


@pytest.mark.parametrize(("spec", "ahead"), [
    ("scale:c=1.0", False), ("scale:c=0.5", False), ("scale:c=1.1", True), ("add:p=800K,f=0", False),
    ("add:f=0", False), ("add:f=50K", True), ("all", True)])
def test_a_curriculum_looks_ahead_when_its_high_can_pass_t(spec, ahead):
    curriculum = Curriculum.parse(spec)
    assert curriculum.looks_ahead is ahead
    highs_past_t = [t for t in range(0, 5000, 7) if curriculum.window(t, 4000)[1] > t]
    assert bool(highs_past_t) is ahead
