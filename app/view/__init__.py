"""Qt-free front-end services shared by the GUI and the command line: the tile pyramid of the
scans, predictions, snapping, numeric entry, the 3D scene (pyvista) and the HTML report export."""
