"""triplet-at core: the project document, the solvers and their statistics (no Qt)."""

