"""Reading the small text files users hand us (chains, tasks, grids) with one-line errors."""

from __future__ import annotations

import json
import tomllib
from pathlib import Path

from jaxlift.errors import JaxliftError

_PARSERS = {"JSON": (json.loads, json.JSONDecodeError), "TOML": (tomllib.loads, tomllib.TOMLDecodeError)}


def read_structured(path: str | Path, what: str, fmt: str) -> dict:
    """Parse the ``fmt`` ("JSON" or "TOML") file at ``path``; ``what`` names it in errors."""
    path = Path(path)
    parse, decode_error = _PARSERS[fmt]
    try:
        return parse(path.read_text())
    except FileNotFoundError:
        raise JaxliftError(f"{what} {path} does not exist") from None
    except (OSError, UnicodeDecodeError, decode_error) as err:
        raise JaxliftError(f"{what} {path} is not valid {fmt}: {err}") from None
