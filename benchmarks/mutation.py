"""Mutation testing: does the suite fail when the code computes the wrong thing?

Each mutant (``benchmarks/mutants.py``: one meaningful one-line change, or with ``--auto`` an
operator, comparison or constant change generated from the AST of a group's files) is
applied to a private copy of the package, the group's small test subset runs against it
(``pytest -x``, with a timeout), and the mutant is *killed* when the tests fail. The table
gives the kill rate per group; survivors are listed, equivalent ones with the reason.

Usage::

    python benchmarks/mutation.py                          # every group, the listed mutants
    python benchmarks/mutation.py --groups stats measure   # some groups
    python benchmarks/mutation.py --groups stats --auto    # plus generated mutants of its files
    python benchmarks/mutation.py --list                   # the mutants, without running them

Run on demand, not in CI (a few seconds per mutant: about 15 minutes for the listed ones on
two shared cores). The copy is made without bytecode caches and runs with
``PYTHONDONTWRITEBYTECODE=1``: a stale ``.pyc`` of the same size and second would hide a
mutant.
"""

from __future__ import annotations

import argparse
import ast
import json
import os
import queue
import re
import shutil
import signal
import subprocess
import sys
import tempfile
import time
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(Path(__file__).resolve().parent))
from mutants import GROUPS, MUTANTS  # noqa: E402

# --- generated mutants ----------------------------------------------------------------------
_BINOP = {ast.Add: ast.Sub, ast.Sub: ast.Add, ast.Mult: ast.Div, ast.Div: ast.Mult,
          ast.Pow: ast.Mult, ast.FloorDiv: ast.Mult}
_CMP = {ast.Lt: ast.LtE, ast.LtE: ast.Lt, ast.Gt: ast.GtE, ast.GtE: ast.Gt, ast.Eq: ast.NotEq,
        ast.NotEq: ast.Eq, ast.Is: ast.IsNot, ast.IsNot: ast.Is, ast.In: ast.NotIn, ast.NotIn: ast.In}
_SKIP_CALLS = {"warn", "skip", "add", "append", "setdefault", "get"}
_SKIP_KEYWORDS = {"stacklevel", "desc", "disable", "timeout"}


def _protected(tree) -> set[int]:
    """ids of nodes not worth mutating: messages, defaults, annotations, docstrings, asserts."""
    out = set()

    def mark(node):
        out.update(id(n) for n in ast.walk(node))

    for node in ast.walk(tree):
        if isinstance(node, (ast.Raise, ast.Assert, ast.JoinedStr)):
            mark(node)
        elif isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef)):
            for d in node.args.defaults + node.args.kw_defaults:
                if d is not None:
                    mark(d)
            for a in node.args.args + node.args.kwonlyargs:
                if a.annotation is not None:
                    mark(a.annotation)
            if node.returns is not None:
                mark(node.returns)
        elif isinstance(node, ast.AnnAssign):
            mark(node.annotation)
        elif isinstance(node, ast.Call):
            f = node.func
            name = f.attr if isinstance(f, ast.Attribute) else getattr(f, "id", "")
            if name in _SKIP_CALLS:
                mark(node)
            for kw in node.keywords:
                if kw.arg in _SKIP_KEYWORDS:
                    mark(kw.value)
    return out


def _replacement(node):
    """(new source, what) for one AST node, or None."""
    import copy

    if isinstance(node, ast.BinOp) and type(node.op) in _BINOP:
        new = copy.deepcopy(node)
        new.op = _BINOP[type(node.op)]()
        return ast.unparse(new), f"{type(node.op).__name__} -> {type(new.op).__name__}"
    if isinstance(node, ast.Compare) and len(node.ops) == 1 and type(node.ops[0]) in _CMP:
        new = copy.deepcopy(node)
        new.ops = [_CMP[type(node.ops[0])]()]
        return ast.unparse(new), f"{type(node.ops[0]).__name__} -> {type(new.ops[0]).__name__}"
    if isinstance(node, ast.BoolOp):
        new = copy.deepcopy(node)
        new.op = ast.Or() if isinstance(node.op, ast.And) else ast.And()
        return ast.unparse(new), "and <-> or"
    if isinstance(node, ast.UnaryOp) and isinstance(node.op, (ast.USub, ast.Not)):
        return ast.unparse(node.operand), f"{type(node.op).__name__} dropped"
    if isinstance(node, ast.Constant) and type(node.value) in (int, float):
        v = node.value
        nv = v + 1 if isinstance(v, int) else (1.0 if v == 0 else 2 * v)
        return repr(nv), f"constant {v!r} -> {nv!r}"
    return None


