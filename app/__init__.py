"""The front ends of triplet-at: ``cli`` (the command line), ``view`` (Qt-free services the
front ends share) and ``gui`` (the PySide6 workstation). Only ``gui`` imports Qt."""
