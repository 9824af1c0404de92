"""The tuner's panels: main control, beam size per evaluation, GA front.

This module is the one description both display managers are generated from
(``tuner panel --generate config`` writes ``config/phoebus/*.bob`` and
``config/pydm/*.ui``).  The daemon's PVs and their labels come from the PV schema
(:mod:`tuner.daemon.pv_schema`): a run parameter added there appears in :data:`PARAMETERS`;
a readback of the run is one more line in :data:`PROGRESS`, a machine readback in
:data:`MACHINE`; the layout makes room for it.
"""

from __future__ import annotations

import os
from dataclasses import dataclass, replace

from tuner.daemon.core import Command
from tuner.daemon.pv_schema import ENUM, PROGRESS_PVS, PV, STATUS, TEXT, label, parameters
from tuner.daemon.settings import defaults
from tuner.panels.model import Bar, Box, Button, Choice, Entry, Label, Lamp, Panel, Plot, Readback, Trace, Widget
from tuner.panels.text import text_width


def _machine_names() -> tuple[str, str, str]:
    """The packaged configuration's VBSM and beam-current PV names split after the prefix they share (up to
    its last ``:``): the ``M`` macro's default, then the rest of each name."""
    machine = defaults()["machine"]
    vbsm, current = machine["vbsm"], machine["beam_current"]
    shared = os.path.commonprefix([vbsm, current])
    prefix = shared[: shared.rfind(":") + 1]
    return prefix, vbsm[len(prefix):], current[len(prefix):]


_MACHINE_PREFIX, _VBSM, _CURRENT = _machine_names()
#: Default macros, from the packaged configuration: P = the daemon's PV prefix, M = the machine's.
MACROS = {"P": defaults()["prefix"], "M": _MACHINE_PREFIX}
#: Row pitch and field height [pixels].
ROW, HEIGHT = 27, 22
#: Height of a long message (three lines) [pixels].
TEXT_HEIGHT = 60


@dataclass(frozen=True)
class Field:
    """A PV shown as label and value: PV suffix, label, long text (a char waveform), an enum's states
    (``choice``, entered from a drop-down), a value too long for half a row (``wide``; long texts are), macro
    of the prefix, tooltip."""

    suffix: str
    label: str
    text: bool = False
    choice: bool = False
    wide: bool = False
    macro: str = "P"
    tooltip: str = ""

    @property
    def pv(self) -> str:
        return f"$({self.macro}){self.suffix}"


#: Hints shown over a parameter's entry field.
TOOLTIPS = {"CHAIN": "stages separated by commas, e.g. SCAN,RCDS", "ORBIT:TARGET": "one value per BPM, separated by spaces",
            "BO:PRIOR": "MODEL: BO starts from the bowl of the model's beam-size curvature; NONE: BO without it"}

#: Run parameters (written by the operator, frozen while a run is active): the schema's, in its panel order.
PARAMETERS: tuple[Field, ...] = tuple(
    Field(p.suffix, p.label, text=isinstance(p, PV) and p.kind == TEXT, choice=isinstance(p, PV) and p.kind == ENUM,
          tooltip=TOOLTIPS.get(p.suffix, ""))
    for p in parameters(defaults()["machine"]))


def _progress(suffix: str, wide: bool = False) -> Field:
    """A readback of the run with the schema's label; a text PV takes a row of its own."""
    entry = next(e for e in PROGRESS_PVS + STATUS if e.suffix == suffix)
    return Field(suffix, entry.label, text=entry.kind == TEXT, wide=wide)


#: Readbacks of the current run, two to a row (a wide one takes a row of its own).
PROGRESS: tuple[Field, ...] = (
    *(_progress(s) for s in ("NEVAL", "NPLAN", "STAGE", "ELAPSED", "FAULTS", "INITIAL", "BEST", "FINAL", "GA:GEN",
                             "GA:EPS")),
    _progress("RUNID", wide=True), _progress("ARCHIVE"),
)

#: Machine readbacks (read only).
MACHINE: tuple[Field, ...] = (
    Field(_VBSM, "VBSM beam size", macro="M"),
    Field(_CURRENT, "Beam current", macro="M"),
)

#: Operator commands: button text and tooltip, in the order of the buttons.
COMMANDS: dict[str, tuple[str, str]] = {
    "START": ("Start", "start a run with the parameters below"),
    "PAUSE": ("Pause", "hold the magnets where they are"),
    "RESUME": ("Resume", "continue a paused run"),
    "ABORT": ("Abort", "stop now; restore the initial setpoints (default)"),
    "RESTORE": ("Restore", "put back the initial setpoints of the run"),
    "APPLY_BEST": ("Apply best", "write the best setting found"),
    "DISCARD": ("Discard", "close the archive of an unfinished (crashed) run without moving the magnets"),
}
#: Command buttons in a row (run control on the first, settings on the second).
BUTTONS_PER_ROW = 4

