"""Errors that mean "the user asked for something wrong", as opposed to a bug."""


class UsageError(ValueError):
    """A bad argument, path or file. The message names the problem and the fix in one line."""
