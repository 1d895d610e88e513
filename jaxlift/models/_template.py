"""Chain templates: DH rows and limits written as expressions of a few named parameters."""

from __future__ import annotations

import ast
import json
import math
import operator
from importlib import resources

from jaxlift.arrays import as_float
from jaxlift.errors import JaxliftError

_OPS = {ast.Add: operator.add, ast.Sub: operator.sub, ast.Mult: operator.mul, ast.Div: operator.truediv}


def evaluate(expression: str | float | None, names: dict[str, float]) -> float | None:
    """Value of an arithmetic ``expression`` over ``names`` and ``pi`` (``None`` stays ``None``);
    a name may stand for a JAX tracer (then so does the value)."""
    if expression is None or isinstance(expression, (int, float)):
        return expression

    def walk(node):
        if isinstance(node, ast.Expression):
            return walk(node.body)
        if isinstance(node, ast.Constant) and isinstance(node.value, (int, float)):
            return float(node.value)
        if isinstance(node, ast.Name):
            if node.id == "pi":
                return math.pi
            if node.id in names:
                return as_float(names[node.id])
            raise JaxliftError(f"unknown name {node.id!r} in expression {expression!r}")
        if isinstance(node, ast.UnaryOp) and isinstance(node.op, (ast.USub, ast.UAdd)):
            value = walk(node.operand)
            return -value if isinstance(node.op, ast.USub) else value
        if isinstance(node, ast.BinOp) and type(node.op) in _OPS:
            return _OPS[type(node.op)](walk(node.left), walk(node.right))
        raise JaxliftError(f"unsupported expression {expression!r}")

    try:
        return walk(ast.parse(str(expression), mode="eval"))
    except SyntaxError:
        raise JaxliftError(f"malformed expression {expression!r}") from None


def read_data(filename: str) -> str:
    """Text of a data file shipped in ``jaxlift/models/data``."""
    return resources.files("jaxlift.models").joinpath("data", filename).read_text()


def read_json(filename: str) -> dict:
    return json.loads(read_data(filename))
