"""usdview plugin: the "SHE Probes" menu.

Loaded by usdview through Plug (``plugins/shexpUsdview/plugInfo.json``: a
``"Type": "python"`` plugin named ``usd_shexp.usd.usdview_plugin`` that
declares :class:`ShExpProbesContainer`, a ``pxr.Usdviewq.plugin.PluginContainer``).
usdview imports this module at start-up, calls ``registerPlugins`` and then
``configureView``.  Start-up cost is kept to this module: everything heavy
(numpy maths, OpenImageIO, the validators, Qt widgets) is imported inside
the command callbacks, on first use.

Menu items (command names in parentheses):

* Preview selected probes (``ShExpProbes.preview``): a window with the
  sphere strips of :mod:`usd_shexp.qa.preview` for every probe the selection
  stands for (see :func:`usd_shexp.usd.inspect.probes_in_selection`), and
  the per-alpha error table for probes with a capture.
* Validate selected probes (``ShExpProbes.validate``): the ShExp validators'
  findings on the selection.
* Select all probes (``ShExpProbes.selectAll``).
* Probe statistics (``ShExpProbes.statistics``): count, degrees, probe
  lights, bytes, fit errors of the stage's probes.

The callbacks compute text and images with the library (``*_report``
functions, testable without usdview) and only show them with Qt.
"""

from __future__ import annotations

from contextlib import nullcontext

from pxr import Tf

MENU = "SHE Probes"
#: (command name, menu text, callback name, tooltip); a None entry is a separator.
COMMANDS = (
    ("ShExpProbes.preview", "Preview selected probes", "preview_selected",
     "Sphere renders of the selected probes across roughness (SHE; with a capture also reference and split-sum)"),
    ("ShExpProbes.validate", "Validate selected probes", "validate_selected",
     "Run the ShExp validators on the selected probes and probe volumes"),
    None,
    ("ShExpProbes.selectAll", "Select all probes", "select_all", "Select every prim with ShExpLightProbeAPI"),
    ("ShExpProbes.statistics", "Probe statistics", "show_statistics",
     "Probe count, SH degrees, probe lights, coefficient bytes and fit errors of the stage"),
)
#: Preview settings in usdview: interactive, so smaller than the CLI's defaults.
GUI_PREVIEW = {"resolution": 48, "splitsum_face": 64, "splitsum_samples": 256}

_open_windows: list = []  # keeps non-modal windows alive until closed


# -- reports (no Qt) -------------------------------------------------------------
def _library():
    """:mod:`usd_shexp.usd.inspect`, imported on first use (numpy maths, OpenImageIO, the validators)."""
    from usd_shexp.usd import inspect  # not at usdview's start-up: see the docstring

    return inspect


def preview_report(prims, time=None):
    """``(Preview or None, text)`` for the probes the selection ``prims`` stands for."""
    inspect = _library()
    probes = inspect.probes_in_selection(prims)
    if not probes:
        return None, "No probes in the selection: select prims with ShExpLightProbeAPI, or prims above them."
    kwargs = dict(GUI_PREVIEW)
    if time is not None:
        kwargs["time"] = time
    renders, bad = inspect.render_prims(probes, **kwargs)
    lines = [str(b) for b in bad]
    if not renders:
        return None, "\n".join(["No selected probe could be read."] + lines)
    return inspect.compose(renders), "\n".join([inspect.format_error_table(renders)] + lines)


def validation_report(prims) -> str:
    """The findings of the ShExp validators on the selection, one per line."""
    findings = _library().validate_prims(prims)
    if not findings:
        return "No findings: the selected probes and probe volumes pass every ShExp check."
    counts = {}
    for f in findings:
        counts[f.severity] = counts.get(f.severity, 0) + 1
    summary = ", ".join(f"{n} {s}{'s' if n != 1 else ''}" for s, n in counts.items())
    return "\n".join([summary] + [str(f) for f in findings])


def statistics_report(stage) -> str:
    """:func:`usd_shexp.usd.inspect.probe_statistics` of every probe on ``stage``, as text."""
    inspect = _library()
    return inspect.format_statistics(inspect.probe_statistics(inspect.find_probe_prims(stage)))


