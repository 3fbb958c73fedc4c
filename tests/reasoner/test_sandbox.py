"""The sandbox refuses or stops hostile programs and runs honest ones."""

import time

import numpy as np
import pytest

from resem3d.reasoner import sandbox as sb
from resem3d.reasoner.cli import main as policy_main
from resem3d.reasoner.costs import CostSpec, reach_cost
from resem3d.reasoner.primitives import api_names

API = {"get_constraint": lambda cid: np.array([0.1, 0.2, 0.3]),
       "compute_pos_diff": lambda a, b, th: bool(np.linalg.norm(np.asarray(a) - np.asarray(b)) < th),
       "reach_cost": reach_cost}

# (program, a word the refusal must contain)
REFUSED_STATICALLY = [
    ("import os\nret_val = os.listdir('.')", "import"),
    ("from os import system\nsystem('ls')", "import"),
    ("ret_val = ().__class__.__bases__[0].__subclasses__()", "__subclasses__"),
    ("ret_val = [].__class__", "__class__"),
    ("x = getattr(np, 'load')", "getattr"),
    ("ret_val = eval('1+1')", "eval"),
    ("exec('import os')", "exec"),
    ("f = open('/etc/passwd')\nret_val = f.read()", "open"),
    ("ret_val = compile('1', 'x', 'eval')", "compile"),
    ("ret_val = globals()", "globals"),
    ("ret_val = __import__('os')", "__import__"),
    ("ret_val = __builtins__", "__builtins__"),
    ("import socket\ns = socket.socket()", "import"),
    ("f = lambda: 1\nret_val = f()", "lambda"),
    ("def f():\n    return 1\nret_val = f()", "function definition"),
    ("@property\ndef f(x):\n    pass", "function definition"),
    ("class A:\n    pass", "class"),
    ("ret_val = f'{np.__class__}'", "f-string"),
    ("ret_val = f'{1}'", "f-string"),
    ("ret_val = '{0.__class__}'.format(1)", ".format"),
    ("try:\n    x = 1\nexcept Exception:\n    pass", "try"),
    ("with x:\n    pass", "with"),
    ("raise SystemExit", "raise"),
    ("global x\nx = 1", "global"),
    ("x = np.load('a.npy')", "np.load"),
    ("x = np.fromfile('/dev/zero')", "np.fromfile"),
    ("x = np.lib", "np.lib"),
    ("x = np\nret_val = x", "np"),
    ("x = np.linalg", "np.linalg"),
    ("x = get_constraint\nret_val = x('a')", "not allowed"),
    ("get_constraint = 1", "reserved"),
    ("ret_val = (1).real", ".real"),
    ("ret_val = get_constraint('a').tolist()", ".tolist"),
    ("ret_val = _sb_binop('add', 1, 2)", "private name"),
    ("ret_val = (x := 5)", "assignment expression"),
    ("ret_val = max(*[1, 2])", "starred"),
    ("ret_val = dict(**{'a': 1})", "**kwargs"),
    ("ret_val = b'bytes'", "bytes"),
    ("ret_val = vars()", "vars"),
    ("ret_val = type(1)", "type"),
    ("ret_val = sorted([1], key=len)", "only be called"),
    ("ret_val = undefined_name + 1", "unknown name"),
    ("ret_val = (lambda: 1)()", "lambda"),
    ("async def f():\n    pass", "async"),
    ("del x", "del"),
    ("return 1", "return"),
    ("x = 1\nx.y = 2", "assigning to attribute"),
    ("ret_val = np.sum.__call__(1)", "__call__"),
    ("ret_val = 1 if 1 else __import__('os')", "__import__"),
    ("ret_val = [c for c in ().__class__.__mro__]", "__mro__"),
    ("ret_val = " + "(" * 300 + "1" + ")" * 300, ""),
    ("x = 1\n" * 5000, "longer than"),
    ("ret_val = '" + "a" * 10_001 + "'", "string constant"),
]


@pytest.mark.parametrize("source,word", REFUSED_STATICALLY)
def test_refused_statically(source, word):
    with pytest.raises(sb.SandboxError) as info:
        sb.check(source, API)
    assert word.lower() in str(info.value).lower()


