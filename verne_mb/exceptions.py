"""Exceptions of verne_mb, in one place.

Every error a user can cause by input (a model file, a command-line value)
derives from :class:`InputError`; the command line turns it into exit
status 2 with its one-line message.
"""


class VerneError(Exception):
    """Base class of all verne_mb errors."""


class InputError(VerneError):
    """Bad input from the user: the message names the offending key or argument."""


class ModelFileError(InputError):
    """A model file (``verne.toml``) failed validation.

    Attributes:
        key: dotted path of the offending key, e.g. ``"housings.A11.psi"``.
        path: the model file, when known.
    """

    def __init__(self, key: str, message: str, path: str | None = None):
        self.key = key
        self.path = path
        where = f"{path}: " if path else ""
        super().__init__(f"{where}key '{key}': {message}")


class ModelBuildError(VerneError):
    """The Pinocchio model could not be built from the generated files."""
