"""The shape every result shares, and the vocabulary of optima.

Every result of markovmix (a run of the chain, of the continuous-time model, a steady
state, a fit, a study of many scenes) derives from :class:`ResultBase` and has:

- ``scene_name`` and ``components``: what was answered, by name;
- ``time`` (array, in ``time_unit``) or ``None`` where the answer has no time axis (a
  steady state, a chain scene without a transition duration: its rows are transitions);
- ``states`` (array ``(T, N, m)``, the stored states at ``time``) or ``None`` when none
  were stored, and ``final_state`` (array ``(N, m)``) or ``None``;
- ``status`` and ``message``: ``"ok"`` when the answer is what was asked with nothing to
  fix; otherwise one of :data:`STATUSES`, and the message says what to do;
- ``notes``: what a user should know about how the answer was made;
- ``to_dict()`` (JSON-ready; the keys above under the names ``scene``, ``components``,
  ``status``, ``message``, ``notes``, then the result's own), ``summary()`` (a few lines
  for a human), and ``repr`` and ``_repr_html_`` for the terminal and the notebook.

Each kind adds only what is its own.

Optima, in one vocabulary across results:

- ``optimum``: ``{"mixture": k, "components": {name: k}}`` in **transitions**, on results
  of the chain: the first transition whose measure is within the noise floor of its best
  (:func:`markovmix.measures.observables.optimum_details`);
- ``optimum_time``: ``{"mixture": t, "components": {name: t}}`` in **time units**, on every
  result with a physical time axis (``None`` without one); a fit or a prediction adds an
  ``"interval"``;
- ``optimum_method``: how ``optimum_time`` was found: ``"transition"`` (the chain: the
  optimum transition times the transition duration, exact), ``"parabola"`` (the vertex of
  the parabola through the best output time and its two neighbours, for a solver whose
  output times are not its steps) or ``"smoothed"`` (the minimum of a smoothing spline
  through the sampled curve, for a fitted model).
"""

from __future__ import annotations

from typing import Any, ClassVar

import numpy as np

#: The statuses a result may have; ``ok`` means nothing needs fixing.
STATUSES = ("ok", "not settled", "not converged", "poor fit", "failed")

#: The ways an optimum time is found (``optimum_method``; module docstring).
OPTIMUM_METHODS = ("transition", "parabola", "smoothed")


class ResultBase:
    """The base of every result (module docstring).

    A subclass is a frozen dataclass that provides, as fields or properties,
    ``scene_name``, ``components``, ``notes``, ``time``, ``states``, ``final_state``,
    ``status`` and ``message``, and implements :meth:`_header`, :meth:`_lines` and
    :meth:`_own_dict`. Here they are only declared: a property on this class would stop a
    subclass from holding the same name as a dataclass field.
    """

    #: What kind of answer this is, as ``to_dict()["kind"]`` and the repr say.
    kind: ClassVar[str] = "result"

    scene_name: str
    components: tuple[str, ...]
    notes: tuple[str, ...]
    status: str
    message: str

    # -- what each kind provides -------------------------------------------------------

    def _header(self) -> str:
        """The first line of the summary: what was answered."""
        raise NotImplementedError

    def _lines(self) -> list[str]:
        """The summary's own lines, after the header (indented by two spaces)."""
        raise NotImplementedError

    def _own_dict(self) -> dict[str, Any]:
        """The keys of :meth:`to_dict` that only this kind has."""
        raise NotImplementedError

    # -- the shared shape --------------------------------------------------------------

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready dict: ``kind``, ``scene``, ``components``, ``status``, ``message``,
        then the result's own keys, then ``notes`` (when there are any)."""
        return self._compose(self._own_dict())

    def summary(self) -> str:
        """A few lines for a human: the header, the result's own lines, the status when it
        is not ``ok`` (with what to do) and the notes."""
        return self._summarize(self._lines())

    def _compose(self, own: dict[str, Any]) -> dict[str, Any]:
        """:meth:`to_dict` around ``own``, the result's own keys (for a kind whose
        ``to_dict`` takes options, such as the measure of a chain run)."""
        out: dict[str, Any] = {
            "kind": self.kind,
            "scene": self.scene_name,
            "components": list(self.components),
            "status": self.status,
            "message": self.message,
        }
        out.update(own)
        notes = out.pop("notes", None) or list(self.notes)
        if notes:
            out["notes"] = notes
        return out

    def _summarize(self, own: list[str]) -> str:
        """:meth:`summary` around ``own``, the result's own lines."""
        lines = [self._header(), *own]
        if self.status != "ok":
            lines.append(f"  status: {self.status}: {self.message}")
        lines.extend(f"  note: {n}" for n in self.notes)
        return "\n".join(lines)

    def __repr__(self) -> str:
        state = "" if self.status == "ok" else f", {self.status}"
        return f"<{type(self).__name__} {self._header()}{state}>"

    def _repr_html_(self) -> str:
        import html  # for notebooks only (its entity tables cost a start-up some ms)

        lines = self.summary().splitlines()
        head, rest = lines[0], lines[1:]
        body = "<br>".join(html.escape(x.strip()) for x in rest)
        return f"<p><b>{html.escape(head)}</b><br>{body}</p>"


def timed(values: dict[str, Any], dt: float | None) -> dict[str, Any] | None:
    """``{"mixture": k dt, "components": {name: k dt}}`` of optima in transitions
    (``None`` without a transition duration ``dt``)."""
    if dt is None:
        return None
    return {
        "mixture": float(values["mixture"]) * dt,
        "components": {n: float(k) * dt for n, k in values["components"].items()},
    }


def json_number(x: float) -> float | None:
    """``x`` as a JSON number, ``None`` where it is not finite (strict JSON has no NaN)."""
    return float(x) if np.isfinite(x) else None
