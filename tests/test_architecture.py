"""Architecture rules of the source tree, checked by reading it: no import circle (imports inside
functions included) and no private framework names."""
import ast
from pathlib import Path

import dmzoo

SRC = Path(dmzoo.__file__).parent
#: The frameworks whose private names (a component starting with one underscore) dmzoo must not use.
FRAMEWORKS = ("torch", "timm", "lightning", "pytorch_lightning", "torchmetrics")


def _is_private(path: str) -> bool:
    return any(part.startswith("_") and not part.startswith("__") for part in path.split("."))


def _dotted(node: ast.expr) -> list[str] | None:
    """``a.b.c`` as ``["a", "b", "c"]``; None for an expression rooted elsewhere than a name."""
    parts = []
    while isinstance(node, ast.Attribute):
        parts.append(node.attr)
        node = node.value
    return [node.id, *reversed(parts)] if isinstance(node, ast.Name) else None


def private_framework_names(source: str, filename: str = "<source>") -> list[str]:
    """``file:line: dotted.path`` for each private framework name imported, or reached as an
    attribute path from an imported framework name, in ``source``."""
    tree = ast.parse(source, filename)
    bound: dict[str, str] = {}  # local name -> the framework path it was imported as
    found: list[tuple[int, str]] = []
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            imported = [(alias.name, alias.asname or alias.name.split(".")[0],
                         alias.name if alias.asname else alias.name.split(".")[0]) for alias in node.names]
        elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
            imported = [(f"{node.module}.{alias.name}", alias.asname or alias.name, f"{node.module}.{alias.name}")
                        for alias in node.names]
        else:
            continue
        for path, local, target in imported:
            if path.split(".")[0] in FRAMEWORKS:
                bound[local] = target
                if _is_private(path):
                    found.append((node.lineno, path))
    for node in ast.walk(tree):
        if isinstance(node, ast.Attribute) and node.attr.startswith("_") and not node.attr.startswith("__"):
            parts = _dotted(node)
            if parts and parts[0] in bound:
                found.append((node.lineno, ".".join([bound[parts[0]], *parts[1:]])))
    return [f"{filename}:{line}: {path}" for line, path in sorted(found)]


def test_the_scan_finds_private_framework_names():
    source = ("import timm.models._manipulate\nfrom torch.nn.modules.batchnorm import _BatchNorm\n"
              "import torch\nfrom torch import nn as tnn\nimport lightning as L\n"
              "torch.utils._foreach_utils._get_fused_kernels_supported_devices()\n"
              "tnn.modules.batchnorm._BatchNorm\nL.pytorch.plugins.layer_sync._x\ntorch.__version__\n"
              "other._private\nself._trainer\n")
    assert private_framework_names(source) == [
        "<source>:1: timm.models._manipulate", "<source>:2: torch.nn.modules.batchnorm._BatchNorm",
        "<source>:6: torch.utils._foreach_utils",
        "<source>:6: torch.utils._foreach_utils._get_fused_kernels_supported_devices",
        "<source>:7: torch.nn.modules.batchnorm._BatchNorm", "<source>:8: lightning.pytorch.plugins.layer_sync._x"]


def test_no_private_framework_names():
    found = [name for path in sorted(SRC.rglob("*.py"))
             for name in private_framework_names(path.read_text(), str(path.relative_to(SRC.parent)))]
    assert found == []


def module_name(path: Path) -> str:
    parts = list(path.relative_to(SRC.parent).with_suffix("").parts)
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def imported_modules(path: Path, modules: set[str]) -> set[str]:
    """The dmzoo modules that ``path`` imports anywhere in it (at the top, in functions, under ``if``)."""
    name = module_name(path)
    package = name if path.name == "__init__.py" else name.rpartition(".")[0]
    found = set()
    for node in ast.walk(ast.parse(path.read_text(), str(path))):
        if isinstance(node, ast.Import):
            targets = [alias.name for alias in node.names]
        elif isinstance(node, ast.ImportFrom):
            base = node.module or ""
            if node.level:
                anchor = package.split(".")[:len(package.split(".")) - node.level + 1]
                base = ".".join(anchor + ([base] if base else []))
            # ``from package import module`` imports the module; ``from module import name`` the module
            targets = [f"{base}.{alias.name}" if f"{base}.{alias.name}" in modules else base for alias in node.names]
        else:
            continue
        for target in targets:
            while target and target not in modules:  # ``import dmzoo.a.b.name``: the nearest module
                target = target.rpartition(".")[0]
            if target and target != name:
                found.add(target)
    return found


def import_graph() -> dict[str, set[str]]:
    paths = {module_name(path): path for path in SRC.rglob("*.py")}
    return {name: imported_modules(path, set(paths)) for name, path in paths.items()}


def cycles(graph: dict[str, set[str]]) -> list[list[str]]:
    """The strongly connected components of more than one module (Tarjan), each sorted."""
    index, low, stack, on_stack, found = {}, {}, [], set(), []

    def visit(node: str) -> None:
        index[node] = low[node] = len(index)
        stack.append(node)
        on_stack.add(node)
        for successor in sorted(graph[node]):
            if successor not in index:
                visit(successor)
                low[node] = min(low[node], low[successor])
            elif successor in on_stack:
                low[node] = min(low[node], index[successor])
        if low[node] == index[node]:
            component = []
            while True:
                member = stack.pop()
                on_stack.discard(member)
                component.append(member)
                if member == node:
                    break
            if len(component) > 1:
                found.append(sorted(component))

    for node in sorted(graph):
        if node not in index:
            visit(node)
    return found


def test_no_import_cycles():
    graph = import_graph()
    found = cycles(graph)
    described = ["; ".join(f"{module} -> {', '.join(sorted(graph[module] & set(cycle)))}" for module in cycle)
                 for cycle in found]
    assert not found, "import cycles (counting imports inside functions): " + " | ".join(described)


def test_the_cycle_check_finds_a_circle_through_a_function_level_import():
    graph = {"dmzoo.export": {"dmzoo.inference"}, "dmzoo.inference": {"dmzoo.runtimes"},
             "dmzoo.runtimes": {"dmzoo.export"}, "dmzoo.ops": set()}
    assert cycles(graph) == [["dmzoo.export", "dmzoo.inference", "dmzoo.runtimes"]]
    assert imported_modules(SRC / "runtimes.py", set(import_graph())) >= {"dmzoo.export", "dmzoo.reference",
                                                                          "dmzoo.frames"}
