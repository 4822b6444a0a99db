"""The error type of bad input, at the bottom of the layers so that every module can raise it."""

from __future__ import annotations


class DataError(ValueError):
    """Bad or missing input: a config value, a data, checkpoint or statistics file (the message is one line:
    the file or field, what is wrong, the fix). ``python -m wat.run`` prints it and exits 1."""
