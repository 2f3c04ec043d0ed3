import pytest


@pytest.fixture
def project(tmp_path, monkeypatch):
    """An empty project folder (experiments/, results/) as the working directory."""
    (tmp_path / "experiments").mkdir()
    (tmp_path / "results").mkdir()
    monkeypatch.chdir(tmp_path)
    return tmp_path
