"""The accent- and case-free form of text that patient search compares (the same on SQLite and PostgreSQL:
SQLite's ``lower()`` folds only ASCII, so the folding is done here and stored)."""

from __future__ import annotations

import unicodedata

# letters NFKD does not split into a base letter and a mark
_LETTERS = str.maketrans({"ø": "o", "đ": "d", "ð": "d", "ł": "l", "ħ": "h", "ı": "i", "æ": "ae", "œ": "oe", "þ": "th"})
SEPARATOR = "\n"
"""Between the parts of a stored key: a search (one line) never matches across two parts."""


def fold(text: str) -> str:
    """``text`` casefolded with its accents stripped: "Søren Ñúñez-O'Brien" -> "soren nunez-o'brien",
    "Straße" -> "strasse"."""
    decomposed = unicodedata.normalize("NFKD", text.casefold())
    bare = "".join(c for c in decomposed if not unicodedata.combining(c))
    return unicodedata.normalize("NFKC", bare.translate(_LETTERS)).casefold()


def search_key(*parts: str) -> str:
    """The stored key of a row searched by ``parts`` (a patient: code and name)."""
    return SEPARATOR.join(fold(p) for p in parts)
