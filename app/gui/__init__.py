"""The PySide6 workstation: the main window, its docks and views, the controller and undo."""
