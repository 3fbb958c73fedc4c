"""``resem3d policy check FILE``: check a generated program against the sandbox.

    resem3d policy check cost.py --kind cost
    resem3d policy check plan.json          # a saved plan: every program in it

Exit status 0 when every program passes, 1 when one is refused (the message
names the offending construct and its line), 2 on a usage error.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from resem3d.reasoner import sandbox
from resem3d.reasoner.primitives import api_names


def _programs_of(path: Path, kind: str) -> list[tuple[str, str, str]]:
    """(where, kind, source) for each program in the file."""
    text = path.read_text()
    if path.suffix == ".json":
        data = json.loads(text)
        out = []
        for i, sub in enumerate(data.get("subtasks", [])):
            for field, k in (("precondition", "condition"), ("postcondition", "condition"),
                             ("cost", "cost"), ("execution", "action")):
                if sub.get(field):
                    out.append((f"subtask {i} {field}", k, sub[field]))
        return out
    return [(str(path), kind, text)]


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="resem3d policy", description="Check generated policy code.")
    sub = parser.add_subparsers(dest="command", required=True)
    chk = sub.add_parser("check", help="check a program (or every program of a saved plan .json)")
    chk.add_argument("file")
    chk.add_argument("--kind", choices=["condition", "cost", "action"], default="cost",
                     help="which primitive API the program may call (default: cost, the largest "
                          "but for actions)")
    args = parser.parse_args(argv)
    path = Path(args.file)
    if not path.is_file():
        print(f"policy check: {path} does not exist", file=sys.stderr)
        return 2
    try:
        programs = _programs_of(path, args.kind)
    except (json.JSONDecodeError, UnicodeDecodeError, AttributeError) as exc:
        print(f"policy check: {path} is not a program or a plan: {exc}", file=sys.stderr)
        return 2
    failed = 0
    for where, kind, source in programs:
        try:
            sandbox.check(source, api_names(kind))
        except sandbox.SandboxError as exc:
            failed += 1
            print(f"{where}: refused: {exc}", file=sys.stderr)
        else:
            print(f"{where}: ok ({kind})")
    return 1 if failed else 0


if __name__ == "__main__":
    sys.exit(main())
