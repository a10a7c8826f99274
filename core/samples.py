"""The bundled sample projects (built from the data in ``resources/``).

``python -m triplet_at.core.samples`` rebuilds the project files in ``resources/``.
"""
from __future__ import annotations

from pathlib import Path

from .formats.photomodeler import dbat_control_points, read_marks
from .model import Camera, GroundPoint, Measurement, Photo, Project, Settings

def _resources_folder() -> Path:
    """The samples' folder: the package data ``triplet_at.resources`` (``resources/`` of the source
    tree, inside the wheel when installed), found by ``importlib.resources``."""
    from importlib.resources import files

    return Path(str(files("triplet_at.resources")))


RESOURCES = _resources_folder()
STRASBOURG = RESOURCES / "strasbourg"
STRASBOURG_PHOTOS = ["8811", "8936", "8937", "8938", "9111"]  # PhotoModeler photo numbers 1..5
# 8936-8938 are one strip; 8811 and 9111 come from the neighbouring strips.
STRASBOURG_STRIPS = {"8811": (0, 0), "8936": (1, 0), "8937": (1, 1), "8938": (1, 2), "9111": (2, 0)}
STRASBOURG_PROJECT = STRASBOURG / "strasbourg-op0.tat"
SYNTHETIC_PROJECT = RESOURCES / "synthetic" / "synthetic-strip.tat"
CALGARY_PROJECT = RESOURCES / "calgary_pair" / "calgary-pair.tat"


def strasbourg_camera() -> Camera:
    """The Strasbourg scanner camera as DBAT reports it (pp from the top-left corner)."""
    return Camera(
        id="sxb", name="Strasbourg aerial camera (scanned, 6 um)", focal_mm=123.939,
        principal_point_mm=(26.577, -38.811), format_mm=(53.148, 77.976), pixel_size_mm=0.006,
        image_size_px=(8858, 12996),
    )


def strasbourg_project(marks: str = "op0", control: str = "weighted", with_images: bool = True) -> Project:
    """The real Strasbourg data as a project: marks op0/op1, control weighted/fixed.

    Weighted control has sigmas 0.02, 0.02, 0.04 m; fixed control holds every
    coordinate (sigma 0). Image sigma 1 px = 6 um, as in DBAT's adjustment.
    """
    marks_by_photo = read_marks(STRASBOURG / "marks" / f"{marks}-2dpts.txt", STRASBOURG_PHOTOS)
    project = Project(name=f"Strasbourg ({marks}, {control} control)")
    project.control_crs = None  # DBAT's local frame (the original's coordinates, metres)
    cam = strasbourg_camera()
    project.cameras[cam.id] = cam
    project.settings = Settings(image_sigma_um=6.0, method="bundle", io_model="affine")
    for pid in STRASBOURG_PHOTOS:
        strip, pos = STRASBOURG_STRIPS[pid]
        ph = Photo(id=pid, camera_id=cam.id, image=f"images/{pid}.jpg" if with_images else None,
                   strip=strip, position=pos)
        ph.measurements = marks_by_photo.get(pid, [])
        project.photos.append(ph)
    project.points.update(dbat_control_points(
        STRASBOURG / "control" / f"ctrlpts-{'weighted' if control == 'weighted' else 'fixed'}.txt"))
    for _, m in project.iter_measurements():
        if project.point_role(m.point_id) != "tie":
            m.kind = "control"
    project.sort_photos()
    return project


CALGARY = RESOURCES / "calgary_pair"


def calgary_project(image_sigma_um: float = 10.0) -> Project:
    """The real Calgary stereo pair (photos 27, 28) from its refined photo coordinates (mm):
    6 tie points, control 200, 202, 105 and check points 100, 201, 102, 104, 203 (the order of
    the *_refined_mm.txt files); c = 153.358 mm. Control is weighted 1 cm."""
    import numpy as np

    tie = np.loadtxt(CALGARY / "tie_points_refined_mm.txt", delimiter=",", ndmin=2)
    ctl = np.loadtxt(CALGARY / "control_points_refined_mm.txt", delimiter=",", ndmin=2)
    chk = np.loadtxt(CALGARY / "check_points_refined_mm.txt", delimiter=",", ndmin=2)
    cg = np.loadtxt(CALGARY / "control_ground.txt", ndmin=2)
    kg = np.loadtxt(CALGARY / "check_ground.txt", ndmin=2)
    project = Project(name="Calgary pair 27-28 (refined coordinates)")
    project.cameras["rc"] = Camera(id="rc", name="Calgary course camera", focal_mm=153.358)
    project.settings = Settings(image_sigma_um=image_sigma_um, method="pairs")
    left, right = Photo(id="27", camera_id="rc", position=0), Photo(id="28", camera_id="rc", position=1)
    ids = [f"T{i + 1}" for i in range(len(tie))] + [str(int(v)) for v in cg[:, 0]] + [str(int(v)) for v in kg[:, 0]]
    kinds = ["tie"] * len(tie) + ["control"] * len(cg) + ["check"] * len(kg)
    for pid, kind, row in zip(ids, kinds, np.vstack([tie, ctl, chk])):
        left.measurements.append(Measurement(pid, float(row[0]), float(row[1]), "mm", kind=kind))
        right.measurements.append(Measurement(pid, float(row[2]), float(row[3]), "mm", kind=kind))
    project.photos = [left, right]
    for row in cg:
        pid = str(int(row[0]))
        project.points[pid] = GroundPoint(pid, *map(float, row[1:4]), sigma_m=(0.01, 0.01, 0.01), role="control")
    for row in kg:
        pid = str(int(row[0]))
        project.points[pid] = GroundPoint(pid, *map(float, row[1:4]), role="check")
    return project


def default_sample() -> Path:
    """The project `triplet-at` opens with no arguments."""
    return STRASBOURG_PROJECT


def main() -> None:  # pragma: no cover - maintenance entry point
    from .project_file import save_project

    save_project(strasbourg_project(), STRASBOURG_PROJECT, keep_backup=False)
    print(f"wrote {STRASBOURG_PROJECT}")
    save_project(calgary_project(), CALGARY_PROJECT, keep_backup=False)
    print(f"wrote {CALGARY_PROJECT}")
    try:
        from .synthetic import write_sample
    except ImportError:
        return
    path = write_sample(SYNTHETIC_PROJECT)
    print(f"wrote {path}")


if __name__ == "__main__":
    main()
