"""What an effect is to discovery: its parameters, its roles, and its words.

An :class:`Effect` is one physical change to the nominal drive model (a spring in
the chain, a lag in the torque channel, a load turning with the wheel).  The
engine's passes never ask for an effect by name: they ask what it is (a spring,
a scale on the whole rigid response, a lag in the torque channel), what it
needs, what it is confusable with, and whether it is worth trying on this
recording, and the effect answers.  Each built-in effect is one module beside
this one; a lab adds its own through the ``ergorig.effects`` entry-point group
(docs/discovery.md, "Adding an effect").

The physics an effect adds to the simulation is either one of the drive's own
plants (the spring, the one-way clutch and the free play live in
:mod:`pipeline.models`, :mod:`pipeline.freewheel` and :mod:`pipeline.backlash`,
shared with the simulator), or a load at the crank (:meth:`Effect.load`), which is
how an effect from outside the library changes the model.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import TYPE_CHECKING, ClassVar

import numpy as np

if TYPE_CHECKING:
    from pipeline.discovery.data import CycleBatch
    from pipeline.discovery.fitting import Fit
    from pipeline.discovery.models import Spec


@dataclass(frozen=True)
class Param:
    """A fitted parameter: physical units, bounds, optionally fitted in its log, and
    the starts of the coarse grid.  ``torque_scaled``: the parameter is a torque or
    turns a torque into motion, so a dynamometer gain g scales it (the model with
    τ/g and the parameter × g gives the same motion)."""

    name: str
    lo: float
    hi: float
    log: bool = False
    start: tuple[float, ...] = ()
    torque_scaled: bool = False


def fmt(v: float, se: float | None, unit: str, digits: int = 0) -> str:
    """A value with its standard error and unit, for an effect's evidence."""
    if se is not None and math.isfinite(se) and se > 0:
        return f"{v:.{digits}f} ± {se:.{digits}f} {unit}"
    return f"{v:.{digits}f} {unit}"


class Effect:
    """One candidate effect.  Subclasses set :attr:`name` and :meth:`params`, and the
    roles and hooks that apply; every default is "not that kind of effect"."""

    #: Its name in reports, the JSON and ``--demo-effect``.
    name: ClassVar[str]
    #: The chain's spring (K_Eff and its damping ratio ζ).
    spring: ClassVar[bool] = False
    #: A plant stepped sample by sample, through whose engagements a spring behind it
    #: rings (its cost has a basin per ringing phase: more starts are refined).
    stepper: ClassVar[bool] = False
    #: A one-way clutch: a chain behind it rings at its mode after each engagement.
    clutch: ClassVar[bool] = False
    #: Free play in the spring: a dead zone the crank side crosses on each reversal.
    free_play: ClassVar[bool] = False
    #: A scale on the whole rigid response: ``"plant"`` (an inertia) or ``"sensor"`` (a
    #: dynamometer gain).  On a rigid model the two are the same recording.
    scale: ClassVar[str | None] = None
    #: Its scale parameter and, for its profile, what it is in words.
    scale_param: ClassVar[str] = ""
    direction_words: ClassVar[str] = ""
    #: A lag in the torque channel: its parameter (a delay's, a cut-off's).
    lag: ClassVar[str | None] = None
    #: Modelled on the simulated angle, not on the torque (a low-pass undone there).
    filters_angle: ClassVar[bool] = False
    #: The one-term variants a resistance's terms may be (its kind), by parameter.
    variants: ClassVar[dict[str, str]] = {}
    #: The effect it sits in (free play is play in a spring), fitted with it.
    needs: ClassVar[str | None] = None
    #: The effect it is confusable with: the two fit alike on some recordings, and the
    #: engine weighs each against the other and names the experiment that parts them.
    confusable: ClassVar[str | None] = None
    #: Effects that cannot be in one model with it.
    excludes: ClassVar[tuple[str, ...]] = ()
    #: Tried only in a step where this effect helps, started from it (a low-pass after a
    #: delay), or beside it once it is in the model.
    after: ClassVar[str | None] = None
    #: Its parameter and the end of its range where it is no effect (a rigid chain, no
    #: delay): a trial that sends it there says it stood in for the trial's effect.
    absent_at: ClassVar[tuple[str, str] | None] = None
    #: Pinned at a bound in these parameters, it is refitted beside each effect with
    #: the role ``relieved_by`` names (a compliance's damping takes up a lag).
    relief: ClassVar[tuple[str, ...]] = ()
    relieved_by: ClassVar[str | None] = None
    #: Its detection limit when absent: the parameter, the probe size, and how the
    #: limit scales ("share" of the nominal, "size", or "inverse"); limits are listed in
    #: ``probe_rank`` order.
    probe: ClassVar[tuple[str, float, str] | None] = None
    probe_rank: ClassVar[int] = 0
    #: Its signature is a non-synchronous line in the mismatch: an effect that takes
    #: the line away earns its place short of the 20 % cut.
    line_signature: ClassVar[bool] = False
    #: The mismatch follows its prediction only weakly (a resistance's is a cycle-mean
    #: balance, not a shape): its slope is judged by its z alone.
    weak_follow: ClassVar[bool] = False
    #: ``nominal`` keys its :meth:`gate` may set for :meth:`params` to start from.
    hints: ClassVar[tuple[str, ...]] = ()

    def params(self, nominal: dict[str, float]) -> list[Param]:
        raise NotImplementedError

    # -- judging ----------------------------------------------------------------
    def gate(self, current: Fit, b: CycleBatch) -> dict[str, float] | None:
        """Whether it is worth trying on this step: ``None`` if not, else the hints
        (``nominal`` keys, :attr:`hints`) to start from, ``{}`` for none."""
        return {}

    def plausible(self, f: Fit, b: CycleBatch, debiased: bool) -> tuple[bool, str]:
        """Whether its fitted values in ``f`` are physical (besides pinned bounds)."""
        return True, ""

    def scale_of(self, spec: Spec) -> float:
        """The scale a scale effect puts on the rigid response."""
        raise NotImplementedError(self.name)

    # -- simulation -------------------------------------------------------------
    def load(self, spec: Spec, b: CycleBatch, R: np.ndarray) -> np.ndarray | None:
        """The resistance at the crank with this effect's load added (N·m, ``R`` per
        cycle ``(C,)`` or per sample ``(C, L)``), or ``None`` if it adds none."""
        return None

    # -- words --------------------------------------------------------------------
    def describe(self, f: Fit, b: CycleBatch) -> tuple[dict[str, float], str]:
        """Its parameters as reported (``params``) and the evidence, in words."""
        return {p.name: f.spec.value(p.name) for p in self.params(f.spec.nominal)}, ""

    def undetermined(self, f: Fit) -> list[str]:
        """Reported parameters that the recording leaves undetermined."""
        return []

    def limit_words(self, x: float) -> str:
        """Its detection limit ``x`` in words ("a … under …")."""
        return f"{self.name.replace('_', ' ')} under {x:g}"

    def said(self, spec: Spec) -> str:
        """A lag effect as fitted in ``spec``, in words ("a 5.0 ms delay")."""
        return self.name.replace("_", " ")

    def __repr__(self) -> str:
        return f"<effect {self.name}>"

