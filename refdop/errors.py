"""The one exception type that the CLI turns into a one-line message and exit code 2."""


class RefdopError(ValueError):
    """Bad user input: an unknown name, an out-of-range value, a corrupt file.

    The message is one line that names the bad value and what is allowed.
    """


class NumericalError(RefdopError):
    """Training produced a NaN or inf (loss or gradient). The message names the iteration."""
