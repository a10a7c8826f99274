"""Automatic measurement: fiducials (interior orientation) and tie points, proposed for review.

* ``images``     -- the image interface the matchers read (reduced levels, full-resolution
                    windows): ``app.image_pyramid.ImagePyramid`` or an in-memory ``ArrayImage``;
* ``templates``  -- fiducial templates, cut from a measured photo or drawn (cross, dot, circle,
                    dot-in-square);
* ``fiducials``  -- automatic interior orientation (NCC on a reduced level, then least-squares
                    matching at full resolution, the IO fitted and checked);
* ``ties``       -- automatic tie points (SIFT on a reduced level, RANSAC on the fundamental
                    matrix, LSM at full resolution, chained into three-ray points, thinned by
                    von Gruber areas);
* ``hand_check`` -- the hand measurements of a point checked by matching its rays onto each
                    other: names the photo at fault (which a triplet cannot tell for an x error).

Everything here is Qt-free; results are report objects, and the changes to the project are
undoable commands (``core.commands``) whose measurements are marked ``source="automatic"``.
A measurement placed by hand is never replaced.
"""
