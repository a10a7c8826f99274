"""The command line, ``triplet-at``: thin wrappers that call the core's stages (no Qt; the
``gui`` command imports the GUI only when it runs)."""
from triplet_at.app.cli.main import build_parser, main

__all__ = ["build_parser", "main"]
