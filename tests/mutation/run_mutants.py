"""Named mutants: each one a known bug, put back on purpose, that the tests must catch.

Every entry of `mutants.toml` (next to this file) names a source file, an exact snippet
of it, the snippet's replacement (the bug), and the tests that must fail with it. The
checked-out tree (tracked and untracked files, `git ls-files`) is copied into a temporary
directory once per parallel job; for each mutant the snippet is replaced in a copy, pytest
runs the named tests against that copy (its packages first on PYTHONPATH, for the servers
the tests start too), and the original is restored before the copy takes the next mutant.

The check fails when a mutant survives (its tests pass), when its tests error out instead
of failing (a replacement that does not import, a node id that no longer exists), or when
a snippet is missing or ambiguous: code that moved must bring its mutants along, so the
list cannot silently go stale.

Mutants in service and client code leave the kernels as they are, so every run shares the
checkout's Warp kernel cache (`WARP_CACHE_PATH`) and compiles nothing.

    python tests/mutation/run_mutants.py            # all mutants (`make mutants`)
    python tests/mutation/run_mutants.py NAME ...   # only these
    python tests/mutation/run_mutants.py --list
"""

from __future__ import annotations

import argparse
import os
import pathlib
import queue
import re
import shutil
import subprocess
import sys
import tempfile
import time
import tomllib
from concurrent.futures import ThreadPoolExecutor

ROOT = pathlib.Path(__file__).resolve().parents[2]
MUTANTS = pathlib.Path(__file__).with_name("mutants.toml")
# pytest's exit status 1 means "tests failed": the only way a mutant counts as killed
KILLED = 1
ERRORED = "ERROR: the tests errored instead of failing"


def load(path: pathlib.Path = MUTANTS) -> list[dict]:
    """The mutants, each checked for the keys the runner needs."""
    mutants = tomllib.loads(path.read_text())["mutant"]
    names = set()
    for m in mutants:
        missing = {"name", "file", "original", "replacement", "tests"} - set(m)
        if missing:
            raise SystemExit(f"{path}: mutant {m.get('name', '?')} lacks {sorted(missing)}")
        if m["name"] in names:
            raise SystemExit(f"{path}: two mutants named {m['name']}")
        names.add(m["name"])
    return mutants


SKIP_DIRS = {".git", ".venv", ".warp_cache", ".pytest_cache", ".ruff_cache", "__pycache__"}


def copy_tree(dest: pathlib.Path) -> None:
    """The checkout's tracked and untracked (not ignored) files into `dest` (without git:
    everything but the virtual environment, caches and build outputs)."""
    try:
        listed = subprocess.run(
            ["git", "ls-files", "-z", "--cached", "--others", "--exclude-standard"],
            cwd=ROOT,
            check=True,
            capture_output=True,
        ).stdout.split(b"\0")
    except (OSError, subprocess.CalledProcessError):
        shutil.copytree(ROOT, dest, ignore=shutil.ignore_patterns(*SKIP_DIRS, "*.egg-info"))
        return
    for raw in listed:
        if not raw:
            continue
        rel = raw.decode()
        src = ROOT / rel
        if not src.is_file():  # deleted in the work tree but still in the index
            continue
        target = dest / rel
        target.parent.mkdir(parents=True, exist_ok=True)
        shutil.copy2(src, target)


def run_one(mutant: dict, tree: pathlib.Path, env: dict) -> tuple[str, float, str]:
    """(verdict, seconds, pytest's tail): verdict killed, SURVIVED, or an ERROR."""
    path = tree / mutant["file"]
    if not path.is_file():
        return f"ERROR: no file {mutant['file']}", 0.0, ""
    text = path.read_text()
    count = text.count(mutant["original"])
    if count != 1:
        where = "not found" if count == 0 else f"found {count} times"
        return f"ERROR: snippet {where} in {mutant['file']} (update mutants.toml)", 0.0, ""
    path.write_text(text.replace(mutant["original"], mutant["replacement"]))
    start = time.perf_counter()
    try:
        proc = subprocess.run(
            [sys.executable, "-m", "pytest", "-x", "-q", "-p", "no:cacheprovider", "--no-header"]
            + list(mutant["tests"]),
            cwd=tree,
            env=env,
            capture_output=True,
            text=True,
            timeout=600,
        )
    except subprocess.TimeoutExpired:
        return "ERROR: the tests ran past 600 s", time.perf_counter() - start, ""
    finally:
        path.write_text(text)
    seconds = time.perf_counter() - start
    tail = "\n".join((proc.stdout + proc.stderr).strip().splitlines()[-15:])
    if proc.returncode == KILLED:
        # a test must fail on the bug: errors in fixtures (a server that did not start)
        # say nothing about the tests
        if re.search(r"\b\d+ failed\b", tail):
            return "killed", seconds, tail
        return ERRORED, seconds, tail
    if proc.returncode == 0:
        return "SURVIVED", seconds, tail
    if proc.returncode in (2, 3):  # interrupted or internal error: collection, fixtures
        return ERRORED, seconds, tail
    return f"ERROR: pytest exited {proc.returncode}", seconds, tail


