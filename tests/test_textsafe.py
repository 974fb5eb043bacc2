"""Recording-derived text made inert for the terminal: control characters visible, rich markup literal."""

from __future__ import annotations

import io

import pytest
from rich.console import Console

from pipeline.textsafe import safe_cell, safe_markup, safe_text


@pytest.mark.parametrize(
    ("raw", "shown"),
    [
        ("/camera/color/image_raw", "/camera/color/image_raw"),
        ("joint_ü_6 Ω", "joint_ü_6 Ω"),  # printable non-ASCII stays as it is
        ("\x1b[31mred\x1b[0m", "\\x1b[31mred\\x1b[0m"),  # SGR colour
        ("\x1b]0;title\x07", "\\x1b]0;title\\x07"),  # OSC: retitles the terminal
        ("a\x9bb", "a\\x9bb"),  # C1 CSI
        ("abc\u202efed", "abc\\u202efed"),  # right-to-left override
        ("zero\u200bwidth", "zero\\u200bwidth"),
        ("line\nbreak\rreturn\x00nul\x7fdel", "line\\x0abreak\\x0dreturn\\x00nul\\x7fdel"),
        ("tab\there", "tab here"),
        ("\U000e0041tag", "\\U000e0041tag"),  # an invisible tag character
    ],
)
def test_safe_text_makes_every_non_printing_character_visible(raw, shown):
    assert safe_text(raw) == shown
    assert safe_text(raw).isprintable()


def test_safe_text_keeps_armpipes_own_newlines_when_asked():
    assert safe_text("a\nb\x1b", keep_newlines=True) == "a\nb\\x1b"
    assert safe_text(7) == "7"


def _render(renderable) -> str:
    buf = io.StringIO()
    Console(file=buf, width=200, force_terminal=True, color_system="truecolor").print(renderable)
    return buf.getvalue()


@pytest.mark.parametrize("raw", ["[/]", "joint[/]_1", "[bold red]x[/bold red]", "[link=file:///etc]y", "a\\[b]"])
def test_markup_in_a_name_is_printed_literally(raw):
    assert _render(safe_cell(raw)).rstrip("\n") == raw
    plain = io.StringIO()
    Console(file=plain, width=200).print(safe_markup(raw))  # escaped markup renders as the original text
    assert plain.getvalue().rstrip("\n") == raw


def test_a_cell_never_carries_a_recordings_escape_sequence_to_the_terminal():
    out = _render(safe_cell("\x1b[2J\x1b]0;pwned\x07name", style="bold"))
    assert "\x07" not in out and "]0;pwned" in out
    # the only escapes left are rich's own styling (bold on/off), never the recording's clear-screen
    assert "\x1b[2J" not in out


def test_safe_cell_cuts_long_text_with_an_ellipsis():
    assert safe_cell("x" * 100, max_len=10).plain == "x" * 9 + "…"
    assert safe_cell("short", max_len=10).plain == "short"
