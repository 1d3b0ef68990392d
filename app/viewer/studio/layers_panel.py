"""The Layers panel: shelves, truth, rays, beam, errors, 95 % ellipsoids and labels on or off."""

from __future__ import annotations


class LayersPanel:
    """Owns ``g_layers`` and ``layers``."""

    def _build_layers_panel(self, gui) -> None:
        with gui.add_folder("Layers", expand_by_default=False):
            self.g_layers = {k: gui.add_checkbox(k.capitalize(), v) for k, v in self.layers.items()}
        for key, box in self.g_layers.items():
            box.on_update(lambda e, k=key: self.set_layer(k, e.target.value))

    def set_layer(self, layer: str, on: bool) -> None:
        self.layers[layer] = bool(on)
        prefixes = {"shelves": ["/shelves/"], "truth": ["/tags/truth"], "rays": ["/rays"],
                    "beam": ["/beam"], "errors": ["/errors"], "labels": ["/labels/"],
                    "uncertainty": ["/tags/uncertainty"]}[layer]
        for name, node in self.nodes.items():
            if any(name.startswith(p) or name.endswith(p) for p in prefixes):
                node.visible = bool(on)
