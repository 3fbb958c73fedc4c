"""The `resem3d` command.

    resem3d up [--viewer] [--only NAMES] [--duration S]   the stack as local processes
    resem3d run SERVICE [--set KEY=VALUE ...]            one service in the foreground
    resem3d status [--connect EP]                        the live services
    resem3d monitor [--seconds S] [--connect EP]         the rate of every key on the bus
    resem3d compose [--check | --write | --secrets]      docker/compose.yaml from the service list
    resem3d bench NAME [--quick] [--out PATH]            a benchmark (JSON)
    resem3d demo                                         the main job (offline)
    resem3d recon submit RGB [--wait] | status | list     reconstruction jobs (HTTP, port 8101)
    resem3d train submit | predict | status | list        training jobs (HTTP, port 8102)
    resem3d sim | task | policy ...                      service tools (see their --help)
"""

from __future__ import annotations

import argparse
import importlib
import sys

# Subcommands whose implementation lives in a service package: name -> module with main(argv).
DELEGATED = {
    "sim": "resem3d.simulator.cli",
    "task": "resem3d.reasoner.cli_task",
    "policy": "resem3d.reasoner.cli",
    "demo": "resem3d.demo",
    "recon": "resem3d.reconstruction.cli",
    "train": "resem3d.trainer.cli",
}
BENCHMARKS = ("transport", "mppi", "perception", "tasks", "recon", "train", "jobs", "loop_jobs", "brake")


def _delegate(module: str, argv: list[str]) -> int:
    try:
        mod = importlib.import_module(module)
    except ModuleNotFoundError as exc:
        if exc.name and (exc.name == module or module.startswith(exc.name + ".")):
            print(f"resem3d: {module} is not part of this checkout yet", file=sys.stderr)
            return 2
        raise
    return int(mod.main(argv) or 0)


def main(argv: list[str] | None = None) -> int:
    """Every command: a bad configuration (TOML, a setting, a RESEM3D_* name) exits 2 with the reason."""
    from resem3d.config import ConfigError

    try:
        return _main(argv)
    except ConfigError as exc:
        print(f"resem3d: bad configuration: {exc}", file=sys.stderr)
        return 2


def _main(argv: list[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    if argv and argv[0] in DELEGATED:
        return _delegate(DELEGATED[argv[0]], argv[1:])
    if argv and argv[0] == "run":
        if len(argv) < 2 or argv[1].startswith("-"):
            print("usage: resem3d run SERVICE [--set KEY=VALUE ...]", file=sys.stderr)
            return 2
        from resem3d.services import by_name

        try:
            spec = by_name(argv[1])
        except KeyError as exc:
            print(f"resem3d run: {exc.args[0]}", file=sys.stderr)
            return 2
        import runpy

        sys.argv = [f"resem3d run {spec.name}", *argv[2:]]
        try:
            runpy.run_module(spec.module, run_name="__main__", alter_sys=True)
        except SystemExit as exc:
            return exc.code if isinstance(exc.code, int) else (0 if exc.code is None else 1)
        return 0
    if argv and argv[0] == "bench":
        if len(argv) < 2 or argv[1] not in BENCHMARKS:
            print(f"usage: resem3d bench {{{','.join(BENCHMARKS)}}} [--quick] [--out PATH]", file=sys.stderr)
            return 2
        return _delegate(f"resem3d.bench.{argv[1]}", argv[2:])

    parser = argparse.ArgumentParser(prog="resem3d", description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    sub = parser.add_subparsers(dest="command", required=True)
    p_up = sub.add_parser("up", help="start the whole stack locally")
    p_up.add_argument("--viewer", action="store_true", help="serve the rerun web viewer on 127.0.0.1")
    p_up.add_argument("--only", default="", help="comma-separated services (default: all enabled)")
    p_up.add_argument("--duration", type=float, default=None, help="stop after this many seconds")
    p_status = sub.add_parser("status", help="list the live services")
    p_mon = sub.add_parser("monitor", help="print the rate of every key on the bus")
    for p in (p_status, p_mon):
        p.add_argument("--connect", action="append", default=[], metavar="ENDPOINT",
                       help="a stack's router (e.g. tcp/127.0.0.1:PORT, printed by demo and task run); "
                            "default: the bus configuration")
    p_mon.add_argument("--seconds", type=float, default=5.0)
    p_mon.add_argument("--min-frames", type=int, default=0,
                       help="exit 1 unless at least this many RGB-D frames arrived")
    p_comp = sub.add_parser("compose", help="generate or check docker/compose.yaml")
    mode = p_comp.add_mutually_exclusive_group()
    mode.add_argument("--check", action="store_true")
    mode.add_argument("--write", action="store_true")
    mode.add_argument("--secrets", action="store_true", help="make docker/secrets/ (bus passwords) if missing")
    sub.add_parser("run", help="run one service in the foreground")
    sub.add_parser("bench", help="run a benchmark")
    for name in DELEGATED:
        sub.add_parser(name, help=f"{name} tools")
    args = parser.parse_args(argv)

    if args.command == "up":
        from resem3d.launcher import up

        only = [s.strip() for s in args.only.split(",") if s.strip()] or None
        return up(only, viewer=args.viewer, duration_s=args.duration)
    if args.command == "status":
        from resem3d.tools import status

        return status(connect=args.connect)
    if args.command == "monitor":
        from resem3d.tools import monitor

        return monitor(args.seconds, min_frames=args.min_frames, connect=args.connect)
    if args.command == "compose":
        from resem3d.compose import main as compose_main

        return compose_main(check=args.check, write=args.write, make_secrets=args.secrets)
    parser.error(f"unknown command {args.command}")
    return 2


if __name__ == "__main__":
    sys.exit(main())
