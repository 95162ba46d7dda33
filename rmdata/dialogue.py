"""Dialogue bookkeeping: the paper's hint-folding rule.

After a successful episode each user hint u_t leaves its user turn and becomes the opening of the next assistant
turn, so that the kept dialogue reads as the model's own self-talk ("Move over the cube first. <reasoning> ACTION:..").
The unfolded dialogue is kept beside it.
"""

from __future__ import annotations

from collections.abc import Sequence

from rmdata.errors import RmdataError
from rmdata.records import Message


def fold_hints(messages: Sequence[Message]) -> tuple[Message, ...]:
    """Move every user message's ``hint`` (the trailing text of that message) to the start of the next assistant turn.

    A hint on the last user message, with no assistant turn after it, is dropped with its user text kept clean.
    """
    out: list[Message] = []
    pending: str | None = None
    for m in messages:
        if m.role == "user":
            text = m.text
            hint = (m.hint or "").strip()
            if hint:  # a blank hint is no hint (stripping "" would cut the whole text: s[:-0] == "")
                if not text.rstrip().endswith(hint):
                    raise RmdataError(f"a user message's hint {m.hint!r} is not at the end of its text")
                text = text.rstrip()[: -len(hint)].rstrip()
                pending = hint
            else:
                pending = None
            out.append(Message("user", text))
        elif m.role == "assistant":
            text = f"{pending}\n{m.text}" if pending else m.text
            out.append(Message("assistant", text))
            pending = None
        else:
            out.append(Message(m.role, m.text))
    return tuple(out)
