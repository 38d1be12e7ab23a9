"""Exceptions of verne_mb, in one place.

Every error a user can cause by input (a model file, an argument's value)
derives from :class:`InputError`; the command line turns it into exit
status 2 with its one-line message. The library names the offending
argument by its Python name (``parameter``); only the command line turns
that name into its option (``tool_mm`` -> ``--tool``).
"""


class VerneError(Exception):
    """Base class of all verne_mb errors."""


class InputError(VerneError):
    """Bad input from the user: the message names the offending key or argument.

    Args:
        detail: what is wrong, a sentence fragment without the argument's name.
        parameter: the offending argument's Python name (``"tool_mm"``), or
            several names when the error is about how they combine
            (``("step_mm", "samples")``); None when no argument is to blame
            (a damaged file on disk, say).
        value: the offending value, as given.

    Attributes:
        detail: as given.
        parameter: as given.
        value: as given.
    """

    def __init__(self, detail: str, parameter: str | tuple[str, ...] | None = None, value=None):
        self.detail = detail
        self.parameter = parameter
        self.value = value
        super().__init__(self.render(lambda name: name))

    @property
    def parameters(self) -> tuple[str, ...]:
        """The offending arguments' names (empty when none)."""
        if self.parameter is None:
            return ()
        return (self.parameter,) if isinstance(self.parameter, str) else tuple(self.parameter)

    def render(self, name_of) -> str:
        """The one-line message with each parameter named by ``name_of(parameter)`` (a flag, say)."""
        if not self.parameters:
            return self.detail
        return " / ".join(name_of(p) for p in self.parameters) + ": " + self.detail


#: The key of a :class:`ModelFileError` about the file as a whole (unreadable, not text, not TOML).
FILE_KEY = "<file>"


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
        what = "" if key == FILE_KEY else f"key '{key}': "
        super().__init__(f"{where}{what}{message}")


class ModelBuildError(VerneError):
    """The Pinocchio model could not be built from the generated files."""
