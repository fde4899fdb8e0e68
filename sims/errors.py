"""The simulators' one error: bad arguments, in one line that names the value and the range.

sims imports nothing from refdop; refdop.errors re-exports this class, and refdop's
command lines treat it as any other bad input (one line, exit code 2).
"""


class SimulatorError(ValueError):
    """A simulator was built or called with an argument outside its range."""
