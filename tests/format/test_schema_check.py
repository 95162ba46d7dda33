"""The fast schema check against jsonschema itself: on the channels' real messages and thousands of mutations of
them, whatever the fast check accepts jsonschema accepts, and it accepts every real message (so the fast path is
the one taken); keywords it does not know are refused when compiled."""

from __future__ import annotations

import copy
import json
import random

import jsonschema
import pytest

from rmdata.format.foxglove_msgs import EPISODE, JSON_CHANNELS, episode_json, json_schema, round_json, schema_errors
from rmdata.format.schema_check import compile_schema
from rmdata.testing.episodes import make_test_episode

ODD_VALUES = [None, True, False, 0, 1, -3, 2.0, 2.5, float("nan"), "", "jpeg", "x", [], [1], [1.0] * 9, {}, {"a": 1},
              [[]], {"round": 1}]


def _messages() -> list[tuple[str, object]]:
    out = []
    for ep in (make_test_episode(4, image_format="jpeg", image_size=(32, 24)),
               make_test_episode(3, with_hints=False, missing_image_round=2)):
        for r in ep.rounds:
            out += round_json(r)
        out.append((EPISODE, episode_json(ep)))
    # Through JSON, as a reader sees them (tuples become lists).
    return [(topic, json.loads(json.dumps(msg))) for topic, msg in out]


def _paths(v, path=()):
    yield path
    if isinstance(v, dict):
        for k, x in v.items():
            yield from _paths(x, (*path, k))
    elif isinstance(v, list):
        for i, x in enumerate(v):
            yield from _paths(x, (*path, i))


def _mutate(msg, rng: random.Random):
    msg = copy.deepcopy(msg)
    path = rng.choice(list(_paths(msg)))
    if not path:
        return rng.choice(ODD_VALUES)
    parent = msg
    for k in path[:-1]:
        parent = parent[k]
    key = path[-1]
    action = rng.random()
    if action < 0.55:
        parent[key] = copy.deepcopy(rng.choice(ODD_VALUES))
    elif action < 0.7 and isinstance(parent, dict):
        del parent[key]
    elif action < 0.8 and isinstance(parent, dict):
        parent[f"extra{rng.randint(0, 3)}"] = rng.choice(ODD_VALUES)
    elif isinstance(parent, list):
        if action < 0.9:
            parent.append(copy.deepcopy(parent[key]))
        else:
            parent.pop(key)
    else:
        parent[key] = [parent[key]]
    return msg


def test_every_real_message_takes_the_fast_path():
    msgs = _messages()
    assert {t for t, _ in msgs} == set(JSON_CHANNELS)
    for topic, msg in msgs:
        assert compile_schema(json_schema(topic))(msg), topic
        assert schema_errors(topic, msg) == []


def test_the_fast_check_never_accepts_what_jsonschema_rejects():
    rng = random.Random(0)
    checks = {t: compile_schema(json_schema(t)) for t in JSON_CHANNELS}
    validators = {t: jsonschema.Draft202012Validator(json_schema(t)) for t in JSON_CHANNELS}
    msgs = _messages()
    counts = {"both accept": 0, "both reject": 0, "only jsonschema accepts": 0}
    for _ in range(6000):
        topic, msg = rng.choice(msgs)
        bad = msg
        for _ in range(rng.randint(1, 3)):
            bad = _mutate(bad, rng)
        fast, full = checks[topic](bad), validators[topic].is_valid(bad)
        assert not (fast and not full), (topic, bad)
        counts["both accept" if fast else "only jsonschema accepts" if full else "both reject"] += 1
        # Whatever the fast check says, schema_errors reports exactly jsonschema's verdict.
        assert (schema_errors(topic, bad) == []) == full
    # The mutations reach both verdicts, and the fast check is not simply stricter everywhere.
    assert counts["both reject"] > 1000 and counts["both accept"] > 500, counts
    assert counts["only jsonschema accepts"] < 0.02 * counts["both accept"], counts


@pytest.mark.parametrize("schema", [{"type": "string", "pattern": "^a"}, {"oneOf": [{"type": "null"}]},
                                    {"type": "object", "properties": {"x": {"minimum": 0}}}, {"type": "decimal"}])
def test_unknown_keywords_and_types_are_refused(schema):
    with pytest.raises(ValueError):
        compile_schema(schema)


def test_json_types_as_jsonschema_defines_them():
    integer, number = compile_schema({"type": "integer"}), compile_schema({"type": "number"})
    assert integer(3) and integer(3.0) and not integer(3.5) and not integer(True) and not integer("3")
    assert number(3) and number(2.5) and not number(False) and not number(None)
    assert compile_schema({"enum": ["jpeg", "png"]})("png") and not compile_schema({"enum": [1]})(True)
    nullable = compile_schema({"type": ["object", "null"], "required": ["a"]})
    assert nullable(None) and nullable({"a": 1}) and not nullable({}) and not nullable([])
