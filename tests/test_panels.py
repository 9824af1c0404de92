"""Panels: the Phoebus and pydm files are the ones generated from the one description and show the
same PVs; every PV a widget references exists on the running daemon or IOC, with the type the widget
needs and write access where the widget writes."""

from __future__ import annotations

import json
import queue
import re
import threading
import xml.etree.ElementTree as ET
from dataclasses import dataclass
from pathlib import Path

import pytest

from tuner.panels.phoebus import to_bob
from tuner.panels.pydm_ui import to_ui
from tuner.panels.screens import PANELS as PANEL_DESCRIPTIONS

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


def ui_channels(path: Path, macros: dict[str, str]) -> dict[str, list[str]]:
    """PV names (macros expanded) of every pydm widget of a ``.ui`` file, by object name; plots list their curves."""
    def expand(address: str) -> str:
        return re.sub(r"\$\{(\w+)\}", lambda m: macros[m.group(1)], address.removeprefix("ca://"))

    found: dict[str, list[str]] = {}
    for w in ET.parse(path).getroot().iter("widget"):
        pvs = [expand(p.findtext("string")) for p in w.findall("property[@name='channel']")]
        for curve in w.findall("property[@name='curves']/stringlist/string"):
            spec = json.loads(curve.text)
            pvs += [expand(spec[key]) for key in ("x_channel", "y_channel") if spec[key]]
        if pvs:
            found[w.get("name")] = pvs
    return found


@pytest.mark.parametrize("which", sorted(PANEL_DESCRIPTIONS))
def test_panel_files_are_the_ones_generated_from_the_description(which):
    panel = PANEL_DESCRIPTIONS[which]()
    for path, text in ((ROOT / "config" / "phoebus" / f"{panel.stem}.bob", to_bob(panel)),
                       (ROOT / "config" / "pydm" / f"{panel.stem}.ui", to_ui(panel))):
        assert path.read_text() == text, f"{path} differs from its description: run `tuner panel --generate config`"


@pytest.mark.parametrize("which", sorted(PANEL_DESCRIPTIONS))
def test_phoebus_pva_variant_is_generated_and_names_the_daemons_pvs_over_pva(which):
    from tuner.panels.screens import over_pva

    panel = PANEL_DESCRIPTIONS[which]()
    path = ROOT / "config" / "phoebus" / "pva" / f"{panel.stem}.bob"
    assert path.read_text() == to_bob(over_pva(panel)), f"{path} differs: run `tuner panel --generate config`"
    ca, pva = panel_uses(ROOT / "config" / "phoebus" / f"{panel.stem}.bob"), panel_uses(path)
    assert [(u.widget, u.name) for u in pva] == [(u.widget, u.name) for u in ca]
    for over_ca, over_pva_ in zip(ca, pva, strict=True):
        daemon = not over_ca.pv.startswith(panel.macros["M"])
        assert over_pva_.pv == (f"pva://{over_ca.pv}" if daemon else over_ca.pv), (over_ca, over_pva_)
    assert any(u.pv.startswith("pva://") for u in pva)


@pytest.mark.parametrize("which", sorted(PANEL_DESCRIPTIONS))
def test_pydm_and_phoebus_panels_show_the_same_pvs_in_the_same_widgets(which):
    from tuner.daemon.core import Command
    from tuner.panels.pydm_ui import object_name

    panel = PANEL_DESCRIPTIONS[which]()
    bob = panel_uses(ROOT / "config" / "phoebus" / f"{panel.stem}.bob")
    ui_path = ROOT / "config" / "pydm" / f"{panel.stem}.ui"
    ui = ui_channels(ui_path, panel.macros)
    by_widget: dict[str, list[str]] = {}
    for u in bob:
        by_widget.setdefault(object_name(u.name), []).append(u.pv)
    assert {k: sorted(v) for k, v in ui.items()} == {k: sorted(v) for k, v in by_widget.items()}
    assert set(panel.pvs()) == {u.pv for u in bob}
    # a pydm button writes the index of the state a Phoebus button writes by name
    press = {w.get("name"): int(w.findtext("property[@name='pressValue']/string"))
             for w in ET.parse(ui_path).getroot().iter("widget") if w.get("class") == "PyDMPushButton"}
    names = [c.name for c in Command]
    assert press == {object_name(u.name): names.index(u.value) for u in bob if u.widget == "action_button"}


def _overlap(a, b) -> bool:
    return a.x < b.right and b.x < a.right and a.y < b.bottom and b.y < a.bottom


@pytest.mark.parametrize("which", sorted(PANEL_DESCRIPTIONS))
def test_no_two_widgets_of_a_panel_overlap(which):
    panel = PANEL_DESCRIPTIONS[which]()
    widgets = panel.widgets
    clashes = [(a.name, b.name) for i, a in enumerate(widgets) for b in widgets[i + 1:] if _overlap(a.box, b.box)]
    assert clashes == []
    assert all(w.box.right <= panel.width and w.box.bottom <= panel.height for w in widgets)


def test_a_new_parameter_is_one_line_and_reaches_both_panels(monkeypatch):
    from tuner.panels import screens

    monkeypatch.setattr(screens, "PARAMETERS", (*screens.PARAMETERS, screens.Field("BO:NINIT", "BO initial points")))
    monkeypatch.setattr(screens, "PROGRESS", (*screens.PROGRESS, screens.Field("BO:LENGTH", "BO trust region")))
    panel = screens.main_panel()
    assert {"TUNER:BO:NINIT", "TUNER:BO:LENGTH"} <= set(panel.pvs())
    assert "<pv_name>$(P)BO:NINIT</pv_name>" in to_bob(panel) and "ca://${P}BO:NINIT" in to_ui(panel)
    assert "<pv_name>$(P)BO:LENGTH</pv_name>" in to_bob(panel) and "ca://${P}BO:LENGTH" in to_ui(panel)
    widgets = panel.widgets
    assert not [(a.name, b.name) for i, a in enumerate(widgets) for b in widgets[i + 1:] if _overlap(a.box, b.box)]


def test_panel_descriptions_refuse_clashing_names_unknown_macros_and_bad_macro_options():
    from tuner.panels.cli import parse_macros
    from tuner.panels.model import Box, Label, Panel, Readback

    box = Box(0, 0, 10, 10)
    with pytest.raises(ValueError, match="used twice"):
        Panel("p", "t", "c", {"P": "X:"}, (Label("a", box), Label("a", Box(20, 0, 10, 10))))
    with pytest.raises(ValueError, match=r"undefined macros \['Q'\]"):
        Panel("p", "t", "c", {"P": "X:"}, (Readback("a", box, pv="$(Q)STATE"),))
    assert parse_macros(["P=SR:TUNER:", "M="]) == {"P": "SR:TUNER:", "M": ""}
    for bad in ("P", "X=1"):
        with pytest.raises(ValueError, match="NAME=VALUE"):
            parse_macros([bad])


def test_the_default_macros_and_machine_fields_come_from_the_packaged_configuration():
    from tuner.daemon.settings import defaults
    from tuner.panels.screens import MACHINE, MACROS

    daemon = defaults()
    assert MACROS["P"] == daemon["prefix"]
    vbsm, current = MACHINE
    assert MACROS["M"] + vbsm.suffix == daemon["machine"]["vbsm"] and vbsm.macro == "M"
    assert MACROS["M"] + current.suffix == daemon["machine"]["beam_current"] and current.macro == "M"
    assert MACROS["M"].endswith(":")
