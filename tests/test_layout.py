"""The package layout holds: imports go one way, no cycles, no private names across
modules, no command-line parsing in the libraries. Read from the source with ``ast``
(lazy imports inside functions count too)."""
from __future__ import annotations

import ast
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
PACKAGES = ("dgtr", "sim_eval", "baselines", "bench")

#: the target order: a module may import its own layer and the layers before it
LAYERS = (
    ("foundation", ("dgtr", "dgtr.errors", "dgtr.geometry", "dgtr.grasp", "dgtr.hand", "dgtr.objects", "dgtr.provenance",
                    "dgtr.workers")),
    ("data", ("dgtr.data",)),
    ("judge", ("sim_eval",)),
    ("builder", ("dgtr.synthesis",)),  # builds datasets *with* the judge
    ("learning", ("dgtr.learning",)),  # the method interface, registry, checkpoints, one trainer, shared blocks
    ("dgtr", ("dgtr.model",)),
    ("baselines", ("baselines",)),  # baselines import dgtr, never the reverse
    ("harness", ("bench",)),
)


def layer_of(module: str) -> int:
    best, index = -1, None
    for i, (_, prefixes) in enumerate(LAYERS):
        for p in prefixes:
            if (module == p or module.startswith(p + ".")) and len(p) > best:
                best, index = len(p), i
    if index is None:
        raise AssertionError(f"{module}: in no layer of tests/test_layout.py LAYERS; add it where it belongs")
    return index


def modules() -> dict[str, Path]:
    out = {}
    for pkg in PACKAGES:
        for f in sorted((ROOT / pkg).rglob("*.py")):
            parts = list(f.relative_to(ROOT).with_suffix("").parts)
            if parts[-1] == "__init__":
                parts = parts[:-1]
            out[".".join(parts)] = f
    return out


def imports(name: str, path: Path) -> list[tuple[str, list[str], int]]:
    """``(imported module, imported names, line)`` of every import in the file."""
    tree = ast.parse(path.read_text(), filename=str(path))
    package = name if path.name == "__init__.py" else name.rpartition(".")[0]
    out = []
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            out += [(a.name, [], node.lineno) for a in node.names]
        elif isinstance(node, ast.ImportFrom):
            mod = node.module or ""
            if node.level:
                base = package.split(".")[: len(package.split(".")) - node.level + 1]
                mod = ".".join(base + ([mod] if mod else []))
            out.append((mod, [a.name for a in node.names], node.lineno))
    return out


def own(module: str, known: dict[str, Path]) -> str | None:
    """The project module an import refers to (``None`` for third-party ones)."""
    if module.split(".")[0] not in PACKAGES:
        return None
    while module and module not in known:
        module = module.rpartition(".")[0]
    return module or None


def edges_of(m: str, p: Path) -> set[tuple[str, tuple[str, ...], int]]:
    out = set()
    for i, names, line in imports(m, p):
        target = own(i, MODULES)
        if target is None:
            continue
        subs = [n for n in names if f"{i}.{n}" in MODULES]  # ``from pkg import submodule``
        out |= {(f"{i}.{n}", (), line) for n in subs}
        rest = tuple(n for n in names if n not in subs)
        if rest or not names:
            out.add((target, rest, line))
    return out


MODULES = modules()
GRAPH = {m: edges_of(m, p) for m, p in MODULES.items()}


def test_every_module_has_a_layer():
    for m in MODULES:
        layer_of(m)


def test_imports_go_one_way():
    bad = []
    for m, deps in GRAPH.items():
        for dep, _, line in deps:
            if layer_of(dep) > layer_of(m):
                bad.append(f"{MODULES[m].relative_to(ROOT)}:{line}: {m} ({LAYERS[layer_of(m)][0]}) imports "
                           f"{dep} ({LAYERS[layer_of(dep)][0]})")
    assert not bad, "imports against the layer order:\n" + "\n".join(bad)


