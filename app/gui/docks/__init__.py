"""The main window's dock panels, one module each: each reads the controller and requests edits from it."""
