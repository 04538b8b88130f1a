"""``python -m polypwfs``: the ``polypwfs`` command, from the interpreter that runs it."""

from .cli import main

if __name__ == "__main__":
    main()
