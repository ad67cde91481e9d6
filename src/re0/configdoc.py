"""Field docstrings of config dataclasses, so CLI help text comes from the code itself.

A field's documentation is the string literal right under it in the class body (the
convention nerfstudio and tyro use). Reading it back keeps ``--help`` and defaults from
drifting apart from the dataclasses.
"""

from __future__ import annotations

import ast
import inspect
import textwrap
from functools import cache


@cache
def field_docs(cls: type) -> dict[str, str]:
    """``{field name: docstring}`` for a dataclass whose fields carry docstrings."""
    try:
        tree = ast.parse(textwrap.dedent(inspect.getsource(cls)))
    except (OSError, TypeError):
        return {}
    body = tree.body[0].body if tree.body and isinstance(tree.body[0], ast.ClassDef) else []
    docs: dict[str, str] = {}
    for prev, node in zip(body, body[1:], strict=False):
        if (
            isinstance(prev, ast.AnnAssign)
            and isinstance(prev.target, ast.Name)
            and isinstance(node, ast.Expr)
            and isinstance(node.value, ast.Constant)
            and isinstance(node.value.value, str)
        ):
            docs[prev.target.id] = " ".join(node.value.value.split())
    return docs


def doc(cls: type, name: str, default: object = None) -> str:
    """Help text for one field, with its default appended."""
    text = field_docs(cls).get(name, "")
    if default is None:
        default = getattr(cls(), name, None)
    out = f"{text} (default: {default})" if text else f"(default: {default})"
    return out.replace("%", "%%")  # argparse %-formats help strings