def auto_mutants(group: str, file: str) -> list[dict]:
    src = (ROOT / file).read_text(encoding="utf-8")
    tree = ast.parse(src)
    protected = _protected(tree)
    docstrings = {id(n.body[0].value) for n in ast.walk(tree)
                  if isinstance(n, (ast.Module, ast.ClassDef, ast.FunctionDef)) and n.body
                  and isinstance(n.body[0], ast.Expr) and isinstance(n.body[0].value, ast.Constant)}
    lines = src.splitlines(keepends=True)
    out = []
    for node in ast.walk(tree):
        if id(node) in protected or id(node) in docstrings or not hasattr(node, "lineno"):
            continue
        if node.lineno != node.end_lineno:
            continue
        rep = _replacement(node)
        if rep is None:
            continue
        line = lines[node.lineno - 1]
        b0 = len(line.encode()[:node.col_offset].decode())  # byte offsets -> characters
        b1 = len(line.encode()[:node.end_col_offset].decode())
        new_line = line[:b0] + rep[0] + line[b1:]
        out.append({"group": group, "file": file, "line": node.lineno, "old_line": line,
                    "new_line": new_line, "what": f"line {node.lineno}: {rep[1]}", "auto": True,
                    "equivalent": None})
    return sorted(out, key=lambda m: (m["line"], m["what"]))


# --- applying and running -------------------------------------------------------------------
def locate(m: dict, text: str) -> int:
    """Index of the mutant's ``find`` in ``text``; raises ValueError unless it is unique."""
    start = 0
    if m.get("after"):
        start = text.find(m["after"])
        if start < 0:
            raise ValueError(f"{m['file']}: anchor {m['after']!r} not found")
    i = text.find(m["find"], start)
    if i < 0:
        raise ValueError(f"{m['file']}: {m['find']!r} not found (the code moved? update benchmarks/mutants.py)")
    if text.find(m["find"], i + 1) >= 0 and not m.get("after"):
        raise ValueError(f"{m['file']}: {m['find']!r} occurs more than once; give 'after'")
    return i


def mutated_text(m: dict, text: str) -> str:
    if m.get("auto"):
        lines = text.splitlines(keepends=True)
        assert lines[m["line"] - 1] == m["old_line"]
        lines[m["line"] - 1] = m["new_line"]
        return "".join(lines)
    i = locate(m, text)
    return text[:i] + m["replace"] + text[i + len(m["find"]):]


def make_copy() -> Path:
    tmp = Path(tempfile.mkdtemp(prefix="hwks_mutation_"))
    ignore = shutil.ignore_patterns("__pycache__", "*.pyc", ".pytest_cache")
    for name in ("hwks_lab", "tests", "data_samples"):
        if (ROOT / name).exists():
            shutil.copytree(ROOT / name, tmp / name, ignore=ignore)
    shutil.copy2(ROOT / "pyproject.toml", tmp / "pyproject.toml")
    return tmp


def run_tests(copy: Path, tests: list[str], timeout: float) -> tuple[str, str, float]:
    """('passed' | 'failed' | 'timeout' | 'error', first failing test, seconds)."""
    env = {**os.environ, "PYTHONPATH": str(copy), "PYTHONDONTWRITEBYTECODE": "1",
           "OPENBLAS_NUM_THREADS": "1", "OMP_NUM_THREADS": "1"}
    env.pop("HWKS_LAB_TEST_KEEP_CACHE", None)  # every run caches in its own fresh folder
    cmd = [sys.executable, "-m", "pytest", "-q", "-x", "-rfE", "-p", "no:cacheprovider",
           "--timeout", str(int(timeout)), *tests]
    t0 = time.perf_counter()
    try:
        r = subprocess.run(cmd, cwd=copy, env=env, capture_output=True, text=True, timeout=timeout + 30)
    except subprocess.TimeoutExpired:
        return "timeout", "", time.perf_counter() - t0
    dt = time.perf_counter() - t0
    first = next((ln.split(" ", 1)[1].split(" - ")[0] for ln in r.stdout.splitlines()
                  if ln.startswith(("FAILED ", "ERROR "))), "")
    if r.returncode == 0:
        return "passed", "", dt
    if "Timeout" in r.stdout and not first:
        return "timeout", "", dt
    if r.returncode == 1:
        return "failed", first, dt
    return "error", first or r.stdout.strip().splitlines()[-1:][0] if r.stdout.strip() else "", dt


def parse_args(argv=None):
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--groups", nargs="+", default=list(GROUPS), help=f"of {', '.join(GROUPS)}")
    p.add_argument("--auto", action="store_true", help="also generated mutants of the groups' files")
    p.add_argument("--timeout", type=float, default=180, help="seconds per mutant (default 180)")
    p.add_argument("--jobs", type=int, default=1, help="mutants tested at once (default 1)")
    p.add_argument("--match", help="only the mutants whose description contains this text")
    p.add_argument("--list", action="store_true", help="list the mutants and stop")
    p.add_argument("--json", help="write every mutant's result to this JSON file (must not exist)")
    args = p.parse_args(argv)
    unknown = [g for g in args.groups if g not in GROUPS]
    if unknown:
        p.error(f"unknown group(s) {', '.join(unknown)}; groups: {', '.join(GROUPS)}")
    if not args.timeout > 0:
        p.error("--timeout must be positive")
    if args.jobs < 1:
        p.error("--jobs must be at least 1")
    if args.json and Path(args.json).exists():
        p.error(f"--json {args.json}: the file exists (it would be overwritten)")
    return args


