"""Retrieval: which part of the support database a description names (``find_part``).

Two strategies. ``naive_match`` is the paper's (appendix, "Database Design"): the key "that hits the query the most",
read as the count of the query's words contained in the description. It is kept to reproduce the paper and to
measure against; its flaws are plain: "the", "of" and even "a" (a substring of most words) count as hits, and
"handles" misses "handle".

The default, ``"tokens"``, compares normalised tokens (``text.tokens``: case-folded, punctuation, stop words and
plurals stripped) of the query against every description *and synonym*, ranked by, in order: an exact match (the
same words, in any order), then a covering match (every word of the query is in the name, or every word of the name
in the query: "red drawer handle" → "drawer handle"), then the Jaccard overlap of the two word sets. Ties go to a
match by description over one by synonym, then to the alphabetically first description, so the answer never
depends on the order parts were added. A query that matches nothing exactly, covers nothing and overlaps no name by
at least ``min_overlap`` is a miss: ``PartNotFound`` names the nearest descriptions.
"""

from __future__ import annotations

import difflib
from collections.abc import Callable
from dataclasses import dataclass

from rmdata.errors import ConfigError, PartNotFound
from rmdata.segment.database import PartEntry, SupportDatabase
from rmdata.segment.text import tokens

MIN_OVERLAP = 0.5  # a partial match below this Jaccard overlap is a miss: "drawer knob" is no "drawer handle"
_SUGGESTIONS = 3


@dataclass(frozen=True)
class Match:
    """How well one part answers a query: through which of its names, and by the ranking's three measures."""

    entry: PartEntry
    name: str  # the description or synonym that matched best
    exact: bool  # the same words
    covered: bool  # the query's words all in the name, or the name's all in the query
    overlap: float  # Jaccard overlap of the two word sets, in (0, 1]

    @property
    def by_synonym(self) -> bool:
        return self.name != self.entry.description

    def sort_key(self) -> tuple:
        return (not self.exact, not self.covered, -self.overlap, self.by_synonym, self.entry.description)

    def good_enough(self, min_overlap: float = MIN_OVERLAP) -> bool:
        return self.exact or self.covered or self.overlap >= min_overlap


def _match(entry: PartEntry, query: frozenset[str]) -> Match | None:
    best = None
    for name in entry.keys:
        words = frozenset(tokens(name))
        common = words & query
        if not common:
            continue
        m = Match(entry, name, words == query, words <= query or query <= words, len(common) / len(words | query))
        if best is None or m.sort_key() < best.sort_key():
            best = m
    return best


def rank_parts(db: SupportDatabase, query: str) -> list[Match]:
    """Every part sharing at least one word with ``query``, best first (the module doc's order)."""
    words = frozenset(tokens(query))
    matches = [m for e in db.entries if (m := _match(e, words)) is not None]
    return sorted(matches, key=Match.sort_key)


def _not_found(db: SupportDatabase, query: str, partial: list[Match], why: str) -> PartNotFound:
    # The partial matches first (they share words), then the names closest as strings (typos: "drawr handel").
    by_name = {" ".join(tokens(name)): e.description for e in db.entries for name in e.keys}
    close = difflib.get_close_matches(" ".join(tokens(query)), list(by_name), n=_SUGGESTIONS, cutoff=0.6)
    nearest = tuple(dict.fromkeys([m.entry.description for m in partial] + [by_name[c] for c in close]))
    nearest = nearest[:_SUGGESTIONS]
    if nearest:
        hint = "nearest: " + ", ".join(repr(d) for d in nearest)
    elif db.entries:
        shown = ", ".join(repr(d) for d in db.descriptions[:5])
        hint = f"the database holds {len(db)} part{'s' if len(db) > 1 else ''}: {shown}{', ...' if len(db) > 5 else ''}"
    else:
        hint = f"the database at {db.root} holds no parts"
    return PartNotFound(f"no support part matches {query!r} {why}; {hint}", query, nearest)


def find_by_tokens(db: SupportDatabase, query: str, *, min_overlap: float = MIN_OVERLAP) -> PartEntry:
    """The default strategy (module doc)."""
    ranked = rank_parts(db, query)
    if ranked and ranked[0].good_enough(min_overlap):
        return ranked[0].entry
    raise _not_found(db, query, ranked, "well enough" if ranked else "(no part shares a word with it)")


def naive_hits(description: str, query: str) -> int:
    """The paper's score: how many of the query's words (split on spaces) are substrings of the description."""
    key = description.lower()
    return sum(word in key for word in query.lower().split())


def naive_match(db: SupportDatabase, query: str) -> PartEntry:
    """The paper's retrieval: the part whose description the query's words hit the most; synonyms are not keys.
    Ties go to the alphabetically first description (the paper's argmax over an ordered key list)."""
    best, best_hits = None, 0
    for entry in db.entries:  # sorted by description: the first of equals wins
        hits = naive_hits(entry.description, query)
        if hits > best_hits:
            best, best_hits = entry, hits
    if best is None:
        raise _not_found(db, query, [], "(no word of it is in any description)")
    return best


STRATEGIES: dict[str, Callable[[SupportDatabase, str], PartEntry]] = {"tokens": find_by_tokens, "naive": naive_match}


def find_part(db: SupportDatabase, query: str, *, strategy: str = "tokens") -> PartEntry:
    """The part ``query`` describes, by ``strategy``: "tokens" (the default) or "naive" (the paper's). Raises
    PartNotFound, with the nearest descriptions in its message, when no part matches well enough."""
    try:
        find = STRATEGIES[strategy]
    except KeyError:
        raise ConfigError(f"unknown retrieval strategy {strategy!r}; choose one of {', '.join(STRATEGIES)}") from None
    return find(db, query)


__all__ = ["MIN_OVERLAP", "STRATEGIES", "Match", "find_by_tokens", "find_part", "naive_hits", "naive_match",
           "rank_parts"]
