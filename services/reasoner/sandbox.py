"""A whitelisting sandbox for generated policy code (preconditions, costs,
postconditions, written by an LLM or by the offline templates).

Nothing is passed to ``exec`` before it passes `check`:

* the source is parsed with `ast`; every node type must be on `ALLOWED_NODES`
  (no import, def, lambda, class, try, with, raise, global, f-strings, walrus,
  starred arguments, ``**kwargs``, match, yield, await);
* every name read must be a primitive of the API given to the sandbox, a safe
  builtin of `SAFE_BUILTINS`, or a variable the program itself assigns; names
  starting with ``_`` are refused (so no dunders and no access to the guards the
  sandbox inserts); an API name cannot be reassigned;
* a call may only target an API function, a safe builtin or ``np.<fn>`` /
  ``np.linalg.<fn>`` from `NUMPY_FUNCTIONS` (so values such as a list or an
  array have no methods, and ``"{0.__class__}".format`` cannot be reached);
  functions are never values (``f = open`` is refused even if it were allowed);
* attribute access is limited to ``np.<name>`` and to the data attributes
  ``shape``, ``ndim``, ``size``, ``T`` (checked again at run time on arrays);
* string, bytes, complex and ellipsis constants: only ``str`` (<= 10 000 chars)
  and numbers; the source is limited to 20 000 characters and 5 000 nodes.

At run time:

* every binary and unary operation, augmented assignment, comparison and
  subscript goes through a guard; binary operations refuse results above the
  size limits *before* computing them
  (``10**10**10``, ``1 << 10**9``, ``[0] * 10**9``, ``"a" * 10**9``, broadcasting
  to a huge array, ``"%999999999d" % 1``) and counts the bytes the program
  allocates, as do the results of numpy functions, builtins and primitives
  (default cap 64 MB per run, cumulative);
* ``range``, ``list``, numpy allocation functions check their sizes;
* a step budget: the program's frames (and only them) are traced opcode by
  opcode with ``sys.settrace`` (``frame.f_trace_opcodes``); when the budget
  (default 200 000 opcodes) or the time limit (default 1 s) is spent the
  trace function raises `SandboxLimit` inside the program, which cannot catch it
  (no ``try``). This stops ``while True: pass``. Work inside C functions is not
  counted; that is why their sizes are bounded instead. The time limit counts the
  running thread's CPU time (``time.thread_time``), not wall time: what it bounds is
  the program's own work, and on a loaded machine a wall-clock 0.5 s stopped a
  one-line postcondition whose thread had waited for a core (a lockstep episode at
  nice 19 beside a realtime one on 2 cores, pour, tuning seed 100).

The result of a program is the variable ``ret_val`` (the reference's
convention); ``return`` is not allowed at top level.

`check(source, api_names)` raises `SandboxError` naming the construct and line;
`compile_program` returns a `Program` that can be run many times.
"""

from __future__ import annotations

import ast
import math
import sys
import threading
import time
from dataclasses import dataclass, field
from typing import Any, Callable, Iterable, Mapping

import numpy as np

FILENAME = "<policy>"
MAX_SOURCE_CHARS = 20_000
MAX_NODES = 5_000
MAX_STR_CONST = 10_000
MAX_ELEMENTS = 1_000_000        # elements of one array / list / string
MAX_RANGE = 100_000             # length of one range()
MAX_INT_BITS = 4_096            # magnitude of integers produced by arithmetic
DEFAULT_MAX_STEPS = 200_000
DEFAULT_TIMEOUT_S = 1.0
DEFAULT_MAX_BYTES = 64 * 1024 * 1024


class SandboxError(ValueError):
    """The program is refused (statically or at run time) by the sandbox."""

    def __init__(self, message: str, *, line: int | None = None, construct: str = "") -> None:
        self.line = line
        self.construct = construct
        where = f"line {line}: " if line else ""
        super().__init__(f"{where}{message}")


class SandboxLimit(SandboxError):
    """The program ran out of its step, time or memory budget."""


class SandboxRuntimeError(SandboxError):
    """The program raised an ordinary error (e.g. ZeroDivisionError, KeyError)."""


# ---------------------------------------------------------------------------
# The whitelist
# ---------------------------------------------------------------------------
ALLOWED_NODES: frozenset[type] = frozenset({
    ast.Module, ast.Expr, ast.Assign, ast.AugAssign, ast.If, ast.For, ast.While,
    ast.Break, ast.Continue, ast.Pass, ast.Assert,
    ast.Name, ast.Load, ast.Store, ast.Constant, ast.Attribute, ast.Subscript, ast.Slice,
    ast.BinOp, ast.UnaryOp, ast.BoolOp, ast.Compare, ast.IfExp, ast.Call, ast.keyword,
    ast.List, ast.Tuple, ast.Dict, ast.Set,
    ast.ListComp, ast.GeneratorExp, ast.DictComp, ast.SetComp, ast.comprehension,
    # operators
    ast.Add, ast.Sub, ast.Mult, ast.Div, ast.FloorDiv, ast.Mod, ast.Pow, ast.MatMult,
    ast.LShift, ast.RShift, ast.BitAnd, ast.BitOr, ast.BitXor,
    ast.USub, ast.UAdd, ast.Not, ast.Invert, ast.And, ast.Or,
    ast.Eq, ast.NotEq, ast.Lt, ast.LtE, ast.Gt, ast.GtE, ast.In, ast.NotIn, ast.Is, ast.IsNot,
})

