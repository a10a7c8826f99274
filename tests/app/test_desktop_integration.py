"""The application icon, the freedesktop .desktop file and the MIME type of project files."""
import configparser
import shutil
import subprocess
import sys
import xml.etree.ElementTree as ET
from pathlib import Path

import pytest

from triplet_at.core.samples import RESOURCES

ROOT = Path(__file__).resolve().parents[2]
ICONS = RESOURCES / "icons"
MIME_NS = "{http://www.freedesktop.org/standards/shared-mime-info}"


def desktop_entry() -> dict:
    parser = configparser.ConfigParser(interpolation=None)
    parser.optionxform = str
    parser.read(RESOURCES / "triplet-at.desktop", encoding="utf-8")
    return dict(parser["Desktop Entry"])


def test_desktop_file_starts_the_gui_entry_point_with_the_icon():
    entry = desktop_entry()
    if sys.version_info >= (3, 11):
        import tomllib

        scripts = tomllib.loads((ROOT / "pyproject.toml").read_text(encoding="utf-8"))["project"]["gui-scripts"]
        assert entry["Exec"].split()[0] in scripts
    assert entry["Exec"] == "triplet-at-gui %f" and entry["Type"] == "Application"
    assert (ICONS / f"{entry['Icon']}.svg").is_file() and (ICONS / f"{entry['Icon']}.png").is_file()


def test_mime_type_of_project_files():
    entry = desktop_entry()
    mime = ET.parse(RESOURCES / "triplet-at-mime.xml").getroot().find(f"{MIME_NS}mime-type")
    assert entry["MimeType"] == mime.get("type") + ";"
    assert mime.find(f"{MIME_NS}glob").get("pattern") == "*.tat"
    # the magic string is what the saver writes near the start of every project file
    magic = mime.find(f"{MIME_NS}magic/{MIME_NS}match")
    head = (RESOURCES / "strasbourg" / "strasbourg-op0.tat").read_text(encoding="utf-8")[:64]
    assert magic.get("value") in head


@pytest.mark.skipif(shutil.which("desktop-file-validate") is None, reason="desktop-file-utils not installed")
def test_desktop_file_validates():
    r = subprocess.run(["desktop-file-validate", str(RESOURCES / "triplet-at.desktop")], capture_output=True, text=True)
    assert r.returncode == 0 and not r.stdout.strip(), r.stdout + r.stderr


def test_icon_renders(qapp):
    from PySide6.QtGui import QImage
    from PySide6.QtSvg import QSvgRenderer

    from triplet_at.app.gui.main import application_icon

    assert QSvgRenderer(str(ICONS / "triplet-at.svg")).isValid()
    png = QImage(str(ICONS / "triplet-at.png"))
    assert (png.width(), png.height()) == (256, 256)
    assert png.pixelColor(128, 128).alpha() == 255 and png.pixelColor(0, 0).alpha() == 0  # drawn, corners clear
    icon = application_icon()
    assert not icon.isNull() and not icon.pixmap(48, 48).isNull()
