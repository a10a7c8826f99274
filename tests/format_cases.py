"""Every reader and writer of the program, with a valid input of each and the mutations and
failures they must survive (used by tests/test_reliability.py and benchmarks/probe_reliability.py).

* ``READERS``: name -> ``ReaderCase`` (the file to mutate, written from the Strasbourg sample,
  and how the program reads it).
* ``mutate(data, kind, where, token)``: one mutation of a file's bytes (truncation, encodings,
  BOM, CRLF, huge and non-finite numbers, long ids, dropped columns, binary garbage, deep JSON).
* ``classify(call)``: 'accepted', 'clear' (one line naming the file, <= 1000 characters) or
  'unclear' / 'traceback' with the text.
* ``WRITERS``: name -> a function ``write(folder)`` returning the paths it wrote.
"""
from __future__ import annotations

import json
import os
import re
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path
from typing import Callable

from triplet_at.core.formats import FormatError
from triplet_at.core.model import ExteriorOrientation
from triplet_at.core.project_file import ProjectFileError

NASTY_TOKENS = ["", "nan", "inf", "-inf", "1e400", "-1e400", "1e200", "9" * 400, "9" * 5000, "-" + "9" * 5000,
                "x" * 300, '<img src="/etc/passwd">', '"><img onerror=alert(1)>', "\x00", ",", ";", "-99", "0", "-1",
                "1.5.5", "0x10", "١٢٣", "é", "\ufeff", '"', "#", "\t", "3 4"]
MUTATIONS = ["truncate", "insert_bytes", "token", "duplicate_line", "delete_line", "crlf", "bom", "long_line",
             "latin1", "deep_json", "drop_column", "empty", "garbage", "swap_lines", "nul_bytes"]
MAX_MESSAGE = 1000


@dataclass
class ReaderCase:
    name: str
    file: str  # the file (under the case folder) that is mutated
    read: Callable[[Path], object]  # folder -> Project (raises on bad input)


def strasbourg_oriented():
    from triplet_at.core.samples import strasbourg_project

    p = strasbourg_project()
    for k, ph in enumerate(p.photos):
        ph.approx_eo = ExteriorOrientation(999660.0 + 150 * k, 112368.0 - 40 * k, 1916.5 - k, 0.8 - 0.3 * k,
                                           -0.4 + 0.2 * k, -89.9 + 1.7 * k)
    return p


def make_inputs(folder: Path) -> None:
    """Write one valid file of every input format into ``folder``."""
    from triplet_at.core.formats import control_csv, opk, patb, photomodeler
    from triplet_at.core.project_file import save_project

    p = strasbourg_oriented()
    patb.write(p, None, folder / "block")
    opk.write(p, None, folder / "orient.txt")
    with_crs = p.copy()
    with_crs.control_crs = "EPSG:32632"
    control_csv.write(with_crs, None, folder / "gcp_list.txt", flavour="odm")
    control_csv.write(p, None, folder / "reference.csv", flavour="metashape")
    photomodeler.write_marks(p, folder / "marks.txt")
    cam = next(iter(p.cameras.values()))
    (folder / "camera.json").write_text(json.dumps({"focal_mm": cam.focal_mm, "principal_point_mm":
                                                    list(cam.principal_point_mm), "pixel_size_mm": cam.pixel_size_mm}))
    lines = ["# id, name, X, Y, Z, sX, sY, sZ"]
    for g in p.points.values():
        if g.has_xyz():
            lines.append(f"{g.id}, {g.name or g.id}, {g.X}, {g.Y}, {g.Z}, 0.01, 0.01, 0.02")
    (folder / "dbat.txt").write_text("\n".join(lines) + "\n")
    obs = ["photo,point,x_mm,y_mm,sigma_um"]
    for ph in p.photos:
        for k, m in enumerate(ph.points()):
            obs.append(f"{ph.id},{m.point_id},{m.x * 0.01:.4f},{m.y * 0.01:.4f},{'' if k % 3 else 4}")
    (folder / "obs.csv").write_text("\n".join(obs) + "\n")
    ctl = ["point,X,Y,Z,sX,sY,sZ,role"]
    for g in p.points.values():
        if g.has_xyz():
            ctl.append(f"{g.id},{g.X},{g.Y},{g.Z},0.05,0.05,0.1,")
    (folder / "control.csv").write_text("\n".join(ctl) + "\n")
    (folder / "order.txt").write_text("\n".join(ph.id for ph in p.photos) + "\n")
    save_project(p, folder / "project.tat", keep_backup=False)


