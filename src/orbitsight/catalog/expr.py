"""Safe expressions over template parameters, parsed with ``ast`` (never eval).

Number fields accept a JSON number or a string such as ``"L/2 + 0.015"``:
numbers, parameter names, ``pi``, ``+ - * / **``, unary minus and parentheses.
Condition fields (a part's ``when``) add comparisons (``< <= > >= == !=``,
chainable) and ``and`` / ``or``.  Anything else is a TemplateError naming the
file, the field and the offending text.
"""

from __future__ import annotations

import ast
import math
import operator
from collections.abc import Mapping
from dataclasses import dataclass

from orbitsight.errors import TemplateError

CONSTANTS: dict[str, float] = {"pi": math.pi}
"""Names every expression may use besides the template's parameters."""

_BINOPS = {ast.Add: operator.add, ast.Sub: operator.sub, ast.Mult: operator.mul,
           ast.Div: operator.truediv, ast.Pow: operator.pow}
_UNARY = {ast.USub: operator.neg, ast.UAdd: operator.pos}
_CMPOPS = {ast.Lt: operator.lt, ast.LtE: operator.le, ast.Gt: operator.gt,
           ast.GtE: operator.ge, ast.Eq: operator.eq, ast.NotEq: operator.ne}
_ALLOWED = ("numbers, parameter names, pi, + - * / **, unary -, parentheses; "
            "comparisons and and/or only in 'when'")


@dataclass(frozen=True)
class Expr:
    """A parsed, checked expression; call it with a parameter dict."""

    src: str
    """The source text as written in the template (a number is kept as its repr)."""
    kind: str
    """'number' or 'condition'."""
    where: str
    """'<file>: <field>' prefix used in error messages."""
    names: frozenset[str]
    """Parameter names the expression reads."""
    tree: ast.expr
    """The checked syntax tree."""

    def __call__(self, params: Mapping[str, float]) -> float | bool:
        try:
            value = _eval(self.tree, params)
        except (ZeroDivisionError, OverflowError, ValueError, TypeError) as exc:
            raise TemplateError(f"{self.where}: cannot evaluate '{self.src}' at "
                                f"{_fmt_params(params)}: {exc}") from None
        if self.kind == "condition":
            return bool(value)
        if isinstance(value, complex) or not math.isfinite(value):
            raise TemplateError(f"{self.where}: '{self.src}' is not a finite real number at "
                                f"{_fmt_params(params)} (got {value})")
        return float(value)


def _fmt_params(params: Mapping[str, float]) -> str:
    return ", ".join(f"{k}={float(v):.6g}" for k, v in params.items())


def parse_expr(value, where: str, param_names, kind: str = "number") -> Expr:
    """Parse a JSON number or expression string into an Expr.

    ``where`` is the '<file>: <field>' prefix for messages; ``param_names`` the
    parameters the template defines; ``kind`` is 'number' or 'condition'.
    """
    if isinstance(value, bool) or not isinstance(value, int | float | str):
        expected = "an expression string" if kind == "condition" else \
            "a number or an expression string"
        raise TemplateError(f"{where}: expected {expected}, got {type(value).__name__} "
                            f"{value!r}")
    if isinstance(value, int | float):
        if kind == "condition":
            raise TemplateError(f"{where}: expected a condition such as 'C > 0', got {value!r}")
        if not math.isfinite(value):
            raise TemplateError(f"{where}: number {value!r} is not finite")
        tree = ast.Constant(value=float(value))
        return Expr(repr(value), kind, where, frozenset(), tree)
    src = value
    try:
        tree = ast.parse(src.strip(), mode="eval").body
    except SyntaxError as exc:
        raise TemplateError(f"{where}: malformed expression '{src}': {exc.msg}") from None
    names = frozenset(param_names)
    got = _check(tree, src.strip(), where, names)
    if got != kind:
        if kind == "number":
            raise TemplateError(f"{where}: expected a number-valued expression, got the "
                                f"condition '{src}'")
        raise TemplateError(f"{where}: expected a condition such as 'C > 0', got the "
                            f"number-valued expression '{src}'")
    used = frozenset(n.id for n in ast.walk(tree) if isinstance(n, ast.Name)) - set(CONSTANTS)
    return Expr(src, kind, where, used, tree)


def _check(node: ast.expr, src: str, where: str, names: frozenset[str]) -> str:
    """Return 'number' or 'condition' for a node, or raise TemplateError."""

    def bad(n: ast.AST, why: str = "unsupported syntax") -> TemplateError:
        text = ast.get_source_segment(src, n) or type(n).__name__
        return TemplateError(f"{where}: {why} '{text}' in expression '{src}' "
                             f"(allowed: {_ALLOWED})")

    def need(n: ast.expr, want: str) -> None:
        got = _check(n, src, where, names)
        if got != want:
            raise bad(n, f"expected a {want} but got a {got}:")

    if isinstance(node, ast.Constant):
        if isinstance(node.value, bool) or not isinstance(node.value, int | float):
            raise bad(node, "unsupported constant")
        return "number"
    if isinstance(node, ast.Name):
        if node.id in CONSTANTS:
            return "number"
        if node.id not in names:
            defined = ", ".join(sorted(names)) or "none"
            raise TemplateError(f"{where}: undefined parameter '{node.id}' in expression "
                                f"'{src}' (defined: {defined}; constants: pi)")
        return "number"
    if isinstance(node, ast.UnaryOp) and type(node.op) in _UNARY:
        need(node.operand, "number")
        return "number"
    if isinstance(node, ast.BinOp) and type(node.op) in _BINOPS:
        need(node.left, "number")
        need(node.right, "number")
        return "number"
    if isinstance(node, ast.Compare) and all(type(op) in _CMPOPS for op in node.ops):
        for n in (node.left, *node.comparators):
            need(n, "number")
        return "condition"
    if isinstance(node, ast.BoolOp):
        for n in node.values:
            need(n, "condition")
        return "condition"
    raise bad(node)


def _eval(node: ast.expr, params: Mapping[str, float]):
    if isinstance(node, ast.Constant):
        return float(node.value)
    if isinstance(node, ast.Name):
        return CONSTANTS[node.id] if node.id in CONSTANTS else float(params[node.id])
    if isinstance(node, ast.UnaryOp):
        return _UNARY[type(node.op)](_eval(node.operand, params))
    if isinstance(node, ast.BinOp):
        return _BINOPS[type(node.op)](_eval(node.left, params), _eval(node.right, params))
    if isinstance(node, ast.Compare):
        left = _eval(node.left, params)
        for op, comp in zip(node.ops, node.comparators, strict=True):
            right = _eval(comp, params)
            if not _CMPOPS[type(op)](left, right):
                return False
            left = right
        return True
    if isinstance(node, ast.BoolOp):
        values = (_eval(n, params) for n in node.values)
        return all(values) if isinstance(node.op, ast.And) else any(values)
    raise TypeError(f"unsupported node {type(node).__name__}")  # unreachable after _check
