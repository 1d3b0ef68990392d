"""The Method panel: which localization method, and Locate again."""

from __future__ import annotations

from antspin.methods import METHODS


class MethodPanel:
    """Owns ``g_method`` and ``g_relocate``."""

    def _build_method_panel(self, gui) -> None:
        with gui.add_folder("Method"):
            self.g_method = gui.add_dropdown("Method", list(METHODS), initial_value=self.method)
            self.g_relocate = gui.add_button("Locate again")
        self.g_method.on_update(lambda e: self._safely(lambda: self._method_chosen(e.client)))
        self.g_relocate.on_click(lambda e: self._safely(self.relocate))

    def _method_chosen(self, client) -> None:
        if client is None:
            return  # the studio showing its method, not a choice of the user's
        self.method = self.g_method.value
        if self.capture is not None and not self.spinning:
            self.relocate()
