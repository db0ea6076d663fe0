"""Architecture rules of the source tree, checked by reading it."""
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
