"""Dialogue bookkeeping: the paper's hint-folding rule.

After a successful episode each user hint u_t leaves its user turn and becomes the opening of the next assistant
turn's reasoning, so that the kept dialogue reads as the model's own self-talk: ``<think>\nMove over the cube first.
\n<reasoning></think><answer>ACTION: ...</answer>``. The hint goes *inside* ``<think>``, as its first line, so that
every folded turn keeps the base prompt's ``<think>...</think><answer>...</answer>`` format. The unfolded dialogue is
kept beside it.

A hint has two forms (``rmdata.records.Hint``): what the annotator said, which the teacher read, and its self-talk,
the same content in the model's own voice ("I read the cube's y as 0.010, but the table gives -0.025"). Where a
message carries the self-talk (``Message.fold``), that is the line folded; a person's hint without one folds as
typed.

A teacher that read the hint often quotes it back ('The hint says: "Move over the cube first." I ...'). Folded, that
quote would repeat the line just above it and speak of a hint the dialogue no longer holds, which a model trained on
it learns to imitate; so folding drops a sentence that is only such a quote of the hint (a short lead-in, then the
hint verbatim in quotes) and keeps the reasoning after it.
"""

from __future__ import annotations

import re
from collections.abc import Callable, Sequence

from rmdata.errors import RmdataError
from rmdata.records import IMAGE_MARKER, Message

_THINK_OPEN = re.compile(r"\s*<think>")
_QUOTES = "\"\u201c\u201d'"
_LEAD_IN = r"[^\n.!?\"\u201c\u201d]{0,60}?"  # "The hint says:", "You said", "The user says": a clause, no sentence end


def _drop_quote(hint: str, text: str) -> str:
    """``text`` less the sentences that are a lead-in and ``hint`` in quotes, nothing else (the sentences after it
    on the same line are kept; a quote inside a longer sentence stays). Whitespace in the quote may differ."""
    words = [re.escape(w) for w in hint.split()]
    if not words:
        return text
    spaced = r"\s+".join(words)
    quote = rf"[{_QUOTES}]\s*{spaced}\s*[{_QUOTES}]"
    # ...and the sentence ends there: a line end, the end, or a new sentence (a capital) after it.
    sentence = re.compile(rf"(?:(?<=\n)|(?<=[.!?] )|\A){_LEAD_IN}:?\s*{quote}[.!?]?(?: +(?=[A-Z<])|[ \t]*(?=\n)|\Z)")
    out, at = [], 0
    for m in sentence.finditer(text):
        end = m.end()
        if (m.start() == 0 or text[m.start() - 1] == "\n") and text.startswith("\n", end):
            end += 1  # the quote was the whole line: the line goes with it
        out.append(text[at:m.start()])
        at = end
    return "".join(out) + text[at:]


def fold_into(hint: str, answer: str, quoted: str | None = None) -> str:
    """``answer`` with ``hint`` as the first line of its reasoning: right after its opening ``<think>`` (leading
    blanks before the tag are dropped), or, for an answer that does not open with ``<think>`` (a teacher that broke
    the format), before the whole text. A sentence of the answer that only quotes the hint is dropped (see above);
    ``quoted`` is the form the teacher read and may have quoted, when another form (the self-talk) is folded.

    >>> fold_into("Too low.", "<think>\\nRaise it.</think>\\n<answer>ACTION: ...</answer>")
    '<think>\\nToo low.\\nRaise it.</think>\\n<answer>ACTION: ...</answer>'
    """
    said = quoted if quoted is not None else hint
    m = _THINK_OPEN.match(answer)
    if not m:
        return f"{hint}\n{_drop_quote(said, answer)}"
    rest = _drop_quote(said, answer[m.end():])
    return f"<think>\n{hint}\n{rest[1:] if rest.startswith(chr(10)) else rest}"


def fold_hints(messages: Sequence[Message]) -> tuple[Message, ...]:
    """Move every user message's ``hint`` (the trailing text of that message) into the next assistant turn, as the
    first line of its reasoning (``fold_into``): its self-talk form (``Message.fold``) where it has one.

    A hint on the last user message, with no assistant turn after it, is dropped with its user text kept clean.
    """
    out: list[Message] = []
    pending: tuple[str, str] | None = None  # (what is folded, what the teacher read)
    for m in messages:
        if m.role == "user":
            text = m.text
            hint = (m.hint or "").strip()
            if hint:  # a blank hint is no hint (stripping "" would cut the whole text: s[:-0] == "")
                if not text.rstrip().endswith(hint):
                    raise RmdataError(f"a user message's hint {m.hint!r} is not at the end of its text")
                text = text.rstrip()[: -len(hint)].rstrip()
                pending = ((m.fold or "").strip() or hint, hint)
            else:
                pending = None
            out.append(Message("user", text))
        elif m.role == "assistant":
            text = fold_into(pending[0], m.text, quoted=pending[1]) if pending else m.text
            out.append(Message("assistant", text))
            pending = None
        else:
            out.append(Message(m.role, m.text))
    return tuple(out)


def content_parts(text: str, image_part: Callable[[], dict]) -> list[dict]:
    """A message's text as chat-template content parts: its text between ``<image>`` markers as text parts, each
    marker as the part ``image_part()`` makes (called once per marker, in order; empty text pieces are left out)."""
    parts: list[dict] = []
    pieces = text.split(IMAGE_MARKER)
    for i, piece in enumerate(pieces):
        if piece:
            parts.append({"type": "text", "text": piece})
        if i < len(pieces) - 1:
            parts.append(image_part())
    return parts
