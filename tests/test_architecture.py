"""The package's import graph against docs/architecture.md: the layer table read from the doc
(every module in one layer, every listed name present, no import down the table), no private
names imported across modules, `research/` outside the core `world_model/`, no cycles, and no
import inside a function except the optional or slow-to-import extras listed here."""

import ast
import re
from pathlib import Path

import pytest

import dreamsac

ROOT = Path(dreamsac.__file__).parent
DOC = ROOT.parent / "docs" / "architecture.md"
# named in the layer table before they exist: the research package is being added beside the core
OPTIONAL = {"research/"}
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


# ----------------------------------------------------------------------------- the layer table
def _doc_layers(text: str | None = None) -> list[tuple[str, list[str]]]:
    """[(layer, [entries as written: `errors.py`, `envs/`, `configs.yaml`, ...])] in the doc's
    order, from the table whose header is `| layer | modules | owns |`; names in parentheses
    (a package's modules) are not entries."""
    lines = (DOC.read_text() if text is None else text).splitlines()
    start = next(i for i, line in enumerate(lines) if re.match(r"\|\s*layer\s*\|\s*modules\s*\|", line))
    layers = []
    for line in lines[start + 2:]:
        if not line.startswith("|"):
            break
        layer, modules = (c.strip() for c in line.split("|")[1:3])
        layers.append((layer, re.findall(r"`([^`]+)`", re.sub(r"\([^)]*\)", "", modules))))
    return layers


def _entry_module(entry: str) -> str | None:
    """`errors.py` -> dreamsac.errors, `envs/` -> dreamsac.envs; None for data (`configs.yaml`,
    `grids/`: no Python package). An OPTIONAL package counts before it exists."""
    if entry.endswith(".py"):
        return "dreamsac." + entry[:-3].replace("/", ".")
    if entry.endswith("/") and ((ROOT / entry / "__init__.py").exists() or entry in OPTIONAL):
        return "dreamsac." + entry.rstrip("/").replace("/", ".")
    return None


def _rank(layers) -> dict[str, int]:
    """Module prefix -> its layer's position in the table."""
    return {m: i for i, (_, entries) in enumerate(layers) for m in map(_entry_module, entries) if m}


def _layer_of(module: str, rank: dict[str, int]) -> int | None:
    owners = [p for p in rank if module == p or module.startswith(p + ".")]
    return rank[max(owners, key=len)] if owners else None


def _violations(graph: dict[str, set[str]], layers) -> list[str]:
    rank, names = _rank(layers), [name for name, _ in layers]
    bad = []
    for mod, deps in sorted(graph.items()):
        here = _layer_of(mod, rank)
        for dep in sorted(deps):
            there = _layer_of(dep, rank)
            if here is not None and there is not None and there > here:
                bad.append(f"{mod} ({names[here]}) imports {dep} ({names[there]}), a layer below it")
    return bad


def test_every_module_is_in_exactly_one_layer_and_every_listed_name_exists():
    layers = _doc_layers()
    names = [name for name, _ in layers]
    assert names[0] == "base" and names[-1] == "CLI" and len(names) >= 10
    entries = [e for _, es in layers for e in es]
    assert len(entries) == len(set(entries)), "an entry is listed twice"
    missing = [e for e in entries if not (ROOT / e).exists() and e not in OPTIONAL]
    assert not missing, f"docs/architecture.md lists {missing}, which dreamsac/ does not have"
    rank = _rank(layers)
    unplaced = sorted(m for m in _graph() if m != "dreamsac" and _layer_of(m, rank) is None)
    assert not unplaced, f"modules in no layer of docs/architecture.md: {unplaced}"


def test_no_module_imports_from_a_layer_below_its_own():
    bad = _violations(_graph(), _doc_layers())
    assert not bad, "\n".join(bad)


def test_nothing_in_the_core_world_model_imports_research():
    """Holds with or without dreamsac/research/: top-level and inner imports alike."""
    bad = []
    for f in sorted((ROOT / "world_model").rglob("*.py")):
        top, inner = _imports(f)
        bad += [f"{f.relative_to(ROOT)}: {n}" for n in [*top, *inner]
                if n == "dreamsac.research" or n.startswith("dreamsac.research.")]
    assert not bad, bad
    layers = [name for name, _ in _doc_layers()]
    assert layers.index("world model") < layers.index("research")   # the layer rule says it too


def _private_imports(path: Path, mod: str | None = None) -> list[str]:
    """`from dreamsac.x import _y` in a file (dreamsac.x another module): its private names."""
    tree = ast.parse(path.read_text())
    mod = mod or _module(path)
    package = mod if path.name == "__init__.py" else mod.rsplit(".", 1)[0]
    bad = []
    for node in ast.walk(tree):
        if isinstance(node, ast.ImportFrom):
            name = node.module or ""
            if node.level:
                base = package.rsplit(".", node.level - 1)[0] if node.level > 1 else package
                name = f"{base}.{name}" if name else base
            if name.startswith("dreamsac") and name != mod:
                bad += [f"{mod}: from {name} import {a.name}" for a in node.names
                        if a.name.startswith("_") and not a.name.startswith("__")]
    return bad


def test_no_private_names_are_imported_across_modules():
    bad = [b for f in sorted(ROOT.rglob("*.py")) for b in _private_imports(f)]
    assert not bad, bad


def test_the_layer_checks_can_fail(tmp_path):
    """Each rule above sees its violation: an import down the table (explore -> envs), the core
    importing research, a module the table does not place, and a private import."""
    layers = _doc_layers()
    down = {"dreamsac.explore.streams": {"dreamsac.envs.dmc"}, "dreamsac.world_model.model": {"dreamsac.research"},
            "dreamsac.agent": {"dreamsac.errors", "dreamsac.world_model.model"}}
    bad = "\n".join(_violations(down, layers))
    assert bad.count("\n") == 1 and "explore.streams (behaviour) imports dreamsac.envs.dmc (environments)" in bad
    assert "world_model.model (world model) imports dreamsac.research (research)" in bad
    assert _layer_of("dreamsac.brand_new", _rank(layers)) is None
    table = "| layer | modules | owns |\n|---|---|---|\n| a | `x.py`, `pkg/` (`y.py`) | - |\n| b | `z.py` | - |\n"
    assert _doc_layers(table) == [("a", ["x.py", "pkg/"]), ("b", ["z.py"])]
    src = tmp_path / "m.py"
    src.write_text("from dreamsac.checkpoint import _atomic, atomic_write\nfrom .nets import _private\n")
    assert _private_imports(src, "dreamsac.m") == ["dreamsac.m: from dreamsac.checkpoint import _atomic",
                                                   "dreamsac.m: from dreamsac.nets import _private"]


@pytest.mark.parametrize("entry,module", [("errors.py", "dreamsac.errors"), ("envs/", "dreamsac.envs"),
                                          ("configs.yaml", None), ("grids/", None)])
def test_table_entries_name_modules(entry, module):
    assert _entry_module(entry) == module
