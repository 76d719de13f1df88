"""``python -m mmbench``: the ``mmbench`` command, for an environment whose scripts folder
is not on PATH (a venv run by its interpreter, a notebook's ``!python -m mmbench``)."""

from mmbench.cli import main

if __name__ == "__main__":
    main()