HISTORY = Trace("beam size", y="$(P)HIST:SIGY", x="$(P)HIST:N", style="line", color=(0, 0, 255))
FRONT = Trace("front", y="$(P)GA:FRONT:SIGY", x="$(P)GA:FRONT:ORBIT", style="points", color=(200, 0, 0))
KNOBS = Trace("knobs", y="$(P)KNOBS", style="bars", color=(0, 128, 0))


def _history_plot(box: Box) -> Plot:
    return Plot("Beam size history", box, title="Beam size per evaluation", x_title="evaluation",
                y_title="beam size (um)", traces=(HISTORY,))


def _pair(f: Field, x: int, y: int, label_width: int, value_width: int, entry: bool = False) -> list[Widget]:
    """A field's label and its value widget, side by side."""
    kind = (Choice if f.choice else Entry) if entry else Readback
    value = kind(f.suffix, Box(x + label_width + 5, y, value_width, HEIGHT), f.tooltip, pv=f.pv, text=f.text)
    return [Label(f"{f.suffix} label", Box(x, y, label_width, HEIGHT), text=f.label), value]


def _label_width(fields: tuple[Field, ...]) -> int:
    """The width of a column of these fields' labels: the widest label's text."""
    return max(text_width(f.label) for f in fields)


def _grid(fields: tuple[Field, ...], x: int, y: int, width: int) -> tuple[list[Widget], int]:
    """Readbacks two to a row in ``width`` pixels from (x, y); returns the widgets and the next free y."""
    column = width // 2
    label_width = _label_width(fields)
    value_width = column - label_width - 15
    widgets: list[Widget] = []
    slot = 0
    for f in fields:
        if f.text or f.wide:
            if slot:
                y, slot = y + ROW, 0
            widgets += _pair(f, x, y, label_width, width - label_width - 5)
            y += ROW
            continue
        widgets += _pair(f, x + slot * column, y, label_width, value_width)
        slot = 1 - slot
        if not slot:
            y += ROW
    return widgets, y + (ROW if slot else 0)


def _heading(name: str, text: str, x: int, y: int, width: int) -> Label:
    return Label(name, Box(x, y, max(width, text_width(text, bold=True)), HEIGHT), text=text, heading=True)


def _title(text: str) -> Label:
    return Label("Title", Box(20, 10, text_width(text, bold=True), 28), text=text, heading=True)


def _text(name: str, text: str, x: int, y: int) -> Label:
    """A label as wide as its text."""
    return Label(name, Box(x, y, text_width(text), HEIGHT), text=text)


