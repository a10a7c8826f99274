"""Fixtures of every test: the log file of the entry points goes to a session folder, never to the
user's log folder (``app.view.paths``)."""
import os

import pytest


@pytest.fixture(scope="session", autouse=True)
def _log_folder(tmp_path_factory):
    if "TRIPLET_AT_LOG_DIR" not in os.environ:
        os.environ["TRIPLET_AT_LOG_DIR"] = str(tmp_path_factory.mktemp("log"))
    yield
