"""fold_hints: each user hint leaves its user turn and opens the next assistant turn's reasoning (the paper's
self-talk form), inside its <think>, so that the base prompt's format survives the fold."""

from __future__ import annotations

import copy
import re

import pytest

from rmdata.dialogue.folding import fold_hints, fold_into
from rmdata.errors import RmdataError
from rmdata.records import Message

U1 = ("Scene information:\ngripper: position [0.000, 0.000, 0.300]; ...\n\nScene observation: <image>\n\n"
      "The task: stack the red cube on top of the green cube.")
A1 = ("<think>The red cube is at x = 0.1.</think>\n"
      "<answer>ACTION: np.array([0.1, 0, 0.2, 0, 0, -1, 0, 1, 0, 0])</answer>")
HINT2 = "Move over the red cube first, then descend."
U2_BODY = "The gripper reached the target.\n\nScene information:\ngripper: position [0.100, 0.000, 0.200]; ...\n\n" \
          "Scene observation: <image>"
U2 = U2_BODY + "\n\n" + HINT2
A2 = "<think>Descend to z = 0.02.</think>\n<answer>ACTION: np.array([0.1, 0, 0.02, 0, 0, -1, 0, 1, 0, 0])</answer>"
HINT3 = "Close the gripper now."
U3_BODY = "Scene information:\ngripper: position [0.100, 0.000, 0.020]; ...\n\nScene observation: <image>"
U3 = U3_BODY + "\n\n" + HINT3 + "\n"  # trailing blank after the hint
A3 = "<think>Grasp.</think>\n<answer>ACTION: np.array([0.1, 0, 0.02, 0, 0, -1, 0, 1, 0, 1])</answer>"
FORMAT = re.compile(r"<think>.*</think>\s*<answer>.*</answer>", re.S)


def folded_text(hint: str, answer: str) -> str:
    """What folding must give, spelled out: the hint as the first line inside <think>."""
    assert answer.startswith("<think>")
    return "<think>\n" + hint + "\n" + answer[len("<think>"):]


def dialogue():
    return (Message("user", U1), Message("assistant", A1), Message("user", U2, hint=HINT2), Message("assistant", A2),
            Message("user", U3, hint=HINT3), Message("assistant", A3))


def test_three_round_fold():
    folded = fold_hints(dialogue())
    expected = (
        Message("user", U1),
        Message("assistant", A1),
        Message("user", U2_BODY),
        Message("assistant", "<think>\n" + HINT2 + "\nDescend to z = 0.02.</think>\n"
                             "<answer>ACTION: np.array([0.1, 0, 0.02, 0, 0, -1, 0, 1, 0, 0])</answer>"),
        Message("user", U3_BODY),
        Message("assistant", "<think>\n" + HINT3 + "\nGrasp.</think>\n"
                             "<answer>ACTION: np.array([0.1, 0, 0.02, 0, 0, -1, 0, 1, 0, 1])</answer>"),
    )
    assert folded == expected
    assert isinstance(folded, tuple)


def test_hint_leaves_user_turn_and_opens_next_assistant_turn():
    folded = fold_hints(dialogue())
    for k, hint in ((2, HINT2), (4, HINT3)):
        assert hint not in folded[k].text
        assert folded[k].hint is None
        assert folded[k + 1].text.startswith("<think>\n" + hint + "\n")  # the reasoning's first line
        assert folded[k + 1].text.count(hint) == 1
        assert FORMAT.fullmatch(folded[k + 1].text)  # the base prompt's format survives
    # no words are lost: the folded user text plus the hint is the original text, up to blanks at the join
    assert (folded[2].text + "\n\n" + HINT2) == U2
    # images stay where they were
    assert [m.n_images for m in folded] == [m.n_images for m in dialogue()] == [1, 0, 1, 0, 1, 0]
    assert [m.role for m in folded] == ["user", "assistant"] * 3


def test_messages_without_hint_are_unchanged():
    original = dialogue()
    folded = fold_hints(original)
    for k in (0, 1):
        assert folded[k] == original[k]
    # the assistant turns keep their own text after the hint
    assert folded[3].text == folded_text(HINT2, A2) and folded[5].text == folded_text(HINT3, A3)


def test_input_is_not_modified():
    original = list(dialogue())
    snapshot = copy.deepcopy(original)
    fold_hints(original)
    assert original == snapshot
    assert original[2].hint == HINT2 and original[2].text == U2


def test_unfolded_dialogue_is_a_fixed_point():
    plain = tuple(Message(m.role, m.text) for m in dialogue())
    assert fold_hints(plain) == plain
    assert fold_hints(()) == ()


def test_hint_not_at_end_raises():
    bad = Message("user", HINT2 + "\n\n" + U2_BODY, hint=HINT2)
    with pytest.raises(RmdataError, match="not at the end"):
        fold_hints([Message("user", U1), Message("assistant", A1), bad, Message("assistant", A2)])
    with pytest.raises(RmdataError, match="hint"):
        fold_hints([Message("user", U2_BODY, hint="A hint that is nowhere in the text.")])


def test_hint_on_final_user_turn_without_reply():
    msgs = dialogue()[:5]  # ends with round 3's user turn, no assistant answer
    folded = fold_hints(msgs)
    assert len(folded) == 5
    assert folded[4] == Message("user", U3_BODY)
    assert all(HINT3 not in m.text for m in folded)
    assert folded[3] == Message("assistant", folded_text(HINT2, A2))


def test_hint_goes_only_to_the_next_assistant_turn():
    folded = fold_hints(dialogue())
    assert HINT2 not in folded[1].text  # not backwards
    assert HINT2 not in folded[5].text


