"""The teacher registry: each teacher by name, with a lazy factory, so that naming them imports none of them (the
hf teacher would bring torch, the openai one httpx)."""

from __future__ import annotations

from collections.abc import Callable

from rmdata.collect.registry import build
from rmdata.collect.teachers.base import Teacher


def _scripted(noise: float = 0.0, seed: int = 0, representation: str = "axis", **_: object) -> Teacher:
    from rmdata.collect.teachers.oracle import ScriptedTeacher

    return ScriptedTeacher(noise=noise, seed=seed, representation=representation)


def _openai(**options: object) -> Teacher:
    from rmdata.collect.teachers.openai import make_openai_teacher

    return make_openai_teacher(**options)


def _hf(**options: object) -> Teacher:
    # A local Qwen2.5-VL checkpoint folder run with transformers (the optional `hf` extra); torch loads only here.
    from rmdata.collect.teachers.hf import make_hf_teacher

    return make_hf_teacher(**options)


TEACHERS: dict[str, Callable[..., Teacher]] = {"scripted": _scripted, "openai": _openai, "hf": _hf}


def make_teacher(name: str, **options) -> Teacher:
    return build(TEACHERS, "teacher", name, **options)
