"""The package's layers point only down: read from every module's imports (module and function level).

core -> decompose -> render -> generation -> workflows -> front ends (README, "Code map"). A module
imports from its own layer or those below it, never above; no imports go round in a circle; no
module imports another's private (``_x``) names. Each failure names the two files.
"""

import ast
from dataclasses import dataclass
from pathlib import Path

import pytest

PACKAGE = Path(__file__).resolve().parents[1] / "sq2img"

# Lowest first. A module is in the layer of its longest matching entry (``sq2img.render`` covers
# render/*; ``sq2img`` is the package's __init__ alone); a new module needs an entry here.
LAYERS = {
    "core": (
        "sq2img",  # the package: its version and a lazy table of the main names (no imports)
        "sq2img.version",
        "sq2img.errors",
        "sq2img.text",
        "sq2img.io",
        "sq2img.limits",
        "sq2img.rotation",
        "sq2img.superquadric",
        "sq2img.camera",
        "sq2img.validate",
        "sq2img.scene",
        "sq2img.contact",
        "sq2img.styles",
        "sq2img.devices",
        "sq2img.sampler_names",
    ),
    "decompose": ("sq2img.decompose",),
    "render": ("sq2img.render", "sq2img.interop"),
    "generation": ("sq2img.generation", "sq2img.metadata", "sq2img.record"),
    "workflows": (
        "sq2img.views",
        "sq2img.batch",
        "sq2img.engines",
        "sq2img.dataset",
        "sq2img.reproduce",
        "sq2img.edit",
    ),
    "front ends": ("sq2img.cli", "sq2img.app", "sq2img.__main__"),
}
RANK = {prefix: rank for rank, prefixes in enumerate(LAYERS.values()) for prefix in prefixes}
NAMES = list(LAYERS)


@dataclass(frozen=True)
class Import:
    source: str  # the importing module
    target: str  # the imported module (a submodule where ``from package import submodule``)
    name: str | None  # the name taken from ``target``; None: the module itself, bound as ``bound``
    line: int
    bound: str | None = None


def module_name(path):
    parts = list(path.relative_to(PACKAGE.parent).with_suffix("").parts)
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


MODULES = {module_name(path): path for path in sorted(PACKAGE.rglob("*.py"))}


def file_of(module):
    return MODULES[module].relative_to(PACKAGE.parent)


def parse(module):
    return ast.parse(MODULES[module].read_text(encoding="utf-8"), str(MODULES[module]))


def imports_of(module):
    """Every import of an sq2img module in ``module``, at any depth (functions, classes, branches)."""
    package = module.split(".") if MODULES[module].name == "__init__.py" else module.split(".")[:-1]
    found = []
    for node in ast.walk(parse(module)):
        if isinstance(node, ast.Import):
            found += [Import(module, a.name, None, node.lineno, a.asname or a.name) for a in node.names]
        elif isinstance(node, ast.ImportFrom):
            base = node.module if node.level == 0 else ".".join(package[: len(package) - node.level + 1])
            base = f"{base}.{node.module}" if node.level and node.module else base
            for alias in node.names:
                submodule = f"{base}.{alias.name}"
                if submodule in MODULES:
                    found.append(Import(module, submodule, None, node.lineno, alias.asname or alias.name))
                else:
                    found.append(Import(module, base, alias.name, node.lineno))
    return [f for f in found if f.target.split(".")[0] == "sq2img"]


IMPORTS = [found for module in MODULES for found in imports_of(module)]


def layer_of(module):
    prefixes = [p for p in RANK if module == p or (p != "sq2img" and module.startswith(p + "."))]
    return RANK[max(prefixes, key=len)] if prefixes else None


def where(found):
    return f"{file_of(found.source)}:{found.line} imports {found.target}"


def test_every_module_has_a_layer():
    missing = [str(file_of(module)) for module in MODULES if layer_of(module) is None]
    assert not missing, f"modules without a layer: {', '.join(missing)}; add them to LAYERS in {Path(__file__).name}"


def defined_names(module):
    """Names ``module`` defines at module level, or None when it makes names on demand (``__getattr__``)."""
    names = set()
    for node in ast.walk(parse(module)):
        if isinstance(node, ast.FunctionDef | ast.AsyncFunctionDef | ast.ClassDef):
            names.add(node.name)
        elif isinstance(node, ast.Import | ast.ImportFrom):
            names |= {(alias.asname or alias.name).split(".")[0] for alias in node.names}
        elif isinstance(node, ast.Name) and isinstance(node.ctx, ast.Store):
            names.add(node.id)
    return None if "__getattr__" in names else names


def test_imports_name_existing_modules_and_names():
    gone = [where(found) for found in IMPORTS if found.target not in MODULES]
    for found in IMPORTS:
        if found.name and found.target in MODULES:
            names = defined_names(found.target)
            if names is not None and found.name not in names:
                gone.append(f"{where(found)}'s {found.name}, which {file_of(found.target)} does not define")
    assert not gone, "imports of modules or names that do not exist:\n" + "\n".join(gone)


def test_no_import_points_up():
    upward = [
        f"{where(found)} ({file_of(found.target)}): {NAMES[layer_of(found.source)]} may not import"
        f" {NAMES[layer_of(found.target)]}"
        for found in IMPORTS
        if found.target in MODULES and layer_of(found.target) > layer_of(found.source)
    ]
    assert not upward, "imports pointing up a layer:\n" + "\n".join(upward)


def private(name):
    return name.startswith("_") and not name.startswith("__")


def test_no_private_name_crosses_modules():
    crossing = [f"{where(f)}'s {f.name}" for f in IMPORTS if f.name and private(f.name) and f.target != f.source]
    for module in MODULES:  # ``module._name`` on a module imported as ``module``
        bound = {f.bound: f.target for f in IMPORTS if f.source == module and f.bound}
        for node in ast.walk(parse(module)):
            if isinstance(node, ast.Attribute) and private(node.attr):
                value = ast.unparse(node.value)
                target = bound.get(value, value if value in MODULES else None)
                if target is not None and target != module:
                    crossing.append(f"{file_of(module)}:{node.lineno} uses {target}'s {node.attr}")
    assert not crossing, "private names used across modules:\n" + "\n".join(crossing)


def _cycle():
    """One import cycle among the modules (module- and function-level imports alike), or None."""
    graph = {m: sorted({f.target for f in IMPORTS if f.source == m and f.target in MODULES}) for m in MODULES}
    state, stack = {}, []

    def visit(module):
        state[module] = "open"
        stack.append(module)
        for target in graph[module]:
            if target == module:
                continue
            if state.get(target) == "open":
                return stack[stack.index(target) :] + [target]
            if target not in state and (cycle := visit(target)):
                return cycle
        state[module] = "done"
        stack.pop()
        return None

    for module in graph:
        if module not in state and (cycle := visit(module)):
            return cycle
    return None


def test_no_import_cycles():
    cycle = _cycle()
    assert cycle is None, "import cycle: " + " -> ".join(str(file_of(module)) for module in cycle)


@pytest.mark.parametrize("layer", NAMES)
def test_the_table_names_modules_that_exist(layer):
    unknown = [p for p in LAYERS[layer] if p not in MODULES]
    assert not unknown, f"LAYERS[{layer!r}] names modules that do not exist: {', '.join(unknown)}"
