"""The one error hierarchy of refdop and sims, documented here and nowhere else.

    ValueError
    +-- RefdopError            bad input: an unknown name, an out-of-range value, a corrupt
    |   |                      file. The CLI prints its one-line message and exits with 2.
    |   +-- NumericalError     training produced a NaN or inf (loss or gradient)
    +-- SimulatorError         a simulator was built or called with bad arguments
                               (sims.errors: sims imports nothing from refdop)

`INPUT_ERRORS` is both, what every command line catches. Every message is one line
that names the bad value and what is allowed. They derive from ValueError so that
`except ValueError` in callers keeps working.
"""

from sims.errors import SimulatorError


class RefdopError(ValueError):
    """Bad user input: an unknown name, an out-of-range value, a corrupt file.

    The message is one line that names the bad value and what is allowed.
    """


class NumericalError(RefdopError):
    """Training produced a NaN or inf (loss or gradient). The message names the iteration."""


#: every error that is bad input: one line on stderr, exit code 2
INPUT_ERRORS = (RefdopError, SimulatorError)

__all__ = ["INPUT_ERRORS", "NumericalError", "RefdopError", "SimulatorError"]
