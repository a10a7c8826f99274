"""Checking hand measurements by image matching (core.auto.hand_check) on the rendered synthetic strip.

The sample's two planted blunders (truth.json) are 150 um (1.5 px): one in x on the three-ray control
point 1-09C of photo 1-08 -- which the triplet's data snooping cannot pin on a photo, the three x
residuals share one condition and have equal |w| -- and one in y on tie point 1-06U of photo 1-06.
"""
import json
from pathlib import Path

import pytest

from triplet_at.core.auto.hand_check import HandCheckConfig, check_hand_measurements
from triplet_at.core.auto.images import ArrayImage
from triplet_at.core.project_file import load_project

ROOT = Path(__file__).resolve().parents[2]
SYN = ROOT / "resources" / "synthetic"
PHOTOS = ["1-05", "1-06", "1-07", "1-08", "1-09", "1-10"]


@pytest.fixture(scope="module")
def strip():
    project = load_project(SYN / "synthetic-strip.tat")
    images = {p: ArrayImage.from_file(SYN / f"images/{p}.jpg") for p in PHOTOS}
    project.photos = [ph for ph in project.photos if ph.id in images]
    return project, images


def test_the_planted_blunders_are_pinned_on_their_photos(strip):
    project, images = strip
    chk = check_hand_measurements(project, lambda ph: images[ph.id])
    planted = {(b["photo"], b["point"]) for b in json.loads((SYN / "truth.json").read_text())["blunders"]}
    assert {(r.photo_id, r.point_id) for r in chk.suspects} == planted, chk.brief()
    for r in chk.suspects:
        assert 1.2 < r.distance_px < 1.8, r.line()  # the blunder is 1.5 px
    x_blunder = next(r for r in chk.suspects if r.point_id == "1-09C")
    assert abs(x_blunder.dx_px) > 1.2 and abs(x_blunder.dy_px) < 0.3  # along x, the axis planted
    good = [r for r in chk.rays if not r.suspect]
    assert good and all(r.transfers >= 1 and r.distance_px < 0.5 for r in good)
    assert chk.points_checked >= 10
    assert "2 suspect" in chk.brief() and "1-09C on 1-08" in chk.brief()


def test_a_corrected_measurement_passes_and_the_threshold_is_the_operators(strip):
    project, images = strip
    q = project.copy()
    m = q.photo("1-08").find("1-09C")
    bad = next(r for r in check_hand_measurements(q, lambda ph: images[ph.id], point_ids=["1-09C"]).suspects)
    m.x += bad.dx_px
    m.y += bad.dy_px  # moved to where the matching finds it
    again = check_hand_measurements(q, lambda ph: images[ph.id], point_ids=["1-09C"])
    assert not again.suspects and len(again.rays) == 3
    lax = check_hand_measurements(project, lambda ph: images[ph.id], HandCheckConfig(max_discrepancy_px=2.0))
    assert not lax.suspects
    coarse = project.copy()
    coarse.settings.image_sigma_um = 50.0  # marks of 0.5 px sigma: 1.5 px is within 4 sigma
    chk = check_hand_measurements(coarse, lambda ph: images[ph.id], point_ids=["1-09C"])
    assert not chk.suspects and all(r.limit_px == pytest.approx(2.0) for r in chk.rays)


def test_points_with_two_rays_and_automatic_rays_are_not_checked(strip):
    project, images = strip
    q = project.copy()
    q.photo("1-10").find("1-09C").active = False  # 1-09C keeps two hand rays: the ray at fault cannot be told
    q.photo("1-05").find("1-06U").source = "automatic"  # and 1-06U two hand rays
    chk = check_hand_measurements(q, lambda ph: images[ph.id], point_ids=["1-09C", "1-06U"])
    assert chk.points_checked == 0 and not chk.rays


def test_an_unreadable_photo_is_named(strip):
    project, images = strip

    def opener(ph):
        if ph.id == "1-06":
            raise OSError("cannot read image 1-06.jpg: truncated")
        return images[ph.id]

    chk = check_hand_measurements(project, opener)
    assert any("photo 1-06" in s and "truncated" in s for s in chk.skipped)
    assert all(r.photo_id != "1-06" for r in chk.rays)


def test_cli_autotie_check_hand_names_the_photo(tmp_path, capsys):
    from triplet_at.app.cli.main import main
    from triplet_at.core.project_file import save_project

    p = load_project(SYN / "synthetic-strip.tat")
    p.photos = [ph for ph in p.photos if ph.id in ("1-08", "1-09", "1-10")]
    for ph in p.photos:
        ph.image = str(SYN / ph.image)
    path = tmp_path / "three.tat"
    save_project(p, path, keep_backup=False)
    assert main(["autotie", str(path), "--per-area", "1", "--max-per-photo", "6", "--check-hand", "-q"]) == 1
    out = capsys.readouterr().out
    assert "point 1-09C on 1-08: SUSPECT" in out and "1 suspect" in out
    assert "automatic tie points:" in out