# What to call a refused node in messages.
_CONSTRUCT_NAMES = {
    ast.Import: "import", ast.ImportFrom: "import", ast.FunctionDef: "function definition (def)",
    ast.AsyncFunctionDef: "function definition (async def)", ast.Lambda: "lambda",
    ast.ClassDef: "class definition", ast.Try: "try/except", ast.With: "with",
    ast.AsyncWith: "async with", ast.Raise: "raise", ast.Global: "global", ast.Nonlocal: "nonlocal",
    ast.Delete: "del", ast.Return: "return (assign ret_val instead)", ast.Yield: "yield",
    ast.YieldFrom: "yield from", ast.Await: "await", ast.JoinedStr: "f-string",
    ast.FormattedValue: "f-string", ast.NamedExpr: "assignment expression (:=)",
    ast.Starred: "starred expression (*x)", ast.AnnAssign: "annotated assignment",
    ast.AsyncFor: "async for", ast.Match: "match",
}
if hasattr(ast, "TryStar"):
    _CONSTRUCT_NAMES[ast.TryStar] = "try/except*"

SAFE_BUILTIN_NAMES = frozenset({
    "abs", "min", "max", "sum", "len", "round", "float", "int", "bool", "range", "list",
    "tuple", "dict", "enumerate", "zip", "all", "any", "sorted", "reversed", "print",
    "True", "False", "None",
})

NUMPY_FUNCTIONS = frozenset({
    "array", "asarray", "zeros", "ones", "full", "eye", "arange", "linspace",
    "dot", "cross", "clip", "abs", "sqrt", "square", "sin", "cos", "tan", "arcsin", "arccos",
    "arctan", "arctan2", "degrees", "radians", "deg2rad", "rad2deg", "exp", "log", "hypot",
    "mean", "sum", "min", "max", "argmin", "argmax", "concatenate", "stack", "hstack", "vstack",
    "minimum", "maximum", "sign", "round", "floor", "ceil", "allclose", "isclose", "any", "all",
    "where", "isfinite", "isnan", "cumsum", "diff", "transpose", "reshape", "median", "std",
    "matmul", "float64",
})
NUMPY_LINALG_FUNCTIONS = frozenset({"norm", "inv", "det"})
NUMPY_CONSTANTS = frozenset({"pi", "e", "inf"})
DATA_ATTRIBUTES = frozenset({"shape", "ndim", "size", "T"})

_OP_NAMES = {
    ast.Add: "add", ast.Sub: "sub", ast.Mult: "mul", ast.Div: "truediv", ast.FloorDiv: "floordiv",
    ast.Mod: "mod", ast.Pow: "pow", ast.MatMult: "matmul", ast.LShift: "lshift",
    ast.RShift: "rshift", ast.BitAnd: "and_", ast.BitOr: "or_", ast.BitXor: "xor",
}
_CMP_NAMES = {
    ast.Eq: "eq", ast.NotEq: "ne", ast.Lt: "lt", ast.LtE: "le", ast.Gt: "gt", ast.GtE: "ge",
    ast.In: "in", ast.NotIn: "not_in", ast.Is: "is_", ast.IsNot: "is_not",
}
_GUARD_BINOP = "_sb_binop"
_GUARD_CMP = "_sb_compare"
_GUARD_ATTR = "_sb_attr"
_GUARD_SIZE = "_sb_size"
_GUARD_UNARY = "_sb_unary"
_GUARD_ITEM = "_sb_item"
_UNARY_NAMES = {ast.USub: "neg", ast.UAdd: "pos", ast.Not: "not_", ast.Invert: "invert"}


def _describe(node: ast.AST) -> str:
    return _CONSTRUCT_NAMES.get(type(node), type(node).__name__)


