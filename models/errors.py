"""The two ways a user's problem can be refused, each with its own exit status."""


class _OneLine:
    """A message on one line, whatever it quotes (a YAML key may hold a newline)."""

    def __str__(self) -> str:
        return " ".join(super().__str__().splitlines())


class InputError(_OneLine, ValueError):
    """A malformed or non-physical input; the message names the field and the value (exit 2)."""


class InfeasibleError(_OneLine, RuntimeError):
    """A well-formed task that no motion can satisfy; the message says which case and why (exit 3)."""


class SimulationError(InfeasibleError):
    """An integrator that gave up on a case (CVODES: too much work, convergence failures):
    the message names the case and the integrator's reason (exit 3, as infeasible: the plan
    cannot be judged). `profile`: which of several profiles simulated together, if known."""

    profile: int | None = None   # set on the instance: pickled with it from a worker


class EngineError(_OneLine, RuntimeError):
    """The machine, not the problem, failed: a process could not be started or died before it
    answered. Never a problem's answer (a sweep stops on it); exit status 4."""
