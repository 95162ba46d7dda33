"""``--fold-rewrite``: a person's typed hint ("you are too low, go up 2 cm") rewritten by a model into the robot
model's own self-talk ("I am too low; I will go up 2 cm."), stored beside the typed hint (``Round.hint_self_talk``)
and folded in its place (``rmdata.dialogue.folding``).

One short chat-completions request per hint, with one fixed prompt (``REWRITE_PROMPT``), over the openai teacher's
HTTP client (``OpenAITeacher``: its retries, API-key handling and errors), so that there is one HTTP client in the
project to get right. A reply is data: it is cleaned (``<think>`` blocks dropped, whitespace joined) and checked
(``rewrite_problem``) before it is used, and one that fails a check, like a server that fails, gives None: the caller
keeps the typed form and counts the failure (``run_episode``'s ``meta.annotator["rewrite"]``).
"""

from __future__ import annotations

import re

from rmdata.collect.teachers.openai import DEFAULT_KEY_ENV, OpenAITeacher
from rmdata.errors import TeacherError
from rmdata.format.audit_text import addresses_someone
from rmdata.records import Conversation, Message

# The one instruction every rewrite is asked with (the system message; the user message is the typed hint alone).
# Fixed, so that a dataset's self-talk lines come from one recipe and the recipe is in the code a reader can find.
# What it asks is what ``rewrite_problem`` checks: first person, no one addressed, no hint or person spoken of (the
# folded dialogue holds none), every number kept exactly (the table's numbers are the truth a hint restates).
REWRITE_PROMPT = """\
You rewrite feedback that a person gave a robot arm's planning model into that model's own reasoning.
The model is choosing the next gripper pose for a manipulation task. Rewrite the feedback as the model's own \
thought, in the first person: what it now sees it got wrong, and what it will do next.
Rules:
- One or two sentences, plain text, no quotes, no lists, no markup.
- First person ("I", "my"). Never address anyone: no "you" or "your".
- Never mention feedback, a hint, a user, an annotator, a person or being told anything: the thought is the \
model's own.
- Keep every number exactly as written (same digits, same units); add no number that is not in the feedback.
- Add no fact that the feedback does not state.
Example feedback: you are too low, go up 2 cm
Example thought: I am too low, so I will go up 2 cm.
Reply with the thought only."""

MAX_CHARS = 400  # a self-talk line opens a <think> block: one or two sentences, not a paragraph

_THINK_BLOCK = re.compile(r"<think>.*?</think>", re.S | re.I)
_NUMBER = re.compile(r"\d+(?:\.\d+)?")  # digits as written: 0.010 and 0.01 are different numbers in a table
_FIRST_PERSON = re.compile(r"\b(?:i|i'm|i'll|i've|i'd|me|my|mine|myself)\b", re.I)
_SECOND_PERSON = re.compile(r"\b(?:you|your|yours|yourself|yourselves)\b", re.I)
_SPEAKS_OF_HINT = re.compile(r"\b(?:hints?|hinted|annotators?|users?|person|feedback)\b", re.I)
_MARKUP = re.compile(r"</?[A-Za-z][^<>]*>")  # a tag would break the folded turn's <think>...</think> format
_QUOTES = "\"'\u201c\u201d\u2018\u2019`"


def clean_reply(reply: str) -> str:
    """A reply as a one-line candidate: ``<think>`` blocks (a reasoning model's) dropped, whitespace joined, one pair
    of wrapping quotes removed."""
    text = " ".join(_THINK_BLOCK.sub(" ", reply or "").split())
    if len(text) >= 2 and text[0] in _QUOTES and text[-1] in _QUOTES:
        text = text[1:-1].strip()
    return text


def numbers(text: str) -> set[str]:
    """The numbers of a text, as the strings of digits they are written with (signs and units aside)."""
    return set(_NUMBER.findall(text))


def rewrite_problem(hint: str, text: str) -> str | None:
    """Why ``text`` (a cleaned reply) cannot stand for the typed ``hint`` as the model's self-talk, or None."""
    if not text:
        return "empty"
    if len(text) > MAX_CHARS:
        return f"{len(text)} characters, more than {MAX_CHARS}"
    if "<think>" in text.lower() or _MARKUP.search(text):
        return "markup (an unfinished <think> or another tag)"
    if _SECOND_PERSON.search(text) or addresses_someone(text):
        return "addresses someone (you, or an order)"
    if _SPEAKS_OF_HINT.search(text):
        return "speaks of a hint or a person"
    if not _FIRST_PERSON.search(text):
        return "not in the first person"
    typed, said = numbers(hint), numbers(text)
    if typed - said:
        return f"drops the number(s) {', '.join(sorted(typed - said))}"
    if said - typed:
        return f"adds the number(s) {', '.join(sorted(said - typed))}"
    return None


class ServerRewriter:
    """The ``HintRewriter`` of ``--fold-rewrite``: an OpenAI-compatible server rewrites each typed hint.

    ``base_url`` with its API prefix (``http://host:8000/v1``), ``model`` the name it serves; the API key is read
    from ``api_key_env`` as the openai teacher reads it (and never leaves the HTTP client's headers).
    ``timeout_s`` bounds each attempt, ``attempts`` counts them (retries as the teacher's: 5xx, 429, timeouts and
    dropped connections, not other 4xx). ``temperature`` 0: one hint, one rewrite, as far as the server allows.
    ``last_problem`` says why the last rewrite was refused (None after one that was used).
    """

    name = "server"

    def __init__(self, base_url: str, model: str, *, api_key_env: str = DEFAULT_KEY_ENV, timeout_s: float = 30.0,
                 attempts: int = 2, temperature: float | None = 0.0, max_tokens: int | None = None,
                 backoff: float = 0.5):
        # include_reasoning off: a reasoning parser's thinking is not part of the rewrite.
        self._client = OpenAITeacher(base_url, model, api_key_env=api_key_env, timeout=timeout_s,
                                     max_retries=max(0, int(attempts) - 1), temperature=temperature,
                                     max_tokens=max_tokens, backoff=backoff, backoff_max=max(backoff, 4.0),
                                     include_reasoning=False)
        self.last_problem: str | None = None

    @property
    def base_url(self) -> str:
        return self._client.base_url

    @property
    def model(self) -> str:
        return self._client.model

    def identity(self) -> dict:
        return {"url": self._client.base_url, "model": self._client.model}

    def request(self, hint: str) -> Conversation:
        """What is sent for ``hint``: the fixed prompt, then the hint as typed."""
        return Conversation((Message("system", REWRITE_PROMPT), Message("user", hint.strip())))

    def rewrite(self, hint: str) -> str | None:
        """``hint`` as the model's first-person self-talk, or None (the server failed, or its reply failed a check
        of ``rewrite_problem``; ``last_problem`` says which)."""
        try:
            reply = self._client.respond(self.request(hint))
        except TeacherError as e:  # retries exhausted, a refusal, a reply that is no completion: keep the typed form
            self.last_problem = str(e)
            return None
        text = clean_reply(reply)
        self.last_problem = rewrite_problem(hint, text)
        return None if self.last_problem else text

    def close(self) -> None:
        self._client.close()

    def __enter__(self) -> ServerRewriter:
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def __repr__(self) -> str:
        return f"ServerRewriter(model={self.model!r}, base_url={self.base_url!r})"