# ---------------------------------------------------------------------------
# Static check
# ---------------------------------------------------------------------------
class _Checker(ast.NodeVisitor):
    def __init__(self, api_names: frozenset[str]) -> None:
        self.api = api_names
        self.callables = api_names | SAFE_BUILTIN_NAMES
        self.assigned: set[str] = set()
        self.count = 0
        self.call_funcs: set[int] = set()   # ids of Name/Attribute nodes that are call targets

    def fail(self, node: ast.AST, message: str, construct: str) -> None:
        raise SandboxError(message, line=getattr(node, "lineno", None), construct=construct)

    def generic_visit(self, node: ast.AST) -> None:
        self.count += 1
        if self.count > MAX_NODES:
            self.fail(node, f"program too large (more than {MAX_NODES} syntax nodes)", "size")
        if type(node) not in ALLOWED_NODES:
            what = _describe(node)
            self.fail(node, f"{what} is not allowed", what)
        super().generic_visit(node)

    # names ------------------------------------------------------------------
    def _check_name(self, node: ast.AST, name: str) -> None:
        if name.startswith("_"):
            kind = "dunder name" if name.startswith("__") else "private name"
            self.fail(node, f"{kind} {name!r} is not allowed", name)

    def visit_Name(self, node: ast.Name) -> None:
        self._check_name(node, node.id)
        if isinstance(node.ctx, ast.Store):
            if node.id in self.callables or node.id == "np":
                self.fail(node, f"assigning to the reserved name {node.id!r} is not allowed", node.id)
        self.generic_visit(node)

    def visit_Attribute(self, node: ast.Attribute) -> None:
        attr = node.attr
        if attr.startswith("_"):
            self.fail(node, f"attribute {attr!r} is not allowed (no dunder or private attributes)", attr)
        value = node.value
        if isinstance(node.ctx, ast.Store):
            self.fail(node, f"assigning to attribute {attr!r} is not allowed", attr)
        if isinstance(value, ast.Name) and value.id == "np":
            allowed = NUMPY_FUNCTIONS | NUMPY_CONSTANTS | {"linalg"}
            if attr not in allowed:
                self.fail(node, f"np.{attr} is not on the list of allowed numpy functions", f"np.{attr}")
            if attr == "linalg":  # np.linalg.<fn> is handled below without visiting np.linalg
                self.fail(node, "np.linalg may only be used as np.linalg.<function>", "np.linalg")
            if attr in NUMPY_FUNCTIONS and id(node) not in self.call_funcs:
                self.fail(node, f"np.{attr} may only be called, not used as a value", f"np.{attr}")
            self.count += 1
            return
        if (isinstance(value, ast.Attribute) and isinstance(value.value, ast.Name)
                and value.value.id == "np" and value.attr == "linalg"):
            if attr not in NUMPY_LINALG_FUNCTIONS:
                self.fail(node, f"np.linalg.{attr} is not allowed", f"np.linalg.{attr}")
            if id(node) not in self.call_funcs:
                self.fail(node, f"np.linalg.{attr} may only be called", f"np.linalg.{attr}")
            self.count += 2
            return
        if attr not in DATA_ATTRIBUTES:
            self.fail(node, f"attribute access .{attr} is not allowed (only np.<fn> and "
                            f"{sorted(DATA_ATTRIBUTES)})", f".{attr}")
        self.generic_visit(node)

    def visit_Call(self, node: ast.Call) -> None:
        func = node.func
        if isinstance(func, ast.Name):
            if func.id not in self.callables:
                self._check_name(func, func.id)
                self.fail(node, f"calling {func.id!r} is not allowed (not a primitive or safe builtin)",
                          func.id)
        elif isinstance(func, ast.Attribute):
            if not (isinstance(func.value, ast.Name) and func.value.id == "np") and not (
                    isinstance(func.value, ast.Attribute) and isinstance(func.value.value, ast.Name)
                    and func.value.value.id == "np" and func.value.attr == "linalg"):
                if func.attr.startswith("_"):
                    self.fail(node, f"attribute {func.attr!r} is not allowed", func.attr)
                self.fail(node, f"method call .{func.attr}() is not allowed (only primitives, "
                                "safe builtins and np.<fn>)", f".{func.attr}()")
        else:
            self.fail(node, f"calling the result of {_describe(func)} is not allowed", _describe(func))
        for kw in node.keywords:
            if kw.arg is None:
                self.fail(node, "**kwargs in a call is not allowed", "**kwargs")
            self._check_name(node, kw.arg)
        self.generic_visit(node)

    def visit_Constant(self, node: ast.Constant) -> None:
        value = node.value
        if isinstance(value, bool) or value is None or isinstance(value, (int, float)):
            if isinstance(value, int) and not isinstance(value, bool) and value.bit_length() > MAX_INT_BITS:
                self.fail(node, "integer constant too large", "constant")
        elif isinstance(value, str):
            if len(value) > MAX_STR_CONST:
                self.fail(node, f"string constant longer than {MAX_STR_CONST} characters", "constant")
        else:
            self.fail(node, f"{type(value).__name__} constant is not allowed", type(value).__name__)
        self.generic_visit(node)

    def visit_Subscript(self, node: ast.Subscript) -> None:
        self.generic_visit(node)

    def check_loads(self, tree: ast.AST) -> None:
        """Every name read is an API name, a safe builtin, np, or assigned somewhere."""
        for node in ast.walk(tree):
            if isinstance(node, ast.Name) and isinstance(node.ctx, ast.Store):
                self.assigned.add(node.id)
        for node in ast.walk(tree):
            if isinstance(node, ast.Name) and isinstance(node.ctx, ast.Load):
                name = node.id
                if name == "np":
                    if not self._np_ok(node):
                        self.fail(node, "np may only be used as np.<function>", "np")
                    continue
                if name in self.callables:
                    if id(node) not in self.call_funcs and name not in ("True", "False", "None"):
                        self.fail(node, f"{name!r} may only be called, not used as a value", name)
                    continue
                if name not in self.assigned:
                    self.fail(node, f"unknown name {name!r} (not a primitive, a safe builtin or "
                                    "a variable of the program)", name)

    def _np_ok(self, node: ast.Name) -> bool:
        return id(node) in self._np_attr_values

    _np_attr_values: set[int]


# CPython 3.11 before 3.11.9 keeps the AST constructor's recursion count per interpreter, not per
# thread: two threads parsing at once can make an honest parse raise "SystemError: AST constructor
# recursion depth mismatch" (python/cpython gh-106905; seen once in the suite, 2026-12-21). Every
# parse of the reasoner goes through parse_source, one at a time, and a SystemError is tried again.
_AST_LOCK = threading.Lock()


