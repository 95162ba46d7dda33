"""Part descriptions as words: the tokens retrieval compares (``tokens``, ``match_key``) and the folder name a part is
stored under (``slugify``). Both the database's keys and a query go through the same ``tokens``, so a crude rule (the
plural stripping below is no lemmatiser) still matches like with like.
"""

from __future__ import annotations

import hashlib
import re
import unicodedata

# Words that carry no part identity: "the handle of the drawer" and "drawer handle" name the same part. Kept short on
# purpose: "top", "left", "inner"... do distinguish parts and stay.
STOP_WORDS = frozenset({"a", "an", "the", "of", "on", "in", "at", "to", "for", "with", "and", "or", "its", "this",
                        "that", "from", "by", "part", "object"})

_WORD = re.compile(r"[^\W_]+")  # runs of letters or digits, in any script
_POSSESSIVE = re.compile(r"['\u2019]s\b")
_SLUG_MAX = 64


def singular(word: str) -> str:
    """A plural's stem by the commonest English rules ("handles" → "handle", "boxes" → "box", "shelves" stays).
    Words under four letters and words ending in -ss/-us/-is ("glass", "axis") are left alone."""
    if len(word) < 4 or not word.isalpha():
        return word
    if word.endswith("ies") and len(word) > 4:
        return word[:-3] + "y"
    if word.endswith(("sses", "ches", "shes", "xes", "zes")):
        return word[:-2]
    if word.endswith("s") and not word.endswith(("ss", "us", "is")):
        return word[:-1]
    return word


def tokens(text: str) -> tuple[str, ...]:
    """The words of ``text`` that retrieval compares: case-folded, punctuation dropped, possessive 's and stop words
    dropped, plurals stripped; in their order, duplicates kept.

    >>> tokens("The handles of the top drawer!")
    ('handle', 'top', 'drawer')
    """
    text = _POSSESSIVE.sub("", unicodedata.normalize("NFKC", text).casefold())
    return tuple(singular(w) for w in _WORD.findall(text) if w not in STOP_WORDS)


def match_key(text: str) -> tuple[str, ...]:
    """``tokens`` as a sorted set: two descriptions with the same key are the same query to retrieval (word order and
    repeats do not count), so two parts may not share one."""
    return tuple(sorted(set(tokens(text))))


def slugify(description: str) -> str:
    """A folder name for a part: ASCII letters, digits and ``_`` ("Drawer-Handle" → ``drawer_handle``). A description
    with nothing ASCII in it, or one cut to fit 64 characters, gets a short hash of the description, so that distinct
    descriptions keep distinct folders."""
    ascii_text = unicodedata.normalize("NFKD", description).encode("ascii", "ignore").decode("ascii").lower()
    slug = re.sub(r"[^a-z0-9]+", "_", ascii_text).strip("_")
    if slug and len(slug) <= _SLUG_MAX:
        return slug
    digest = hashlib.sha1(description.encode("utf-8")).hexdigest()[:8]
    return f"{slug[:_SLUG_MAX - 9].rstrip('_')}_{digest}" if slug else f"part_{digest}"


__all__ = ["STOP_WORDS", "match_key", "singular", "slugify", "tokens"]
