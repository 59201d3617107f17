"""A restricted arithmetic-expression parser for user metrics: never `eval`.

`compile_expression('1 - r_s/r', variables=('r',), constants={'r_s': 0.0031})` returns a callable
`f(r)` that works on floats, numpy arrays and complex numbers (so derivatives can be taken by the
complex step, exact to rounding). Allowed: numbers, the named variables and constants, `pi`, `e`,
binary `+ - * / ** ^`, unary `+ -`, parentheses and the functions in `FUNCTIONS`. Anything else
(attributes, subscripts, calls of other names, comparisons, lambdas, strings, ...) raises
`ExpressionError` naming the offending piece. Parsing uses the Python tokenizer/AST only to read
the text; evaluation walks the whitelisted tree with our own interpreter.
"""
from __future__ import annotations

import ast
import math
from typing import Callable, Iterable, Mapping

import numpy as np


class ExpressionError(ValueError):
    """A metric expression is malformed or uses something outside the allowed grammar."""


FUNCTIONS: dict[str, Callable] = {
    'sqrt': np.sqrt, 'exp': np.exp, 'log': np.log, 'sin': np.sin, 'cos': np.cos,
    'tan': np.tan, 'atan': np.arctan, 'sinh': np.sinh, 'cosh': np.cosh, 'tanh': np.tanh,
}
NAMED = {'pi': math.pi, 'e': math.e}
MAX_LENGTH = 500
MAX_NODES = 400

_BINOPS = {ast.Add: np.add, ast.Sub: np.subtract, ast.Mult: np.multiply,
           ast.Div: np.true_divide, ast.Pow: np.power}


def _check(node: ast.AST, names: set[str], text: str) -> None:
    if isinstance(node, ast.Expression):
        _check(node.body, names, text)
    elif isinstance(node, ast.Constant):
        if isinstance(node.value, bool) or not isinstance(node.value, (int, float)):
            raise ExpressionError(f'{text!r}: only numbers are allowed, got {node.value!r}')
        try:
            float(node.value)       # evaluation works on floats: a huge int literal overflows
        except OverflowError:
            raise ExpressionError(f'{text!r}: number {str(node.value)[:20]}... is too large '
                                  f'for a float') from None
    elif isinstance(node, ast.Name):
        if node.id not in names:
            raise ExpressionError(f'{text!r}: unknown name {node.id!r} '
                                  f'(allowed: {", ".join(sorted(names))})')
    elif isinstance(node, ast.BinOp):
        if type(node.op) not in _BINOPS:
            raise ExpressionError(f'{text!r}: operator {type(node.op).__name__} is not allowed')
        _check(node.left, names, text)
        _check(node.right, names, text)
    elif isinstance(node, ast.UnaryOp):
        if not isinstance(node.op, (ast.UAdd, ast.USub)):
            raise ExpressionError(f'{text!r}: operator {type(node.op).__name__} is not allowed')
        _check(node.operand, names, text)
    elif isinstance(node, ast.Call):
        if not isinstance(node.func, ast.Name) or node.func.id not in FUNCTIONS:
            what = node.func.id if isinstance(node.func, ast.Name) else ast.dump(node.func)[:40]
            raise ExpressionError(f'{text!r}: function {what!r} is not allowed '
                                  f'(allowed: {", ".join(sorted(FUNCTIONS))})')
        if node.keywords or len(node.args) != 1:
            raise ExpressionError(f'{text!r}: {node.func.id}() takes exactly one argument')
        _check(node.args[0], names, text)
    else:
        raise ExpressionError(f'{text!r}: {type(node).__name__} is not allowed in an expression')


def _eval(node: ast.AST, env: Mapping[str, object]):
    if isinstance(node, ast.Constant):
        return float(node.value)
    if isinstance(node, ast.Name):
        return env[node.id]
    if isinstance(node, ast.BinOp):
        return _BINOPS[type(node.op)](_eval(node.left, env), _eval(node.right, env))
    if isinstance(node, ast.UnaryOp):
        v = _eval(node.operand, env)
        return -v if isinstance(node.op, ast.USub) else v
    if isinstance(node, ast.Call):
        return FUNCTIONS[node.func.id](_eval(node.args[0], env))
    raise ExpressionError(f'cannot evaluate {type(node).__name__}')  # unreachable after _check


def parse_expression(text: str, names: Iterable[str]) -> ast.Expression:
    """Parse and validate `text`; ExpressionError says what is wrong."""
    if not isinstance(text, str) or not text.strip():
        raise ExpressionError(f'expression must be a non-empty string, got {text!r}')
    if len(text) > MAX_LENGTH:
        raise ExpressionError(f'expression is {len(text)} characters, at most {MAX_LENGTH}')
    try:
        tree = ast.parse(text.replace('^', '**').strip(), mode='eval')
    except SyntaxError as exc:
        raise ExpressionError(
            f'{text!r}: syntax error at column {exc.offset}: {exc.msg}') from None
    if sum(1 for _ in ast.walk(tree)) > MAX_NODES:
        raise ExpressionError(f'{text!r}: expression too long (more than {MAX_NODES} nodes)')
    _check(tree, set(names), text)
    return tree


def compile_expression(text: str, variables: Iterable[str] = ('r',),
                       constants: Mapping[str, float] | None = None) -> Callable:
    """Callable f(*variables) evaluating `text` with the given constants (floats, arrays, complex).

    >>> compile_expression('1 - r_s/r', constants={'r_s': 0.5})(1.0)
    0.5
    """
    variables = tuple(variables)
    consts = dict(NAMED)
    for name, value in (constants or {}).items():
        if not name.isidentifier() or name in FUNCTIONS:
            raise ExpressionError(f'constant name {name!r} is not a valid identifier')
        if not isinstance(value, (int, float)) or isinstance(value, bool) \
                or not math.isfinite(value):
            raise ExpressionError(f'constant {name} must be a finite number, got {value!r}')
        consts[name] = float(value)
    clash = set(variables) & set(consts)
    if clash:
        raise ExpressionError(f'names used both as variable and constant: {sorted(clash)}')
    tree = parse_expression(text, set(variables) | set(consts))

    def f(*args):
        if len(args) != len(variables):
            raise TypeError(f'expression takes {len(variables)} argument(s), got {len(args)}')
        env = dict(consts)
        env.update(zip(variables, args))
        with np.errstate(all='ignore'):
            out = _eval(tree.body, env)
        if np.ndim(out) == 0 and np.ndim(args[0]) != 0:
            out = np.full(np.shape(args[0]), out)
        return out

    f.__doc__ = f'f({", ".join(variables)}) = {text}'
    f.text = text
    return f