def parse_source(source: str, filename: str = "<unknown>") -> ast.Module:
    with _AST_LOCK:
        try:
            return ast.parse(source, filename=filename, mode="exec")
        except SystemError:
            return ast.parse(source, filename=filename, mode="exec")


def _parse(source: str) -> ast.Module:
    if not isinstance(source, str):
        raise SandboxError("program must be a string", construct="type")
    if len(source) > MAX_SOURCE_CHARS:
        raise SandboxError(f"program longer than {MAX_SOURCE_CHARS} characters", construct="size")
    try:
        return parse_source(source, FILENAME)
    except SyntaxError as exc:
        raise SandboxError(f"syntax error: {exc.msg}", line=exc.lineno, construct="syntax") from None
    except (RecursionError, MemoryError, ValueError) as exc:
        raise SandboxError(f"program cannot be parsed: {type(exc).__name__}", construct="syntax") from None


def check(source: str, api_names: Iterable[str] = ()) -> ast.Module:
    """Parse and check `source`; return its tree or raise `SandboxError`."""
    tree = _parse(source)
    api = frozenset(api_names)
    bad = [n for n in api if n.startswith("_")]
    if bad:
        raise ValueError(f"API names may not start with '_': {bad}")
    checker = _Checker(api)
    checker._np_attr_values = set()
    # Record the np Name nodes that are the value of an np.<attr> access.
    for node in ast.walk(tree):
        if isinstance(node, ast.Attribute) and isinstance(node.value, ast.Name) and node.value.id == "np":
            checker._np_attr_values.add(id(node.value))
    # First pass: record call targets so that attribute checks know them.
    for node in ast.walk(tree):
        if isinstance(node, ast.Call):
            checker.call_funcs.add(id(node.func))
    try:
        checker.visit(tree)
        checker.check_loads(tree)
    except RecursionError:
        raise SandboxError("program nested too deeply", construct="size") from None
    return tree


# ---------------------------------------------------------------------------
# Rewriting: route arithmetic and comparisons through the guards
# ---------------------------------------------------------------------------
class _Rewriter(ast.NodeTransformer):
    def visit_BinOp(self, node: ast.BinOp) -> ast.AST:
        self.generic_visit(node)
        return ast.copy_location(ast.Call(
            func=ast.Name(_GUARD_BINOP, ast.Load()),
            args=[ast.Constant(_OP_NAMES[type(node.op)]), node.left, node.right], keywords=[]), node)

    def visit_AugAssign(self, node: ast.AugAssign) -> ast.AST:
        self.generic_visit(node)
        target = node.target
        load = _as_load(target)
        value = ast.Call(func=ast.Name(_GUARD_BINOP, ast.Load()),
                         args=[ast.Constant(_OP_NAMES[type(node.op)]), load, node.value], keywords=[])
        return ast.copy_location(ast.Assign(targets=[target], value=value), node)

    def visit_Compare(self, node: ast.Compare) -> ast.AST:
        self.generic_visit(node)
        ops = ast.List([ast.Constant(_CMP_NAMES[type(op)]) for op in node.ops], ast.Load())
        operands = ast.List([node.left, *node.comparators], ast.Load())
        return ast.copy_location(ast.Call(func=ast.Name(_GUARD_CMP, ast.Load()),
                                          args=[ops, operands], keywords=[]), node)

    def visit_Attribute(self, node: ast.Attribute) -> ast.AST:
        self.generic_visit(node)
        if isinstance(node.value, ast.Name) and node.value.id == "np":
            return node
        if isinstance(node.value, ast.Attribute) and isinstance(node.value.value, ast.Name) \
                and node.value.value.id == "np":
            return node
        return ast.copy_location(ast.Call(func=ast.Name(_GUARD_ATTR, ast.Load()),
                                          args=[node.value, ast.Constant(node.attr)], keywords=[]), node)

    def _sized(self, node: ast.AST) -> ast.AST:
        self.generic_visit(node)
        return ast.copy_location(ast.Call(func=ast.Name(_GUARD_SIZE, ast.Load()),
                                          args=[node], keywords=[]), node)

    def visit_UnaryOp(self, node: ast.UnaryOp) -> ast.AST:
        self.generic_visit(node)
        return ast.copy_location(ast.Call(func=ast.Name(_GUARD_UNARY, ast.Load()),
                                          args=[ast.Constant(_UNARY_NAMES[type(node.op)]), node.operand],
                                          keywords=[]), node)

    def visit_Subscript(self, node: ast.Subscript) -> ast.AST:
        self.generic_visit(node)
        if not isinstance(node.ctx, ast.Load):
            return node
        return ast.copy_location(ast.Call(func=ast.Name(_GUARD_ITEM, ast.Load()), args=[node], keywords=[]), node)

    visit_ListComp = _sized
    visit_SetComp = _sized
    visit_DictComp = _sized


def _as_load(target: ast.AST) -> ast.AST:
    if isinstance(target, ast.Name):
        return ast.Name(target.id, ast.Load())
    if isinstance(target, ast.Subscript):
        return ast.Subscript(value=target.value, slice=target.slice, ctx=ast.Load())
    raise SandboxError("unsupported augmented assignment target", line=getattr(target, "lineno", None),
                       construct=type(target).__name__)


