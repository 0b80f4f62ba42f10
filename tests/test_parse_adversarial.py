"""The reply parsers on adversarial replies: fast on any reply up to 1 MB, and exact.

- every reply of about 1 MB parses in linear time: at most 200 ms of CPU time here (the best
  of a few tries), a guard loose enough for a loaded machine that still fails the old
  parser (250 ms) and any quadratic shape; the 50 ms target is ``benchmarks/parse.py``'s,
  which prints the figures;
- cutting a long reply (only its end is read) never splits a number or a word;
- a label is an integer written without a fractional part or an exponent, of at most 18
  digits: ``4.0``, ``3.5``, ``1e3``, ``1e400``, ``inf``, ``nan`` and 40-digit numbers are not;
- a JSON list whose items are lists (``[[5, 7]]``) is coordinates, never labels;
- a JSON answer key whose value has the wrong type (an object, text that names no number) is
  ignored: the other readers answer as they do when there is no answer.
"""

from __future__ import annotations

import json
import re
import time
from collections.abc import Callable

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from pivot_vlm.parsing.arrows import MAX_READ as ARROWS_READ
from pivot_vlm.parsing.arrows import parse_direction
from pivot_vlm.parsing.lexicon import WINDOW
from pivot_vlm.parsing.points import parse_points
from pivot_vlm.parsing.regions import parse_region
from pivot_vlm.parsing.selection import MAX_READ, parse_selection

V = range(1, 11)
MEGABYTE = 1_000_000
LIMIT_S = 0.200  # a regression guard; the target (50 ms) is benchmarks/parse.py's


def _best(fn: Callable[[], object], tries: int = 5) -> float:
    """The least CPU time (s) this process spends on ``fn()`` in ``tries`` calls."""
    best = float("inf")
    for _ in range(tries):
        start = time.process_time()
        fn()
        best = min(best, time.process_time() - start)
    return best


