"""The package's layout: dependencies point one way (build <- model <- control <- native <-
scenario <- sim <- campaign <- analysis <- plots, cli; build, the compiled-code cache, imports
nothing else of ours and no two packages import each other), everything that crosses into C lives in tiltrotor.native, no two modules share a
name, no private name is imported across modules, and the simulator names no concrete
controller class."""

import ast
from pathlib import Path

import pytest

import tiltrotor

ROOT = Path(tiltrotor.__file__).parent
#: Each may import only those before it: what a flight asks (scenario) comes before the loops
#: that fly it (sim), campaigns fly many, analyses read both (identify-w reads a store).
LAYERS = ["build", "model", "control", "native", "scenario", "sim", "campaign", "analysis", "plots"]
CONTROL_CLASSES = {
    "CascadeController",
    "TubeMPCOuterLoop",
    "OuterController",
    "GainOnlyOuterController",
    "NominalOuterController",
    "InnerController",
    "TubeMPC",
    "GainPlanner",
}


def _modules():
    for path in sorted(ROOT.rglob("*.py")):
        rel = path.relative_to(ROOT.parent).with_suffix("")
        parts = list(rel.parts)
        if parts[-1] == "__init__":
            parts = parts[:-1]
        yield path, ".".join(parts)


def _imports(path: Path, module: str):
    """(imported module, names) of every import in the file, relative ones resolved."""
    tree = ast.parse(path.read_text())
    package = module.split(".") if path.name == "__init__.py" else module.split(".")[:-1]
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            for a in node.names:
                yield a.name, []
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = package[: len(package) - node.level + 1]
                target = ".".join(base + ([node.module] if node.module else []))
            else:
                target = node.module or ""
            yield target, [a.name for a in node.names]


def _layer(module: str) -> str | None:
    parts = module.split(".")
    return parts[1] if len(parts) > 1 and parts[0] == "tiltrotor" and parts[1] in LAYERS else None


def test_dependencies_point_one_way():
    bad = []
    for path, module in _modules():
        own = _layer(module)
        if own is None:
            continue
        for target, names in _imports(path, module):
            for full in [target] + [f"{target}.{n}" for n in names]:
                other = _layer(full)
                if other is None or LAYERS.index(other) <= LAYERS.index(own):
                    continue
                bad.append(f"{module} imports {full}")
                break
    assert not bad, bad


def test_the_c_boundary_lives_in_native():
    outside = [
        str(p.relative_to(ROOT))
        for p in ROOT.rglob("*")
        if p.suffix in (".c", ".h") and "native" not in p.relative_to(ROOT).parts
    ]
    assert not outside
    users = sorted(
        module
        for path, module in _modules()
        if any(t == "ctypes" or t.startswith("ctypes.") for t, _ in _imports(path, module))
        and not module.startswith(("tiltrotor.native", "tiltrotor.build.compiler"))
    )  # the compiler loads what it builds
    assert not users, users


def test_no_two_modules_share_a_name():
    names: dict[str, list[str]] = {}
    for path, module in _modules():
        if path.name != "__init__.py":
            names.setdefault(path.stem, []).append(module)
    assert {k: v for k, v in names.items() if len(v) > 1} == {}


def test_no_private_name_is_imported_across_modules():
    bad = []
    for path, module in _modules():
        for target, names in _imports(path, module):
            if target == "__future__":
                continue
            bad += [
                f"{module}: {target}.{n}"
                for n in names
                if n.startswith("_") and not (n.startswith("__") and n.endswith("__"))
            ]
    assert not bad, bad


@pytest.mark.parametrize(
    "name",
    [
        "sim/closed_loop",
        "sim/compiled_loop",
        "analysis/margins",
        "analysis/envelope",
        "analysis/hover",
    ],
)
def test_the_simulator_names_no_concrete_controller_class(name):
    tree = ast.parse((ROOT / f"{name}.py").read_text())
    used = {n.id for n in ast.walk(tree) if isinstance(n, ast.Name)}
    used |= {a.name for n in ast.walk(tree) if isinstance(n, ast.ImportFrom) for a in n.names}
    assert not used & CONTROL_CLASSES


