"""The Export panel: the estimates saved in a data folder (asking before an overwrite) or
handed to the browser."""

from __future__ import annotations

import os
from pathlib import Path

from ..folders import AccessError


class ExportPanel:
    """Owns ``g_export_path``, ``g_save_json``, ``g_save_csv``, ``g_dl_json``, ``g_dl_csv``."""

    def _build_export_panel(self, gui) -> None:
        with gui.add_folder("Export", expand_by_default=False):
            self.g_export_path = gui.add_text("Save to", f"{self.folders.work.label}/estimates.json",
                                              hint="a file in a data folder; .csv for Save CSV")
            self.g_save_json = gui.add_button("Save JSON")
            self.g_save_csv = gui.add_button("Save CSV")
            self.g_dl_json = gui.add_button("Download JSON")
            self.g_dl_csv = gui.add_button("Download CSV")
        self.g_save_json.on_click(lambda e: self._safely(lambda: self._save_from_gui(e.client, "json")))
        self.g_save_csv.on_click(lambda e: self._safely(lambda: self._save_from_gui(e.client, "csv")))
        self.g_dl_json.on_click(lambda e: self._safely(lambda: self._download(e.client, "json")))
        self.g_dl_csv.on_click(lambda e: self._safely(lambda: self._download(e.client, "csv")))

    def _save_from_gui(self, client, fmt: str) -> None:
        """Save to the Save-to file; an existing file is overwritten only once the user says so."""
        path = self.folders.target(self.g_export_path.value)
        path = path.with_suffix("." + fmt)
        if not path.exists():
            self.export(path, fmt)
            return
        shown = self.folders.shown(path)
        if client is None:
            raise FileExistsError(f"{shown} exists: choose another name")
        with client.gui.add_modal(f"Overwrite {path.name}?") as modal:
            client.gui.add_markdown(f"`{shown}` already exists. Replace it with these estimates?")
            yes = client.gui.add_button("Overwrite", color="red")
            no = client.gui.add_button("Cancel")

        def overwrite(_e) -> None:
            modal.close()
            self._safely(lambda: self.export(path, fmt, overwrite=True))

        def cancel(_e) -> None:
            modal.close()
            self.g_summary.content = self._summary_text() + f"\n\nnot saved: {shown} kept as it was"

        yes.on_click(overwrite)
        no.on_click(cancel)

    def _download(self, client, fmt: str) -> None:
        """Hand the estimates to the browser as a file (nothing is written on this machine)."""
        if self.estimates is None:
            raise ValueError("nothing located yet: open a capture or spin a scene first")
        name = f"{self._stem()}-{self.estimates.method}.{fmt}"
        client.send_file_download(name, self.estimates_bytes(fmt), save_immediately=True)
        self.g_summary.content = self._summary_text() + f"\n\ndownloaded {name}"

    def _stem(self) -> str:
        p = self.source_path
        return "estimates" if p is None else (p.stem if p.suffix == ".json" else p.name)

    def estimates_bytes(self, fmt: str) -> bytes:
        """The estimates as the file `export` writes, in memory."""
        return self._text(fmt).encode("utf-8")

    def export(self, path: str | Path, fmt: str | None = None, overwrite: bool = False) -> Path:
        """Write the estimates as JSON (`Estimates.write_json`) or CSV (`write_csv`) to a file
        in a data folder; an existing file only with ``overwrite``."""
        if self.estimates is None:
            raise ValueError("nothing located yet: open a capture or spin a scene first")
        path = self.folders.target(path)
        if path.is_dir():
            raise AccessError(f"{self.folders.shown(path)} is a folder: add a file name to Save to")
        fmt = fmt or path.suffix.lstrip(".") or "json"
        if path.exists() and not overwrite:
            raise FileExistsError(f"{self.folders.shown(path)} exists: choose another name, or confirm "
                                  "the overwrite")
        self._write(path, fmt)
        self.g_summary.content = self._summary_text() + f"\n\nsaved {self.folders.shown(path)}"
        return path

    def _text(self, fmt: str) -> str:
        if fmt == "csv":
            return self.estimates.csv_text()
        if fmt == "json":
            return self.estimates.json_text()
        raise ValueError(f"export format must be json or csv, not {fmt!r}")

    def _write(self, path: Path, fmt: str) -> None:
        text = self._text(fmt)  # an unknown format is refused before anything is written
        # as Estimates.write_csv / write_json write them (the CSV's own CR-LF rows kept), to a
        # file beside it that then replaces it: whoever reads the file never sees half of it
        part = path.with_name(f".{path.name}.part")
        with open(part, "w", newline="" if fmt == "csv" else None, encoding="utf-8") as fh:
            fh.write(text)
        os.replace(part, path)
