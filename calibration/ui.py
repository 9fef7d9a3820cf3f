"""The wizard's faces: a person at a terminal, and the review plot."""

from __future__ import annotations

import sys
from collections.abc import Callable
from pathlib import Path
from typing import Any

from calibration.wizard import HEADINGS, PlanPoint, Point, Result, format_value
from contract.errors import CalibrationError


class ConsoleOperator:
    """Prompts on the terminal; answers are typed in full or by their first letter
    (accept, redo, skip, quit; Enter takes the default).

    On a terminal the wait for steady state redraws one line in place.  When
    answers come from a pipe instead, the wizard says so before the first step,
    and the end of the input stops it cleanly (nothing written) rather than
    being taken for an answer."""

    def __init__(self, console: Any, ask: Callable[[str], str] | None = None,
                 act: Callable[[PlanPoint], int | None] | None = None,
                 interactive: bool | None = None):
        self.c = console
        # Prompts go where the console writes: stderr under --json, so stdout stays JSON.
        self.ask = ask or (lambda prompt: console_ask(console, prompt))
        self.act = act            # the virtual rig's operator, when there is no rig to touch
        self._last: tuple[str, float] | None = None
        self._line_open = False
        self.interactive = sys.stdin.isatty() if interactive is None else interactive
        if not self.interactive:
            self.c.print("note: standard input is not a terminal; answers are read from it "
                         "line by line, and if it ends before the last step the wizard stops "
                         "and writes nothing", highlight=False)

    def _input(self, prompt: str) -> str:
        self._close_line()
        try:
            return self.ask(prompt).strip().lower()
        except EOFError:
            raise CalibrationError("standard input ended before the wizard finished: nothing "
                                   "was written (run it at a terminal, or --scripted for "
                                   "an unattended virtual run)") from None

    def _close_line(self) -> None:
        if self._line_open:
            self.c.file.write("\n")
            self._line_open = False

    def instruct(self, step: int, total: int, text: str, point: PlanPoint) -> int | None:
        self.c.print(f"\n[bold]Step {step}/{total}[/]: {text}.")
        self._input("Press Enter when ready (Ctrl-C aborts, nothing is written) ")
        self._last = None
        return self.act(point) if self.act else None

    def progress(self, text: str, fraction: float) -> None:
        prev, self._last = self._last, (text, fraction)
        if prev == self._last:
            return
        bar = "#" * int(20 * min(max(fraction, 0.0), 1.0))
        line = f"  waiting for steady state [{bar:<20}] {text}"
        if self.c.is_terminal:
            # One line, redrawn in place (carriage return, clear to end of line).
            self.c.file.write("\r\x1b[2K" + line[: max(self.c.width - 1, 20)])
            self.c.file.flush()
            self._line_open = True
        elif prev is None or prev[1] != fraction:
            self.c.print(line, highlight=False)

    def _choose(self, prompt: str, choices: tuple[str, ...]) -> str:
        """One of ``choices``, typed in full or by its first letter; Enter takes the
        first.  Anything else is answered with what is accepted, and asked again."""
        while True:
            a = self._input(prompt) or choices[0]
            for c in choices:
                if a in (c, c[0]):
                    return c
            self.c.print(f"  {a!r} is not an answer here: type "
                         + ", ".join(f"{c} ({c[0]})" for c in choices)
                         + f", or Enter for {choices[0]}", highlight=False)

    def review_point(self, point: Point) -> str:
        self._close_line()
        self.c.print(f"  measured: {point.detail}", highlight=False)
        return self._choose("  accept, redo or quit? [accept] ", ("accept", "redo", "quit"))

    def problem(self, message: str, rider: bool = False) -> str:
        self._close_line()
        self.c.print(f"  [red]problem:[/] {message}")
        return self._choose("  redo this point, skip it, or quit? [redo] ",
                            ("redo", "skip", "quit"))

    def confirm_write(self, summary: str) -> bool:
        self._close_line()
        self.c.print(summary, highlight=False)
        return self._choose("Write the calibration file? yes or no [yes] ",
                            ("yes", "no")) == "yes"


class ScriptedOperator:
    """Unattended: the plan's steps are done by ``act`` (the virtual operator)."""

    def __init__(self, act: Callable[[PlanPoint], int | None], log: Callable[[str], None]):
        self.act, self.log = act, log
        self._step = 0
        self._redone: set[int] = set()

    def instruct(self, step: int, total: int, text: str, point: PlanPoint) -> int | None:
        self.log(f"step {step}/{total}: {text}")
        self._step = step
        return self.act(point)

    def progress(self, text: str, fraction: float) -> None:
        pass

    def review_point(self, point: Point) -> str:
        self.log(f"  {point.detail}")
        return "accept"

    def problem(self, message: str, rider: bool = False) -> str:
        # As the lab's engineer would: a point the pedalling spoiled is redone once,
        # as its message says; anything else (the rig, the wiring) stops the run.
        if rider and self._step not in self._redone:
            self._redone.add(self._step)
            self.log(f"  redo: {message}")
            return "redo"
        return "quit"

    def confirm_write(self, summary: str) -> bool:
        return True


