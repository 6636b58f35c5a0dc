"""The one exception type that the CLI turns into a one-line message, and the
"did you mean" hint its messages give for a mistyped name."""

from __future__ import annotations

from collections.abc import Iterable

__all__ = ["UserError", "did_you_mean"]


class UserError(Exception):
    """Bad input from the user: a file, a key, a value or a plugin name.

    The message is a single line that names what is wrong and how to fix it;
    the CLI prints it to stderr and exits with status 2, without a traceback.
    """


def did_you_mean(word: str, choices: Iterable[str]) -> str:
    """`` (did you mean NAME?)`` for the choice closest to a mistyped ``word``, else ``""``.

    The same name in another case first (``k3`` for ``K3``), then difflib's
    closest match (a ratio of at least 0.6: ``K33`` for ``K3``), then a
    choice that the word begins (``karnop`` for ``karnopp-stribeck``).
    """
    import difflib

    names = [c for c in dict.fromkeys(choices) if c != word]
    if not word or not names:
        return ""
    same = [c for c in names if c.lower() == word.lower()]
    close = same or difflib.get_close_matches(word, names, n=1, cutoff=0.6)
    if not close:
        lowered = {c.lower(): c for c in names}
        close = [lowered[c] for c in difflib.get_close_matches(word.lower(), list(lowered), n=1)]
    if not close and len(word) >= 3:
        close = [c for c in names if c.lower().startswith(word.lower())][:1]
    return f" (did you mean {close[0]}?)" if close else ""
