"""Which characters a stored text may hold: one rule for every request body and every CSV cell.

Text is refused (422), never cleaned, when it holds a character that has no business in a name or a
description and that some part of the stack mishandles: PostgreSQL cannot store NUL at all (a 500
before this rule), SQLite stores it and hands it back to every reader, and the other controls are
invisible in listings and logs. Refused everywhere:

* C0 controls U+0000–U+001F, DEL U+007F and C1 controls U+0080–U+009F (Unicode category ``Cc``);
  free text (a venue's ``description``) may hold tab, line feed and carriage return;
* lone surrogates U+D800–U+DFFF (not text; no UTF-8 encoder writes them).

Single-line text (names, labels, keys, addresses, ids, every CSV cell) also refuses the Unicode line and
paragraph separators U+2028/U+2029 and the bidirectional embedding, override and isolate controls
U+202A–U+202E and U+2066–U+2069, which make a name display as something else.
"""

from __future__ import annotations

import re
import unicodedata

#: inclusive code-point ranges refused in all text: C0 controls but tab/LF/CR, DEL and C1
_CONTROLS = ((0x00, 0x08), (0x0B, 0x0C), (0x0E, 0x1F), (0x7F, 0x9F))
#: lone surrogates: not characters at all, so the published patterns (which JSON Schema validators
#: apply to Unicode scalar values, and some cannot compile with a surrogate range) leave them out
_SURROGATES = ((0xD800, 0xDFFF),)
_FORBIDDEN_EVERYWHERE = _CONTROLS + _SURROGATES
#: refused in single-line text as well: tab, LF, CR, line/paragraph separators, bidi controls
_FORBIDDEN_IN_LINES_ONLY = ((0x09, 0x0A), (0x0D, 0x0D), (0x2028, 0x202E), (0x2066, 0x2069))


def _character_class(ranges: tuple[tuple[int, int], ...], *, negated: bool = False) -> str:
    """A regex character class over ``ranges`` (or its negation), written with ``\\uXXXX`` escapes.

    The same text is a Python and an ECMA-262 (JSON Schema ``pattern``) regex.
    """
    merged: list[list[int]] = []
    for low, high in sorted(ranges):
        if merged and low <= merged[-1][1] + 1:
            merged[-1][1] = max(merged[-1][1], high)
        else:
            merged.append([low, high])
    parts = [f"\\u{low:04x}" + ("" if low == high else f"-\\u{high:04x}") for low, high in merged]
    return f"[{'^' if negated else ''}{''.join(parts)}]"


_IN_LINES = _FORBIDDEN_EVERYWHERE + _FORBIDDEN_IN_LINES_ONLY
#: JSON Schema ``pattern`` (ECMA-262) of what single-line text may hold; published for every such field
LINE_PATTERN = f"^{_character_class(_CONTROLS + _FORBIDDEN_IN_LINES_ONLY, negated=True)}*$"
#: JSON Schema ``pattern`` of what free text (tab, LF and CR allowed) may hold
FREE_TEXT_PATTERN = f"^{_character_class(_CONTROLS, negated=True)}*$"
#: finds the first character single-line text (names, labels, CSV cells …) may not hold
FORBIDDEN_IN_LINE = re.compile(_character_class(_IN_LINES))
#: finds the first character free text may not hold
FORBIDDEN_IN_FREE_TEXT = re.compile(_character_class(_FORBIDDEN_EVERYWHERE))


def forbidden_character(text: str, *, multiline: bool = False) -> tuple[int, str] | None:
    """The first character ``text`` may not hold, as ``(index, character)``, or None when it is clean.

    Parameters
    ----------
    text
        The text as received (before any whitespace is stripped).
    multiline
        True for free text, which may also hold tab, line feed and carriage return.
    """
    found = (FORBIDDEN_IN_FREE_TEXT if multiline else FORBIDDEN_IN_LINE).search(text)
    return None if found is None else (found.start(), found.group())


def describe_character(character: str) -> str:
    """``U+0000 (NULL)``: a code point and, where Unicode has one, its name or alias."""
    name = unicodedata.name(character, "")
    if not name:
        name = _CONTROL_NAMES.get(ord(character), "")
    return f"U+{ord(character):04X}" + (f" ({name})" if name else "")


def character_problem(text: str, *, multiline: bool = False) -> str | None:
    """Why ``text`` is refused (a sentence naming the character and where it is), or None if it is not."""
    found = forbidden_character(text, multiline=multiline)
    if found is None:
        return None
    index, character = found
    allowed = "; only tab, line feed and carriage return are allowed" if multiline else ""
    kind = "a line break or control character" if not multiline else "a control character"
    return f"must not contain {kind}: {describe_character(character)} at character {index + 1}{allowed}"


#: names of the C0/C1 controls (Unicode gives them no character name, only aliases)
_CONTROL_NAMES = {
    0x00: "NULL", 0x07: "BELL", 0x08: "BACKSPACE", 0x09: "TAB", 0x0A: "LINE FEED",
    0x0B: "LINE TABULATION", 0x0C: "FORM FEED", 0x0D: "CARRIAGE RETURN", 0x1B: "ESCAPE",
    0x7F: "DELETE", 0x85: "NEXT LINE",
}  # fmt: skip
