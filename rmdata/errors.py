"""The error hierarchy. Every error a user or a model can cause is an RmdataError; the CLI prints it in one line."""

from __future__ import annotations

# What the CLI exits with: success, a check that found problems, a usage or configuration error.
EXIT_OK, EXIT_FAIL, EXIT_USAGE = 0, 1, 2


class RmdataError(Exception):
    """Root of every error rmdata raises on purpose. ``exit_code`` is what the CLI exits with."""

    exit_code = 1


class ConfigError(RmdataError, ValueError):
    """A configuration or command-line value is wrong (unknown task, bad number, unwritable folder)."""

    exit_code = 2


class ActionParseError(RmdataError, ValueError):
    """The model's answer holds no usable ACTION line. The message is written for the model to act on."""


class EpisodeFormatError(RmdataError):
    """An episode file is not an rmdata episode, is truncated, or breaks its schema. ``problems`` lists every issue."""

    exit_code = 2

    def __init__(self, message: str, problems: list[str] | None = None):
        super().__init__(message)
        self.problems = list(problems or [message])


class SimulatorError(RmdataError):
    """The simulator could not be created, rendered, reset or stepped."""


class RendererError(SimulatorError):
    """No working Vulkan/EGL renderer; the message says what is missing and how to fix it."""

    exit_code = 3


class TeacherError(RmdataError):
    """The teacher could not produce an answer (server down, retries exhausted)."""


class RepresentationError(RmdataError, ValueError):
    """An orientation that cannot be written in the asked representation (``rmdata.dialogue.representation``): axes of
    zero length, parallel or far from perpendicular, a binormal that is not longitudinal x normal, or a matrix that is
    no rotation."""


class DatabaseError(RmdataError):
    """A support database (``rmdata.segment``) is missing, broken, or refuses a pair: a manifest that does not parse,
    missing files, a mask that is not binary, empty or not its image's size, two parts sharing a description or
    synonym. ``problems`` lists every issue, each prefixed with the file it is about."""

    exit_code = 2

    def __init__(self, message: str, problems: list[str] | None = None):
        super().__init__(message)
        self.problems = list(problems or [message])


class PartNotFound(RmdataError, LookupError):
    """No part of the support database matches a description well enough. ``suggestions`` holds the nearest
    descriptions, which the message lists too."""

    def __init__(self, message: str, query: str = "", suggestions: tuple[str, ...] = ()):
        super().__init__(message)
        self.query = query
        self.suggestions = tuple(suggestions)
