"""What the extension tests share (a module of its own: `conftest` names several modules).

Blender's user resources go to a temporary folder, set before bpy is first imported.
"""

import os
import pathlib
import secrets
import tempfile

ROOT = pathlib.Path(__file__).resolve().parents[2]
ZIP = ROOT / "dist" / "gabortex-0.1.0.zip"
CLIENT = ROOT / "clients" / "python" / "src"
os.environ.setdefault("BLENDER_USER_RESOURCES", tempfile.mkdtemp(prefix="gabortex-blender-"))
API_KEY = secrets.token_urlsafe(24)
