"""How ``rmdata audit`` reads the text of an assistant turn: the base prompt's format, the reasoning inside
``<think>``, its sentences as templates, and the words that say a turn refers to the image or takes up a hint."""

from __future__ import annotations

import re

_FORMAT_RE = re.compile(r"\s*<think>(?:(?!</?think>).)*</think>\s*<answer>(?:(?!</?answer>).)*</answer>\s*", re.S)
_THINK_RE = re.compile(r"<think>(.*?)</think>", re.S)
_ANSWER_RE = re.compile(r"<answer>.*?(?:</answer>|\Z)", re.S)
_ACTION_LINE_RE = re.compile(r"^\s*ACTION:.*$", re.M)
_NUM = r"(?<![A-Za-z_])[-+]?(?:\d+\.?\d*|\.\d+)(?:[eE][-+]?\d+)?"
_VEC_RE = re.compile(rf"\[\s*{_NUM}(?:\s*,\s*{_NUM})*\s*\]")
_NUM_RE = re.compile(_NUM)
_SENTENCE_END_RE = re.compile(r"(?<=[.!?])\s+|\n+")
_IMAGE_RE = re.compile(r"\bimages?\b|\bpictures?\b|\bphoto\b|\bi can see\b|\bcamera\b|\b(?:in)?visible\b|\bhidden\b"
                       r"|\boccluded\b|\bocclusion\b", re.I)


def format_problem(text: str) -> str | None:
    """What keeps an assistant turn from the base prompt's ``<think>…</think>`` then ``<answer>…</answer>``, or None."""
    if _FORMAT_RE.fullmatch(text):
        return None
    for tag in ("think", "answer"):
        if f"<{tag}>" not in text:
            return f"no <{tag}> block"
        if f"</{tag}>" not in text:
            return f"<{tag}> is never closed"
    return "text outside, or a repeated or misordered block"


def reasoning_of(text: str) -> str:
    """The reasoning of a turn: inside ``<think>``; for a turn without one, the text less its answer and ACTION."""
    m = _THINK_RE.search(text)
    return m.group(1) if m else _ACTION_LINE_RE.sub("", _ANSWER_RE.sub("", text))


def sentence_templates(reasoning: str) -> list[str]:
    """Sentences with vectors as ``[#]`` and numbers as ``#``, lower-cased; words (part names) are kept."""
    found = (" ".join(_NUM_RE.sub("#", _VEC_RE.sub("[#]", s)).lower().split())
             for s in _SENTENCE_END_RE.split(reasoning))
    return [t for t in found if t]


# A turn takes up its hint when it quotes it or speaks of it (the scripted oracle: 'The hint says: "..."').
_HINT_REPLY_RE = re.compile(r"\bhints?\b|\byou (?:said|say|told|pointed out)\b|\bas (?:you|told)\b", re.I)


# A folded hint line opens the model's own reasoning: one that speaks to someone ("you read...") or gives an order
# ("Turn the fingers: ...") teaches the model to open its thinking in the annotator's voice.
_ADDRESS_RE = re.compile(r"\byou(?:r|rs|rself|'re|'ve|'ll)?\b", re.I)
_ORDER_RE = re.compile(r"^\s*(?:please\s+)?(?:turn|choose|move|close|open|lower|raise|go|push|pull|release|grasp|try|"
                       r"keep|rotate|aim|put|place|lift|stop|use|check|don't|do not)\b", re.I)


def addresses_someone(line: str) -> bool:
    """Whether a hint, as the first line of a folded turn, is not the model's own voice: second person, or an
    order."""
    return bool(_ADDRESS_RE.search(line) or _ORDER_RE.search(line))


def refers_to_image(reasoning: str) -> bool:
    return bool(_IMAGE_RE.search(reasoning))


def takes_up_hint(answer: str, hint: str) -> bool:
    """Whether a collected (unfolded) answer reacts to the hint that opened its round: it quotes the hint or speaks
    of it. The folded turn holds the hint itself, so it cannot tell."""
    reasoning = reasoning_of(answer)
    return " ".join(hint.split()) in " ".join(reasoning.split()) or bool(_HINT_REPLY_RE.search(reasoning))


def echoes_hint(folded: str, hint: str) -> bool:
    """Whether a folded assistant turn, past the hint that opens its reasoning, still quotes that hint or speaks of
    a hint: after folding no hint is left in the dialogue for it to refer to, so the self-talk reads false."""
    reasoning = " ".join(reasoning_of(folded).split())
    hint = " ".join(hint.split())
    rest = reasoning[len(hint):] if reasoning.startswith(hint) else reasoning.replace(hint, "", 1)
    return hint in rest or bool(_HINT_REPLY_RE.search(rest))


__all__ = ["addresses_someone", "echoes_hint", "format_problem", "reasoning_of", "refers_to_image",
           "sentence_templates",
           "takes_up_hint"]
