"""Errors markovmix raises on purpose, and how they are shown to a user."""

from __future__ import annotations

from pydantic import ValidationError


class MarkovmixError(Exception):
    """Base class of the errors markovmix raises deliberately."""


class SceneLoadError(MarkovmixError):
    """A scene source could not be read: missing file, directory, not JSON."""


class ValidityError(MarkovmixError):
    """A transition probability left [0, 1] during a run.

    Attributes give where: ``transition`` (1-based: the transition being
    computed), ``cell`` (0-based from the top), ``component`` (index), ``value``
    (the offending probability or volume) and ``batch`` (index in a batch run).
    """

    def __init__(self, message: str, *, transition: int, cell: int, component: int | None,
                 value: float, batch: int = 0) -> None:
        super().__init__(message)
        self.transition = transition
        self.cell = cell
        self.component = component
        self.value = value
        self.batch = batch


def _loc(loc: tuple) -> str:
    out = ""
    for part in loc:
        out += f"[{part}]" if isinstance(part, int) else (f".{part}" if out else str(part))
    return out or "(scene)"


#: The fix to suggest when pydantic's own type or range check fails on a scene field
#: (the physics checks in markovmix.spec carry their own fix in their message).
FIELD_HINTS = {
    "dispersion": "d is the probability of a move to each neighbouring cell: give a number "
                  "with 0 <= d <= 0.5 (in physical units, a smaller dt lowers d = D dt/dx^2)",
    "steps": "give a whole number of transitions, 0 <= steps <= 100000000",
    "segregation_rates": "give an N x N list of lists of numbers in [0, 1]",
    "initial_state": "give N rows (components) of m numbers (cells from the top) in [0, 1]",
    "transition_duration": "give a positive, finite duration of one transition (or leave it out)",
    "components": 'give a list of objects such as {"name": "fine"}',
}


def format_validation_error(exc: ValidationError, label: str = "scene") -> str:
    """One line per problem: ``label: field: message (got value)``."""
    lines = [f"{label}: {exc.error_count()} problem(s):"]
    for err in exc.errors(include_url=False):
        msg = err["msg"]
        if msg.startswith("Value error, "):
            msg = msg[len("Value error, "):]
        line = f"  {_loc(err['loc'])}: {msg}"
        if err["type"] not in ("value_error", "missing") and "input" in err:
            shown = repr(err["input"])
            if len(shown) > 60:
                shown = shown[:57] + "..."
            line += f" (got {shown})"
        hint = FIELD_HINTS.get(err["loc"][0]) if err["loc"] else None
        if err["type"] not in ("value_error", "missing", "extra_forbidden") and hint:
            line += f"; {hint}"
        if err["type"] == "extra_forbidden":
            line += "; remove it or check its spelling (markovmix schema lists the fields)"
        elif err["type"] == "missing":
            line += "; add this field (markovmix schema lists the fields)"
        lines.append(line)
    return "\n".join(lines)
