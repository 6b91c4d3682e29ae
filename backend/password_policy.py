"""What a password must be (API and ``genu admin create-user`` alike): at least ``MIN_LENGTH`` characters,
no control character, not all of one kind (lower case, upper case, digits, the rest), and not a common
password: not one of the 30,000 of the ``zxcvbn`` package's list, nor one with digits or punctuation
added before or after (``Password1234!`` is ``password``)."""

from __future__ import annotations

import functools
import string
import unicodedata

MIN_LENGTH = 12
"""Shortest accepted password, in characters."""
MAX_LENGTH = 256

_AFFIXES = string.digits + string.punctuation + " "


@functools.cache
def _common() -> frozenset[str]:
    # imported when first needed: the package's lists take about 16 MB
    from zxcvbn.frequency_lists import FREQUENCY_LISTS

    return frozenset(FREQUENCY_LISTS["passwords"])


def _kind(c: str) -> str:
    if c.isdigit():
        return "digit"
    if c.islower():
        return "lower"
    if c.isupper():
        return "upper"
    return "other"


def problem(password: str) -> str | None:
    """The first rule ``password`` breaks, as the end of a sentence starting "the password ...", or None."""
    if any(unicodedata.category(c) == "Cc" for c in password):
        return "must not contain control characters (such as NUL, tab or newline)"
    if len(password) < MIN_LENGTH:
        return f"must have at least {MIN_LENGTH} characters"
    if len(password) > MAX_LENGTH:
        return f"must have at most {MAX_LENGTH} characters"
    if len({_kind(c) for c in password}) < 2:
        return "must mix two kinds of character or more (lower case, upper case, digits, others)"
    folded = password.casefold()
    if folded in _common() or folded.strip(_AFFIXES) in _common():
        return "is too common (it, or it without the digits and signs around it, is a well-known password)"
    return None
