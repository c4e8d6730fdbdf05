"""The house rules the code must keep (issues 13, 27): layers point one way, no import cycle between modules, no private
name imported from another module, and no private attribute reached across modules (`world._obj_geoms`, a test
patching `ex._sample_action`). `pytest tests/test_architecture.py -q` is the check."""
import ast
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
PACKAGES = ("controller", "retarget", "web", "teleop_app")
# Who may import whom: a library package never imports the app that wires it.
ALLOWED = {"controller": {"controller"}, "retarget": {"retarget", "controller"}, "web": {"web", "controller"},
           "teleop_app": set(PACKAGES)}


def modules() -> dict[str, Path]:
    out = {}
    for pkg in PACKAGES:
        for path in (REPO / pkg).rglob("*.py"):
            parts = list(path.relative_to(REPO).with_suffix("").parts)
            if parts[-1] == "__init__":
                parts = parts[:-1]
            out[".".join(parts)] = path
    return out


def imports(name: str, path: Path, known: dict[str, Path]) -> list[tuple[str, list[str], int]]:
    """(imported module, names taken from it, line) for every import in the file, function-local ones too."""
    is_pkg = path.name == "__init__.py"
    here = name.split(".") if is_pkg else name.split(".")[:-1]
    found = []
    for node in ast.walk(ast.parse(path.read_text(), str(path))):
        if isinstance(node, ast.Import):
            found += [(a.name, [], node.lineno) for a in node.names]
        elif isinstance(node, ast.ImportFrom):
            base = here[:len(here) - node.level + 1] if node.level else []
            mod = ".".join(base + (node.module.split(".") if node.module else []))
            names = [a.name for a in node.names]
            # `from pkg import submodule` imports the submodule.
            subs = [f"{mod}.{n}" for n in names if f"{mod}.{n}" in known]
            found += [(s, [], node.lineno) for s in subs]
            rest = [n for n in names if f"{mod}.{n}" not in known]
            if rest or not subs:
                found.append((mod, rest, node.lineno))
    return [(m, n, line) for m, n, line in found if m.split(".")[0] in PACKAGES]


def graph() -> dict[str, set[str]]:
    known = modules()
    g: dict[str, set[str]] = {m: set() for m in known}
    for name, path in known.items():
        for mod, _names, _line in imports(name, path, known):
            while mod not in known and "." in mod:
                mod = mod.rsplit(".", 1)[0]
            # A package's own __init__ re-exporting its modules is not a dependency of those modules on it.
            if mod in known and mod != name and not (name.startswith(mod + ".") and known[mod].name == "__init__.py"):
                g[name].add(mod)
    return g


def test_layers_point_one_way():
    known = modules()
    bad = []
    for name, path in known.items():
        pkg = name.split(".")[0]
        for mod, _names, line in imports(name, path, known):
            if mod.split(".")[0] not in ALLOWED[pkg]:
                bad.append(f"{path.relative_to(REPO)}:{line} imports {mod}")
    assert not bad, "\n".join(bad)


def test_no_private_name_is_imported_from_another_module():
    known = modules()
    bad = []
    for name, path in known.items():
        for mod, names, line in imports(name, path, known):
            for n in names:
                if n.startswith("_") and not n.startswith("__"):
                    bad.append(f"{path.relative_to(REPO)}:{line} imports {n} from {mod}")
    assert not bad, "\n".join(bad)


# Private attributes of other libraries the project needs, where they are used and why; viser's are all in one module.
THIRD_PARTY_PRIVATE = {
    "web/viser_private.py": {"_websock_interface", "_impl", "_submit_cb"},  # each function there says why
    "controller/model/fast_unet.py": {"_packed_params"},  # a dynamic-int8 Linear's prepacked weight: torch has no getter
    "controller/model/train.py": {"_foreach_lerp_"},  # the fused multi-tensor EMA update (one kernel, not one per tensor)
}


def _private(name: str) -> bool:
    return name.startswith("_") and not name.startswith("__")


def defined_names(tree: ast.AST) -> set[str]:
    """Names a module defines: functions, classes, variables, and attributes it sets on self/cls."""
    out: set[str] = set()
    for n in ast.walk(tree):
        if isinstance(n, (ast.FunctionDef, ast.AsyncFunctionDef, ast.ClassDef)):
            out.add(n.name)
        elif isinstance(n, ast.Name) and isinstance(n.ctx, ast.Store):
            out.add(n.id)
        elif (isinstance(n, ast.Attribute) and isinstance(n.ctx, ast.Store) and isinstance(n.value, ast.Name)
              and n.value.id in ("self", "cls")):
            out.add(n.attr)
    return out