# ---------------------------------------------------------------------------
# Run-time guards
# ---------------------------------------------------------------------------
_BINOPS: dict[str, Callable[[Any, Any], Any]] = {
    "add": lambda a, b: a + b, "sub": lambda a, b: a - b, "mul": lambda a, b: a * b,
    "truediv": lambda a, b: a / b, "floordiv": lambda a, b: a // b, "mod": lambda a, b: a % b,
    "pow": lambda a, b: a ** b, "matmul": lambda a, b: a @ b, "lshift": lambda a, b: a << b,
    "rshift": lambda a, b: a >> b, "and_": lambda a, b: a & b, "or_": lambda a, b: a | b,
    "xor": lambda a, b: a ^ b,
}
_CMPS: dict[str, Callable[[Any, Any], Any]] = {
    "eq": lambda a, b: a == b, "ne": lambda a, b: a != b, "lt": lambda a, b: a < b,
    "le": lambda a, b: a <= b, "gt": lambda a, b: a > b, "ge": lambda a, b: a >= b,
    "in": lambda a, b: a in b, "not_in": lambda a, b: a not in b,
    "is_": lambda a, b: a is b, "is_not": lambda a, b: a is not b,
}
_SEQ = (list, tuple, str)


def _is_int(x: Any) -> bool:
    return isinstance(x, (int, np.integer)) and not isinstance(x, (bool, np.bool_))


def _elements(x: Any) -> int:
    if isinstance(x, np.ndarray):
        return int(x.size)
    if isinstance(x, (list, tuple, str, dict, set, frozenset)):
        return len(x)
    return 1


def _deep_elements(x: Any, limit: int) -> int:
    """Elements of nested lists/tuples (aliases counted each time), stopping once above `limit`."""
    total = 0
    stack = [x]
    while stack:
        v = stack.pop()
        if isinstance(v, np.ndarray):
            total += int(v.size)
        elif isinstance(v, (list, tuple)):
            total += len(v)
            if total > limit:
                return total
            stack.extend(e for e in v if isinstance(e, (list, tuple, np.ndarray)))
        if total > limit:
            return total
    return total


_ALLOWED_DTYPES = {None, float, int, bool, np.float64, np.float32, np.int64, np.int32, np.bool_,
                   "float", "float64", "float32", "int", "int64", "int32", "bool"}
MAX_FLOPS = 50_000_000          # one matrix product / inversion


def _nbytes(x: Any) -> int:
    if isinstance(x, np.ndarray):
        return int(x.nbytes) + 112
    if isinstance(x, (list, tuple, dict, set, frozenset)):
        return 8 * len(x) + 56
    if isinstance(x, str):
        return len(x) + 49
    if isinstance(x, int):
        return x.bit_length() // 8 + 28
    return 32


_clock = time.thread_time      # the time limit's clock: this thread's CPU seconds (see the docstring)


class _Budget:
    """Step, time and allocation accounting for one run."""

    def __init__(self, max_steps: int, timeout_s: float, max_bytes: int, max_elements: int) -> None:
        self.max_steps = max_steps
        self.timeout_s = timeout_s
        self.max_bytes = max_bytes
        self.max_elements = max_elements
        self.steps = 0
        self.bytes = 0
        self.deadline = _clock() + timeout_s
        self.line = None

    def allocate(self, value: Any) -> Any:
        self.bytes += _nbytes(value)
        if _elements(value) > self.max_elements:
            raise SandboxLimit(f"value of {_elements(value)} elements exceeds the limit of "
                               f"{self.max_elements}", construct="memory")
        if self.bytes > self.max_bytes:
            raise SandboxLimit(f"program allocated more than {self.max_bytes} bytes", construct="memory")
        return value

    def check_elements(self, n: int, what: str) -> None:
        if n > self.max_elements:
            raise SandboxLimit(f"{what} would make {n} elements (limit {self.max_elements})",
                               construct="memory")


def _shape(x: Any) -> tuple[int, ...] | None:
    if isinstance(x, np.ndarray):
        return x.shape
    if isinstance(x, (np.generic, int, float, bool)):
        return ()
    return None