def test_no_import_cycles():
    edges = {m: {d for d, _, _ in deps if d != m} for m, deps in GRAPH.items()}
    # a module importing its own package's __init__ is not a cycle worth a name
    edges = {m: {d for d in ds if not m.startswith(d + ".")} for m, ds in edges.items()}
    index, low, stack, on, cycles, counter = {}, {}, [], set(), [], [0]

    def visit(v):  # Tarjan's strongly connected components
        index[v] = low[v] = counter[0]
        counter[0] += 1
        stack.append(v)
        on.add(v)
        for w in edges[v]:
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            comp = []
            while True:
                w = stack.pop()
                on.discard(w)
                comp.append(w)
                if w == v:
                    break
            if len(comp) > 1:
                cycles.append(sorted(comp))

    for v in edges:
        if v not in index:
            visit(v)
    assert not cycles, f"import cycles: {cycles}"


def test_no_private_names_across_modules():
    bad = [f"{MODULES[m].relative_to(ROOT)}:{line}: {m} imports {dep}.{n}"
           for m, deps in GRAPH.items() for dep, names, line in deps if dep != m
           for n in names if n.startswith("_") and not n.startswith("__")]
    assert not bad, "private names imported across modules:\n" + "\n".join(bad)


def test_command_line_parsing_only_in_bench():
    bad = [str(MODULES[m].relative_to(ROOT)) for m, p in MODULES.items()
           if not m.startswith("bench") and any(i == "argparse" for i, _, _ in imports(m, p))]
    assert not bad, f"argparse outside bench/: {bad}"
    mains = [str(p.relative_to(ROOT)) for m, p in MODULES.items()
             if not m.startswith("bench") and '__name__ == "__main__"' in p.read_text()]
    assert not mains, f"script entry points outside bench/: {mains}"


def test_no_module_named_like_a_test_or_the_standard_library():
    import sys

    for m, p in MODULES.items():
        leaf = m.rpartition(".")[2]
        assert not (p.name.endswith("_test.py") or p.name.startswith("test_")), f"{p}: matches pytest's patterns"
        assert leaf not in sys.stdlib_module_names or leaf in PACKAGES, f"{p}: shadows the standard library's {leaf}"


def test_the_checker_sees_a_wrong_arrow(tmp_path):
    # the rule is not vacuous: an upward import in a data module is caught
    f = tmp_path / "probe.py"
    f.write_text("def f():\n    from bench.run import run_benchmark\n")
    deps = [own(i, MODULES) for i, _, _ in imports("dgtr.data.probe", f)]
    assert deps == ["bench.run"] and layer_of("bench.run") > layer_of("dgtr.data.probe")


def test_library_modules_import_without_output():
    # a fresh interpreter: in this one, other tests have imported most modules already
    import subprocess
    import sys

    names = sorted(m for m in MODULES if not m.startswith("bench"))
    code = "import importlib, sys\nfor m in sys.argv[1:]:\n    importlib.import_module(m)\n"
    r = subprocess.run([sys.executable, "-c", code, *names], capture_output=True, text=True, cwd=ROOT, timeout=300)
    assert r.returncode == 0, r.stderr[-2000:]
    assert r.stdout == "" and r.stderr == "", f"importing the library printed: {(r.stdout + r.stderr)[-2000:]}"


def test_the_judge_imports_only_the_foundation():
    # sim_eval judges a hand on an object: datasets, the builder, methods and the harness (its
    # timing and validation runs included) use it, never the other way round
    foundation = [name for name, _ in LAYERS].index("foundation")
    bad = [f"{MODULES[m].relative_to(ROOT)}:{line}: {m} imports {dep} ({LAYERS[layer_of(dep)][0]})"
           for m, deps in GRAPH.items() if m.split(".")[0] == "sim_eval"
           for dep, _, line in deps if dep.split(".")[0] != "sim_eval" and layer_of(dep) != foundation]
    assert not bad, "sim_eval imports beyond the foundation layer:\n" + "\n".join(bad)
