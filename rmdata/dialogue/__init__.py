"""The conversation's grammar: what a round's prompt holds and what a turn may answer.

``prompt.py`` is the paper's base prompt (verbatim in ``base_prompt.txt``) and the scene table's text; ``action.py``
parses an ``ACTION: np.array([...])`` with a strict grammar (model output is data, never code); ``representation.py``
writes orientations as the paper's axes or as Euler angles (its ablation, ``base_prompt_euler.txt``);
``reasoning.py`` is what a turn says (the target line, the hint kinds, sentence forms the audit reads);
``instruction.py`` the task instructions' grammar; ``folding.py`` the paper's hint-folding rule.

May import: ``rmdata.scene`` (the pose algebra) and the records. Never a simulator, the store or anything above
(import-linter's contracts in pyproject.toml).
"""
