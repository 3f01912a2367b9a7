"""Blender with the built extension installed and enabled, and a live service for it.

Blender's user resources (where extensions are installed) go to a temporary folder,
set before bpy is first imported; the zip is the one `make blender-extension` built
(built here when missing). The service runs with an API key, so that the preferences'
key is what lets the operators in, and with small render tiles, so that a preview has
many progress steps to follow and to cancel between.
"""

from __future__ import annotations

import os
import pathlib
import sys
import tempfile

import pytest
from extension_env import API_KEY, CLIENT, ROOT, ZIP

_EXIT_STATUS = pytest.StashKey[int]()


def pytest_sessionfinish(session, exitstatus):
    session.config.stash[_EXIT_STATUS] = int(exitstatus)


@pytest.hookimpl(trylast=True)
def pytest_unconfigure(config):
    """Leave a process that imported bpy without running its C++ static destructors.

    bpy 4.5's module, once the extension has been installed and run, deadlocks at
    interpreter exit: a static object's destructor waits on a condition variable that its
    own helper thread still waits on, and the process hangs for ever after the summary
    line. By now pytest has torn the fixtures down (the server stopped) and printed its
    report, so the exit status is all that is left to hand back."""
    if "bpy" in sys.modules:
        sys.stdout.flush()
        sys.stderr.flush()
        os._exit(config.stash.get(_EXIT_STATUS, 1))


@pytest.fixture(scope="session")
def server():
    from server_process import Server

    srv = Server({"GABORTEX_API_KEYS": API_KEY, "GABORTEX_RENDER_TILE_PIXELS": "1024"})
    try:
        srv.wait_ready()
    except BaseException:
        srv.kill()
        raise
    yield srv
    srv.stop()


@pytest.fixture(scope="session")
def extension(server):
    """The extension's module, installed from the zip and enabled, pointed at `server`."""
    bpy = pytest.importorskip("bpy", reason="Blender's bpy is not installed (make test-blender)")
    sources = [*(ROOT / "clients" / "blender").iterdir(), *CLIENT.rglob("*.py")]
    if not ZIP.exists() or max(p.stat().st_mtime for p in sources) > ZIP.stat().st_mtime:
        sys.path.insert(0, str(ROOT / "clients" / "blender"))
        import build  # a zip older than its sources: built again (the wheels from PyPI)

        build.build(ZIP.parent, pathlib.Path(tempfile.mkdtemp()))
    result = bpy.ops.extensions.package_install_files(
        filepath=str(ZIP), repo="user_default", enable_on_install=True
    )
    assert result == {"FINISHED"}
    module = sys.modules["bl_ext.user_default.gabortex"]
    prefs = bpy.context.preferences.addons[module.__name__].preferences
    prefs.url, prefs.api_key = server.url, API_KEY
    return module
