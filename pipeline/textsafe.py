"""Text from a recording made safe for a terminal.

Topic names, joint names, frame ids, file names and the problems that quote them come from files that anyone may
have written. Printed raw, an ANSI escape sequence in one of them moves the cursor, recolours or retitles the
terminal; a right-to-left override reorders what the user reads; and in a rich table ``[/]`` or ``[bold]`` is
markup (``[/]`` with nothing open raises MarkupError). Everything recording-derived that armpipe prints goes
through :func:`safe_text` (plain output) or :func:`safe_markup` (rich markup strings); in rich tables, prefer
:func:`safe_cell`, a ``rich.text.Text`` that is never parsed as markup.
"""

from __future__ import annotations

import unicodedata

from rich.markup import escape as _escape_markup
from rich.text import Text

# Unicode categories that do not print: controls (C0, DEL, C1: ESC, BEL, CSI ...), format characters (bidi
# overrides and isolates, zero-width characters), line and paragraph separators, and unassigned or surrogate code
# points.
_UNSAFE_CATEGORIES = frozenset({"Cc", "Cf", "Cs", "Co", "Cn", "Zl", "Zp"})


def _visible(ch: str) -> str:
    code = ord(ch)
    if code < 0x100:
        return f"\\x{code:02x}"
    if code < 0x10000:
        return f"\\u{code:04x}"
    return f"\\U{code:08x}"


def safe_text(value: object, *, keep_newlines: bool = False) -> str:
    """``str(value)`` with every non-printing character written as a visible escape (ESC -> ``\\x1b``).

    Tabs become spaces; newlines stay only with ``keep_newlines`` (for multi-line output armpipe composed itself).
    Printable text, including non-ASCII letters, is unchanged, so names stay readable and distinct.
    """
    text = str(value)
    if text.isprintable() and "\t" not in text:
        return text  # the common case, at C speed
    out: list[str] = []
    for ch in text:
        if ch == "\n" and keep_newlines:
            out.append(ch)
        elif ch == "\t":
            out.append(" ")
        elif ch.isprintable() or unicodedata.category(ch) not in _UNSAFE_CATEGORIES:
            out.append(ch)
        else:
            out.append(_visible(ch))
    return "".join(out)


def safe_markup(value: object) -> str:
    """:func:`safe_text`, with rich markup escaped, for strings that rich parses (``console.print``, titles)."""
    return _escape_markup(safe_text(value))


def safe_cell(value: object, max_len: int | None = None, **style: object) -> Text:
    """A rich table cell: safe text, never parsed as markup, cut to ``max_len`` characters (with an ellipsis)."""
    text = safe_text(value)
    if max_len is not None and len(text) > max_len:
        text = text[: max(max_len - 1, 0)] + "…"
    return Text(text, **style)  # type: ignore[arg-type]