def package_env(tree: pathlib.Path) -> dict:
    """The environment that makes `tree`'s packages the ones imported, in the tests and in
    the servers they start, with the checkout's kernel cache."""
    paths = [str(tree), str(tree / "clients" / "python" / "src"), os.environ.get("PYTHONPATH")]
    return {
        **os.environ,
        "PYTHONPATH": os.pathsep.join(p for p in paths if p),
        "WARP_CACHE_PATH": os.environ.get("WARP_CACHE_PATH", str(ROOT / ".warp_cache")),
        "PYTHONDONTWRITEBYTECODE": "1",
    }


def check_imports(tree: pathlib.Path, env: dict) -> None:
    """Fail unless `tree`'s service and client packages are the ones imported there."""
    probe = "import service, gabortex_client as c; print(service.__file__); print(c.__file__)"
    found = subprocess.run(
        [sys.executable, "-c", probe], cwd=tree, env=env, check=True, capture_output=True, text=True
    ).stdout.split()
    for where in found:
        if not pathlib.Path(where).resolve().is_relative_to(tree.resolve()):
            raise SystemExit(f"mutants: the copy's packages are shadowed ({where})")


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("names", nargs="*", help="run only these mutants")
    parser.add_argument("--list", action="store_true", help="list the mutants and exit")
    parser.add_argument("--file", type=pathlib.Path, default=MUTANTS, help="the mutant list")
    parser.add_argument(
        "--jobs", type=int, default=min(2, os.cpu_count() or 1), help="mutants run at once"
    )
    args = parser.parse_args(argv)
    mutants = load(args.file)
    if args.list:
        for m in mutants:
            print(f"{m['name']:44s} {m['file']}")
        return 0
    unknown = set(args.names) - {m["name"] for m in mutants}
    if unknown:
        print(f"no such mutants: {sorted(unknown)}", file=sys.stderr)
        return 2
    chosen = [m for m in mutants if not args.names or m["name"] in args.names]
    jobs = max(1, min(args.jobs, len(chosen)))
    start = time.perf_counter()
    with tempfile.TemporaryDirectory(prefix="gabortex-mutants-") as tmp:
        # one copy of the tree per job: a mutant is applied to its copy and undone after
        trees = queue.Queue()
        for k in range(jobs):
            tree = pathlib.Path(tmp) / f"tree{k}"
            copy_tree(tree)
            env = package_env(tree)
            check_imports(tree, env)
            trees.put((tree, env))

        def run(m: dict) -> tuple[dict, str, float, str]:
            tree, env = trees.get()
            try:
                verdict, seconds, tail = run_one(m, tree, env)
                if verdict == ERRORED:  # once more: a port taken by a parallel run, say
                    verdict, again, tail = run_one(m, tree, env)
                    seconds += again
                return m, verdict, seconds, tail
            finally:
                trees.put((tree, env))

        failed = 0
        with ThreadPoolExecutor(jobs) as pool:
            for m, verdict, seconds, tail in pool.map(run, chosen):
                print(f"mutant {m['name']}: {verdict} ({seconds:.1f} s)", flush=True)
                if verdict != "killed":
                    failed += 1
                    print(f"  {m['file']}: {m.get('bug', '')}\n{tail}", flush=True)
    total = time.perf_counter() - start
    print(f"mutants: {len(chosen) - failed} of {len(chosen)} killed in {total:.0f} s")
    return 1 if failed else 0


if __name__ == "__main__":
    sys.exit(main())
