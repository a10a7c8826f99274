"""`triplet-at fiducials` and `triplet-at autotie`: automatic measurement from the command line.

    triplet-at fiducials PROJECT [--photos ID ...] [--template-photo ID | --mark cross --mark-size-mm 3]
                         [--save]
    triplet-at autotie PROJECT [--per-area N] [--max-per-photo N] [--photos ID ...] [--check-hand] [--save]

Both only call the Qt-free stages of ``core.auto``; the photos are read through the tiled
image pyramid (``app.image_pyramid``, built once and cached on disk). Without ``--save``
nothing is written. Exit code 1 when a photo could not be processed or needs review.
"""
from __future__ import annotations

import sys
from pathlib import Path


def _opener(project_path: Path):
    """photo -> ImageSource (the image pyramid, built in this thread on first use)."""
    from triplet_at.app.view.image_pyramid import ImagePyramid, ImagePyramidError

    base = project_path.resolve().parent

    def open_photo(photo):
        if not photo.image:
            raise OSError(f"photo {photo.id}: no image file in the project")
        path = (base / photo.image) if not Path(photo.image).is_absolute() else Path(photo.image)
        try:
            return ImagePyramid.open(path, background=False)
        except ImagePyramidError as exc:
            raise OSError(f"photo {photo.id}: {exc}") from exc

    return open_photo


class _Progress:
    """One self-overwriting progress line on stderr."""

    def __init__(self, enabled: bool) -> None:
        self.enabled = enabled and sys.stderr.isatty()
        self.plain = enabled and not self.enabled
        self.last = ""

    def __call__(self, done: int, total: int, what: str) -> None:
        line = f"[{done}/{total}] {what}"
        if self.enabled:
            print("\r" + line.ljust(60), end="", file=sys.stderr, flush=True)
        elif self.plain and what != self.last:
            print(line, file=sys.stderr, flush=True)
        self.last = what

    def close(self) -> None:
        if self.enabled:
            print(file=sys.stderr)


def _cmd_fiducials(args) -> int:
    # core.auto is imported by its commands only (its matching pulls in scipy.signal/ndimage: ~1 s of start-up);
    # AutoError is a ValueError: one line on stderr, exit 1
    from triplet_at.core.auto.fiducials import AutoError, FiducialConfig, fiducial_commands, measure_fiducials
    from triplet_at.core.auto.templates import draw_template
    from triplet_at.core.project_file import load_project_with_fingerprint

    path = Path(args.project)
    project, fingerprint = load_project_with_fingerprint(path)
    ids = args.photos or project.photo_ids()
    unknown = [i for i in ids if i not in project.photo_ids()]
    if unknown:
        raise AutoError(f"no photo {', '.join(unknown)} in {path}")
    templates = None
    if args.mark:
        templates = {}
        for cam in project.cameras.values():
            if cam.fiducials_mm and cam.pixel_size_mm:
                t = draw_template(args.mark, cam.pixel_size_mm, args.mark_size_mm, args.line_mm, args.dot_mm,
                                  dark=args.dark)
                templates[cam.id] = {f: t for f in cam.fiducials_mm}
    elif args.template_photo:
        from triplet_at.core.auto.fiducials import default_template_half_size
        from triplet_at.core.auto.templates import templates_from_photo

        tp = project.photo(args.template_photo)
        cam = project.cameras[tp.camera_id]
        templates = {cam.id: templates_from_photo(_opener(path)(tp), tp, cam, default_template_half_size(cam))}
    cfg = FiducialConfig(search_radius_mm=args.search_mm)
    progress = _Progress(not args.quiet)
    run = measure_fiducials(project, _opener(path), ids, cfg, templates, progress=progress)
    progress.close()
    for res in run.photos:
        print(res.line())
    print(run.brief())
    if args.save:
        _save(path, project, fingerprint, fiducial_commands(project, run), f"saved the automatic fiducials in {path}")
    return 1 if run.needing_review() else 0