def test_whole_text_hint_and_blank_hint():
    # a user turn that is only the hint becomes empty
    folded = fold_hints([Message("user", HINT2, hint=HINT2), Message("assistant", A2)])
    assert folded == (Message("user", ""), Message("assistant", folded_text(HINT2, A2)))
    # a blank hint is no hint: the user text stays whole and nothing is prepended
    for blank in ("", "   ", "\n"):
        folded = fold_hints([Message("user", U2_BODY, hint=blank), Message("assistant", A2)])
        assert folded == (Message("user", U2_BODY), Message("assistant", A2)), repr(blank)


def test_hint_with_surrounding_blanks_in_field():
    folded = fold_hints([Message("user", U2, hint="  " + HINT2 + "\n"), Message("assistant", A2)])
    assert folded == (Message("user", U2_BODY), Message("assistant", folded_text(HINT2, A2)))


def test_other_roles_pass_through():
    msgs = [Message("system", "You are a robot."), *dialogue()[:4]]
    folded = fold_hints(msgs)
    assert folded[0] == Message("system", "You are a robot.")
    assert folded[4].text == folded_text(HINT2, A2)


def test_hint_is_used_once_even_with_consecutive_assistant_turns():
    folded = fold_hints([Message("user", U2, hint=HINT2), Message("assistant", A2), Message("assistant", A3)])
    assert folded[1].text == folded_text(HINT2, A2)
    assert folded[2].text == A3
    assert folded[2] == Message("assistant", A3)


@pytest.mark.parametrize("answer, expected", [
    ("<think>\nScene.</think>\n<answer>A</answer>", "<think>\nH.\nScene.</think>\n<answer>A</answer>"),
    ("<think>Scene.</think><answer>A</answer>", "<think>\nH.\nScene.</think><answer>A</answer>"),
    ("  \n<think>\n\nScene.</think><answer>A</answer>", "<think>\nH.\n\nScene.</think><answer>A</answer>"),
    # a teacher that broke the format: nothing to keep, the hint opens the turn as before
    ("ACTION: np.array([0, 0, 0.2, 0, 0, -1, 0, 1, 0, 0])", "H.\nACTION: np.array([0, 0, 0.2, 0, 0, -1, 0, 1, 0, 0])"),
    ("I think <think>late</think>", "H.\nI think <think>late</think>"),
])
def test_the_hint_becomes_the_first_line_of_the_reasoning(answer, expected):
    assert fold_into("H.", answer) == expected


def test_a_quote_of_the_hint_is_dropped_when_it_is_folded():
    """Folded, 'The hint says: "..."' would repeat the line above it and speak of a hint no longer there."""
    hint = "That is too low: you read the can's centre at z = 0.030, the table gives z = 0.060."
    answer = ('<think>\nScene analysis: lift the can.\nThe hint says: "' + hint + '" I re-read the heights.\n'
              "Done.</think>\n<answer>ACTION: np.array([0, 0, 0.1, 0, 0, -1, 0, 1, 0, 0])</answer>")
    folded = fold_into(hint, answer)
    assert folded == ("<think>\n" + hint + "\nScene analysis: lift the can.\nI re-read the heights.\nDone.</think>\n"
                      "<answer>ACTION: np.array([0, 0, 0.1, 0, 0, -1, 0, 1, 0, 0])</answer>")
    assert folded.count(hint) == 1 and "hint" not in folded.lower()
    # other lead-ins and quote marks, blanks that differ, the quote alone on its line
    said = "<think>You said \u201cGo  left.\u201d Then I go.\nThe user says: 'Go left.'\nOk.</think><answer>A</answer>"
    assert fold_into("Go left.", said) == "<think>\nGo left.\nThen I go.\nOk.</think><answer>A</answer>"


def test_a_quote_inside_a_longer_sentence_and_other_quotes_stay():
    kept = '<think>I read "Go left." as a move. The table says "cube".</think><answer>A</answer>'
    assert fold_into("Go left.", kept) == "<think>\nGo left.\n" + kept[len("<think>"):]
    other = '<think>The hint says: "Go right." I go.</think><answer>A</answer>'  # not this round's hint
    assert fold_into("Go left.", other) == "<think>\nGo left.\n" + other[len("<think>"):]


def test_the_self_talk_form_is_folded_and_the_typed_hint_is_never_lost():
    typed = "You read the cube's y as 0.010; the table gives -0.025."
    mine = "I read the cube's y as 0.010, but the table gives -0.025, so the gripper is 3.5 cm off in y."
    answer = f'<think>\nThe hint says: "{typed}" I re-read the cube.\nDescend.</think>\n<answer>ACTION: x</answer>'
    msgs = (Message("user", U1), Message("assistant", A1), Message("user", f"{U2_BODY}\n\n{typed}", hint=typed,
                                                                     fold=mine), Message("assistant", answer))
    folded = fold_hints(msgs)
    # The self-talk opens the reasoning, and the quote of the typed form (which the teacher read) is dropped.
    assert folded[3].text == f"<think>\n{mine}\nI re-read the cube.\nDescend.</think>\n<answer>ACTION: x</answer>"
    assert folded[2].text == U2_BODY
    assert msgs[2].hint == typed and msgs[2].fold == mine  # the unfolded dialogue keeps both forms
    assert Message.from_dict(msgs[2].to_dict()) == msgs[2]


def test_a_persons_hint_without_self_talk_folds_verbatim():
    typed = "you are too far left, go right a bit"
    msgs = (Message("user", U1), Message("assistant", A1), Message("user", f"{U2_BODY}\n\n{typed}", hint=typed),
            Message("assistant", A2))
    assert fold_hints(msgs)[3].text == folded_text(typed, A2)
    assert "fold" not in msgs[2].to_dict()  # files without self-talk are written as before
