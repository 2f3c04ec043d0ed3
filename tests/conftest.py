"""Every test runs in a folder of its own: the project's results/ (datasets, cell store, history, logs)
are never read or written by the suite, and a session that changed them fails (pytest_sessionfinish)."""
from pathlib import Path

import pytest

ROOT = Path(__file__).parents[1]


@pytest.fixture(scope="session", autouse=True)
def _session_folder(tmp_path_factory):
    """The working directory while module- and session-scoped fixtures run (set up before them)."""
    import os

    before = os.getcwd()
    os.chdir(tmp_path_factory.mktemp("session"))
    yield
    os.chdir(before)


@pytest.fixture(autouse=True)
def _own_folder(tmp_path, monkeypatch):
    """The working directory of every test: a relative results/ (the CLI's and the API's default) is the
    test's own, empty one."""
    monkeypatch.chdir(tmp_path)


@pytest.fixture
def project(tmp_path):
    """An empty project folder (experiments/, results/) as the working directory."""
    (tmp_path / "experiments").mkdir(exist_ok=True)
    (tmp_path / "results").mkdir(exist_ok=True)
    return tmp_path


def _snapshot():
    """Every file under the project's results/: (size, mtime) by path."""
    folder = ROOT / "results"
    return {str(p.relative_to(folder)): (p.stat().st_size, p.stat().st_mtime_ns)
            for p in folder.rglob("*") if p.is_file()} if folder.is_dir() else {}


def pytest_sessionstart(session):
    session.config._results_before = _snapshot()


def pytest_sessionfinish(session, exitstatus):
    before = getattr(session.config, "_results_before", None)
    if before is None:
        return
    after = _snapshot()
    changed = sorted(k for k in set(before) | set(after) if before.get(k) != after.get(k))
    if changed:
        print(f"\nthe test session changed the project's results/: {', '.join(changed[:5])}"
              + (" ..." if len(changed) > 5 else ""))
        session.exitstatus = 1