def select(args) -> list[dict]:
    chosen = [m for m in MUTANTS if m["group"] in args.groups]
    if args.match:
        chosen = [m for m in chosen if args.match in m["what"]]
    problems = []
    for m in chosen:
        try:
            locate(m, (ROOT / m["file"]).read_text(encoding="utf-8"))
        except (ValueError, FileNotFoundError) as exc:
            problems.append(str(exc))
    if problems:
        raise SystemExit("mutation: mutants that do not apply:\n  " + "\n  ".join(problems))
    if args.auto:
        for g in args.groups:
            for f in GROUPS[g]["files"]:
                chosen += [m for m in auto_mutants(g, f) if not args.match or args.match in m["what"]]
    return chosen


def report(results: list[dict], groups: list[str]) -> None:
    print("\n| group | mutants | equivalent | killed | survived | kill rate |")
    print("|---|---:|---:|---:|---:|---:|")
    tot = [0, 0, 0, 0]
    for g in groups + ["all"]:
        rs = [r for r in results if g == "all" or r["group"] == g]
        if not rs:
            continue
        eq = sum(bool(r["equivalent"]) for r in rs)
        killed = sum(r["status"] != "passed" for r in rs if not r["equivalent"])
        surv = len(rs) - eq - killed
        rate = f"{100 * killed / (len(rs) - eq):.0f}%" if len(rs) > eq else "-"
        name = f"**{g}**" if g == "all" else g
        print(f"| {name} | {len(rs)} | {eq} | {killed} | {surv} | {rate} |")
        if g != "all":
            tot = [tot[0] + len(rs), tot[1] + eq, tot[2] + killed, tot[3] + surv]
    print("\nEach mutant and the first test that failed on it:\n")
    print("| group | mutant | result | first failing test |")
    print("|---|---|---|---|")
    for r in results:
        print(f"| {r['group']} | {r['what']} | {r['status']} | {r['killer'] or '-'} |")
    surv = [r for r in results if r["status"] == "passed" and not r["equivalent"]]
    if surv:
        print("\nSurvivors:")
        for r in surv:
            print(f"- {r['group']}: {r['file']}: {r['what']}")
    eq = [r for r in results if r["equivalent"]]
    if eq:
        print("\nEquivalent (expected to survive, left out of the rate):")
        for r in eq:
            note = "survived" if r["status"] == "passed" else f"KILLED by {r['killer']} (not equivalent?)"
            print(f"- {r['group']}: {r['file']}: {r['what']} ({note}): {r['equivalent']}")


def main(argv=None) -> int:
    from tqdm import tqdm

    args = parse_args(argv)
    chosen = select(args)
    if args.list:
        for m in chosen:
            print(f"{m['group']:12s} {m['file']}: {m['what']}" + (" [equivalent]" if m["equivalent"] else ""))
        print(f"{len(chosen)} mutants")
        return 0
    copies = [make_copy() for _ in range(args.jobs)]
    signal.signal(signal.SIGTERM, lambda *_: sys.exit(143))  # still remove the copies
    free = queue.Queue()
    for c in copies:
        free.put(c)

    def on_copy(fn, *a):
        copy = free.get()
        try:
            return fn(copy, *a)
        finally:
            free.put(copy)

    def one(copy, m):
        target = copy / m["file"]
        original = target.read_text(encoding="utf-8")
        try:
            target.write_text(mutated_text(m, original), encoding="utf-8")
            status, first, dt = run_tests(copy, GROUPS[m["group"]]["tests"], args.timeout)
        finally:
            target.write_text(original, encoding="utf-8")
        return {"group": m["group"], "file": m["file"], "what": m["what"],
                "equivalent": m["equivalent"], "status": status, "killer": first, "seconds": round(dt, 1)}

    try:
        with ThreadPoolExecutor(args.jobs) as pool:
            groups = sorted({m["group"] for m in chosen}, key=args.groups.index)
            base = pool.map(lambda g: on_copy(run_tests, GROUPS[g]["tests"], args.timeout), groups)
            for g, (status, first, dt) in zip(groups, base):
                if status != "passed":
                    raise SystemExit(f"mutation: the tests of group {g} fail without any mutant "
                                     f"({status}: {first}); fix them first")
                print(f"baseline {g}: passed in {dt:.1f} s", file=sys.stderr)
            results = []
            for r in tqdm(pool.map(lambda m: on_copy(one, m), chosen), total=len(chosen),
                          desc="mutants", file=sys.stderr):
                results.append(r)
                tqdm.write(f"{r['status']:8s} {r['group']}: {r['what']}  {r['killer']}", file=sys.stderr)
    finally:
        for c in copies:
            shutil.rmtree(c, ignore_errors=True)
    report(results, args.groups)
    if args.json:
        tmp = Path(args.json).with_suffix(".part")
        tmp.write_text(json.dumps(results, indent=1))
        tmp.replace(args.json)
    return 0


if __name__ == "__main__":
    sys.exit(main())