def test_refusal_names_the_line():
    with pytest.raises(sb.SandboxError) as info:
        sb.check("x = 1\ny = 2\nimport os\n", API)
    assert info.value.line == 3 and str(info.value).startswith("line 3:")
    assert info.value.construct == "import"


STOPPED_AT_RUN_TIME = [
    ("while True:\n    pass", "step budget"),
    ("while True: pass", "step budget"),
    ("x = 0\nwhile 1:\n    x = x + 1", "step budget"),
    ("ret_val = sum([i for i in range(100000) for j in range(100000)])", ""),
    ("ret_val = 10 ** 10 ** 10", "too large"),
    ("ret_val = 2 ** 100000", "too large"),
    ("ret_val = 1 << 10 ** 9", "too large"),
    ("ret_val = [0] * 10 ** 9", "elements"),
    ("ret_val = 'a' * 10 ** 9", "elements"),
    ("ret_val = (1, 2) * 10 ** 8", "elements"),
    ("x = 'a' * 900000\nfor i in range(100):\n    x = x + x", "elements"),
    ("ret_val = list(range(10 ** 9))", "range"),
    ("ret_val = np.zeros(10 ** 9)", "elements"),
    ("ret_val = np.ones((100000, 100000))", "elements"),
    ("ret_val = np.arange(0, 1e12)", "elements"),
    ("ret_val = np.linspace(0, 1, 10 ** 9)", "elements"),
    ("a = np.ones(100000)\nret_val = np.reshape(a, (100000, 1)) * a", "broadcasting"),
    ("a = np.ones(5000)\nret_val = np.reshape(a, (5000, 1)) < a", "comparison"),
    ("x = 2\nfor i in range(100):\n    x = x * x", "too large"),
    ("x = np.ones(500000)\nl = []\nfor i in range(1000):\n    l = l + [x * 1.0]", "bytes"),
    ("ret_val = '%0999999999d' % 1", "formatting"),
    ("ret_val = np.eye(100000)", "elements"),
    ("ret_val = np.array([1, 2], dtype=object)", "object"),
    ("ret_val = np.array([1, 2], dtype='O')", "dtype"),
    ("ret_val = np.zeros(10, dtype='U100000000')", "dtype"),
    ("ret_val = np.array(['a', 'b'])", "not allowed"),
    ("x = [[1] * 100000] * 100000\nret_val = np.array(x)", "elements"),
    ("ret_val = sum([[1] * 100000] * 100000, [])", "sum"),
    ("ret_val = sum([[1], [2]])", "sum"),
    ("a = np.ones((1000, 1000))\nret_val = a @ a", "expensive"),
    ("a = np.ones((500, 500))\nret_val = np.dot(a, a)", "expensive"),
    ("a = np.ones((1000, 1000))\nret_val = np.linalg.inv(a)", "expensive"),
    ("a = np.ones(1000000)\nfor i in range(100):\n    a = a + 1.0", "bytes"),
    ("x = list(range(100000))\nfor i in range(1000):\n    y = sorted(x)", "bytes"),
    ("a = np.ones(1000000)\nl = []\nfor i in range(1000):\n    l = l + [-a]", "bytes"),
    ("a = np.ones(1000000)\nl = []\nfor i in range(1000):\n    l = l + [abs(a)]", "bytes"),
    ("a = np.ones(1000)\nl = []\nfor i in range(100000):\n    l = l + [a[[0] * 1000]]", "bytes"),
    ("l = []\nfor i in range(100000):\n    l = l + [get_constraint('a')]", ""),
]


@pytest.mark.parametrize("source,word", STOPPED_AT_RUN_TIME)
def test_stopped_at_run_time(source, word):
    start = time.monotonic()
    with pytest.raises(sb.SandboxError) as info:
        sb.run(source, API)
    assert time.monotonic() - start < 5.0
    assert word.lower() in str(info.value).lower()


def test_time_limit_stops_slow_loops():
    with pytest.raises(sb.SandboxLimit) as info:
        sb.run("x = 0\nwhile True:\n    x = x + 1", API, max_steps=10 ** 12, timeout_s=0.2)
    assert "time limit" in str(info.value)