def _save(path: Path, project, fingerprint, command, done: str) -> None:
    """Apply the measurement ``command`` to the project file ``path`` under its lock, as ``solve --save``
    stores results: refused (ProjectChangedError, nothing written) if the file's data changed on disk while
    the photos were being measured; its stored results, if another program saved some meanwhile, are kept."""
    from triplet_at.core.project_file import ProjectChangedError, content_without_results, update_project

    if command is None:
        print("nothing to save")
        return
    loaded = content_without_results(project)

    def change(fresh):
        if fresh is not project and content_without_results(fresh) != loaded:
            raise ProjectChangedError(path, ["changed on disk while the photos were being measured; nothing "
                                             "saved (run again)"])
        command.do(fresh)

    update_project(path, change, known=(fingerprint, project))
    print(done)


def _cmd_autotie(args) -> int:
    from triplet_at.core.auto.ties import TieConfig, find_tie_points, tie_commands
    from triplet_at.core.project_file import load_project_with_fingerprint

    path = Path(args.project)
    project, fingerprint = load_project_with_fingerprint(path)
    cfg = TieConfig(per_area=args.per_area, max_per_photo=args.max_per_photo)
    if args.areas:
        cfg.areas = tuple(args.areas)
    opener = _opener(path)
    suspects = 0
    if args.check_hand:
        from triplet_at.core.auto.hand_check import check_hand_measurements

        check = check_hand_measurements(project, opener)
        for ray in check.rays:
            if ray.suspect or not ray.transfers:
                print(ray.line())
        for line in check.skipped:
            print(line)
        print(check.brief())
        suspects = len(check.suspects)
    progress = _Progress(not args.quiet)
    run = find_tie_points(project, opener, cfg, args.photos, progress=progress)
    progress.close()
    per = run.per_photo()
    for pid, n in per.items():
        print(f"  {pid:<12s} {n:4d} points, {run.features.get(pid, 0):6d} features (level {run.detection_level.get(pid, 0)})")
    print(run.brief())
    if args.save:
        _save(path, project, fingerprint, tie_commands(project, run), f"saved {len(run.points)} automatic tie points in {path}")
    return 1 if run.problems or suspects else 0


def add_commands(sub) -> None:
    f = sub.add_parser("fiducials", help="measure the fiducials automatically and fit the interior orientation")
    f.add_argument("project")
    f.add_argument("--photos", nargs="+", metavar="ID", help="only these photos (default: all)")
    f.add_argument("--template-photo", metavar="ID",
                   help="cut the templates from this photo's hand-measured fiducials (default: the photo with most)")
    f.add_argument("--mark", choices=["cross", "dot", "circle", "dot_in_square"], help="a drawn template instead")
    f.add_argument("--mark-size-mm", type=float, default=3.0, help="drawn mark: width tip to tip (mm)")
    f.add_argument("--line-mm", type=float, default=0.1, help="drawn mark: line width (mm)")
    f.add_argument("--dot-mm", type=float, default=0.5, help="drawn mark: dot diameter (mm)")
    f.add_argument("--dark", action="store_true", help="drawn mark: dark on a light ground")
    f.add_argument("--search-mm", type=float, default=None, help="search radius around the nominal position (mm)")
    f.add_argument("--save", action="store_true", help="store the marks found in the project (hand ones are kept)")
    f.add_argument("-q", "--quiet", action="store_true", help="no progress line")
    f.set_defaults(func=_cmd_fiducials)

    t = sub.add_parser("autotie", help="find tie points automatically along the strips")
    t.add_argument("project")
    t.add_argument("--per-area", type=int, default=5, metavar="N", help="points per von Gruber area (default 5)")
    t.add_argument("--areas", type=int, nargs=2, metavar=("NX", "NY"), help="areas across, along (default 3 3)")
    t.add_argument("--max-per-photo", type=int, default=60, metavar="N", help="points per photo at most (default 60)")
    t.add_argument("--photos", nargs="+", metavar="ID", help="only these photos")
    t.add_argument("--check-hand", action="store_true",
                   help="first check the hand measurements of every point on three or more photos by image matching "
                        "and name the rays the other rays do not find (the photo at fault, which the triplet's "
                        "snooping cannot tell for an error in x); nothing is changed")
    t.add_argument("--save", action="store_true", help="add the points to the project")
    t.add_argument("-q", "--quiet", action="store_true", help="no progress line")
    t.set_defaults(func=_cmd_autotie)
