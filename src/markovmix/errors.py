"""Every error markovmix raises on purpose, and how problems are shown to a user.

All derive from :class:`MarkovmixError` and are importable from ``markovmix``:

- :class:`SceneLoadError`: a scene source could not be read;
- :class:`PhysicalSceneError`: a physical scene cannot be discretised as asked;
- :class:`ValidityError`: a transition probability left [0, 1] during a run;
- :class:`ResourceError`: a run or an output would not fit in memory or in floating point;
- :class:`ContinuousSolveError`: the ODE solver of the continuous-time model failed;
- :class:`SteadyStateError`: the steady state could not be found;
- :class:`DataError`: a measurement file is missing, unreadable or does not fit the scene;
- :class:`FitError`: a fit cannot be set up or run;
- :class:`PlottingUnavailable`: a figure was asked for where matplotlib is not installed.

An invalid scene raises pydantic's ``ValidationError``, listing every problem;
:func:`format_validation_error` turns it into the lines the command line prints.
"""

from __future__ import annotations

from pydantic import ValidationError


class MarkovmixError(Exception):
    """Base class of the errors markovmix raises deliberately."""


class SceneLoadError(MarkovmixError):
    """A scene source could not be read: missing file, directory, not JSON."""


class ResourceError(MarkovmixError):
    """A run or an output would need more memory (or a larger number) than there is."""


#: At most this many problems are listed in one error message; the rest are counted.
MAX_PROBLEMS = 20
#: A single problem is cut to this many characters (a value may be shown in it).
MAX_PROBLEM_CHARS = 500
#: A line of an error listing (one field's problems, joined) is cut to this many characters.
MAX_LINE_CHARS = 4000


def shorten(text: str, limit: int = MAX_PROBLEM_CHARS) -> str:
    """``text`` cut to ``limit`` characters, saying how much was left out."""
    if len(text) <= limit:
        return text
    return f"{text[:limit]}... ({len(text) - limit} more characters)"


def cap_problems(
    problems: list[str], total: int | None = None, limit: int = MAX_PROBLEMS
) -> list[str]:
    """The first ``limit`` problems (each shortened) and a line counting the rest.

    ``total`` is the number of problems found when the caller stopped collecting the
    texts early (it still counts them, so that the count is exact).
    """
    total = len(problems) if total is None else total
    shown = [shorten(p) for p in problems[:limit]]
    if total > len(shown):
        shown.append(f"... and {total - len(shown)} more")
    return shown


class ValidityError(MarkovmixError):
    """A transition probability left [0, 1] during a run.

    Attributes give where: ``transition`` (1-based: the transition being
    computed), ``cell`` (0-based from the top), ``component`` (index), ``value``
    (the offending probability or volume), ``batch`` (index in a batch run) and
    ``column`` (0-based from the feed end, in a grid).
    """

    def __init__(
        self,
        message: str,
        *,
        transition: int,
        cell: int,
        component: int | None,
        value: float,
        batch: int = 0,
        column: int = 0,
    ) -> None:
        super().__init__(message)
        self.transition = transition
        self.cell = cell
        self.column = column
        self.component = component
        self.value = value
        self.batch = batch


#: The tags of the discriminated unions of scene fields (a state for every column alike or
#: one per column): pydantic puts them in an error's location, a user never wrote them.
UNION_TAGS = frozenset({"levels", "grid", "all", "each"})


def _loc(loc: tuple) -> str:
    out = ""
    for i, part in enumerate(loc):
        if i == 1 and part in UNION_TAGS:
            continue
        out += f"[{part}]" if isinstance(part, int) else (f".{part}" if out else str(part))
    return out or "(scene)"


#: The fix to suggest when pydantic's own type or range check fails on a scene field
#: (the physics checks in markovmix.scene.spec carry their own fix in their message).
FIELD_HINTS = {
    "dispersion": "d is the probability of a move to each neighbouring cell: give a number "
    "with 0 <= d <= 0.5 (in physical units, a smaller dt lowers d = D dt/dx^2)",
    "steps": "give a whole number of transitions, 0 <= steps <= 100000000",
    "segregation_rates": "give an N x N list of lists of numbers in [0, 1]",
    "initial_state": "give N rows (components) of m numbers (cells from the top) in [0, 1]",
    "transition_duration": "give a positive, finite duration of one transition (or leave it out)",
    "components": 'give a list of objects such as {"name": "fine"}',
}


class Problems:
    """Collects problem texts, keeping only the first :data:`MAX_PROBLEMS` but counting all,
    so that a huge bad input costs time linear in its size and a message of bounded size."""

    def __init__(self) -> None:
        self.texts: list[str] = []
        self.count = 0

    def add(self, text: str) -> None:
        self.count += 1
        if len(self.texts) < MAX_PROBLEMS:
            self.texts.append(text)

    def __bool__(self) -> bool:
        return self.count > 0

    def capped(self) -> list[str]:
        """The texts kept, each shortened, and ``... and K more`` for the rest."""
        return cap_problems(self.texts, self.count)


def format_validation_error(exc: ValidationError, label: str = "scene") -> str:
    """One line per problem: ``label: field: message (got value)``.

    At most :data:`MAX_PROBLEMS` problems are listed, each line at most
    :data:`MAX_LINE_CHARS` long, then a count of the rest: a huge malformed
    file must not produce a message larger than itself.
    """
    count = exc.error_count()
    lines = [f"{label}: {count} problem(s):"]
    for err in exc.errors(include_url=False)[:MAX_PROBLEMS]:
        msg = err["msg"]
        if msg.startswith("Value error, "):
            msg = msg[len("Value error, ") :]
        line = f"  {_loc(err['loc'])}: {msg}"
        if err["type"] not in ("value_error", "missing") and "input" in err:
            shown = repr(err["input"])
            if len(shown) > 60:
                shown = shown[:57] + "..."
            line += f" (got {shown})"
        loc = err["loc"]
        # loc[0] is a field name, or a list index (an int) when the input is a list
        hint = FIELD_HINTS.get(loc[0]) if loc and isinstance(loc[0], str) else None
        if err["type"] not in ("value_error", "missing", "extra_forbidden") and hint:
            line += f"; {hint}"
        if err["type"] == "extra_forbidden":
            line += "; remove it or check its spelling (markovmix schema lists the fields)"
        elif err["type"] == "missing":
            line += "; add this field (markovmix schema lists the fields)"
        lines.append(shorten(line, MAX_LINE_CHARS))
    if count > MAX_PROBLEMS:
        lines.append(f"  ... and {count - MAX_PROBLEMS} more")
    return "\n".join(lines)


class FitError(MarkovmixError):
    """A fit cannot be set up or run: unknown parameter, bad bounds, too few points."""


class PhysicalSceneError(MarkovmixError):
    """A physical scene cannot be discretised as asked (e.g. ``dt`` too large for ``m``)."""


class ContinuousSolveError(MarkovmixError):
    """The ODE solver failed (its status and message are in the error text)."""


class SteadyStateError(MarkovmixError):
    """The steady state could not be found (or is not defined by the scene alone)."""


class DataError(MarkovmixError):
    """A measurement file is missing, unreadable or does not fit the scene."""


class PlottingUnavailable(MarkovmixError):
    """matplotlib is not installed; the message says how to install it."""
