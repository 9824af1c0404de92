"""pydm displays of the panels against live PVs: open one, wait for its channels, grab a picture.

pydm and its Qt binding are optional (the ``gui`` extra); everything that needs
them imports them here, after choosing the binding (``QT_API``, PyQt5 unless set)
and, for pictures, Qt's offscreen platform (no display server needed).
"""

from __future__ import annotations

import os
import tempfile
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from tuner.panels.model import Panel
from tuner.panels.pydm_ui import to_ui

#: What to install when pydm or its binding is missing.
INSTALL_HINT = "pip install 'tuner[gui]' (pydm 1.29 with PyQt5)"


class PanelError(RuntimeError):
    """pydm is not installed, a display cannot be loaded, or a picture cannot be written."""


def use_qt(offscreen: bool) -> None:
    """Pick the Qt binding (PyQt5 unless ``QT_API`` says otherwise), and the offscreen platform if asked;
    then check that pydm imports."""
    os.environ.setdefault("QT_API", "pyqt5")
    os.environ.setdefault("PYDM_EPICS_LIB", "pyepics")
    if offscreen:
        os.environ["QT_QPA_PLATFORM"] = "offscreen"
    try:
        import pydm  # noqa: F401
        import qtpy  # noqa: F401
    except ImportError as exc:
        raise PanelError(f"the pydm panels need pydm and a Qt binding, which are not installed ({exc}); "
                         f"{INSTALL_HINT}") from exc
    except RuntimeError as exc:  # pydm refuses a QT_API it does not support
        raise PanelError(f"pydm cannot use the Qt binding QT_API={os.environ['QT_API']!r}: {exc}") from exc


def write_ui(panel: Panel, directory: Path) -> Path:
    """Write the panel's ``.ui`` file into ``directory``; return its path."""
    path = directory / f"{panel.stem}.ui"
    path.write_text(to_ui(panel))
    return path


_APPLICATION: list[Any] = []  # keeps the QApplication made here alive


def application() -> Any:
    """The process' QApplication (created on first use)."""
    from qtpy.QtWidgets import QApplication

    if QApplication.instance() is None:
        _APPLICATION.append(QApplication([]))
    return QApplication.instance()


def load_display(panel: Panel, macros: dict[str, str]) -> Any:
    """A pydm Display of ``panel`` with ``macros`` over its defaults, shown (offscreen or on screen)."""
    from pydm.display import ScreenTarget, load_file

    application()
    with tempfile.TemporaryDirectory(prefix="tuner-panel-") as tmp:
        display = load_file(str(write_ui(panel, Path(tmp))), macros={**panel.macros, **macros},
                            target=ScreenTarget.HOME)
    display.setWindowTitle(panel.title)
    display.resize(panel.width, panel.height)
    display.show()
    return display


@dataclass(frozen=True)
class ChannelState:
    """One channel of one widget and whether it is connected."""

    widget: str
    address: str
    connected: bool

    def __str__(self) -> str:
        return f"{self.address.removeprefix('ca://')} (widget {self.widget})"


def channel_states(display: Any) -> list[ChannelState]:
    """Every channel of every pydm widget on ``display`` (plot curves included), with its connection."""
    from pydm import data_plugins
    from qtpy.QtWidgets import QWidget

    states = []
    for widget in display.findChildren(QWidget):
        channels = getattr(widget, "channels", None)
        for ch in (channels() if callable(channels) else None) or []:
            if ch is None or not ch.address:
                continue
            plugin = data_plugins.plugin_for_address(ch.address)
            connection = plugin.connections.get(plugin.get_connection_id(ch)) if plugin else None
            states.append(ChannelState(widget.objectName(), ch.address, bool(connection and connection.connected)))
    return states


def process_until(condition: Callable[[], bool], timeout: float, step: float = 0.02) -> bool:
    """Run Qt's event loop until ``condition()`` holds or ``timeout`` seconds pass; return the condition."""
    app = application()
    deadline = time.monotonic() + timeout
    while True:
        app.processEvents()
        if condition():
            return True
        if time.monotonic() > deadline:
            return False
        time.sleep(step)


def wait_connected(display: Any, timeout: float) -> list[ChannelState]:
    """Wait until every channel of ``display`` is connected; return those still disconnected at ``timeout``."""
    process_until(lambda: all(s.connected for s in channel_states(display)), timeout)
    # let the first values that follow each connection arrive and be drawn
    process_until(lambda: False, 0.5)
    return [s for s in channel_states(display) if not s.connected]


def screenshot(display: Any, path: Path) -> Path:
    """Write what ``display`` shows to ``path`` (PNG)."""
    application().processEvents()
    path.parent.mkdir(parents=True, exist_ok=True)
    if not display.grab().save(str(path), "PNG"):
        raise PanelError(f"could not write the picture {path}")
    return path


def close_display(display: Any, timeout: float = 30.0) -> None:
    """Close ``display`` and delete its widgets, so that pydm closes their channels.

    Raises:
        RuntimeError: channels were still open after ``timeout`` s (a later display of the same PVs
            would share those connections, which may no longer be live).
    """
    from pydm import data_plugins
    from qtpy.QtCore import QEvent

    app = application()
    display.close()
    display.deleteLater()

    def closed() -> bool:
        app.sendPostedEvents(None, QEvent.DeferredDelete)
        return not any(plugin.connections for plugin in data_plugins.plugin_modules.values())

    if not process_until(closed, timeout):
        left = [str(key) for plugin in data_plugins.plugin_modules.values() for key in plugin.connections]
        raise RuntimeError(f"pydm kept {len(left)} channel(s) open after the display closed: {left[:5]}")


def render(panel: Panel, macros: dict[str, str], path: Path, timeout: float) -> list[ChannelState]:
    """Render ``panel`` offscreen against the live PVs, write ``path``; return the channels that did not connect."""
    use_qt(offscreen=True)
    display = load_display(panel, macros)
    try:
        missing = wait_connected(display, timeout)
        screenshot(display, path)
    finally:
        close_display(display)
    return missing


def open_for_operator(panel: Panel, macros: dict[str, str]) -> int:
    """Open ``panel`` in pydm's main window and run until the operator closes it; the exit code."""
    use_qt(offscreen=False)
    from pydm import PyDMApplication

    with tempfile.TemporaryDirectory(prefix="tuner-panel-") as tmp:
        app = PyDMApplication(ui_file=str(write_ui(panel, Path(tmp))), macros={**panel.macros, **macros},
                              hide_nav_bar=True)
        return app.exec_()
