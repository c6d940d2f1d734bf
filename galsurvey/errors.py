"""The galsurvey error taxonomy.

Every error a user can cause by what they give us (a file, an option, a config) is a
:class:`GalSurveyError`. The command line turns these into one line on stderr and exit
status 2, without a traceback; anything else is a bug and keeps its traceback.
"""

__all__ = ["ConfigError", "GalSurveyError", "InputError", "OutputExistsError", "TileError"]


class GalSurveyError(Exception):
    """Base class of the errors that are the user's to fix, not ours.

    Parameters
    ----------
    message : str
        What is wrong and what to do, as one sentence.
    arguments : tuple of str, optional
        The arguments the message names, as the Python API spells them (``zero_point``,
        ``fit_time_limit_s``): the command line writes its own option names in their place.
    """

    def __init__(self, message: str = "", *, arguments: tuple[str, ...] = ()):
        super().__init__(message)
        self.arguments = tuple(arguments)


class InputError(GalSurveyError, ValueError):
    """A file or argument given to galsurvey is unusable; the message says why and what to do."""


class ConfigError(InputError):
    """A configuration value (YAML or keyword) is out of range or of the wrong type.

    Parameters
    ----------
    field : str
        Dotted name of the offending field, e.g. ``"sersic.n_range"``.
    value : object
        The value that was given.
    message : str
        What is wrong and what is allowed.
    """

    def __init__(self, field: str, value, message: str):
        self.field = field
        self.value = value
        super().__init__(f"{field} = {value!r}: {message}")


class OutputExistsError(GalSurveyError, FileExistsError):
    """An output path already exists and we were not asked to replace it."""


class TileError(GalSurveyError):
    """A tile of a run that cannot be processed (the message names the tile and the reason).

    Raised in a worker and unpickled in the driver of the run, so it lives here and not beside the tile task,
    whose module brings torch.
    """
