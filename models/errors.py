"""The two ways a user's problem can be refused, each with its own exit status."""


class InputError(ValueError):
    """A malformed or non-physical input; the message names the field and the value (exit 2)."""


class InfeasibleError(RuntimeError):
    """A well-formed task that no motion can satisfy; the message says which case and why (exit 3)."""
