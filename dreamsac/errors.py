"""The project's own error types, at the bottom of the import graph so that every layer can
raise them. Anything raised as a `DreamsacError` is caused by input the user controls (a
setting, a file, a run directory, a dataset) and says what to do; the CLI prints it as one
line. Every other exception is a bug or a resource problem and is shown in full
(docs/reliability.md)."""


class DreamsacError(Exception):
    """Bad input, files or settings; the message names the setting or file and the fix."""


class ConfigError(DreamsacError, ValueError):
    """A preset, key or value that the configuration does not know or cannot use."""


class NonFiniteError(DreamsacError, RuntimeError):
    """A run's numbers stopped being finite: a streak of skipped updates (`train.max_nonfinite`),
    or non-finite outputs while acting. The last finite checkpoint is kept; the message says
    what to change before resuming."""


class Interrupted(BaseException):
    """SIGTERM or SIGINT arrived while a run was starting (`rundir.starting`): the start is
    undone and the CLI exits 128 + `signum`. A BaseException, like KeyboardInterrupt, so that
    no `except Exception` on the way swallows it."""

    def __init__(self, signum: int):
        super().__init__(f"interrupted by signal {signum}")
        self.signum = int(signum)
