"""The bundled samples (data, not code): shipped inside the wheel and found with
``importlib.resources`` (``triplet_at.core.samples``)."""
