"""Build the extension zip: its own files, the client library and its pure-Python
dependencies as wheels, and the manifest listing them (Blender installs the wheels when
the extension is enabled).

    python clients/blender/build.py [--out dist] [--wheels DIR]

`gabortex-client` is built from clients/python (`pip wheel --no-deps`); httpx and what it
needs come from PyPI as py3-none-any wheels (`pip download --only-binary`). numpy is not
bundled: Blender ships its own.
"""

from __future__ import annotations

import argparse
import pathlib
import re
import subprocess
import sys
import tempfile
import tomllib
import zipfile

HERE = pathlib.Path(__file__).resolve().parent
ROOT = HERE.parents[1]
CLIENT = ROOT / "clients" / "python"
SOURCES = ("__init__.py", "blend.py", "core.py", "ops.py", "props.py", "runner.py", "ui.py")


def client_requirements() -> list[str]:
    """The client's dependencies but numpy (Blender's own)."""
    deps = tomllib.loads((CLIENT / "pyproject.toml").read_text())["project"]["dependencies"]
    return [d for d in deps if not re.match(r"numpy\b", d)]


def fetch_wheels(folder: pathlib.Path) -> list[pathlib.Path]:
    pip = [sys.executable, "-m", "pip", "-q"]
    subprocess.run([*pip, "wheel", "--no-deps", "-w", str(folder), str(CLIENT)], check=True)
    subprocess.run(
        [*pip, "download", "--only-binary=:all:", "--platform", "any", "--python-version",
         "3.11", "-d", str(folder), *client_requirements()],
        check=True,
    )  # fmt: skip
    wheels = sorted(folder.glob("*.whl"))
    impure = [w.name for w in wheels if not w.name.endswith("-none-any.whl")]
    if impure:
        raise SystemExit(f"not pure-Python wheels, would not run on every platform: {impure}")
    return wheels


def manifest_with(wheels: list[pathlib.Path]) -> str:
    text = (HERE / "blender_manifest.toml").read_text()
    listed = ", ".join(f'"./wheels/{w.name}"' for w in wheels)
    text, n = re.subn(r"(?m)^wheels = \[\]$", f"wheels = [{listed}]", text)
    if n != 1:
        raise SystemExit("blender_manifest.toml: expected one line `wheels = []`")
    tomllib.loads(text)  # still valid
    return text


def build(out: pathlib.Path, wheel_dir: pathlib.Path) -> pathlib.Path:
    wheels = fetch_wheels(wheel_dir)
    manifest = manifest_with(wheels)
    version = tomllib.loads(manifest)["version"]
    out.mkdir(parents=True, exist_ok=True)
    target = out / f"gabortex-{version}.zip"
    with zipfile.ZipFile(target, "w", zipfile.ZIP_DEFLATED) as z:
        z.writestr("blender_manifest.toml", manifest)
        for name in SOURCES:
            z.write(HERE / name, name)
        for w in wheels:
            z.write(w, f"wheels/{w.name}")
    return target


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=pathlib.Path, default=ROOT / "dist")
    parser.add_argument("--wheels", type=pathlib.Path, help="keep the wheels here")
    args = parser.parse_args()
    if args.wheels:
        args.wheels.mkdir(parents=True, exist_ok=True)
        print(build(args.out, args.wheels))
        return
    with tempfile.TemporaryDirectory() as tmp:
        print(build(args.out, pathlib.Path(tmp)))


if __name__ == "__main__":
    main()
