"""Phoebus panels: every PV a widget references exists on the running daemon or IOC,
with the type the widget needs and write access where the widget writes."""

from __future__ import annotations

import queue
import re
import threading
import xml.etree.ElementTree as ET
from dataclasses import dataclass
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PANELS = sorted((ROOT / "config" / "phoebus").glob("*.bob"))
NUMERIC = {"double", "float", "long", "int", "short"}

pytestmark = pytest.mark.timeout(180)


@dataclass(frozen=True)
class Use:
    """One reference to a PV: panel, widget type and name, what the widget needs."""

    panel: str
    widget: str
    name: str
    pv: str
    kinds: frozenset[str]  # acceptable kinds: numeric, enum, string, text, waveform
    writes: bool
    value: str = ""  # the value a write_pv action writes


def _expand(text: str, macros: dict[str, str]) -> str:
    return re.sub(r"\$\((\w+)\)", lambda m: macros[m.group(1)], text.strip())


def panel_uses(path: Path) -> list[Use]:
    """Every PV reference of a ``.bob`` file, macros expanded from the display's ``<macros>``."""
    root = ET.parse(path).getroot()
    assert root.tag == "display" and root.get("version") == "2.0.0", path
    macros = {m.tag: (m.text or "") for m in root.find("macros") or []}
    uses: list[Use] = []
    for w in root.iter("widget"):
        kind, name = w.get("type"), w.findtext("name", "")

        def add(pv: str, kinds: set[str], writes: bool, value: str = "", kind: str = kind, name: str = name) -> None:
            uses.append(Use(path.name, kind, name, _expand(pv, macros), frozenset(kinds), writes, value))

        pv = w.findtext("pv_name", "").strip()
        text_format = w.findtext("format", "")
        if kind == "textupdate":
            add(pv, {"text", "string"} if text_format == "6" else {"numeric", "enum", "string"}, False)
        elif kind == "textentry":
            add(pv, {"text", "string"} if text_format == "6" else {"numeric", "waveform"}, True)
        elif kind == "combo":
            add(pv, {"enum"}, True)
        elif kind in ("led", "progressbar"):
            add(pv, {"numeric", "enum"} if kind == "led" else {"numeric"}, False)
        elif pv:
            raise AssertionError(f"{path.name}: widget {name!r} of type {kind} has a PV the test does not know")
        for action in w.iter("action"):
            if action.get("type") == "write_pv":
                add(action.findtext("pv_name", ""), {"numeric", "enum", "string"}, True,
                    action.findtext("value", "").strip())
        for trace in w.iter("trace"):
            for tag in ("x_pv", "y_pv"):
                if trace.findtext(tag, "").strip():
                    add(trace.findtext(tag), {"waveform"}, False)
    return uses


def kind_of(pv) -> str:
    """numeric, enum, string (40 characters), text (a long string: char waveform) or waveform (numeric array)."""
    base = pv.type.replace("time_", "").replace("ctrl_", "")
    if base in ("enum", "string"):
        return base
    if base == "char" and pv.nelm > 1:
        return "text"
    if base in NUMERIC or base == "char":
        return "waveform" if pv.nelm > 1 else "numeric"
    return base


def test_panels_are_displays_with_the_required_widgets():
    names = {p.name for p in PANELS}
    assert {"tuner_main.bob", "tuner_history.bob", "tuner_ga_front.bob"} <= names
    uses = {p.name: panel_uses(p) for p in PANELS}
    main = uses["tuner_main.bob"]
    buttons = {u.value for u in main if u.widget == "action_button" and u.pv == "TUNER:CMD"}
    from tuner.daemon.core import Command

    assert buttons == {c.name for c in Command}
    assert any(u.widget == "combo" and u.pv == "TUNER:ALGO" for u in main)
    traces = {(u.panel, u.pv) for us in uses.values() for u in us if u.widget == "xyplot"}
    assert {("tuner_history.bob", "TUNER:HIST:N"), ("tuner_history.bob", "TUNER:HIST:SIGY"),
            ("tuner_ga_front.bob", "TUNER:GA:FRONT:ORBIT"), ("tuner_ga_front.bob", "TUNER:GA:FRONT:SIGY")} <= traces


def test_main_panel_writes_every_writable_control_pv():
    from caproto import AccessRights

    from tuner.daemon.control import ControlServer
    from tuner.daemon.settings import daemon_settings

    server = ControlServer(daemon_settings(None), queue.Queue(), threading.Event(), lambda path: 0)
    writable = {name for name, channel in server.pvdb.items()
                if AccessRights.WRITE in channel.check_access("localhost", "operator")}
    written = {u.pv for u in panel_uses(ROOT / "config" / "phoebus" / "tuner_main.bob") if u.writes}
    assert writable == written


def test_every_panel_pv_exists_with_the_widget_type_and_access(daemon_factory):
    import epics

    daemon_factory()
    uses = [u for p in PANELS for u in panel_uses(p)]
    pvs = {name: epics.PV(name, auto_monitor=False) for name in {u.pv for u in uses}}
    problems = []
    for name, pv in pvs.items():
        if not pv.wait_for_connection(timeout=10):
            problems.append(f"{name}: does not connect (used by {[u.name for u in uses if u.pv == name]})")
    for u in uses:
        pv = pvs[u.pv]
        if not pv.connected:
            continue
        where = f"{u.panel} {u.widget} {u.name!r} -> {u.pv}"
        kind = kind_of(pv)
        if kind not in u.kinds:
            problems.append(f"{where}: PV is {kind} ({pv.type}, {pv.nelm} elements), widget needs {sorted(u.kinds)}")
        if u.writes and not pv.write_access:
            problems.append(f"{where}: widget writes but the PV is read-only")
        if u.value and kind == "enum" and u.value not in pv.enum_strs:
            problems.append(f"{where}: writes {u.value!r}, not one of {pv.enum_strs}")
    for pv in pvs.values():
        pv.disconnect()
    assert not problems, "\n".join(problems)


def test_pv_reference_documents_every_control_pv():
    from tuner.daemon.control import ControlServer
    from tuner.daemon.settings import daemon_settings

    server = ControlServer(daemon_settings(None), queue.Queue(), threading.Event(), lambda path: 0)
    text = (ROOT / "docs" / "pvs.md").read_text()
    assert [name for name in server.pvdb if f"`{name}`" not in text] == []
