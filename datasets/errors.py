"""The one error every loader raises for bad paths, bad layouts and unreadable files."""

from __future__ import annotations

from dicc.errors import UsageError


class DatasetError(UsageError):
    """A missing root or file, an unexpected layout, or a corrupt file.

    The message is one line that names the path and what was expected there, so that the
    ``dicc`` command can print it and exit 2.
    """
