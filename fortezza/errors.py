"""Exceptions that the CLI turns into one-line messages."""


class UserError(Exception):
    """A mistake the user can fix (bad input, missing file, port in use).

    The CLI prints ``error: <message>`` and exits with status 2, no traceback.
    Library code raises it with a message that says what happened and what to do.
    """
