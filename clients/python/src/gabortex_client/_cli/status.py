"""`gabortex info`, `gabortex health` and `gabortex job`: the service and its jobs."""

from __future__ import annotations

from typing import Any

from .._client import Client
from .._exceptions import GabortexError
from .files import saved
from .options import AddCommand, Args, UsageError
from .progress import ProgressBar


def register(command: AddCommand) -> None:
    command("info", "the service's version, device, limits and formats", noise=False).set_defaults(
        run=info
    )
    command(
        "health", "whether the service is alive and ready (exit 4 if not)", noise=False
    ).set_defaults(run=health)

    p = command("job", "a job: its state, its result, or cancel it", noise=False)
    p.add_argument("action", choices=("show", "wait", "result", "cancel"))
    p.add_argument("id")
    p.add_argument("-o", "--output", help="where the result goes (wait, result)")
    p.set_defaults(run=job)


def info(gt: Client, args: Args) -> dict[str, Any]:
    return gt.info()


def health(gt: Client, args: Args) -> dict[str, Any]:
    alive = gt.health()
    ready = gt.ready()
    out = {**alive, "ready": ready}
    if not ready:
        raise GabortexError(
            "the service is alive but not ready (kernels loading)", status=503, title="Not ready"
        )
    return out


def job(gt: Client, args: Args) -> dict[str, Any]:
    if args.action == "show":
        return gt.job(args.id).raw
    if args.action == "cancel":
        state = gt.cancel_job(args.id)
        return {"job": args.id, "state": state.state if state else "cancelled"}
    if args.output is None:
        raise UsageError(f"job {args.action}: needs -o OUTPUT")
    if args.action == "wait":
        bar = ProgressBar("job", enabled=not args.quiet)
        try:
            data = gt.wait(args.id, progress=bar)
        finally:
            bar.close()
    else:
        data = gt.job_result(args.id)
    return {"job": args.id, **saved(args.output, data)}