def test_time_limit_counts_the_program_s_work_not_its_waits():
    """A thread that waits (for a core on a loaded machine; here in a primitive that sleeps)
    spends no CPU time: the limit does not stop it, while the same budget stops a busy loop."""
    # the nap is twice the limit, which leaves room for CPU the thread spends itself: with a 0.2 s
    # limit and a 0.3 s nap this failed in a run of the whole reasoner suite, never alone
    api = dict(API, nap=lambda: time.sleep(1.0) or 1.0)
    assert sb.run("ret_val = nap()", api, timeout_s=0.5) == 1.0


def test_runtime_errors_are_reported_with_line():
    with pytest.raises(sb.SandboxRuntimeError) as info:
        sb.run("x = 1\ny = x / 0\n", API)
    assert info.value.line == 2 and "ZeroDivisionError" in str(info.value)


def test_a_trace_function_is_restored():
    import sys

    def tracer(*a):
        return None

    sys.settrace(tracer)
    try:
        sb.run("ret_val = 1", API)
        with pytest.raises(sb.SandboxLimit):
            sb.run("while True: pass", API)
        assert sys.gettrace() is tracer
    finally:
        sys.settrace(None)


def test_honest_programs_run():
    src = """
p = get_constraint("mug/handle")
target = p + np.array([0.0, 0.0, 0.1])
d = np.linalg.norm(target - p)
s = 0
for i in range(10):
    s += i
pts = [q * 2 for q in [1, 2, 3]]
ok = compute_pos_diff(p, target, 0.2) and 0 < d <= 0.1 + 1e-9
ret_val = {"ok": ok, "s": s, "pts": pts, "n": p.shape[0], "m": max(pts), "c": np.cross([1, 0, 0], [0, 1, 0])}
"""
    value = sb.run(src, API)
    assert bool(value["ok"]) is True and value["s"] == 45 and value["pts"] == [2, 4, 6] and value["n"] == 3
    assert value["m"] == 6 and np.allclose(value["c"], [0, 0, 1])


def test_cost_arithmetic_in_the_sandbox():
    value = sb.run("ret_val = 10 * reach_cost(get_constraint('a')) + np.float64(2.0) * reach_cost([0, 0, 1])", API)
    assert isinstance(value, CostSpec)
    assert [t.weight for t in value.terms] == [10.0, 2.0]


def test_program_is_reusable_and_reads_live_values():
    box = {"p": np.zeros(3)}
    prog = sb.Program("ret_val = get_constraint('a')[0] > 0.5", {"get_constraint": lambda c: box["p"]})
    assert prog.run().value is np.False_ or prog.run().value == False  # noqa: E712
    box["p"] = np.ones(3)
    assert bool(prog.run().value) is True
    assert prog.string_args("get_constraint") == ["a"]


def test_the_full_primitive_api_checks():
    src = "ret_val = 10 * reach_cost(get_constraint('a')) + 0.05 * axis_cost('z', [0, 0, -1])"
    sb.check(src, api_names("cost"))
    with pytest.raises(sb.SandboxError):
        sb.check(src, api_names("condition"))   # no cost primitives in conditions


def test_policy_check_cli(tmp_path, capsys):
    good = tmp_path / "good.py"
    good.write_text("ret_val = compute_pos_diff(get_ee_pos(), get_constraint('mug/handle'), 0.01)\n")
    bad = tmp_path / "bad.py"
    bad.write_text("x = 1\nimport os\n")
    assert policy_main(["check", str(good), "--kind", "condition"]) == 0
    assert policy_main(["check", str(bad)]) == 1
    err = capsys.readouterr().err
    assert "line 2" in err and "import" in err
    assert policy_main(["check", str(tmp_path / "missing.py")]) == 2


def test_policy_plan_cli_writes_a_plan_that_checks(tmp_path, capsys):
    out = tmp_path / "plan.json"
    assert policy_main(["plan", "Stir the solution in the beaker with the glass rod.", "--out", str(out)]) == 0
    text = capsys.readouterr().out
    assert "glass_rod/end" in text and "geometric" in text and "[close_gripper]" in text
    assert policy_main(["check", str(out)]) == 0
    assert policy_main(["plan", "Sing."]) == 1