_BASE: dict[str, Path] = {}


def base_inputs() -> Path:
    """A folder with one valid file of every input format (``make_inputs``), made once a session."""
    if "dir" not in _BASE:
        import tempfile

        d = Path(tempfile.mkdtemp(prefix="tat-inputs-"))
        make_inputs(d)
        _BASE["dir"] = d
    return _BASE["dir"]


@contextmanager
def mutated_inputs(case: "ReaderCase", mutation):
    """A temporary copy of ``base_inputs()`` with ``case.file`` mutated by ``mutation``: yields (folder, file)."""
    import shutil
    import tempfile

    with tempfile.TemporaryDirectory() as tmp:
        d = Path(tmp)
        shutil.copytree(base_inputs(), d, dirs_exist_ok=True)
        f = d / case.file
        f.write_bytes(mutate(f.read_bytes(), *mutation))
        yield d, f


def mutation_strategy():
    """The hypothesis strategy of one mutation: (kind, where, token, rnd) for ``mutate``."""
    from hypothesis import strategies as st

    return st.tuples(st.sampled_from(MUTATIONS), st.floats(0, 0.999), st.sampled_from(NASTY_TOKENS),
                     st.integers(0, 10_000))


def _into():
    return strasbourg_oriented()


def _importer(name):
    from triplet_at.core.formats.registry import importer

    return importer(name)


def _csv(folder, **over):
    from triplet_at.core.formats.csv_import import import_csv

    f = {"observations": folder / "obs.csv", "control": folder / "control.csv", "camera": folder / "camera.json",
         "strip_order": folder / "order.txt"}
    return import_csv(f["observations"], f["control"], f["camera"], f["strip_order"])


def _load(folder):
    from triplet_at.core.project_file import load_project

    return load_project(folder / "project.tat")


READERS = {c.name: c for c in [
    ReaderCase("patb .im", "block.im", lambda d: _importer("patb").read(d / "block")),
    ReaderCase("patb .con", "block.con", lambda d: _importer("patb").read(d / "block")),
    ReaderCase("patb .ori", "block.ori", lambda d: _importer("patb").read(d / "block")),
    ReaderCase("opk", "orient.txt", lambda d: _importer("opk").read(d / "orient.txt", into=_into())),
    ReaderCase("control-csv odm", "gcp_list.txt", lambda d: _importer("control-csv").read(d / "gcp_list.txt",
                                                                                           into=_into())),
    ReaderCase("control-csv metashape", "reference.csv",
               lambda d: _importer("control-csv").read(d / "reference.csv", into=_into())),
    ReaderCase("photomodeler marks", "marks.txt",
               lambda d: _importer("photomodeler").read(d / "marks.txt", camera=str(d / "camera.json"),
                                                        control=str(d / "dbat.txt"))),
    ReaderCase("photomodeler camera", "camera.json",
               lambda d: _importer("photomodeler").read(d / "marks.txt", camera=str(d / "camera.json"))),
    ReaderCase("photomodeler dbat control", "dbat.txt",
               lambda d: _importer("photomodeler").read(d / "marks.txt", camera=str(d / "camera.json"),
                                                        control=str(d / "dbat.txt"))),
    ReaderCase("csv observations", "obs.csv", _csv),
    ReaderCase("csv control", "control.csv", _csv),
    ReaderCase("csv camera", "camera.json", _csv),
    ReaderCase("csv strip order", "order.txt", _csv),
    ReaderCase("project file", "project.tat", _load),
]}


