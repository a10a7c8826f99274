"""Security of what enters and leaves the program (issue 16): markup in ids is escaped in the
HTML report, image paths outside the project folder are named when a project opens, and the
package never evaluates, unpickles or hands to a shell anything (a grep of the source)."""
from __future__ import annotations

import re
from pathlib import Path

from triplet_at.core.html_report import html_report, write_html_report
from triplet_at.core.project_file import images_outside_folder, outside_images_message, save_project
from triplet_at.core.samples import strasbourg_project
from triplet_at.core.solve import solve_project

ROOT = Path(__file__).resolve().parents[2]
SCRIPT_ID = "<script>alert(1)</script>"
IMG_ID = '"><img onerror=alert(2) src=x>'


def test_markup_ids_are_escaped_in_the_html_report(tmp_path):
    p = strasbourg_project(with_images=False)
    old_photo = p.photos[0].id
    p.photos[0].id = SCRIPT_ID
    point = next(g for g in p.points.values() if g.role == "control")
    old_point = point.id
    point.id = IMG_ID
    del p.points[old_point]
    p.points[IMG_ID] = point
    for ph in p.photos:
        for m in ph.measurements:
            if m.point_id == old_point:
                m.point_id = IMG_ID
    p.name = "</title><script>alert(3)</script>"
    report = solve_project(p, "bundle")
    assert old_photo and (SCRIPT_ID in report.photos or any(SCRIPT_ID in str(r) for r in report.residuals.rows()))
    out = write_html_report(tmp_path / "r.html", p, report)
    text = out.read_text()
    assert "<script>alert" not in text and "<img onerror" not in text and 'onerror=alert(2) src=x>' not in text
    assert "&lt;script&gt;alert(1)&lt;/script&gt;" in text
    assert "&quot;&gt;&lt;img onerror=alert(2) src=x&gt;" in text or "&#x27;" in text or "&quot;" in text
    assert html_report(p, report).count("<script") == text.count("<script")  # only the report's own, if any


def test_images_outside_the_project_folder_are_listed(tmp_path, capsys):
    from triplet_at.app.cli.main import main

    p = strasbourg_project(with_images=False)
    p.photos[0].image = "../secret/a.jpg"
    p.photos[1].image = "/etc/passwd"
    p.photos[2].image = "images/inside.jpg"
    path = tmp_path / "p.tat"
    save_project(p, path, keep_backup=False)
    outside = images_outside_folder(p, path)
    assert outside == [(p.photos[0].id, "../secret/a.jpg"), (p.photos[1].id, "/etc/passwd")]
    assert outside_images_message(outside).startswith("2 image path(s) point outside the project's folder")
    assert main(["info", str(path)]) == 0
    assert "2 image path(s) point outside the project's folder" in capsys.readouterr().out


FORBIDDEN = [
    (r"(?<![\w.])eval\(", "eval"),
    (r"(?<![\w.])exec\(", "exec"),
    (r"\bimport pickle\b|\bfrom pickle\b|\bpickle\.", "pickle"),
    (r"\bmarshal\.", "marshal"),
    (r"shell\s*=\s*True", "shell=True"),
    (r"\bos\.system\(|\bos\.popen\(", "os.system/popen"),
    (r"yaml\.load\(", "yaml.load"),
    (r"(?<![\w.])compile\(", "compile"),
]


def test_no_eval_pickle_or_shell_calls_in_the_package():
    found = []
    for folder in ("core", "app"):
        for f in (ROOT / folder).rglob("*.py"):
            for lineno, line in enumerate(f.read_text().splitlines(), 1):
                code = line.split("#", 1)[0]
                for pattern, what in FORBIDDEN:
                    if re.search(pattern, code) and not re.search(r"\.exec\(\)", code):  # Qt's dialog.exec()
                        found.append(f"{f.relative_to(ROOT)}:{lineno}: {what}: {line.strip()}")
    assert not found, "\n".join(found)
