"""`triplet-at solve --export DIR`: the solution as CSV and JSON (a stable contract).

photos.csv     photo,X0,Y0,Z0,omega_deg,phi_deg,kappa_deg      (ground system, metres)
points.csv     point,role,X,Y,Z                                (every point: control, check, tie)
residuals.csv  photo,point,vx_um,vy_um,wx,wy,rx,ry,flag        (w standardised, r redundancy number)
summary.json   method, sigma0, iterations, solve_seconds, check_rmse_m [X, Y, Z], flagged [[photo, point, axis]]
"""
from __future__ import annotations

import csv
import json
import math
from pathlib import Path

from .atomic import AtomicBatch
from .model import Project
from .report import SolveReport


def _fmt(x, digits=6):
    if x is None or (isinstance(x, float) and not math.isfinite(x)):
        return ""
    return f"{x:.{digits}f}"


def _csv(rows, header) -> str:
    import io

    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(header)
    w.writerows(rows)
    return buf.getvalue()


def export_solution(project: Project, report: SolveReport, folder) -> list[Path]:
    folder = Path(folder)
    try:
        folder.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        from .atomic import OutputError

        raise OutputError(folder, f"cannot make the folder: {exc.strerror or exc}") from None
    out = []
    files = AtomicBatch()  # the four files together: a failure leaves the old export or none
    _write_atomic = files.add
    rows = []
    for p in project.photos:
        e = report.photos.get(p.id)
        if e is None:
            continue
        rows.append([p.id, _fmt(e.X0, 4), _fmt(e.Y0, 4), _fmt(e.Z0, 4), _fmt(e.omega_deg, 6), _fmt(e.phi_deg, 6),
                     _fmt(e.kappa_deg, 6)])
    path = folder / "photos.csv"
    _write_atomic(path, _csv(rows, ["photo", "X0", "Y0", "Z0", "omega_deg", "phi_deg", "kappa_deg"]))
    out.append(path)
    rows = [[q, report.point_roles.get(q, project.point_role(q)), _fmt(x[0], 4), _fmt(x[1], 4), _fmt(x[2], 4)]
            for q, x in sorted(report.points.items())]
    path = folder / "points.csv"
    _write_atomic(path, _csv(rows, ["point", "role", "X", "Y", "Z"]))
    out.append(path)
    rows = [[ph, pt, _fmt(vx, 3), _fmt(vy, 3), _fmt(wx, 3), _fmt(wy, 3), _fmt(rx, 4), _fmt(ry, 4), flag]
            for ph, pt, vx, vy, wx, wy, rx, ry, flag in report.residuals.rows()]
    path = folder / "residuals.csv"
    _write_atomic(path, _csv(rows, ["photo", "point", "vx_um", "vy_um", "wx", "wy", "rx", "ry", "flag"]))
    out.append(path)
    s = report.summary()
    summary = {k: s[k] for k in ("method", "sigma0", "iterations", "solve_seconds", "check_rmse_m", "flagged")}
    summary.update({k: s[k] for k in ("converged", "redundancy", "control_rmse_m", "counts", "solved_at")})
    summary.update({k: s[k] for k in ("flagged_control", "global_test", "snooping") if k in s})
    path = folder / "summary.json"
    _write_atomic(path, json.dumps(summary, indent=1) + "\n")
    out.append(path)
    files.commit()
    return out