def mutate(data: bytes, kind: str, where: float, token: str, rnd: int = 0) -> bytes:
    """One mutation of ``data``; ``where`` in [0, 1) places it, ``token`` is the text put in."""
    lines = data.split(b"\n")
    i = min(int(where * len(lines)), len(lines) - 1)
    pos = min(int(where * len(data)), len(data))
    tok = token.encode("utf-8", "surrogatepass")
    if kind == "truncate":
        return data[:pos]
    if kind == "insert_bytes":
        return data[:pos] + bytes((rnd * 37 + k * 101) % 256 for k in range(1 + rnd % 40)) + data[pos:]
    if kind == "token":
        fields = re.split(rb"([,\t ]+)", lines[i])
        if fields:
            j = (rnd % len(fields)) // 2 * 2
            fields[j] = tok
            lines[i] = b"".join(fields)
        return b"\n".join(lines)
    if kind == "duplicate_line":
        return b"\n".join(lines[:i + 1] + [lines[i]] + lines[i + 1:])
    if kind == "delete_line":
        return b"\n".join(lines[:i] + lines[i + 1:])
    if kind == "swap_lines":
        j = (i + 1 + rnd) % len(lines)
        lines[i], lines[j] = lines[j], lines[i]
        return b"\n".join(lines)
    if kind == "crlf":
        return data.replace(b"\n", b"\r\n")
    if kind == "bom":
        return b"\xef\xbb\xbf" + data
    if kind == "long_line":
        return b"\n".join(lines[:i] + [(tok or b"a") * (140_000 // max(1, len(tok or b"a")) + 1)] + lines[i:])
    if kind == "latin1":
        return data[:pos] + b"\xe9\xff" + data[pos:]
    if kind == "deep_json":
        return data[:pos] + b"[" * 60_000 + data[pos:]
    if kind == "drop_column":
        out = []
        for line in lines:
            parts = re.split(rb"[,\t]| +", line.strip())
            if len(parts) > 1:
                parts.pop(rnd % len(parts))
            out.append(b",".join(parts) if b"," in line else b" ".join(parts))
        return b"\n".join(out)
    if kind == "empty":
        return b""
    if kind == "garbage":
        return bytes((rnd * 7919 + k * 104729) % 256 for k in range(2000))
    if kind == "nul_bytes":
        return data[:pos] + b"\x00" * (1 + rnd % 20) + data[pos:]
    raise ValueError(kind)


def classify(call: Callable[[], object], path_hint: str = "") -> tuple[str, str]:
    """('accepted', '') | ('clear', msg) | ('unclear', msg) | ('traceback', 'Type: msg')."""
    try:
        call()
    except (FormatError, ProjectFileError) as exc:
        msg = str(exc)
        if "\n" in msg or len(msg) > MAX_MESSAGE or (path_hint and path_hint not in msg):
            return "unclear", msg[:300]
        return "clear", msg
    except Exception as exc:  # noqa: BLE001 - what the probe counts
        return "traceback", f"{type(exc).__name__}: {str(exc)[:200]}"
    return "accepted", ""


# ----------------------------------------------------------------------------- writers
def _solved():
    from triplet_at.core.samples import strasbourg_project
    from triplet_at.core.solve import solve_project

    p = strasbourg_project()
    return p, solve_project(p, "bundle")


_SOLVED = {}


def solved():
    if "x" not in _SOLVED:
        _SOLVED["x"] = _solved()
    return _SOLVED["x"]


def _exporter(name, out, **options):
    from triplet_at.core.formats.registry import exporter

    p, r = solved()
    return lambda folder: exporter(name).write(p, r, folder / out, **options)


def _report(folder):
    from triplet_at.core.html_report import write_html_report

    p, r = solved()
    return [write_html_report(folder / "report.html", p, r)]


def _solution(folder):
    from triplet_at.core.export import export_solution

    p, r = solved()
    return export_solution(p, r, folder / "solution")


def _project(folder):
    from triplet_at.core.project_file import save_project

    p, _ = solved()
    return [save_project(p, folder / "p.tat")]


WRITERS = {
    "export patb": _exporter("patb", "block"),
    "export opk": _exporter("opk", "orient.txt"),
    "export colmap": lambda folder: (folder / "colmap").mkdir(exist_ok=True) or _exporter("colmap", "colmap")(folder),
    "export control-csv": _exporter("control-csv", "reference.csv"),
    "export photomodeler": _exporter("photomodeler", "marks.txt"),
    "report": _report,
    "solve --export": _solution,
    "project save": _project,
}


def snapshot(folder: Path) -> dict[str, bytes]:
    """Every file under ``folder`` (relative path -> bytes)."""
    out = {}
    for root, _, files in os.walk(folder):
        for f in files:
            p = Path(root) / f
            out[str(p.relative_to(folder))] = p.read_bytes()
    return out


def stray_temporaries(folder: Path) -> list[str]:
    return [k for k in snapshot(folder) if Path(k).name.startswith(".") and k.endswith(".tmp")]
