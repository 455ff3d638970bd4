"""Text shown outside the app (CSV exports, the terminal): control characters neutralised."""

from __future__ import annotations

import unicodedata

#: Bidirectional controls (they reorder what a reader sees, e.g. U+202E RIGHT-TO-LEFT OVERRIDE).
BIDI_CONTROLS = frozenset(
    "\u061c\u200e\u200f\u202a\u202b\u202c\u202d\u202e\u2066\u2067\u2068\u2069"
)
#: Kept: line structure inside a (quoted) CSV cell or on a terminal.
KEPT = frozenset("\t\n\r")
REPLACEMENT = "\ufffd"


def is_control(char: str) -> bool:
    """C0 (but TAB, LF, CR), DEL, C1 and the bidirectional controls."""
    if char in KEPT:
        return False
    return unicodedata.category(char) == "Cc" or char in BIDI_CONTROLS


def printable(value: str) -> str:
    """``value`` with every :func:`is_control` character replaced by U+FFFD."""
    return "".join(REPLACEMENT if is_control(c) else c for c in value)
