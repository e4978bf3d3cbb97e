"""The project's own error type. Anything raised as a `DreamsacError` is caused by input the
user controls (a setting, a file, a run directory, a dataset) and says what to do; the CLI
prints it as one line. Every other exception is a bug or a resource problem and is shown in
full (docs/reliability.md)."""


class DreamsacError(Exception):
    """Bad input, files or settings; the message names the setting or file and the fix."""


class ConfigError(DreamsacError, ValueError):
    """A preset, key or value that the configuration does not know or cannot use."""
