"""``resem3d policy``: check generated programs; make offline plans.

    resem3d policy check cost.py --kind cost
    resem3d policy check plan.json          # a saved plan: every program in it
    resem3d policy plan "Put the pen into the pen holder." --out plan.json

check: exit status 0 when every program passes, 1 when one is refused (the
message names the offending construct and its line), 2 on a usage error.
plan: the offline template planner's seven-module plan (subtasks, constraints
with refinement modes, programs); exit status 1 when the instruction is not
understood.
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
    pl = sub.add_parser("plan", help="the offline planner's plan for an instruction")
    pl.add_argument("instruction")
    pl.add_argument("--out", help="write the plan as JSON (readable by 'policy check')")
    pl.add_argument("--code", action="store_true", help="print the programs too")
    args = parser.parse_args(argv)
    if args.command == "plan":
        return _plan(args)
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


def _plan(args) -> int:
    from resem3d.reasoner.modules import ModuleError, TaskModules
    from resem3d.reasoner.planner import TemplateBackend

    try:
        plan = TaskModules(TemplateBackend()).plan(args.instruction)
    except ModuleError as exc:
        print(f"policy plan: {exc}", file=sys.stderr)
        return 1
    print(f"instruction: {plan.instruction}")
    print("constraints:")
    for c in plan.constraints:
        print(f"  {c.id:32s} {c.mode:10s} {c.description}")
    print("subtasks:")
    for st in plan.subtasks:
        print(f"  {st.index:2d}. [{st.action}] {st.description}  (timeout {st.timeout_s:g} s; uses {', '.join(st.constraints) or '-'})")
        if args.code:
            for name in ("precondition", "cost", "postcondition"):
                src = getattr(st, name)
                if src:
                    print(f"      # {name}\n" + "\n".join("      " + line for line in src.splitlines()))
    if args.out:
        Path(args.out).write_text(json.dumps(plan.to_dict(), indent=1))
        print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
