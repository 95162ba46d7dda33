"""The Teacher seam (``base.py``: ``respond(conversation) -> text``) and its registry (``registry.py``, one lazy
factory per teacher): the scripted oracle (``oracle.py`` with ``oracle_contact.py``, over ``geometry.py``), an
OpenAI-compatible server (``openai.py``) and a local transformers checkpoint (``hf.py``).

May import: the core (records, prompt, instruction...). Never the annotators, the loop, or the simulators: a
teacher sees the conversation only, as a trained model would.
"""
