"""Whether a new password is good enough: long, and not one an attacker tries first.

A password is refused when it is shorter than :data:`MIN_LENGTH` characters, when it is
one of the most common passwords (``common-passwords.txt`` beside this module: the
10,000 most frequent of zxcvbn's list, and every one of its 30,000 of 12 characters or
more; the file says where it comes from), when it is such a password with digits or
symbols around it (``Password1234!``), when it repeats one short piece
(``passwordpassword``, ``abcabcabcabc``), or when it is a run of the alphabet, the
digits or a keyboard row (``123456789012``, ``qwertyuiopas``). Case does not matter.

Only new and changed passwords are checked: a user whose password was set before stays
able to sign in with it.
"""

from __future__ import annotations

import functools
import re
import unicodedata
from pathlib import Path

from agent.errors import ConfigError

__all__ = ["MIN_LENGTH", "check_password", "common_passwords"]

MIN_LENGTH = 12  # characters
_LIST = Path(__file__).with_name("common-passwords.txt")
_AROUND = re.compile(r"[\d\W_]*(.*?)[\d\W_]*")  # a core between digits and symbols
_REPEATED = re.compile(r"(.+?)\1+")  # one piece, said again and again
_ROWS = ("0123456789", "abcdefghijklmnopqrstuvwxyz", "qwertyuiop", "asdfghjkl", "zxcvbnm")
# Each row three times over (so a run may wrap: 7890123...), and backwards.
_RUNS = tuple(r * 3 for r in _ROWS) + tuple(r[::-1] * 3 for r in _ROWS)


@functools.cache
def common_passwords() -> frozenset[str]:
    """The shipped list of common passwords, lowercased."""
    lines = _LIST.read_text(encoding="utf-8").splitlines()
    return frozenset(x for x in lines if x and not x.startswith("#"))


def check_password(password: str) -> None:
    """Refuse a weak new password, saying why (never the password itself).

    Raises
    ------
    ConfigError
        When it is too short, common, a common one with digits or symbols around it,
        one short piece repeated, or a run of the alphabet, the digits or a keyboard row.
    """
    why = _weakness(password)
    if why is not None:
        raise ConfigError("users", "password", "(hidden)", why)


def _weakness(password: str) -> str | None:
    if len(password) < MIN_LENGTH:
        return f"at least {MIN_LENGTH} characters"
    folded = unicodedata.normalize("NFKC", password).casefold()
    common = common_passwords()
    if folded in common:
        return "it is one of the most common passwords"
    match = _AROUND.fullmatch(folded)
    core = match.group(1) if match else folded
    if core != folded and len(core) >= 4 and core in common:
        return "it is a common password with digits or symbols around it"
    if _REPEATED.fullmatch(folded):
        return "it repeats one short piece"
    if any(folded in run for run in _RUNS):
        return "it is a run of the alphabet, the digits or a keyboard row"
    return None
