"""``python -m mvsself task=<name> [overrides]``: the same as the ``mvsself`` command."""

from mvsself.cli import main

if __name__ == "__main__":
    main()
