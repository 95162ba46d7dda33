"""The command line: ``main.py`` builds the parser and dispatches, one module per command family beside it
(``segment.py``, ``train.py``, ``view.py``), ``help.py`` the formatter they share. Each command is a thin layer over
a plain function of the package that owns the work; an ``RmdataError`` becomes a one-line message and an exit code.

May import anything below it; nothing imports it but ``rmdata.__main__``.
"""
