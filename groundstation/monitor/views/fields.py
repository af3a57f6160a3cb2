"""Any numeric field of any live topic, for the strip charts: the catalogue and the chooser.

A field is named by a `FieldRef`: the topic, the key of its ring (the camera of `/serial/cells` and
`/station/cells`, else None), the column of the topic's row dtype (`groundstation.topics`) and, for
an array column, the element (the dendrites' and axons' cells by name). Its id,
"topic|key|column|index", is what the layout keeps. The link panel's figures are fields too: the
model samples every link's snapshot into a ring of `LINK_DTYPE` rows under `/link/<name>`.
`FieldRef` and the catalogue are the monitor model's (`monitor.model`, no Qt); here is their view.
The chooser is a tree of topics and their fields with a check box each, like PlotJuggler's.
"""

from __future__ import annotations

from PySide6 import QtCore, QtWidgets

# the fields themselves are the model's (no Qt); the chooser is the view of their catalogue
from groundstation.monitor.model import (ELEMENT_NAMES, LINK_DTYPE, LINK_PREFIX, NOT_PLOTTED,  # noqa: F401
                                         FieldRef, numeric_fields)


class FieldChooser(QtWidgets.QTreeWidget):
    """Topics (with their camera) and their fields, each field with a check box. `refresh(catalogue)`
    adds the topics and fields not listed yet (never removes: a topic that goes quiet keeps its
    place); `chosen()` is the ids checked; `choose(ids)` checks those (ids of topics not seen yet
    are kept and checked when they appear). `changed` is emitted with the new list."""

    changed = QtCore.Signal(list)

    def __init__(self, parent=None):
        super().__init__(parent)
        self.setObjectName("FieldChooser")
        self.setHeaderLabels(["field"])
        self.setHeaderHidden(True)
        self.setUniformRowHeights(True)
        self.setToolTip("tick a field to plot it on the strip charts' third plot (kept with the layout)")
        self._topics: dict[tuple[str, int | None], QtWidgets.QTreeWidgetItem] = {}
        self._fields: dict[str, QtWidgets.QTreeWidgetItem] = {}
        self._wanted: list[str] = []
        self.itemChanged.connect(self._item_changed)

    def sizeHint(self) -> QtCore.QSize:
        return QtCore.QSize(240, 300)

    def refresh(self, catalogue: list[tuple[str, int | None, list[FieldRef]]]) -> None:
        self.blockSignals(True)
        try:
            for topic, key, refs in catalogue:
                parent = self._topics.get((topic, key))
                if parent is None:
                    parent = QtWidgets.QTreeWidgetItem([topic if key is None else f"{topic} cam {key}"])
                    parent.setFlags(parent.flags() & ~QtCore.Qt.ItemFlag.ItemIsUserCheckable)
                    self.addTopLevelItem(parent)
                    self._topics[(topic, key)] = parent
                for ref in refs:
                    if ref.id in self._fields:
                        continue
                    item = QtWidgets.QTreeWidgetItem([ref.element])
                    item.setData(0, QtCore.Qt.ItemDataRole.UserRole, ref.id)
                    item.setFlags(item.flags() | QtCore.Qt.ItemFlag.ItemIsUserCheckable)
                    item.setCheckState(0, QtCore.Qt.CheckState.Checked if ref.id in self._wanted
                                       else QtCore.Qt.CheckState.Unchecked)
                    parent.addChild(item)
                    self._fields[ref.id] = item
        finally:
            self.blockSignals(False)

    def chosen(self) -> list[str]:
        return list(self._wanted)

    def choose(self, ids) -> None:
        wanted = []
        for i in ids:
            try:
                wanted.append(FieldRef.parse(i).id)
            except ValueError:
                continue                        # a layout's entry that is not a field: dropped
        self._wanted = wanted
        self.blockSignals(True)
        for fid, item in self._fields.items():
            item.setCheckState(0, QtCore.Qt.CheckState.Checked if fid in wanted else QtCore.Qt.CheckState.Unchecked)
        self.blockSignals(False)
        self.changed.emit(self.chosen())

    def set_checked(self, field_id: str, on: bool) -> None:
        """Tick or untick one listed field, as a click on its box does."""
        self._fields[field_id].setCheckState(0, QtCore.Qt.CheckState.Checked if on else QtCore.Qt.CheckState.Unchecked)

    def _item_changed(self, item: QtWidgets.QTreeWidgetItem, column: int) -> None:
        fid = item.data(0, QtCore.Qt.ItemDataRole.UserRole)
        if not fid:
            return
        on = item.checkState(0) == QtCore.Qt.CheckState.Checked
        if on and fid not in self._wanted:
            self._wanted.append(fid)
        elif not on and fid in self._wanted:
            self._wanted.remove(fid)
        else:
            return
        self.changed.emit(self.chosen())