def main_panel() -> Panel:
    """Algorithm, state, commands, message and knob source, run parameters (left); progress,
    history plot and machine readbacks (right)."""
    if set(COMMANDS) != {c.name for c in Command}:
        raise ValueError(f"COMMANDS {sorted(COMMANDS)} do not match the daemon's {[c.name for c in Command]}")
    left, width = 20, 590
    algorithm_label = _text("Algorithm label", label("ALGO"), left, 50)
    algorithm = Choice("Algorithm", Box(algorithm_label.box.right, 48, 110, 24), "algorithm of the next run",
                       pv="$(P)ALGO")
    state_label = _text("State label", label("STATE"), algorithm.box.right + 10, 50)
    state = Readback("State", Box(state_label.box.right, 50, 105, HEIGHT), pv="$(P)STATE")
    lamp = Lamp("Faults LED", Box(state.box.right + 5, 50, 22, 22), "lit when this run has had faults (see Faults)",
                pv="$(P)FAULTS")
    heartbeat_label = _text("Heartbeat label", label("HEARTBEAT"), lamp.box.right + 10, 50)
    heartbeat = Readback("Heartbeat", Box(heartbeat_label.box.right, 50, left + width - heartbeat_label.box.right,
                                          HEIGHT), "counts up while the daemon is alive", pv="$(P)HEARTBEAT")
    w: list[Widget] = [_title("Online tuner: RCDS and GA along Hessian knobs"), algorithm_label, algorithm,
                       state_label, state, lamp, heartbeat_label, heartbeat]
    pitch = (width + 8) // BUTTONS_PER_ROW
    for i, c in enumerate(Command):
        text, tip = COMMANDS[c.name]
        row, column = divmod(i, BUTTONS_PER_ROW)
        w.append(Button(f"{text} button", Box(left + column * pitch, 85 + row * 38, pitch - 8, 30), tip,
                        pv="$(P)CMD", value=c.name, index=i, text=text))
    y = 85 + 38 * (1 + (len(COMMANDS) - 1) // BUTTONS_PER_ROW)
    w += [
        _text("Message label", label("MSG"), left, y + 2),
        Readback("Message", Box(left, y + 24, width, TEXT_HEIGHT), pv="$(P)MSG", text=True),
        _text("Knobs label", label("KNOBSRC"), left, y + 30 + TEXT_HEIGHT),
        Readback("Knob source", Box(left, y + 52 + TEXT_HEIGHT, width, TEXT_HEIGHT), pv="$(P)KNOBSRC", text=True),
    ]
    y += 60 + 2 * TEXT_HEIGHT
    w.append(_heading("Parameters", "Run parameters (frozen while a run is active)", left, y, width))
    y += ROW
    label_width = _label_width(PARAMETERS)
    for f in PARAMETERS:
        w += _pair(f, left, y, label_width, width - label_width - 5 if f.text else 160, entry=True)
        y += ROW
    left_bottom = y - ROW + HEIGHT

    right, width = 640, 580
    w += [
        _heading("Progress", "Progress", right, 50, width),
        Bar("Percent bar", Box(right, 50 + ROW, width - 120, HEIGHT), pv="$(P)PERCENT", low=0.0, high=100.0),
        Readback("Percent", Box(right + width - 110, 50 + ROW, 110, HEIGHT), pv="$(P)PERCENT"),
    ]
    grid, y = _grid(PROGRESS, right, 50 + 2 * ROW + 3, width)
    w += grid
    w.append(_heading("Machine", "Machine (read only)", right, y + 5, width))
    grid, y = _grid(MACHINE, right, y + 5 + ROW, width)
    w += grid
    w.append(_history_plot(Box(right, y + 5, width, max(250, left_bottom - y - 5))))
    return Panel("tuner_main", "Tuner: main control",
                 "Main control of the tuning daemon: algorithm, commands, run parameters, state, message, progress, "
                 "beam size history. Macros: P = daemon prefix, M = machine prefix.", dict(MACROS), tuple(w))


def _readout_row(fields: tuple[tuple[str, str, str, int], ...], y: int) -> list[Widget]:
    """(name, label, PV, value width) readouts left to right, 20 pixels apart, each label as wide as its text."""
    widgets: list[Widget] = []
    x = 20
    for name, text, pv, value_width in fields:
        label = _text(f"{name} label", text, x, y)
        widgets += [label, Readback(name, Box(label.box.right, y, value_width, HEIGHT), pv=pv)]
        x = label.box.right + value_width + 20
    return widgets


def history_panel() -> Panel:
    """Beam size of every evaluation of the run, and the knob values last set."""
    w: list[Widget] = [_title("Beam size per evaluation")]
    w += _readout_row((("Best", "Best", "$(P)BEST", 120), ("Initial", "Initial", "$(P)INITIAL", 120),
                       ("Evals", "Evaluations", "$(P)NEVAL", 80)), 45)
    w += [_history_plot(Box(20, 80, 700, 420)),
          Plot("Knob values", Box(20, 510, 700, 250), title="Current knob values", x_title="knob index",
               y_title="amplitude (knob units)", traces=(KNOBS,))]
    return Panel("tuner_history", "Tuner: beam size per evaluation",
                 "Beam size of every evaluation of the current run (HIST:N against HIST:SIGY) and the knob values "
                 "last set.", dict(MACROS), tuple(w))


def ga_panel() -> Panel:
    """The SPEA2 archive's non-dominated front."""
    w: list[Widget] = [_title("GA: Pareto front (beam size against orbit)")]
    w += _readout_row((("Generation", "Generation", "$(P)GA:GEN", 70), ("Epsilon", "Epsilon indicator", "$(P)GA:EPS", 90),
                       ("State", "State", "$(P)STATE", 110)), 45)
    w.append(Plot("GA front", Box(20, 80, 700, 480), title="Current non-dominated front",
                  x_title="orbit objective (mm^2)", y_title="beam size (um)", traces=(FRONT,)))
    return Panel("tuner_ga_front", "Tuner: GA front",
                 "The SPEA2 archive's non-dominated front: orbit objective (GA:FRONT:ORBIT) against beam size "
                 "(GA:FRONT:SIGY).", dict(MACROS), tuple(w))


def over_pva(panel: Panel) -> Panel:
    """The panel with the daemon's PVs (``$(P)...``) named ``pva://$(P)...``: the Phoebus variant that
    reaches the daemon over pvAccess; the machine's PVs keep Phoebus' default protocol."""
    def pva(pv: str) -> str:
        return f"pva://{pv}" if pv.startswith("$(P)") else pv

    def widget(w: Widget) -> Widget:
        if isinstance(w, Plot):
            return replace(w, traces=tuple(replace(t, x=pva(t.x), y=pva(t.y)) for t in w.traces))
        return replace(w, pv=pva(w.pv)) if isinstance(w, (Readback, Button)) else w

    return Panel(panel.stem, f"{panel.title} (pvAccess)", f"{panel.comment} The daemon's PVs over pvAccess (pva://).",
                 dict(panel.macros), tuple(widget(w) for w in panel.widgets))


#: The panels by the name ``tuner panel --which`` takes.
PANELS = {"main": main_panel, "history": history_panel, "ga": ga_panel}

