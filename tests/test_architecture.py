"""The package's import graph (docs/architecture.md): no cycles, and no import inside a
function except the optional or slow-to-import extras listed here, each for its reason."""

import ast
from pathlib import Path

import dreamsac

ROOT = Path(dreamsac.__file__).parent
# imported where they are used, and only there: optional extras (ray, sklearn), libraries that
# must come after the GL backend is chosen (dm_control, mujoco, gymnasium_robotics), matplotlib
# (the Agg backend first), POSIX-only fcntl, and the two that cost ~1 s at import for a feature
# that is often off (TensorBoard; kornia, only with L_vr)
LAZY = ("ray", "sklearn", "dm_control", "mujoco", "gymnasium_robotics", "matplotlib", "fcntl",
        "torch.utils.tensorboard", "kornia")


def _module(path: Path) -> str:
    parts = path.relative_to(ROOT.parent).with_suffix("").parts
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def _imports(path: Path, mod: str | None = None):
    """(top-level imports, function-level imports) of one file, as dotted names; `from a
    import b` gives both a and a.b (the graph keeps whichever is a module)."""
    tree = ast.parse(path.read_text())
    mod = mod or _module(path)
    package = mod if path.name == "__init__.py" else mod.rsplit(".", 1)[0]
    top, inner = set(), []
    for node in ast.walk(tree):
        if isinstance(node, ast.ImportFrom):
            name = node.module or ""
            if node.level:  # relative: from .x import y
                base = package.rsplit(".", node.level - 1)[0] if node.level > 1 else package
                name = f"{base}.{name}" if name else base
            names = [name, *(f"{name}.{a.name}" for a in node.names)]
        elif isinstance(node, ast.Import):
            names = [a.name for a in node.names]
        else:
            continue
        if node.col_offset == 0:
            top.update(n for n in names if n.startswith("dreamsac"))
        else:
            inner.extend(names)
    return top, inner


def _graph():
    files = sorted(ROOT.rglob("*.py"))
    modules = {_module(f) for f in files}
    graph = {}
    for f in files:
        top, _ = _imports(f)
        # `from dreamsac.x import y` depends on dreamsac.x (or on dreamsac.x.y when that is a module)
        graph[_module(f)] = {t for t in top if t in modules} - {_module(f), "dreamsac"}
    return graph


def test_no_import_cycles():
    graph = _graph()
    state: dict[str, int] = {}
    cycles = []

    def visit(node, path):
        state[node] = 1
        for nxt in sorted(graph[node]):
            if state.get(nxt) == 1:
                cycles.append(path[path.index(nxt):] + [nxt] if nxt in path else [node, nxt])
            elif nxt not in state:
                visit(nxt, path + [nxt])
        state[node] = 2

    for node in sorted(graph):
        if node not in state:
            visit(node, [node])
    # a package's __init__ importing its own submodules is not a cycle of the code's layers
    cycles = [c for c in cycles if not all(m.startswith(c[0] + ".") or m == c[0] for m in c[1:])]
    assert not cycles, cycles


def test_imports_inside_functions_are_only_the_lazy_extras():
    bad = []
    for f in sorted(ROOT.rglob("*.py")):
        _, inner = _imports(f)
        bad += [f"{f.relative_to(ROOT)}: {n}" for n in inner if not n.startswith(LAZY)]
    assert not bad, bad


def test_the_checker_sees_a_cycle_and_an_inner_import(tmp_path, monkeypatch):
    """The two checks above can fail: a fake pair of modules importing each other is a cycle."""
    fake = {"dreamsac.a": {"dreamsac.b"}, "dreamsac.b": {"dreamsac.a"}}
    monkeypatch.setattr(__import__(__name__), "_graph", lambda: fake)
    try:
        test_no_import_cycles()
    except AssertionError:
        pass
    else:
        raise AssertionError("a two-module cycle went unnoticed")
    src = tmp_path / "m.py"
    src.write_text("from dreamsac.nets import mlp\n\ndef f():\n    from dreamsac import agent\n")
    top, inner = _imports(src, "dreamsac.m")
    assert "dreamsac.nets" in top and inner == ["dreamsac", "dreamsac.agent"]
