"""Every undo command: do -> undo -> redo returns to equal states, and emits events."""
import pytest

from triplet_at.core.commands import (AddMeasurement, AddPhotos, CommandError, CommandStack, Macro, MoveMeasurement,
                           RemoveMeasurement, RemovePhotos, RenamePoint, ReplaceContent, SetAttributes, SetCamera,
                           SetGroundPoint, SetMeasurementActive, SetResults, SetStripOrder)
from triplet_at.core.model import Camera, GroundPoint, Measurement, Photo
from triplet_at.core.samples import strasbourg_project


def commands():
    return [
        AddMeasurement("8936", Measurement("new", 10.5, 20.25)),
        AddMeasurement("8936", Measurement("F1", 1.0, 2.0, kind="fiducial")),
        RemoveMeasurement("8937", "317"),
        MoveMeasurement("8937", "317", 4061.5, 913.25),
        SetMeasurementActive([("8937", "317"), ("8938", "351")], False),
        RenamePoint("317", "317b"),
        RenamePoint("317", "X1", photo_id="8811"),
        SetGroundPoint("317", GroundPoint("317", 1.0, 2.0, 3.0, (0.1, 0.1, 0.2), "check")),
        SetGroundPoint("317", None),
        SetGroundPoint("new", GroundPoint("new", role="tie")),
        SetAttributes("settings", {"image_sigma_um": 3.0, "method": "pairs"}),
        SetAttributes("camera:sxb", {"focal_mm": 124.0}),
        SetAttributes("photo:8811", {"strip": 5, "image": "elsewhere/8811.jpg"}),
        SetResults("bundle", {"sigma0": 0.98}),
        Macro([RemoveMeasurement("8937", "333"), AddMeasurement("8937", Measurement("333", 1.0, 1.0))], "re-measure"),
        AddPhotos([Photo("n1", "sxb", image="n1.tif", strip=1, position=3), Photo("n2", "cam2", strip=3)],
                  [Camera("cam2", 100.0)]),
        RemovePhotos(["8936", "9111"]),
        SetCamera("cam2", Camera("cam2", 35.0, pixel_size_mm=0.005)),
        SetCamera("sxb", Camera("sxb", 125.0, (0.1, 0.2))),
        SetCamera("sxb2", Camera("x", 125.0), replaces="sxb"),
        SetStripOrder([["9111", "8938"], ["8937", "8936", "8811"]]),
        ReplaceContent(_imported()),
    ]


def _imported():
    p = strasbourg_project()
    p.control_crs = "EPSG:2056"
    p.points["new"] = GroundPoint("new", 1.0, 2.0, 3.0, (0.0, 0.0, 0.0), "control")
    return p


@pytest.mark.parametrize("cmd", commands(), ids=lambda c: type(c).__name__ + ":" + c.text)
def test_do_undo_redo(cmd):
    project = strasbourg_project()
    before = project.copy()
    events = []
    project.events.connect(events.append)
    cmd.do(project)
    after = project.copy()
    assert after != before
    assert events, "a command must emit a change event"
    cmd.undo(project)
    assert project == before
    cmd.do(project)
    assert project == after


def test_stack_merges_a_drag_into_one_step():
    project = strasbourg_project()
    before = project.copy()
    stack = CommandStack(project)
    for i in range(10):
        stack.push(MoveMeasurement("8937", "317", 4000 + i, 900 + i, merge_key=("drag", 1)))
    m = project.photo("8937").find("317")
    assert (m.x, m.y) == (4009, 909)
    assert stack.undo() and project == before
    assert not stack.undo()
    assert stack.redo() and (project.photo("8937").find("317").x == 4009)


def test_stack_dirty_state():
    project = strasbourg_project()
    stack = CommandStack(project)
    assert not stack.dirty
    stack.push(MoveMeasurement("8937", "317", 1, 2))
    assert stack.dirty
    stack.set_clean()
    assert not stack.dirty
    stack.undo()
    assert stack.dirty
    stack.push(MoveMeasurement("8937", "317", 3, 4))  # a different branch: the saved state is gone
    assert stack.dirty


def test_bad_commands_raise_and_leave_the_document_alone():
    project = strasbourg_project()
    before = project.copy()
    with pytest.raises(CommandError):
        AddMeasurement("8937", Measurement("317", 1, 2)).do(project)
    with pytest.raises(CommandError):
        RemoveMeasurement("8937", "nope").do(project)
    with pytest.raises(CommandError):
        Macro([RemoveMeasurement("8937", "317"), RemoveMeasurement("8937", "nope")]).do(project)
    with pytest.raises(CommandError):
        RenamePoint("317", " ").do(project)
    assert project == before


def test_set_up_commands_refuse_what_breaks_the_document():
    project = strasbourg_project()
    before = project.copy()
    with pytest.raises(CommandError, match="already in the project"):
        AddPhotos([Photo("8811", "sxb")]).do(project)
    with pytest.raises(CommandError, match="no camera"):
        AddPhotos([Photo("n1", "nope")]).do(project)
    with pytest.raises(CommandError, match="used by photo"):
        SetCamera("sxb", None).do(project)
    with pytest.raises(CommandError, match="in no strip"):
        SetStripOrder([["8811", "8936"]]).do(project)
    with pytest.raises(CommandError, match="twice"):
        SetStripOrder([["8811", "8936", "8937", "8938", "9111", "8811"]]).do(project)
    assert project == before


def test_strip_order_is_what_the_strips_show():
    project = strasbourg_project()
    SetStripOrder([["9111", "8938", "8937"], ["8936", "8811"]]).do(project)
    assert [[p.id for p in s] for s in project.strips()] == [["9111", "8938", "8937"], ["8936", "8811"]]


def test_set_attributes_reads_as_the_dialogs_name_the_fields():
    """The undo history says what changed in the operator's words, not the file's field names."""
    assert SetAttributes("settings", {"image_sigma_um": 3.0}).text == "change image sigma (µm) of the settings"
    assert (SetAttributes("camera:sxb", {"principal_point_mm": (0.0, 0.0), "focal_mm": 124.0}).text
            == "change principal point (mm), focal (mm) of camera sxb")
    assert SetAttributes("photo:8811", {"strip": 5}).text == "change strip of photo 8811"
    assert SetAttributes("settings", {"gnss_drift": True}).text == "change GNSS drift of the settings"
    assert SetAttributes("settings", {"io_model": "affine"}).text == "change interior orientation model of the settings"
