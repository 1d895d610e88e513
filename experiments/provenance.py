"""What an experiment's result file records about its run: the command that gives it again, the
date and the machine (``python experiments/NAME.py ARGS``, run from the project root)."""

from __future__ import annotations

import platform
import sys
import time
from pathlib import Path


def provenance() -> dict:
    """``{"command", "date", "machine"}`` of this process's run (the script's own arguments)."""
    return {
        "command": f"python experiments/{Path(sys.argv[0]).name} " + " ".join(sys.argv[1:]),
        "date": time.strftime("%Y-%m-%d"),
        "machine": platform.machine(),
    }