def _junk(unit: str, size: int = MEGABYTE) -> str:
    return (unit * (size // len(unit) + 1))[:size]


# --- speed -------------------------------------------------------------------------------------

ISSUE_SHAPES = [
    "Arrow: 11, arrow 11, " * 47619,
    ("- 11\n" * 3 + "arrow 11\n") * 41666,
]
SHAPES = [
    "Arrow: 11, arrow 11, ",  # answer phrases whose lists run on
    "- 1\n",  # a list of 250,000 bullets
    "Top choices:\n1. Circle 12\n2. Circle 14\n",  # announced lists, all misreads
    "Circle 11 and 12. ",  # sentences naming invalid labels
    "99. ",  # short sentences, none with a valid label
    "7",  # one run of a million digits
    "1e400 ",
    '{"points": [11]} ',  # keyed JSON answers, all misreads
    '["\\',
    "[1]",
    "Arrow: [",
    "top 3 are ",  # counts to blank
    "Best: 11. Third: 12. ",  # broken ordinal rankings
    "<think>",
    "</think>x ",
    "<think>a</think>b ",
]


@pytest.mark.parametrize("text", ISSUE_SHAPES, ids=["phrases", "bullets"])
def test_the_issues_shapes_parse_in_linear_time(text: str) -> None:
    assert len(text) >= 999_000
    assert _best(lambda: parse_selection(text, V)) <= LIMIT_S


@pytest.mark.parametrize("unit", SHAPES)
def test_a_megabyte_of_junk_parses_in_linear_time(unit: str) -> None:
    text = _junk(unit)
    assert _best(lambda: parse_selection(text, V), tries=3) <= LIMIT_S


def test_deep_brackets_and_a_huge_thinking_block_parse_in_linear_time() -> None:
    deep = "[" * (MEGABYTE // 2) + "]" * (MEGABYTE // 2)
    assert _best(lambda: parse_selection(deep, V), tries=3) <= LIMIT_S
    thinking = "<think>" + _junk("Arrow 2 points left, arrow 5 misses. ") + "</think>Arrow: [7]"
    assert _best(lambda: parse_selection(thinking, V), tries=3) <= LIMIT_S
    assert parse_selection(thinking, V) == [7]


# --- cutting a long reply ----------------------------------------------------------------------


def _cut_at(head: str, keep: str, size: int) -> str:
    """``head + keep`` padded with digitless filler so that the last ``size`` characters begin
    with ``keep``: the cut falls right before it."""
    filler = " and that is my pick"
    pad = _junk(filler, size - len(keep))
    return head + keep + pad


@pytest.mark.parametrize(
    ("head", "keep"),
    [("Circle 1", "7"), ("Circle 1.", "5"), ("Circle 1e", "7"), ("Circle 2", "4 is it")],
)
def test_the_cut_never_splits_a_number(head: str, keep: str) -> None:
    text = _cut_at(head, keep, MAX_READ)
    assert len(text) > MAX_READ
    assert parse_selection(text, V) == []
    # the same inside a thinking block, where only its end is read too
    assert parse_selection("<think>" + text + "</think>", V) == []


def test_a_number_before_the_cut_is_not_read_and_one_after_it_is() -> None:
    text = "Circle 5 " + _junk(" and that is my pick", MAX_READ - 9) + " Circle 6"
    assert parse_selection(text, V) == [6]
    whole = "x" * 100 + " " + "6" + _junk(". That is my pick", MAX_READ - 1)
    assert parse_selection(whole, V) == [6]  # the cut falls between words: 6 is whole


def test_a_phrases_window_never_splits_a_number() -> None:
    # "Arrow: 4, 4, ..., 3.5": the window read after "Arrow:" ends between "3." and "5"
    k, s = divmod(WINDOW - 3, 3)
    items = "Arrow: " + "4, " * k + " " * s
    assert len(items + "3.") == len("Arrow:") + WINDOW
    assert parse_selection(items + "3.5", V) == [4]
    assert parse_selection(items + "1e7", V) == [4]
    assert parse_selection(items + " 17", V) == [4]  # not 1


def test_the_last_sentences_window_never_splits_a_number() -> None:
    # one sentence longer than the window read of it, "Circle 17" at its cut
    tail = _junk(" and so on", WINDOW - 1)
    assert parse_selection("Circle 1" + "7" + tail, V) == []
    assert parse_selection("Circle 1." + "5" + tail, V) == []


def test_the_direction_readers_cut_never_splits_a_word() -> None:
    text = "north" + "west" + _junk(" and that is all", ARROWS_READ - 4)
    assert parse_direction(text) is None  # "west" alone would read as left
    assert parse_direction("x " + text[5:]) == "left"  # a whole word at the cut is read


# --- numbers that are not labels ---------------------------------------------------------------


@pytest.mark.parametrize(
    "reply",
    [
        "1e400",
        "Arrow: 1e400",
        "Arrow: [3.5, 4.0]",
        "Arrow: 4.0",
        "Circle 4.0 is best.",
        "Arrow: 1e1",
        "Arrow: 2E+3",
        "Circle 1e1",
        "Arrow: inf",
        "nan",
        '{"points": [1e400]}',
        '{"points": [1e3]}',
        '{"points": 1e1}',
        '{"points": ["1e3"]}',
        '{"points": ["4.0"]}',
        '{"points": [NaN, Infinity, -Infinity]}',
        "[1e1]",
        "Best: 1e1. Second: 2e1.",
    ],
)
def test_non_integer_and_non_finite_numbers_are_not_labels(reply: str) -> None:
    assert parse_selection(reply, V) == []


def test_forty_digit_numbers_are_not_labels() -> None:
    huge = "9" * 40
    everything = range(10**41)
    assert parse_selection(f"Arrow: {huge}", everything) == []
    assert parse_selection(f'{{"points": [{huge}]}}', everything) == []
    assert parse_selection(f"[{huge}]", everything) == []
    assert parse_selection(f"- Circle {huge}\n- Circle {huge}", everything) == []
    assert parse_selection(f"Circle {huge}.", everything) == []
    assert parse_selection("Arrow: " + "9" * 18, everything) == [10**18 - 1]  # 18 digits: one


def test_exponents_spoil_lists_and_rankings() -> None:
    assert parse_selection("- Circle 1e1\n- Circle 2", V) == [2]  # no list: the last line
    assert parse_selection("Best: 1e1. Second: 2. Third: 3.", V) == [3]  # no ranking


# --- nested lists are coordinates --------------------------------------------------------------


@pytest.mark.parametrize(
    "reply",
    [
        '{"points": [[5, 7]]}',
        '{"points": [[5, 7], [3, 4]]}',
        json.dumps({"points": [[5, 7]]}, indent=2),
        "[[5, 7]]",
        "[[5, 7], [3, 4]]",
        json.dumps([[5, 7]], indent=2),
        "Arrow: [[5, 7]]",
        "Points: [[5, 7], [3, 4]]",
        "The cup is at [[5, 7]].",
        '{"result": {"points": [[5, 7]]}}',
    ],
)
def test_nested_lists_are_coordinates_never_labels(reply: str) -> None:
    assert parse_selection(reply, V) == []


def test_an_answer_beside_coordinates_is_read() -> None:
    assert parse_selection('{"points": [[5, 7]]}\nArrow: [3]', V) == [3]
    assert parse_selection('Arrow: [3]\n{"points": [[5, 7]]}', V) == [3]
    assert parse_selection("Arrow: [3]\nThe cup is at [[5, 7]].", V) == [3]
    assert parse_selection('{"points": [[5, 7]], "arrows": [2]}', V) == [2]


# --- JSON values of the wrong type -------------------------------------------------------------


@pytest.mark.parametrize(
    "reply",
    [
        '{"points": {"a": 1}}',
        '{"points": {"1": 2}}',
        '{"points": {"a": [1, 2]}}',
        json.dumps({"points": {"a": 1}}, indent=2),
        '{"points": "none of them fits"}',
        '{"answer": {"x": 4, "y": 5}}',
    ],
)
def test_json_values_of_the_wrong_type_are_ignored(reply: str) -> None:
    assert parse_selection(reply, V) == []


def test_other_readers_answer_beside_a_wrong_typed_value() -> None:
    assert parse_selection('{"points": {"a": 1}}\nArrow: [3]', V) == [3]
    assert parse_selection('Arrow: [3]\n{"points": {"a": 1}}', V) == [3]
    assert parse_selection('Arrow: [3]\n{"points": {"1": 2}}', V) == [3]
    assert parse_selection('{"points": {"a": 1}, "arrows": [4]}', V) == [4]
    assert parse_selection('{"points": "abc", "labels": [6]}', V) == [6]
    # still answers: a label item, an explicit empty answer, numbers in text
    assert parse_selection('{"points": {"label": 3}}', V) == [3]
    assert parse_selection('{"points": null}', V) == []
    assert parse_selection('{"points": "3 and 7"}', V) == [3, 7]


# --- the other parsers: points, regions, directions -----------------------------------------------


@pytest.mark.parametrize("call", [parse_region, parse_direction], ids=["region", "direction"])
@pytest.mark.parametrize(
    "unit", ["[1, 2], ", "top left ", "up and to the left ", "not up ", "stop ", "1.2e", "Answer: "]
)
def test_regions_and_directions_read_a_megabyte_in_linear_time(
    call: Callable[[str], object], unit: str
) -> None:
    text = _junk(unit)
    assert _best(lambda: call(text), tries=3) <= LIMIT_S


def test_point_parsers_on_a_megabyte_stay_linear() -> None:
    # a megabyte of real points is 125,000 of them: the time goes on producing the output
    small, large = _junk("[500, 250], ", MEGABYTE // 4), _junk("[500, 250], ")

    def cost(text: str) -> float:
        return _best(lambda: parse_points("gemini", text, width=800, height=600), tries=3)

    assert len(parse_points("gemini", large, width=800, height=600)) == MEGABYTE // 12
    assert cost(large) < 8 * cost(small) + 0.02  # 4x the text; quadratic would be 16x


# --- the regions' parser: one pass, same answers as reading word by word -----------------------

_REGION_WORDS = {
    "upper": "top",
    "lower": "bottom",
    "centre": "center",
    "middle": "center",
    "central": "center",
}


def _region_word_by_word(text: str) -> str | None:
    """The reference: every a-z word in turn, pairing a word with the very next one."""
    low = text.lower()
    tail = low.rsplit("region:", 1)[-1] if "region:" in low else low
    words = [_REGION_WORDS.get(w, w) for w in re.findall(r"[a-z]+", tail)]
    found: list[str] = []
    i = 0
    while i < len(words):
        w, nxt = words[i], words[i + 1] if i + 1 < len(words) else ""
        if w in ("top", "bottom") and nxt in ("left", "right", "center"):
            found.append(f"{w} {nxt}" if nxt != "center" else w)
            i += 2
        elif w == "center" and nxt in ("left", "right"):
            found.append(nxt)
            i += 2
        else:
            if w in ("top", "bottom", "left", "right", "center"):
                found.append(w)
            i += 1
    if not found:
        return None
    return found[0] if "region:" in low else found[-1]


_REGION_PARTS = [
    "top", "bottom", "left", "right", "center", "centre", "middle", "central", "upper", "lower",
    "Region:", "region:", "TOP", "Left", "stop", "lefty", "x", "t", "op", "l", "eft", "re",
    "gion:", " ", "-", "1", "\u00e9", "\n",
]  # fmt: skip


@settings(max_examples=400, deadline=None)
@given(st.lists(st.sampled_from(_REGION_PARTS), max_size=12).map("".join))
def test_parse_region_reads_as_word_by_word(text: str) -> None:
    assert parse_region(text) == _region_word_by_word(text)


def test_a_tag_attribute_is_read_whole_or_not_at_all() -> None:
    assert parse_points("molmo", '<point x="61.5abc" y="40">', width=100, height=100) == []
    assert parse_points("molmo", '<point x="61.5.3" y="40">', width=100, height=100) == []
    assert parse_points("molmo", '<point x="61.5" y="40">', width=100, height=100) == [(61.5, 40.0)]