def review_table(result: Result) -> Any:
    from rich.table import Table

    t = Table(title=f"{result.kind} calibration points")
    keys = list(result.points[0].values) if result.points else []
    for k in ["#", *keys]:
        t.add_column(HEADINGS.get(k, k), justify="right")
    res = result.fit.get("residuals_Nm")
    if res:
        t.add_column("residual (N·m)")
    for i, p in enumerate(result.points):
        row = [str(i + 1), *(format_value(k, p.values[k]) for k in keys)]
        if res:
            row.append(f"{res[i]:+.3f}")
        t.add_row(*row)
    return t


def plot(result: Result, out: Path) -> Path | None:
    """Fit and residuals (pot), torque against deflection (stiffness)."""
    if result.kind not in ("pot", "stiffness"):
        return None
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np

    from pipeline import potcurve

    out.parent.mkdir(parents=True, exist_ok=True)
    fig, (ax, bx) = plt.subplots(2, 1, figsize=(7, 7), height_ratios=[3, 1.3])
    if result.kind == "pot":
        f = result.fit
        V = np.array([p.values["pot_V"] for p in result.points])
        T = np.array([p.values["T_Eff_Nm"] for p in result.points])
        rpm = np.array([p.values["cadence_rpm"] for p in result.points])
        lo, hi = f["valid_range_V"]
        v = np.linspace(lo, hi, 200)
        # One colour and marker per cadence, in the fit, the points and the residuals:
        # hollow markers so that a 60 rpm point is not hidden under a 90 rpm one.
        groups = np.round(rpm / 5) * 5
        markers = "osD^v<>"
        # A form with no cadence term has one curve, drawn once; one with a
        # cadence term has one curve per cadence measured.
        by_cadence = potcurve.has_cadence_term(f["form"])
        if not by_cadence:
            ax.plot(v, potcurve.evaluate(f["form"], f["coefficients"], v, 0.0), color="k",
                    lw=1, label="fit (no cadence term)")
        for j, r in enumerate(sorted(set(groups))):
            col = f"C{j % 10}"      # matplotlib's default cycle: distinct on white
            w = r * 2 * np.pi / 60
            if by_cadence:
                ax.plot(v, potcurve.evaluate(f["form"], f["coefficients"], v, w), color=col,
                        label=f"fit at {r:.0f} rpm")
            m = groups == r
            mk = markers[j % len(markers)]
            ax.scatter(V[m], T[m], facecolors="none", edgecolors=[col], marker=mk, s=50,
                       zorder=3, label=f"points at {r:.0f} rpm")
            bx.scatter(V[m], np.asarray(f["residuals_Nm"])[m], facecolors="none",
                       edgecolors=[col], marker=mk, s=40, zorder=3)
        ax.set(xlabel="potentiometer (V)", ylabel="T_Eff (N·m)",
               title=f"{f['form']}: r² {f['r2']:.4f}, held-out error "
                     f"{f['validation_error_pct_fs']:.2f} % FS")
        bx.axhline(0, color="k", lw=0.5)
        bx.set(xlabel="potentiometer (V)", ylabel="residual (N·m)")
    else:
        f = result.fit
        d = np.degrees(f["deflection_rad"])
        T = np.array(f["torque_Nm"])
        ax.plot(d, T, "o-", label="measured (in order)")
        x = np.linspace(d.min(), d.max(), 50)
        K = f["K_Eff"]
        off = float(np.mean(T - K * np.radians(d)))
        ax.plot(x, K * np.radians(x) + off, label=f"K_Eff {K:.0f} N·m/rad")
        ax.set(xlabel="crank deflection (deg)", ylabel="crank torque (N·m)",
               title=f"locked wheel: r² {f['r2']:.4f}, hysteresis {f['hysteresis_Nm']:.2f} N·m")
        bx.axhline(0, color="k", lw=0.5)
        bx.stem(d, T - (K * np.radians(d) + off))
        bx.set(xlabel="crank deflection (deg)", ylabel="residual (N·m)")
    ax.legend()
    fig.tight_layout()
    fig.savefig(out, dpi=110)
    plt.close(fig)
    return out


def console_ask(console: Any, prompt: str) -> str:
    """A line from stdin, the prompt written on ``console``'s stream."""
    console.file.write(prompt)
    console.file.flush()
    line = sys.stdin.readline()
    if not line:
        raise EOFError
    return line
