"""The Teacher seam: a teacher takes the conversation (text + images) and returns text; ``registry.py`` names them."""

from __future__ import annotations

from typing import Protocol

from rmdata.records import Conversation


class Teacher(Protocol):
    name: str

    def respond(self, conversation: Conversation) -> str: ...

    def identity(self) -> dict:
        """Who answered, for the episode metadata: name, model, options — never a secret."""
        ...
