"""Every undo command: do -> undo -> redo returns to equal states, and emits events."""
import pytest

from triplet_at.core.commands import (AddMeasurement, CommandError, CommandStack, Macro, MoveMeasurement, RemoveMeasurement,
                           RenamePoint, SetAttributes, SetGroundPoint, SetMeasurementActive, SetResults)
from triplet_at.core.model import GroundPoint, Measurement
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
    ]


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