def test_the_build_leaf_imports_nothing_else_of_ours():
    bad = [
        f"{module} imports {target}"
        for path, module in _modules()
        if module.startswith("tiltrotor.build")
        for target, _ in _imports(path, module)
        if target.startswith("tiltrotor") and not target.startswith("tiltrotor.build")
    ]
    assert not bad, bad


def test_the_source_hash_covers_the_whole_package():
    # cache keys hold it: a file anywhere in the package (not only in build/) must enter it
    import hashlib

    from tiltrotor.build.cache import source_hash

    h = hashlib.sha256()
    for f in sorted(ROOT.resolve().rglob("*")):
        if f.suffix in (".py", ".toml") and f.is_file():
            h.update(str(f.relative_to(ROOT.resolve())).encode())
            h.update(f.read_bytes())
    assert source_hash() == h.hexdigest()[:16]
    assert any(p.suffix == ".py" for p in (ROOT / "sim").iterdir())


#: Private attributes of the standard library that the package reads on purpose.
_STDLIB_PRIVATE = {"_getframe", "_handle"}  # sys._getframe (warnings' caller), ctypes' handle


def _private_attribute_reads(tree: ast.AST) -> list[tuple[int, str]]:
    """(line, name) of each ``obj._name`` read (and ``getattr(obj, "_name")``) whose object is
    not ``self`` or ``cls``."""
    found = []
    for n in ast.walk(tree):
        if isinstance(n, ast.Attribute):
            name, base = n.attr, n.value
            if isinstance(base, ast.Name) and base.id in ("self", "cls"):
                continue
        elif (
            isinstance(n, ast.Call)
            and isinstance(n.func, ast.Name)
            and n.func.id in ("getattr", "hasattr", "setattr")
            and len(n.args) >= 2
            and isinstance(n.args[1], ast.Constant)
            and isinstance(n.args[1].value, str)
        ):
            name = n.args[1].value
        else:
            continue
        if name.startswith("_") and not (name.startswith("__") and name.endswith("__")):
            found.append((n.lineno, name))
    return found


def _own_private_names(tree: ast.AST) -> set[str]:
    """The private names a module defines itself (functions, classes, attributes it assigns)."""
    own = set()
    for n in ast.walk(tree):
        if isinstance(n, ast.FunctionDef | ast.ClassDef | ast.AsyncFunctionDef):
            own.add(n.name)
        elif isinstance(n, ast.Attribute) and isinstance(n.ctx, ast.Store):
            own.add(n.attr)
        elif isinstance(n, ast.Name) and isinstance(n.ctx, ast.Store):
            own.add(n.id)
    return own


def test_no_module_reads_another_ones_private_attributes():
    # analysis uses public APIs (the controllers' snapshot/restore and step maps), never another
    # module's private state
    bad = []
    for path, module in _modules():
        tree = ast.parse(path.read_text())
        own = _own_private_names(tree) | _STDLIB_PRIVATE
        bad += [
            f"{module}:{line}: {name}"
            for line, name in _private_attribute_reads(tree)
            if name not in own
        ]
    assert not bad, bad


def test_the_private_attribute_check_sees_a_reach_in():
    tree = ast.parse("def f(ctrl):\n    return ctrl._memory, getattr(ctrl, '_yaw', None)\n")
    assert {name for _, name in _private_attribute_reads(tree)} == {"_memory", "_yaw"}
    assert not _own_private_names(tree) & {"_memory", "_yaw"}


def test_every_import_in_the_package_resolves():
    # function-level imports too (a moved module leaves no import behind that only fails when
    # its function first runs)
    import importlib

    bad = []
    for path, module in _modules():
        for target, names in _imports(path, module):
            if not target.startswith("tiltrotor"):
                continue
            try:
                mod = importlib.import_module(target)
            except ImportError as exc:
                bad.append(f"{module}: {target} ({exc})")
                continue
            for n in names:
                if n != "*" and not hasattr(mod, n):
                    try:
                        importlib.import_module(f"{target}.{n}")
                    except ImportError:
                        bad.append(f"{module}: {target}.{n}")
    assert not bad, bad