def _make_guards(budget: _Budget) -> dict[str, Callable]:
    def binop(op: str, a: Any, b: Any) -> Any:
        # Sizes before computing.
        if op == "pow" and _is_int(a) and _is_int(b):
            if b < 0:
                pass
            elif abs(int(a)) > 1 and int(b) * max(1, abs(int(a)).bit_length()) > MAX_INT_BITS:
                raise SandboxLimit(f"{a} ** {b} is too large", construct="pow")
        if op == "lshift" and _is_int(a) and _is_int(b):
            if int(b) > MAX_INT_BITS:
                raise SandboxLimit(f"<< {b} is too large", construct="lshift")
        if op == "mul":
            for seq, n in ((a, b), (b, a)):
                if isinstance(seq, _SEQ) and _is_int(n):
                    budget.check_elements(len(seq) * max(0, int(n)), "sequence repetition")
        if op == "mod" and isinstance(a, (str, bytes)):
            raise SandboxError("string formatting with % is not allowed", construct="str %")
        if op == "add" and isinstance(a, _SEQ) and isinstance(b, _SEQ):
            budget.check_elements(len(a) + len(b), "concatenation")
        sa, sb = _shape(a), _shape(b)
        if isinstance(a, np.ndarray) or isinstance(b, np.ndarray):
            if sa is None and isinstance(a, (list, tuple)):
                sa = np.shape(a)
            if sb is None and isinstance(b, (list, tuple)):
                sb = np.shape(b)
            if sa is not None and sb is not None:
                if op == "matmul":
                    if len(sa) >= 1 and len(sb) >= 1:
                        n = math.prod(sa[:-1]) * (math.prod(sb[:-2]) * sb[-1] if len(sb) >= 2 else 1)
                        budget.check_elements(n, "matrix product")
                        if n * sa[-1] > MAX_FLOPS:
                            raise SandboxLimit(f"matrix product of {sa} and {sb} is too expensive", construct="@")
                else:
                    try:
                        shape = np.broadcast_shapes(sa, sb)
                    except ValueError:
                        shape = ()
                    budget.check_elements(math.prod(shape), "broadcasting")
        result = _BINOPS[op](a, b)
        if _is_int(result) and not isinstance(result, np.integer) and result.bit_length() > MAX_INT_BITS:
            raise SandboxLimit("integer result too large", construct=op)
        return budget.allocate(result)

    def compare(ops: list[str], operands: list[Any]) -> Any:
        result: Any = True
        for op, a, b in zip(ops, operands, operands[1:]):
            if isinstance(a, np.ndarray) and isinstance(b, np.ndarray):
                try:
                    shape = np.broadcast_shapes(a.shape, b.shape)
                except ValueError:
                    shape = ()
                budget.check_elements(math.prod(shape), "comparison")
            value = _CMPS[op](a, b)
            if isinstance(value, np.ndarray):
                budget.allocate(value)
            if len(ops) == 1:
                return value
            if not value:
                return value
            result = value
        return result

    def attr(value: Any, name: str) -> Any:
        if name not in DATA_ATTRIBUTES or not isinstance(value, (np.ndarray, np.generic)):
            raise SandboxError(f"attribute .{name} is only available on numpy arrays", construct=f".{name}")
        return getattr(value, name)

    def size(value: Any) -> Any:
        return budget.allocate(value)

    unary_ops = {"neg": lambda a: -a, "pos": lambda a: +a, "not_": lambda a: not a, "invert": lambda a: ~a}

    def unary(op: str, a: Any) -> Any:
        if op == "invert" and isinstance(a, bool):
            raise SandboxError("~ on a bool is not allowed", construct="~")
        result = unary_ops[op](a)
        return budget.allocate(result) if isinstance(result, np.ndarray) else result

    def item(value: Any) -> Any:
        # fancy indexing copies; views are counted too (conservative, they are small in honest programs)
        return budget.allocate(value) if isinstance(value, np.ndarray) else value

    return {_GUARD_BINOP: binop, _GUARD_CMP: compare, _GUARD_ATTR: attr, _GUARD_SIZE: size,
            _GUARD_UNARY: unary, _GUARD_ITEM: item}


def _dtype_ok(d: Any) -> bool:
    try:
        return d in _ALLOWED_DTYPES
    except TypeError:
        return False


def _int_arg(x: Any, what: str) -> int:
    if not _is_int(x):
        raise SandboxRuntimeError(f"{what} must be an integer, got {type(x).__name__}", construct=what)
    return int(x)


def _make_builtins(budget: _Budget, log: list[str]) -> dict[str, Any]:
    def safe_range(*args: Any) -> range:
        ints = [_int_arg(a, "range()") for a in args]
        r = range(*ints)
        if len(r) > MAX_RANGE:
            raise SandboxLimit(f"range of {len(r)} elements exceeds the limit of {MAX_RANGE}",
                               construct="range")
        return r

    def sized(fn: Callable) -> Callable:
        def call(*args: Any, **kwargs: Any) -> Any:
            for a in args:
                if isinstance(a, range) or hasattr(a, "__len__"):
                    budget.check_elements(len(a) if not isinstance(a, np.ndarray) else a.size, fn.__name__)
            return budget.allocate(fn(*args, **kwargs))
        call.__name__ = fn.__name__
        return call

    add = _make_guards(budget)[_GUARD_BINOP]

    def safe_sum(values: Any, start: Any = 0) -> Any:
        if not isinstance(start, (int, float, np.number)) or isinstance(start, bool):
            raise SandboxError("sum() start must be a number (no list or string concatenation)", construct="sum")
        total = start
        for k, v in enumerate(values):
            if isinstance(v, (list, tuple, str, dict)):
                raise SandboxError("sum() of sequences is not allowed", construct="sum")
            total = add("add", total, v)
            if (k & 1023) == 1023 and _clock() > budget.deadline:
                raise SandboxLimit(f"time limit of {budget.timeout_s:g} s exceeded", construct="time")
        return total

    def counted(fn: Callable) -> Callable:
        def call(*args: Any, **kwargs: Any) -> Any:
            result = fn(*args, **kwargs)
            return budget.allocate(result) if isinstance(result, np.ndarray) else result
        call.__name__ = fn.__name__
        return call

    def safe_print(*args: Any) -> None:
        if len(log) < 1000:
            log.append(" ".join(str(a)[:200] for a in args))

    def safe_int(x: Any = 0) -> int:
        if isinstance(x, str) and len(x) > 100:
            raise SandboxLimit("int() of a long string", construct="int")
        return int(x)

    def safe_float(x: Any = 0.0) -> float:
        if isinstance(x, str) and len(x) > 100:
            raise SandboxLimit("float() of a long string", construct="float")
        return float(x)

    return {
        "abs": counted(abs), "min": counted(min), "max": counted(max), "sum": safe_sum, "len": len,
        "round": counted(round),
        "float": safe_float, "int": safe_int, "bool": bool, "range": safe_range,
        "list": sized(list), "tuple": sized(tuple), "dict": sized(dict), "enumerate": enumerate,
        "zip": zip, "all": all, "any": any, "sorted": sized(sorted), "reversed": reversed,
        "print": safe_print, "True": True, "False": False, "None": None,
    }


