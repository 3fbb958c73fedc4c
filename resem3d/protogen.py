"""Generate the Python code of the messages in `proto/` (committed, checked by a test).

The `.proto` files import each other as ``resem3d/proto/<file>.proto`` so that
the generated modules import each other as ``resem3d.proto.<file>_pb2``; protoc
needs that folder layout, so the sources are linked into a temporary include
tree first.

    python -m resem3d.protogen            # regenerate in place
    python -m resem3d.protogen --check    # exit 1 when the committed code is stale
"""

from __future__ import annotations

import argparse
import shutil
import sys
import tempfile
from pathlib import Path

PROTO_DIR = Path(__file__).resolve().parent.parent / "proto"


def generate(proto_dir: Path = PROTO_DIR) -> dict[str, str]:
    """Return {file name: generated text} for every `.proto` in proto_dir."""
    from grpc_tools import protoc  # dev extra only

    sources = sorted(proto_dir.glob("*.proto"))
    if not sources:
        raise FileNotFoundError(f"no .proto files in {proto_dir}")
    with tempfile.TemporaryDirectory() as tmp:
        include = Path(tmp) / "include" / "resem3d" / "proto"
        include.mkdir(parents=True)
        for src in sources:
            shutil.copy(src, include / src.name)
        out = Path(tmp) / "out"
        out.mkdir()
        builtin = Path(protoc.__file__).parent / "_proto"
        args = [
            "protoc",
            f"-I{Path(tmp) / 'include'}",
            f"-I{builtin}",
            f"--python_out={out}",
            f"--pyi_out={out}",
            *[str(include / s.name) for s in sources],
        ]
        if protoc.main(args) != 0:
            raise RuntimeError("protoc failed; see the messages above")
        generated = out / "resem3d" / "proto"
        return {p.name: p.read_text() for p in sorted(generated.iterdir()) if p.is_file()}


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--check", action="store_true", help="only compare, write nothing")
    args = parser.parse_args(argv)
    files = generate()
    stale = [name for name, text in files.items()
             if not (PROTO_DIR / name).exists() or (PROTO_DIR / name).read_text() != text]
    if args.check:
        if stale:
            print("stale generated code: " + ", ".join(stale) + " (run: python -m resem3d.protogen)")
            return 1
        print(f"{len(files)} generated files are up to date")
        return 0
    for name in stale:
        (PROTO_DIR / name).write_text(files[name])
    print(f"wrote {len(stale)} of {len(files)} generated files")
    return 0


if __name__ == "__main__":
    sys.exit(main())
