"""The code's shape (issue 23): no class in src/ holds more than MAX_ATTRIBUTES attributes, no module
has more than MAX_LINES lines. Parsed with ``ast``, nothing imported."""

from __future__ import annotations

import ast
from pathlib import Path

SRC = Path(__file__).resolve().parents[1] / "src"
#: Distinct ``self.X`` assigned anywhere in a class, plus its class-level annotated fields.
MAX_ATTRIBUTES = 30
MAX_LINES = 500


def _modules() -> list[Path]:
    return sorted(SRC.rglob("*.py"))


def attributes(cls: ast.ClassDef) -> set[str]:
    """The instance attributes ``cls`` assigns (``self.X = ``, ``self.X: T = ``, ``self.X += ``, in
    any method or nested function) and the fields it annotates at class level (a dataclass's)."""
    names: set[str] = set()
    for node in ast.walk(cls):
        if isinstance(node, ast.Assign):
            targets = node.targets
        elif isinstance(node, (ast.AnnAssign, ast.AugAssign)):
            targets = [node.target]
        else:
            continue
        for target in targets:
            for part in ast.walk(target):
                if (isinstance(part, ast.Attribute) and isinstance(part.value, ast.Name)
                        and part.value.id == "self"):
                    names.add(part.attr)
    names.update(n.target.id for n in cls.body if isinstance(n, ast.AnnAssign) and isinstance(n.target, ast.Name))
    return names


def test_the_count_sees_what_a_class_holds() -> None:
    tree = ast.parse("class A:\n    x: int\n    def f(self):\n        self.a = self.b = 1\n        self.c += 1\n"
                     "        self.d: int = 0\n        (self.e, other.f) = 1, 2\n        self.a = 3\n")
    cls = next(n for n in ast.walk(tree) if isinstance(n, ast.ClassDef))
    assert attributes(cls) == {"x", "a", "b", "c", "d", "e"}


def test_no_class_holds_more_than_30_attributes() -> None:
    over = []
    for path in _modules():
        for node in ast.walk(ast.parse(path.read_text())):
            if isinstance(node, ast.ClassDef) and len(names := attributes(node)) > MAX_ATTRIBUTES:
                over.append(f"{path.relative_to(SRC)}: {node.name} has {len(names)}")
    assert not over, f"classes over {MAX_ATTRIBUTES} attributes (group those that belong together): {over}"


def test_no_module_is_longer_than_500_lines() -> None:
    long = [f"{path.relative_to(SRC)}: {n}" for path in _modules()
            if (n := len(path.read_text().splitlines())) > MAX_LINES]
    assert not long, f"modules over {MAX_LINES} lines: {long}"