class _NumpyNamespace:
    """What ``np`` is inside the sandbox: only the allowed functions, size-checked."""

    def __init__(self, budget: _Budget) -> None:
        self._budget = budget
        for name in NUMPY_FUNCTIONS:
            setattr(self, name, self._wrap(name, getattr(np, name)))
        for name in NUMPY_CONSTANTS:
            setattr(self, name, getattr(np, name))
        self.linalg = type("linalg", (), {})()
        for name in NUMPY_LINALG_FUNCTIONS:
            setattr(self.linalg, name, self._wrap(f"linalg.{name}", getattr(np.linalg, name)))

    def _wrap(self, name: str, fn: Callable) -> Callable:
        budget = self._budget

        def call(*args: Any, **kwargs: Any) -> Any:
            for v in (*args, *kwargs.values()):
                if callable(v) and not isinstance(v, (np.ndarray, type)):
                    raise SandboxError(f"np.{name} cannot take a function argument", construct=f"np.{name}")
                if isinstance(v, type) and v not in (float, int, bool, np.float64, np.float32, np.int64):
                    raise SandboxError(f"np.{name}: type argument {v!r} is not allowed", construct=f"np.{name}")
            if "dtype" in kwargs and not _dtype_ok(kwargs["dtype"]):
                raise SandboxError(f"np.{name}: dtype {kwargs['dtype']!r} is not allowed (numbers and bool only)",
                                   construct=f"np.{name}")
            total = 0
            for v in (*args, *kwargs.values()):
                if isinstance(v, (np.ndarray, list, tuple)):
                    total += _deep_elements(v, budget.max_elements)
                    budget.check_elements(total, f"np.{name} input")
                if isinstance(v, np.ndarray) and v.dtype.kind not in "biuf":
                    raise SandboxError(f"np.{name}: arrays of {v.dtype} are not allowed", construct=f"np.{name}")
            if name in ("zeros", "ones", "full"):
                if name != "reshape":  # reshape keeps the size
                    shape = args[0] if args else kwargs.get("shape", ())
                    dims = [shape] if _is_int(shape) else list(shape) if isinstance(shape, (list, tuple)) else []
                    for d in dims:
                        _int_arg(d, f"np.{name} shape")
                    budget.check_elements(math.prod(int(d) for d in dims), f"np.{name}")
            elif name == "eye":
                n = _int_arg(args[0] if args else kwargs.get("N", 0), "np.eye size")
                m = args[1] if len(args) > 1 and args[1] is not None else kwargs.get("M") or n
                budget.check_elements(n * _int_arg(m, "np.eye size"), "np.eye")
            elif name == "arange":
                nums = [float(a) for a in args[:3]]
                if len(nums) == 1:
                    start, stop, step = 0.0, nums[0], 1.0
                else:
                    start, stop = nums[0], nums[1]
                    step = nums[2] if len(nums) > 2 else 1.0
                if step == 0 or not all(math.isfinite(v) for v in (start, stop, step)):
                    raise SandboxRuntimeError("np.arange with a zero or non-finite argument", construct="np.arange")
                budget.check_elements(max(0, math.ceil((stop - start) / step)), "np.arange")
            elif name == "linspace":
                num = args[2] if len(args) > 2 else kwargs.get("num", 50)
                budget.check_elements(_int_arg(num, "np.linspace num"), "np.linspace")
            elif name in ("dot", "matmul") and len(args) >= 2:
                sa, sb = np.shape(args[0]), np.shape(args[1])
                if len(sa) >= 1 and len(sb) >= 1:
                    n = math.prod(sa[:-1]) * (math.prod(sb[:-2]) * sb[-1] if len(sb) >= 2 else 1)
                    budget.check_elements(n, f"np.{name}")
                    if n * sa[-1] > MAX_FLOPS:
                        raise SandboxLimit(f"np.{name} of shapes {sa} and {sb} is too expensive", construct=f"np.{name}")
            elif name in ("linalg.inv", "linalg.det") and args:
                shape = np.shape(args[0])
                if len(shape) >= 2 and math.prod(shape) * shape[-1] > MAX_FLOPS:
                    raise SandboxLimit(f"np.{name} of shape {shape} is too expensive", construct=f"np.{name}")
            result = fn(*args, **kwargs)
            if isinstance(result, np.ndarray) and result.dtype.kind not in "biuf":
                raise SandboxError(f"np.{name} made an array of {result.dtype}, which is not allowed",
                                   construct=f"np.{name}")
            return budget.allocate(result)

        call.__name__ = name
        return call


