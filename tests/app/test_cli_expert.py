"""`solve` for experts (issue 12): options into the settings, --json, export of the stored solution, a
closed pipe."""
import json
import subprocess
import sys
from pathlib import Path

import pytest

from triplet_at.app.cli.main import main
from triplet_at.core.project_file import load_project, save_project
from triplet_at.core.synthetic import make_strip
from triplet_at.core.synthetic_cases import control_blunder

ROOT = Path(__file__).resolve().parents[2]


@pytest.fixture
def blunder_project(tmp_path):
    s, q = control_blunder()
    path = tmp_path / "cb.tat"
    save_project(s.project, path)
    return path, q


def test_solve_prints_the_tests_and_json(blunder_project, capsys):
    path, q = blunder_project
    assert main(["solve", str(path), "--method", "triplets"]) == 0
    out = capsys.readouterr().out
    assert "global test passed" in out and f"flagged control 1: {q}/Z" in out
    assert "snooping: w-test, alpha 0.001" in out and "rejected" in out
    assert main(["solve", str(path), "--method", "pairs", "--json", "--test", "tau", "--alpha", "0.01"]) == 0
    cap = capsys.readouterr()
    summary = json.loads(cap.out)
    assert summary["flagged_control"] == [[q, "Z"]] and summary["snooping"]["test"] == "tau"
    assert summary["snooping"]["alpha"] == 0.01 and summary["global_test"]["redundancy"] > 0
    assert "snooping_test=tau" in cap.err


def test_options_reach_the_settings_and_are_kept_with_save(blunder_project, capsys):
    path, _ = blunder_project
    assert main(["solve", str(path), "--method", "quads", "--no-snooping", "--image-sigma-um", "4", "--save",
                 "--start", "similarity"]) == 0
    out = capsys.readouterr().out
    assert "data snooping is off" in out and "--start similarity applies to the bundle only" in out
    p = load_project(path)
    assert p.settings.snooping is False and p.settings.image_sigma_um == 4 and p.settings.start == "similarity"
    assert p.results["quads"]["flagged_control"] == []
    assert main(["solve", str(path), "--method", "triplets", "--alpha", "2"]) == 1
    assert "--alpha 2: must lie between 0 and 1" in capsys.readouterr().err


def test_bundle_options_pass_to_the_bundle_config(tmp_path):
    from triplet_at.core.bundle import BundleConfig
    from triplet_at.core.solve import config_from_settings

    s = make_strip(6, seed=3)
    st = s.project.settings
    st.robust, st.start, st.check_points, st.snooping = "huber", "approximate", "independent", False
    cfg = config_from_settings(s.project, "bundle")
    assert isinstance(cfg, BundleConfig)
    assert (cfg.robust, cfg.initial, cfg.check_points_as_ties, cfg.snooping) == ("huber", "approx", False, False)
    strip_cfg = config_from_settings(s.project, "triplets")
    assert strip_cfg.window.snooping is False and strip_cfg.check_points_as_ties is False


def test_export_without_method_writes_the_stored_solution(tmp_path, capsys):
    s = make_strip(8, seed=4)
    path = tmp_path / "s.tat"
    save_project(s.project, path)
    assert main(["export", "opk", str(path), str(tmp_path / "a.opk")]) == 1
    assert "no orientation to export" in capsys.readouterr().err
    assert main(["solve", str(path), "--method", "triplets", "--save"]) == 0
    capsys.readouterr()
    assert main(["export", "opk", str(path), str(tmp_path / "b.opk")]) == 0
    out = capsys.readouterr().out
    assert "the stored triplets solution of 20" in out
    rows = [r for r in (tmp_path / "b.opk").read_text().splitlines() if not r.startswith("#")]
    assert len(rows) == 8


def test_a_closed_pipe_ends_quietly(blunder_project):
    path, _ = blunder_project
    cmd = f"{sys.executable} -m triplet_at solve {path} --method triplets | head -1"
    res = subprocess.run(["bash", "-o", "pipefail", "-c", cmd], cwd=ROOT, capture_output=True, text=True, timeout=120)
    assert res.stdout.startswith("triplets:") and res.stderr == "", res.stderr


