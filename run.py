"""``python run.py task=<name> [overrides]``: the ``mvsself`` command, run from a checkout.

From here, data and outputs go to this folder (``data/``, ``outputs/``); the installed command puts them in
the current folder.
"""

import os
from pathlib import Path

os.environ.setdefault("MVSSELF_ROOT", str(Path(__file__).resolve().parent))

from mvsself.cli import main

if __name__ == "__main__":
    main()