# ---------------------------------------------------------------------------
# Tracing
# ---------------------------------------------------------------------------
class _Tracer:
    def __init__(self, budget: _Budget) -> None:
        self.budget = budget

    def global_trace(self, frame, event, arg):  # noqa: ANN001
        if event == "call" and frame.f_code.co_filename == FILENAME:
            frame.f_trace_opcodes = True
            frame.f_trace_lines = True
            return self.local_trace
        return None

    def local_trace(self, frame, event, arg):  # noqa: ANN001
        if event == "opcode" or event == "line":
            b = self.budget
            b.steps += 1
            if event == "line":
                b.line = frame.f_lineno
            if b.steps > b.max_steps:
                raise SandboxLimit(f"step budget of {b.max_steps} exhausted (an endless loop?)",
                                   line=frame.f_lineno, construct="steps")
            if _clock() > b.deadline:
                raise SandboxLimit(f"time limit of {b.timeout_s:g} s exceeded", line=frame.f_lineno,
                                   construct="time")
        return self.local_trace


# ---------------------------------------------------------------------------
# Programs
# ---------------------------------------------------------------------------
@dataclass
class RunResult:
    value: Any
    variables: dict[str, Any]
    steps: int
    log: list[str] = field(default_factory=list)


class Program:
    """A checked, compiled program; `run` executes it in a fresh namespace."""

    def __init__(self, source: str, api: Mapping[str, Any], *, max_steps: int = DEFAULT_MAX_STEPS,
                 timeout_s: float = DEFAULT_TIMEOUT_S, max_bytes: int = DEFAULT_MAX_BYTES,
                 max_elements: int = MAX_ELEMENTS) -> None:
        self.source = source
        self.api_names = frozenset(api)
        self.api = dict(api)
        tree = check(source, self.api_names)
        self.tree = tree
        self.max_steps, self.timeout_s = max_steps, timeout_s
        self.max_bytes, self.max_elements = max_bytes, max_elements
        rewritten = ast.fix_missing_locations(_Rewriter().visit(tree))
        self.code = compile(rewritten, FILENAME, "exec")
        self._lock = threading.Lock()

    def string_args(self, function: str) -> list[str]:
        """Constant string first arguments of calls to `function` (e.g. the
        constraint ids a program looks up)."""
        out = []
        for node in ast.walk(self.tree):
            if (isinstance(node, ast.Call) and isinstance(node.func, ast.Name) and node.func.id == function
                    and node.args and isinstance(node.args[0], ast.Constant)
                    and isinstance(node.args[0].value, str)):
                out.append(node.args[0].value)
        return out

    def run(self, api: Mapping[str, Any] | None = None, *, result: str = "ret_val") -> RunResult:
        """Run once. `api` replaces the bound primitives (same names) for this run."""
        functions = self.api if api is None else {**self.api, **api}
        budget = _Budget(self.max_steps, self.timeout_s, self.max_bytes, self.max_elements)
        log: list[str] = []
        builtins = _make_builtins(budget, log)
        namespace: dict[str, Any] = {"__builtins__": builtins, "np": _NumpyNamespace(budget)}
        namespace.update(_make_guards(budget))
        namespace.update({k: _counted_api(v, budget) for k, v in functions.items() if k in self.api_names})
        tracer = _Tracer(budget)
        previous = sys.gettrace()
        sys.settrace(tracer.global_trace)
        try:
            exec(self.code, namespace)  # noqa: S102 - checked and guarded above
        except SandboxError as exc:
            if exc.line is None and budget.line is not None:
                raise type(exc)(str(exc), line=budget.line, construct=exc.construct) from None
            raise
        except RecursionError:
            raise SandboxLimit("recursion limit", construct="recursion") from None
        except MemoryError:
            raise SandboxLimit("out of memory", construct="memory") from None
        except Exception as exc:
            line = _error_line(exc)
            raise SandboxRuntimeError(f"{type(exc).__name__}: {exc}", line=line,
                                      construct=type(exc).__name__) from exc
        finally:
            sys.settrace(previous)
        variables = {k: v for k, v in namespace.items()
                     if not k.startswith("_") and k not in self.api_names and k != "np"}
        return RunResult(value=variables.get(result), variables=variables, steps=budget.steps, log=log)


def _counted_api(fn: Callable, budget: _Budget) -> Callable:
    """A primitive whose results count against the allocation budget."""
    if not callable(fn):
        return fn

    def call(*args: Any, **kwargs: Any) -> Any:
        return budget.allocate(fn(*args, **kwargs))

    call.__name__ = getattr(fn, "__name__", "primitive")
    return call


def _error_line(exc: BaseException) -> int | None:
    tb = exc.__traceback__
    line = None
    while tb is not None:
        if tb.tb_frame.f_code.co_filename == FILENAME:
            line = tb.tb_lineno
        tb = tb.tb_next
    return line


def compile_program(source: str, api: Mapping[str, Any], **limits: Any) -> Program:
    return Program(source, api, **limits)


def run(source: str, api: Mapping[str, Any] | None = None, **limits: Any) -> Any:
    """Check, compile and run `source` once; return its ``ret_val``."""
    return Program(source, api or {}, **limits).run().value