# -- command callbacks (each takes usdview's UsdviewApi) -----------------------------
def select_all(usdviewApi) -> int:
    """Replace the selection with every probe of the stage; returns how many."""
    probes = _library().find_probe_prims(usdviewApi.stage)
    selection = getattr(usdviewApi.dataModel, "selection", None)
    with getattr(selection, "batchPrimChanges", None) or nullcontext():
        usdviewApi.ClearPrimSelection()
        for prim in probes:
            usdviewApi.AddPrimToSelection(prim)
    usdviewApi.PrintStatus(f"{MENU}: selected {len(probes)} probe{'s' if len(probes) != 1 else ''}")
    return len(probes)


def preview_selected(usdviewApi) -> None:
    with _busy():
        preview, text = preview_report(usdviewApi.selectedPrims, usdviewApi.frame)
    _show(usdviewApi, "SHE probe preview", text, None if preview is None else preview.image)


def validate_selected(usdviewApi) -> None:
    with _busy():
        text = validation_report(usdviewApi.selectedPrims)
    _show(usdviewApi, "SHE probe validation", text)


def show_statistics(usdviewApi) -> None:
    with _busy():
        text = statistics_report(usdviewApi.stage)
    _show(usdviewApi, "SHE probe statistics", text)


# -- registration --------------------------------------------------------------------
def register_commands(plugRegistry) -> list:
    """Register every command with usdview's plugin registry; returns the command plugins."""
    module = globals()
    return [
        plugRegistry.registerCommandPlugin(name, text, module[callback], tip)
        for name, text, callback, tip in filter(None, COMMANDS)
    ]


def build_menu(plugRegistry, plugUIBuilder) -> None:
    """Add the "SHE Probes" menu with one item per command."""
    menu = plugUIBuilder.findOrCreateMenu(MENU)
    for entry in COMMANDS:
        if entry is None:
            menu.addSeparator()
        else:
            menu.addItem(plugRegistry.getCommandPlugin(entry[0]))


# -- Qt glue (thin; usd-core ships no usdview, so this part is exercised only in usdview) --
class _busy:
    """Show a wait cursor while a command computes (no-op outside a Qt application)."""

    def __enter__(self):
        from pxr.Usdviewq.qt import QtCore, QtWidgets

        self._app = QtWidgets.QApplication.instance()
        if self._app is not None:
            self._app.setOverrideCursor(QtCore.Qt.WaitCursor)

    def __exit__(self, *exc):
        if self._app is not None:
            self._app.restoreOverrideCursor()


def _show(usdviewApi, title: str, text: str, image=None) -> None:
    """A non-modal window with an optional RGB ``image (H, W, 3)`` uint8 and monospaced text."""
    from pxr.Usdviewq.qt import QtGui, QtWidgets

    dialog = QtWidgets.QDialog(usdviewApi.qMainWindow)
    dialog.setWindowTitle(title)
    layout = QtWidgets.QVBoxLayout(dialog)
    if image is not None:
        height, width = image.shape[:2]
        data = image.tobytes()
        fmt = getattr(QtGui.QImage, "Format_RGB888", None) or QtGui.QImage.Format.Format_RGB888
        label = QtWidgets.QLabel()
        label.setPixmap(QtGui.QPixmap.fromImage(QtGui.QImage(data, width, height, 3 * width, fmt)))
        scroll = QtWidgets.QScrollArea()
        scroll.setWidget(label)
        layout.addWidget(scroll, 3)
        dialog.resize(min(width + 40, 1600), min(height + 240, 1000))
    else:
        dialog.resize(800, 400)
    box = QtWidgets.QPlainTextEdit(text)
    box.setReadOnly(True)
    box.setFont(QtGui.QFontDatabase.systemFont(QtGui.QFontDatabase.FixedFont))
    layout.addWidget(box, 1)
    _open_windows.append(dialog)
    dialog.finished.connect(lambda *_: _open_windows.remove(dialog))
    dialog.show()


# -- the container usdview discovers ---------------------------------------------------
try:
    from pxr.Usdviewq.plugin import PluginContainer
except ImportError:  # usd-core ships no usdview: the library parts above still work
    PluginContainer = None

if PluginContainer is not None:

    class ShExpProbesContainer(PluginContainer):
        """usdview's entry point: registers the commands and builds the menu."""

        def registerPlugins(self, plugRegistry, usdviewApi):
            register_commands(plugRegistry)

        def configureView(self, plugRegistry, plugUIBuilder):
            build_menu(plugRegistry, plugUIBuilder)

    Tf.Type.Define(ShExpProbesContainer)
