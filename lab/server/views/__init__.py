"""How a learner shows itself on the dashboard: one view class per snapshot type (the one small interface).

A view is built inside the dashboard's "Learner" tab when a snapshot of its type first arrives, receives
every new snapshot through ``update`` (at the dashboard's rate, on the dashboard's thread) and is removed
when the scenario changes. A new learner (e.g. ch. 5) adds its snapshot type and view class to ``VIEWS``;
the server core does not change. Snapshots of an unknown type get the :class:`GenericView`.
"""

from __future__ import annotations

from types import MappingProxyType
from typing import Any, Protocol

import viser

from lab.learn.snapshots import Ch3Snapshot, Ch5Snapshot, HierarchySnapshot
from lab.server.views.ch3 import Ch3View
from lab.server.views.ch5 import Ch5View
from lab.server.views.generic import GenericView
from lab.server.views.hierarchy import HierarchyView


class LearnerView(Protocol):
    """Built with the GUI to add its elements to (inside the Learner tab); updated with snapshots."""

    def __init__(self, gui: viser.GuiApi) -> None: ...

    def update(self, snapshot: Any) -> None: ...

    def remove(self) -> None: ...


VIEWS: MappingProxyType[type, type] = MappingProxyType({
    Ch3Snapshot: Ch3View,
    HierarchySnapshot: HierarchyView,
    Ch5Snapshot: Ch5View,
})


def view_for(snapshot: Any) -> type:
    """The view class for a snapshot (by its type, then its base classes), GenericView otherwise."""
    for cls in type(snapshot).__mro__:
        if cls in VIEWS:
            return VIEWS[cls]
    return GenericView
