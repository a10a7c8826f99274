"""triplet-at: a photogrammetry workstation for analytical aerotriangulation by triplets
(E. M. Mikhail, 1961), pairs, quadruplets and a sparse bundle adjustment.

One installed package with three layers (``docs/architecture.md``):

- ``triplet_at.core``: the project document, the solvers and their statistics (numpy/scipy, no Qt);
- ``triplet_at.app.view``: Qt-free front-end services (image pyramid, predictions, snapping, the
  3D scene, the report export);
- ``triplet_at.app.gui``: the PySide6 workstation; ``triplet_at.app.cli``: the command line.

The folders are ``core/``, ``app/`` and ``resources/`` at the top of the source tree, mapped onto
this package by ``pyproject.toml``.
"""
__version__ = "0.2.0"
