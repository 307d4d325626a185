"""Exports of a design for the machine: the digital controller as C99 (:mod:`shfes_opt.export.controller_c`)."""

from shfes_opt.export.controller_c import ExportSource, export_files, load_source

__all__ = ["ExportSource", "export_files", "load_source"]
