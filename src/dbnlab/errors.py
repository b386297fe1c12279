"""Errors that dbnlab raises for input it cannot use.

Every error about the user's input (a data frame, a file, a map, a parameter) derives from
:class:`InputError`. The command line turns it into one line on stderr and exit code 2; Python
callers can catch it. Messages name what is wrong and where: the file, column, run, value or
parameter.
"""

from __future__ import annotations


class InputError(ValueError):
    """Input that dbnlab cannot use: the message says what and where."""


class DataError(InputError):
    """A data frame or data file: a wrong column, an unknown state, NaN, an empty run, ..."""


class ModelError(InputError):
    """A model or structure: a cycle, an unknown parent, a CPD of the wrong shape or not normalised,
    a model file that is truncated, of another version, or not a dbnlab model."""


class MapError(InputError):
    """A map file that is malformed or describes an impossible world."""


class ParameterError(InputError):
    """A command-line or notebook parameter out of its domain."""