def test_independent_check_points_in_the_strip_methods():
    """--check-points independent: the check points' images take no part in the windows; the points are
    intersected from the resected photos afterwards (a dense strip has ties enough without them)."""
    from triplet_at.core.solve import solve_project
    from triplet_at.core.synthetic_cases import dense_strip

    s = dense_strip(10, per_photo=40, noise_um=5.0)
    tied = solve_project(s.project, "triplets")
    s.project.settings.check_points = "independent"
    indep = solve_project(s.project, "triplets")
    n_check = sum(1 for g in s.project.points.values() if g.role == "check")
    assert len(indep.check_residuals) == len(tied.check_residuals) == n_check
    assert len(indep.residuals) < len(tied.residuals)  # their images are not in the adjustment
    assert all(q not in {p for p in indep.residuals.point_ids} for q, g in s.project.points.items() if g.role == "check")
    assert max(indep.check_rmse_m) < 0.4


def test_self_calibration_and_gnss_from_the_command_line(tmp_path, capsys):
    """solve --self-calibrate ... --prior-eo-sigma ...: the settings, the camera and GNSS tables in the output,
    --save writes the estimated camera into the project with the results; a bad sigma list is one line."""
    sys.path.insert(0, str(ROOT / "tests" / "core"))
    from test_bundle_gnss_selfcal_synthetic import gnss_block

    from triplet_at.core.synthetic_block import with_camera_error

    s = gnss_block(3, 10)
    true = with_camera_error(s, 0.020, (0.010, -0.015), k1=-4e-9)
    path = tmp_path / "block.tat"
    save_project(s.project, path)
    args = ["solve", str(path), "--method", "bundle", "--self-calibrate", "c,pp,k1", "--prior-eo-sigma",
            "0.05,0.05,0.05", "--start", "approximate"]
    assert main(args + ["--save"]) == 0
    out = capsys.readouterr().out
    assert "interior=self-calibration, calibrate=c,pp,k1, prior_eo_sigma=0.05,0.05,0.05" in out
    assert "camera synthetic (Brown (project convention)):" in out and "GNSS/INS observations tested: 90" in out
    assert "(write the calibrated camera(s) synthetic)" in out
    saved = load_project(path)
    cam = saved.cameras["synthetic"]
    assert cam.focal_mm == pytest.approx(true.focal_mm, abs=0.01) and cam.focal_mm != 152.0
    assert saved.settings.interior == "self-calibration" and saved.settings.prior_eo_sigma == "0.05,0.05,0.05"
    stored = saved.results["bundle"]
    assert stored["cameras"][0]["estimated"] == ["c", "x0", "y0", "k1"] and len(stored["orientation_tests"]) == 90
    assert main(["info", str(path), "--json"]) == 0
    assert json.loads(capsys.readouterr().out)["stored_results_stale"] == {"bundle": False}
    assert main(["solve", str(path), "--method", "bundle", "--prior-eo-sigma", "0.05,x"]) == 1
    assert "--prior-eo-sigma: '0.05,x' is not a list of numbers" in capsys.readouterr().err


def test_results_saved_by_solve_are_current_until_the_document_changes(tmp_path, capsys):
    import json

    s = make_strip(6, seed=5)
    path = tmp_path / "s.tat"
    save_project(s.project, path)
    assert main(["solve", str(path), "--method", "triplets", "--image-sigma-um", "4", "--save"]) == 0
    capsys.readouterr()
    assert main(["info", str(path), "--json"]) == 0
    assert json.loads(capsys.readouterr().out)["stored_results_stale"] == {"triplets": False}
    p = load_project(path)
    p.photos[0].points()[0].x += 0.01
    save_project(p, path)
    assert main(["info", str(path), "--json"]) == 0
    assert json.loads(capsys.readouterr().out)["stored_results_stale"] == {"triplets": True}
