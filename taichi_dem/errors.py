"""Exceptions raised by a run that goes wrong (bad input is a plain ``ValueError``)."""


class SimulationError(RuntimeError):
    """A run stopped: NaN, a particle leaving a non-periodic side, or a capacity overflow.

    Attributes: ``step`` (the step at which it was detected), ``particle`` (index, or -1),
    ``dump`` (path of the last good state written to disk, or None).
    """

    def __init__(self, message, step=-1, particle=-1, dump=None):
        super().__init__(message)
        self.step = step
        self.particle = particle
        self.dump = dump


class UsageError(ValueError):
    """Bad command-line flag or config value: reported in one line, exit status 2."""
