"""The `gabortex` parser and `main`: options, commands, exit codes.

Each command module (`values`, `images`, `meshes`, `status`) adds its own parsers with
`register` and names the function that runs each (`run`); `main` parses, runs the
command with a `Client` and turns what comes back, or what goes wrong, into its output
and exit code.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
from collections.abc import Sequence
from typing import Any

from .. import __version__
from .._base import DEFAULT_URL
from .._client import Client
from .._exceptions import ClientError, GabortexError
from . import images, meshes, status, values
from .options import UsageError, common_options, noise_options

EXIT_OK, EXIT_FAILURE, EXIT_USAGE, EXIT_CLIENT, EXIT_SERVER, EXIT_INTERRUPTED = 0, 1, 2, 3, 4, 130


def _option_words(parser: argparse.ArgumentParser) -> tuple[set[str], set[str]]:
    """(every option string of the command line, those that take a value)."""
    takes_value: set[str] = set()
    options: set[str] = set()
    stack = [parser]
    while stack:
        p = stack.pop()
        for action in p._actions:
            options.update(action.option_strings)
            if action.option_strings and action.nargs is None and action.const is None:
                takes_value.update(action.option_strings)
            if isinstance(action, argparse._SubParsersAction):
                stack.extend(action.choices.values())
    return options, takes_value


def join_negative_values(parser: argparse.ArgumentParser, argv: Sequence[str]) -> list[str]:
    """argv with `--opt -5,0,1` written as `--opt=-5,0,1`.

    argparse takes any word that starts with '-' (and is not a plain negative number) for
    an option, so `--position -5,0,1`, `--colormap '-1:0,0,0;1:1,1,1'` or `--mesh-up -z`
    would be usage errors. A word after an option that takes a value, which starts with '-'
    and is not itself an option of this command line, is that option's value.
    """
    options, takes_value = _option_words(parser)
    out: list[str] = []
    words = list(argv)
    i = 0
    while i < len(words):
        word = words[i]
        nxt = words[i + 1] if i + 1 < len(words) else None
        if (
            word in takes_value
            and nxt is not None
            and nxt.startswith("-")
            and nxt != "-"
            and nxt.split("=", 1)[0] not in options
        ):
            out.append(f"{word}={nxt}")
            i += 2
            continue
        out.append(word)
        i += 1
    return out


def job_id_last(parser: argparse.ArgumentParser, argv: Sequence[str]) -> list[str]:
    """argv with the id of `job <action> <id>` moved behind a `--` at the end when it
    starts with '-': argparse would take it for an option, and a job id may start with
    '-' (writing `--` before the id works as well)."""
    words = list(argv)
    if "job" not in words:
        return words
    options, takes_value = _option_words(parser)
    seen, k = 0, words.index("job") + 1
    while k < len(words) and words[k] != "--":
        word = words[k]
        if word in takes_value:
            k += 2
            continue
        if word.split("=", 1)[0] not in options:
            seen += 1  # a positional: the action, then the id
            if seen == 2 and word.startswith("-"):
                return [*words[:k], *words[k + 1 :], "--", word]
        k += 1
    return words


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="gabortex",
        description="Filtered Gabor noise from a gabortex service.",
        epilog="Exit codes: 0 ok, 2 usage, 3 request refused (4xx), 4 service failed or "
        "unreachable (5xx, connection, failed job), 1 other.",
    )
    parser.add_argument("--version", action="version", version=f"gabortex {__version__}")
    common_options(parser, top=True)
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")

    def command(name: str, help: str, noise: bool = True) -> argparse.ArgumentParser:
        p = sub.add_parser(name, help=help, description=help)
        common_options(p, top=False)
        if noise:
            noise_options(p)
        return p

    for group in (values, images, meshes, status):
        group.register(command)
    return parser


def _human(out: dict[str, Any], command: str) -> str:
    if command in ("info", "job") or "values" in out:
        return json.dumps(out, indent=2)
    return "  ".join(f"{k}={v}" for k, v in out.items() if v is not None)


def main(argv: Sequence[str] | None = None, client: Client | None = None) -> int:
    """Run the command line; returns the exit code (the console script exits with it).

    `client` replaces the one built from --url (tests pass one on a mock transport).
    """
    parser = build_parser()
    try:
        words = sys.argv[1:] if argv is None else argv
        args = parser.parse_args(job_id_last(parser, join_negative_values(parser, words)))
    except SystemExit as exc:  # argparse: --help (0) or a usage error (2)
        return int(exc.code or 0)
    as_json = args.json
    try:
        if client is None:
            client = Client(
                args.url or os.environ.get("GABORTEX_URL") or DEFAULT_URL,
                timeout=args.timeout,
                retries=max(1, args.retries),
                api_key=args.api_key or os.environ.get("GABORTEX_API_KEY"),
            )
        with client:
            out = args.run(client, args)
    except (UsageError, ValueError, TypeError) as exc:  # also the client's argument checks
        return _fail(
            as_json,
            EXIT_USAGE,
            {"title": "Usage error", "detail": str(exc)},
            f"gabortex: error: {exc}",
        )
    except GabortexError as exc:
        # a refused request, or a job that failed on its input (a 4xx problem): exit 3
        refused = isinstance(exc, ClientError) or (exc.status or 0) // 100 == 4
        code = EXIT_CLIENT if refused else EXIT_SERVER
        where = f" (field {exc.field})" if exc.field else ""
        return _fail(as_json, code, exc.to_dict(), f"gabortex: {exc}{where}")
    except OSError as exc:
        return _fail(
            as_json, EXIT_FAILURE, {"title": "I/O error", "detail": str(exc)}, f"gabortex: {exc}"
        )
    except KeyboardInterrupt:
        return EXIT_INTERRUPTED
    if as_json:
        print(json.dumps(out))
    else:
        print(_human(out, args.command))
    return EXIT_OK


def _fail(as_json: bool, code: int, problem: dict[str, Any], message: str) -> int:
    if as_json:
        print(json.dumps({"error": problem, "exit_code": code}))
    print(message, file=sys.stderr)
    return code
