"""Errors that mean "the user asked for something wrong", as opposed to a bug.

One class for the whole project: ``rdsgen`` (the bottom of the ladder, which imports nothing
of ``dicc``) defines it, and ``dicc`` uses the same class, so that a bad rdsgen option met
inside ``dicc report`` or ``dicc bench`` is a one-line error like any other.
"""

from rdsgen.errors import UsageError

__all__ = ["UsageError"]
