"""The exchange formats, self-describing, for the CLI and the GUI's File -> Import / Export menus.

``IMPORTERS`` and ``EXPORTERS`` map a format name (``patb``, ``opk``, ``colmap``,
``control-csv``, ``photomodeler``, ``pmexport`` (import only)) to a :class:`FormatEntry`:

* importers: ``entry.read(source, into=None, **options) -> Project``. ``read``
  never modifies ``into``: it returns a *new* project, ``into`` with the file's
  content merged (so the GUI can make the import one undoable document swap).
  What "merged" means is in ``entry.merges``: PAT-B and PhotoModeler build a
  whole project (with ``into``: photos matched by id get the file's measurements
  and orientation, points are added or replaced); OPK sets the ``approx_eo`` of
  ``into``'s photos (``into`` required); control CSV adds or replaces ground
  points and, for OpenDroneMap's flavour, their image marks on ``into``'s photos.
* exporters: ``entry.write(project, report_or_none, out, **options) -> list[Path]``,
  the orientation from the ``SolveReport`` when one is given, else the photos'
  ``approx_eo``.

``entry.options`` names each keyword option with a one-line help (the CLI passes
them as ``--set KEY=VALUE``; ``parse_option`` turns the text into a value).
Qt-free: the GUI builds its menus from ``description`` and ``file_filter``.
"""
from __future__ import annotations

import logging
from dataclasses import dataclass, field
from functools import partial
from typing import Callable, Optional


from ..model import Project
from . import FormatError
from .guard import UNEXPECTED_READ_ERRORS, checked_import, reader_errors  # noqa: F401 - the readers' guard

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class FormatEntry:
    name: str
    description: str  # a menu entry's text
    file_filter: str  # a Qt file-dialog filter, e.g. "PAT-B (*.im *.con *.ori)"
    function: Callable  # read(source, into=None, **options) or write(project, report, out, **options)
    source: str = "file"  # what the dialog asks for: "file" or "folder"
    merges: str = ""  # importers: what the file adds to a project ("" for exporters)
    needs_project: bool = False  # importers that only modify an existing project
    options: dict = field(default_factory=dict)  # option -> (type, help)

    def read(self, source, into: Optional[Project] = None, **options) -> Project:
        """The imported project, validated as the loader validates a project file: an import never
        gives a project that ``load_project`` would refuse. Every failure is a FormatError."""
        if self.needs_project and into is None:
            raise FormatError(f"{self.name} import {self.merges}: it needs an existing project (--into PROJECT)")
        options = self._checked(options)
        with reader_errors(source):
            read = partial(self.function, source, into=into, **options)
            return checked_import(read(), source, reread=read)

    def write(self, project: Project, report, out, **options):
        """Write ``project`` (with the cameras a self-calibrating ``report`` estimated) to ``out``."""
        from ..self_calibration import calibrated_project

        return self.function(calibrated_project(project, report), report, out, **self._checked(options))

    def _checked(self, options: dict) -> dict:
        unknown = [k for k in options if k not in self.options]
        if unknown:
            known = ", ".join(self.options) or "none"
            raise FormatError(f"{self.name}: unknown option(s) {', '.join(unknown)} (known: {known})")
        return options


def parse_option(entry: FormatEntry, key: str, text: str):
    """The value of option ``key`` of ``entry`` from its command-line text."""
    if key not in entry.options:
        entry._checked({key: None})
    kind = entry.options[key][0]
    try:
        if kind == "float":
            return float(text)
        if kind == "floats3":
            vals = [float(t) for t in text.replace(",", " ").split()]
            if len(vals) == 1:
                vals = vals * 3
            if len(vals) != 3:
                raise ValueError
            return tuple(vals)
        if kind == "list":
            return [t.strip() for t in text.split(",") if t.strip()]
    except ValueError:
        raise FormatError(f"{entry.name}: option {key}={text!r} is not a {kind}") from None
    return text


