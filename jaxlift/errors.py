"""The one exception type users see for bad input.

The CLI turns a :class:`JaxliftError` into a one-line message on stderr and a non-zero exit;
library callers can catch it (it is a :class:`ValueError`).
"""


class JaxliftError(ValueError):
    """Bad input: a malformed model, task, grid or database. The message says what is wrong."""
