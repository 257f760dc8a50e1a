"""The one exception type that fishnb raises for bad input at its edges."""


class FishnbInputError(ValueError):
    """Bad input (file, row, field or option) with a message that names it and the fix.

    The command line prints the message without a traceback and exits with
    status 2; library callers may catch it like any ``ValueError``.
    """