def _entries() -> tuple[dict[str, FormatEntry], dict[str, FormatEntry]]:
    from . import colmap, control_csv, opk, patb, photomodeler, pmexport

    matrix = ("text", "rotation matrix in the .ori: image_to_object (PAT-B, default) or object_to_image")
    unit = ("text", "unit of the image coordinates: mm (default) or um")
    importers = {
        "patb": FormatEntry(
            "patb", "PAT-B image coordinates, control and orientation", "PAT-B (*.im *.con *.ori)", patb.read,
            merges="builds a project (photos, control, approximate orientation)",
            options={"focal_mm": ("float", "camera constant for .im headers without one"), "matrix": matrix,
                     "unit": unit, "sigma_m": ("floats3", "sigma of imported control, m (default 0: fixed)")}),
        "opk": FormatEntry(
            "opk", "Omega-phi-kappa orientation (Pix4D, Metashape) as approximate orientation",
            "Omega phi kappa (*.txt *.csv *.opk)", opk.read, needs_project=True,
            merges="sets the approximate orientation of the project's photos",
            options={"strict": ("text", "yes: an image name matching no photo is an error (default no)")}),
        "control-csv": FormatEntry(
            "control-csv", "Control points (OpenDroneMap gcp_list.txt, Metashape reference CSV, DBAT control list)",
            "Control CSV (*.txt *.csv)", control_csv.read,
            merges="adds ground points (and, from a gcp_list, their image marks on the project's photos)",
            options={"flavour": ("text", "odm, metashape, dbat or auto (default)"),
                     "sigma_m": ("floats3", "sigma of control without one in the file, m (default 0: fixed)")}),
        "photomodeler": FormatEntry(
            "photomodeler", "PhotoModeler 2D points export (pixel marks)", "PhotoModeler marks (*.txt)",
            photomodeler.read,
            merges="builds a project of pixel marks (or adds the marks to the project's photos)",
            options={"photo_names": ("list", "photo ids of PhotoModeler's photos 1, 2, ... (comma separated)"),
                     "camera": ("text", "camera JSON file (as import-csv reads) for a new project"),
                     "control": ("text", "DBAT control file 'id, name, X, Y, Z[, sX, sY, sZ]'")}),
        "pmexport": FormatEntry(
            "pmexport", "PhotoModeler full project export (camera, orientations, marks; DBAT's *-pmexport.txt)",
            "PhotoModeler project export (*.txt)", pmexport.read,
            merges="builds a project (one camera, photos with their orientation as approximate orientation, marks)",
            options={"control": ("text", "DBAT control file 'id, name, X, Y, Z[, sX, sY, sZ]' (fixed without "
                                         "sigmas)")}),
    }
    exporters = {
        "patb": FormatEntry("patb", "PAT-B image coordinates, control and orientation", "PAT-B (*.im *.con *.ori)",
                            patb.write, options={"matrix": matrix, "unit": unit}),
        "opk": FormatEntry("opk", "Omega-phi-kappa orientation (Pix4D / Metashape text)",
                           "Omega phi kappa (*.txt *.csv)", opk.write,
                           options={"separator": ("text", "comma (default), tab or space"),
                                    "names": ("text", "id (default) or image: how photos are named")}),
        "colmap": FormatEntry("colmap", "COLMAP text model (cameras, images, points3D)", "COLMAP model folder",
                              colmap.write, source="folder"),
        "control-csv": FormatEntry("control-csv", "Control points with a CRS (OpenDroneMap / Metashape)",
                                   "Control CSV (*.txt *.csv)", control_csv.write,
                                   options={"flavour": ("text", "odm (gcp_list.txt with image marks) or metashape "
                                                                 "(default: odm for .txt, metashape otherwise)")}),
        "photomodeler": FormatEntry("photomodeler", "PhotoModeler 2D points export (pixel marks)",
                                    "PhotoModeler marks (*.txt)", photomodeler.write),
    }
    return importers, exporters


IMPORTERS, EXPORTERS = _entries()


def importer(name: str) -> FormatEntry:
    if name not in IMPORTERS:
        raise FormatError(f"no importer {name!r} (one of {', '.join(IMPORTERS)})")
    return IMPORTERS[name]


def exporter(name: str) -> FormatEntry:
    if name not in EXPORTERS:
        raise FormatError(f"no exporter {name!r} (one of {', '.join(EXPORTERS)})")
    return EXPORTERS[name]
