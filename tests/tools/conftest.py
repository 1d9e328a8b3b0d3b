"""The tools' tests use the console's fixtures (a data folder with the session's
pre-plan, a running app)."""

from tests.app.conftest import client, data_dir

__all__ = ["client", "data_dir"]