def private_attribute_uses(source: str) -> list[tuple[int, str]]:
    """(line, what) for each private attribute this module reaches that it does not define itself: `x._name` with x
    not self/cls, `setattr(x, "_name", …)` / `getattr` / `monkeypatch.setattr`, and `patch("pkg.mod._name")`."""
    tree = ast.parse(source)
    mine = defined_names(tree)
    found = []
    for n in ast.walk(tree):
        if isinstance(n, ast.Attribute) and _private(n.attr) and n.attr not in mine:
            if not (isinstance(n.value, ast.Name) and n.value.id in ("self", "cls")):
                found.append((n.lineno, ast.unparse(n)))
        elif isinstance(n, ast.Call):
            func = ast.unparse(n.func)
            strings = [a.value for a in n.args[:2] if isinstance(a, ast.Constant) and isinstance(a.value, str)]
            if func.split(".")[-1] in ("setattr", "getattr", "hasattr", "delattr") and len(n.args) >= 2:
                names = strings[-1:] if isinstance(n.args[1], ast.Constant) else []
            elif func.split(".")[-1] in ("patch", "setattr", "object"):
                names = [part for text in strings for part in text.split(".")]  # "pkg.mod._name"
            else:
                names = []
            found += [(n.lineno, f"{func}(… {name!r} …)") for name in names if _private(name) and name not in mine]
    return found


@pytest.mark.parametrize("source, reaches", [
    ("world._obj_geoms", True), ("self._x", False), ("class A:\n    def f(self):\n        self._x = 1\n"
                                                      "a = A()\na._x", False),
    ("monkeypatch.setattr(ex, '_sample_action', None)", True), ("patch('pkg.mod._helper')", True),
    ("getattr(node, '_status')", True), ("setattr(node, 'status', 1)", False), ("x.__dict__", False)])
def test_the_private_attribute_check_finds_a_reach(source, reaches):
    assert bool(private_attribute_uses(source)) == reaches


def test_no_private_attribute_is_reached_across_modules():
    bad = []
    for path in sorted(p for d in (*PACKAGES, "tests") for p in (REPO / d).rglob("*.py")):
        rel = str(path.relative_to(REPO))
        allowed = THIRD_PARTY_PRIVATE.get(rel, set())
        for line, what in private_attribute_uses(path.read_text()):
            if not any(f".{name}" in what or f"'{name}'" in what for name in allowed):
                bad.append(f"{rel}:{line} reaches {what}")
    assert not bad, "give the owner a public property or method instead:\n" + "\n".join(bad)


def find_cycle(g: dict[str, set[str]]) -> list[str] | None:
    state: dict[str, int] = {}
    stack: list[str] = []

    def visit(n: str) -> list[str] | None:
        state[n] = 1
        stack.append(n)
        for m in sorted(g[n]):
            if state.get(m) == 1:
                return stack[stack.index(m):] + [m]
            if m not in state:
                found = visit(m)
                if found:
                    return found
        stack.pop()
        state[n] = 2
        return None

    for n in sorted(g):
        if n not in state:
            found = visit(n)
            if found:
                return found
    return None


def test_no_import_cycle_between_modules():
    cycle = find_cycle(graph())
    assert cycle is None, "import cycle: " + " -> ".join(cycle)


@pytest.mark.parametrize("g, cyclic", [({"a": {"b"}, "b": {"a"}}, True), ({"a": {"b"}, "b": set()}, False)])
def test_the_cycle_check_finds_a_cycle(g, cyclic):
    assert (find_cycle(g) is not None) == cyclic


def test_every_table_node_has_a_config_and_a_server_with_the_node_protocol():
    import dataclasses
    import inspect

    from teleop_app.topology import NODE_SERVERS, NODE_TABLE, load_symbol

    assert set(NODE_SERVERS) == set(NODE_TABLE)
    for name, (config_spec, serve_spec) in NODE_SERVERS.items():
        config_cls, serve = load_symbol(config_spec), load_symbol(serve_spec)
        assert dataclasses.is_dataclass(config_cls) and callable(serve), name
        module = inspect.getmodule(serve)
        node_classes = [c for _, c in inspect.getmembers(module, inspect.isclass)
                        if c.__module__ == module.__name__ and hasattr(c, "run") and hasattr(c, "stop")]
        assert node_classes, f"{name}: no node class beside its serve()"
        for cls in node_classes:
            assert callable(getattr(cls, "close", None)), f"{cls.__name__} has no close()"
