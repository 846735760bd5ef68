"""The problem file as a document: its declared schema (``dob_design/schema/problem-file-1.json``:
the tables, their keys and the kinds of their values) and the readers of its values (numbers,
arithmetic in pi, per-joint lists, gains, ranges), each mistake one
:class:`~dob_design.errors.InputError` whose field is the key path in the file."""

from __future__ import annotations

import ast
import difflib
import functools
import json
import math
import operator
from importlib import resources

import numpy as np

from ..errors import InputError
from ..settings import Settings

__all__ = ["check_document", "problem_file_schema", "Table", "read_number", "read_integer",
           "read_list", "read_vector", "read_gain", "read_range", "value_text", "num_text",
           "unknown_key", "short", "MAX_MAGNITUDE"]

#: No quantity of a manipulator in SI units comes near this; larger numbers only overflow later.
MAX_MAGNITUDE = 1e9

#: The schema of the file's structure (dob_design/schema/).
SCHEMA_FILE = "problem-file-1.json"

_MISSING = object()



class Table:
    """A TOML table being read: key paths for messages; ``keys`` checks a table whose keys the
    schema cannot state (they depend on the model), unknown keys reported with a guess."""

    def __init__(self, data, path: str, keys=None):
        if not isinstance(data, dict):
            raise InputError(path or "file", f"expected a table, got {value_text(data)}")
        self.data, self.path = data, path
        if keys is not None:
            for key in data:
                if key not in keys:
                    raise InputError(self.key(key), unknown_key(key, keys))

    def key(self, key) -> str:
        return f"{self.path}.{key}" if self.path else str(key)

    def get(self, key, default=_MISSING):
        if key in self.data:
            return self.data[key]
        if default is _MISSING:
            raise InputError(self.key(key), "missing required key")
        return default

    def table(self, key, keys=None, required=True) -> "Table | None":
        value = self.get(key, _MISSING if required else None)
        return None if value is None else Table(value, self.key(key), keys)


def unknown_key(key, keys) -> str:
    lowered = {str(k).lower(): k for k in keys}
    guess = difflib.get_close_matches(str(key).lower(), list(lowered), n=1, cutoff=0.6)
    if guess:
        return f"unknown key; did you mean {lowered[guess[0]]!r}?"
    return f"unknown key (expected one of: {', '.join(map(str, keys))})"


def value_text(value) -> str:
    """How a wrong value is named in a message: its TOML type and, if short, the value."""
    kind = {bool: "a boolean", int: "an integer", float: "a number", str: "a string",
            list: "a list", dict: "a table"}.get(type(value), f"a {type(value).__name__}")
    shown = repr(value)
    return f"{kind} {shown}" if len(shown) <= 40 and not isinstance(value, dict) else kind


def num_text(x: float) -> str:
    return f"{x:.10g}"


_OPS = {ast.Add: operator.add, ast.Sub: operator.sub, ast.Mult: operator.mul,
        ast.Div: operator.truediv}


def read_expression(text: str, path: str) -> float:
    """Evaluate arithmetic in numbers and ``pi`` (+ - * / and parentheses), nothing else."""
    bad = InputError(path, "expected a number or arithmetic in pi such as \"pi/6\", "
                     f"got {value_text(text)}")
    if len(text) > 100:
        raise bad

    def ev(node):
        if isinstance(node, ast.Constant) and type(node.value) in (int, float):
            return float(node.value)
        if isinstance(node, ast.Name) and node.id == "pi":
            return math.pi
        if isinstance(node, ast.UnaryOp) and isinstance(node.op, (ast.USub, ast.UAdd)):
            v = ev(node.operand)
            return -v if isinstance(node.op, ast.USub) else v
        if isinstance(node, ast.BinOp) and type(node.op) in _OPS:
            a, b = ev(node.left), ev(node.right)
            if isinstance(node.op, ast.Div) and b == 0:
                raise InputError(path, f"division by zero in {text!r}")
            return _OPS[type(node.op)](a, b)
        raise bad

    try:
        return ev(ast.parse(text.strip(), mode="eval").body)
    except (SyntaxError, ValueError, OverflowError, RecursionError):
        raise bad from None


def read_number(value, path, positive=False, nonnegative=False) -> float:
    if isinstance(value, str):
        x = read_expression(value, path)
    elif isinstance(value, (int, float)) and not isinstance(value, bool):
        try:
            x = float(value)
        except OverflowError:
            x = math.inf
    else:
        raise InputError(path, f"expected a number, got {value_text(value)}")
    if not math.isfinite(x):
        raise InputError(path, f"must be a finite number, got {value!r}")
    if abs(x) > MAX_MAGNITUDE:
        raise InputError(path, f"must be at most {MAX_MAGNITUDE:g} in magnitude, got {num_text(x)}")
    if positive and x <= 0:
        raise InputError(path, f"must be positive, got {num_text(x)}")
    if nonnegative and x < 0:
        raise InputError(path, f"must not be negative, got {num_text(x)}")
    return x


def read_integer(value, path, minimum) -> int:
    if isinstance(value, bool) or not isinstance(value, int):
        raise InputError(path, f"expected an integer, got {value_text(value)}")
    if value < minimum:
        raise InputError(path, f"must be an integer >= {minimum}, got {value}")
    return value


def read_list(value, path, length=None, what="values") -> list:
    if not isinstance(value, list):
        count = f"{length} " if length is not None else ""
        raise InputError(path, f"expected a list of {count}{what}, got {value_text(value)}")
    if length is not None and len(value) != length:
        raise InputError(path, f"expected {length} {what}, got {len(value)}")
    return value


def read_vector(value, path, n, positive=False, what="values (one per joint)") -> np.ndarray:
    items = read_list(value, path, n, what)
    return np.array([read_number(v, f"{path}[{i}]", positive=positive) for i, v in enumerate(items)])


def read_gain(value, path, n):
    """A scalar (times I), a list of n diagonal entries or an n x n matrix (list of rows)."""
    if not isinstance(value, list):
        return read_number(value, path, positive=True)
    if value and all(isinstance(row, list) for row in value):
        rows = read_list(value, path, n, "rows")
        return np.array([read_vector(row, f"{path}[{i}]", n, what="entries per row")
                         for i, row in enumerate(rows)])
    return read_vector(value, path, n, positive=True, what="diagonal entries (one per joint)")


def read_range(value, path):
    """(min, nominal, max, actual) from a number (known exactly) or a range table."""
    if not isinstance(value, dict):
        x = read_number(value, path)
        return x, x, x, x
    t = Table(value, path, ("min", "nominal", "max", "relative", "actual"))
    nominal = read_number(t.get("nominal"), t.key("nominal"))
    has_range = "min" in value or "max" in value
    if "relative" in value and has_range:
        raise InputError(t.key("relative"), "give either min and max or relative, not both")
    if "relative" in value:
        r = read_number(value["relative"], t.key("relative"), nonnegative=True)
        if r >= 1:
            raise InputError(t.key("relative"), f"must be less than 1, got {num_text(r)}")
        lo, hi = nominal - r * abs(nominal), nominal + r * abs(nominal)
    elif has_range:
        lo, hi = read_number(t.get("min"), t.key("min")), read_number(t.get("max"), t.key("max"))
        if lo > hi:
            raise InputError(path, f"min {num_text(lo)} is greater than max {num_text(hi)}")
        if not lo <= nominal <= hi:
            raise InputError(t.key("nominal"), f"{num_text(nominal)} lies outside its range "
                             f"[min, max] = [{num_text(lo)}, {num_text(hi)}]")
    else:
        raise InputError(path, "give min and max, or relative (or a plain number for a "
                         "parameter known exactly)")
    actual = read_number(value["actual"], t.key("actual")) if "actual" in value else nominal
    if not lo <= actual <= hi:
        raise InputError(t.key("actual"), f"{num_text(actual)} lies outside its range "
                         f"[{num_text(lo)}, {num_text(hi)}]")
    return lo, nominal, hi, actual


def short(v) -> str:
    return "[" + ", ".join(f"{x:.4g}" for x in v) + "]"


# ------------------------------------------------------------------------------ the schema
@functools.lru_cache(maxsize=None)
def problem_file_schema() -> dict:
    """The declared JSON Schema of a problem file, with the ``[settings]`` keys filled in from
    :class:`~dob_design.settings.Settings` (every field, and ``time_budget``)."""
    text = (resources.files("dob_design") / "schema" / SCHEMA_FILE).read_text(encoding="utf-8")
    schema = json.loads(text)
    integers, words, flags = (Settings.integer_fields(), Settings.text_fields(),
                              Settings.flag_fields())
    keys = {name: ({"type": "string"} if name in words else {"type": "boolean"} if name in flags
                   else {"$ref": "#/$defs/integer" if name in integers else "#/$defs/number"})
            for name in Settings.field_names() + ("time_budget",)}
    schema["properties"]["settings"].update(properties=keys, additionalProperties=False)
    return schema


@functools.lru_cache(maxsize=None)
def _validator():
    import jsonschema

    schema = problem_file_schema()
    cls = jsonschema.validators.validator_for(schema)
    cls.check_schema(schema)
    return cls(schema)


def _key_path(path) -> str:
    out = ""
    for part in path:
        out += f"[{part}]" if isinstance(part, int) else (f".{part}" if out else str(part))
    return out


#: Which violation is named first at one depth of the file: unknown keys, then missing ones,
#: then values of the wrong kind, then wrong values.
_ORDER = {"additionalProperties": 0, "required": 1, "type": 2}


def _message(error) -> tuple[str, str]:
    """(key path, one line) of a jsonschema ValidationError, in the words of the schema's
    ``x-message``, ``x-expected`` and ``x-unknown``."""
    path = list(error.absolute_path)
    schema, value = error.schema, error.instance
    if error.validator == "required":
        missing = [k for k in error.validator_value if k not in value]
        return _key_path(path + missing[:1]), "missing required key"
    if error.validator == "additionalProperties":
        keys = tuple(schema.get("properties", {}))
        extra = [k for k in value if k not in keys]
        return _key_path(path + extra[:1]), unknown_key(extra[0], keys)
    if "propertyNames" in error.schema_path:  # a key the model's kind does not use
        return (_key_path(path + [value]),
                schema["x-message"].format(keys=", ".join(schema["enum"])))
    if "x-unknown" in schema:
        return _key_path(path), unknown_key(value, tuple(schema["enum"])).replace(
            "unknown key", f"unknown {schema['x-unknown']} {value!r}")
    if "x-message" in schema:
        return _key_path(path) or "file", schema["x-message"].format(what=value_text(value))
    expected = schema.get("x-expected") or {"object": "a table", "string": "a string",
                                            "array": "a list", "integer": "an integer",
                                            "boolean": "true or false"}.get(
        schema.get("type"), "a number")
    return _key_path(path) or "file", f"expected {expected}, got {value_text(value)}"


def check_document(data) -> None:
    """Check the parsed TOML of a problem file against its declared schema.

    Raises
    ------
    InputError
        The first violation, the shallowest in the file: an unknown key (with a guess), a
        missing required key, or a value of the wrong kind; the field is its key path.
    """
    errors = list(_validator().iter_errors(data))
    if not errors:
        return
    ranked = [(len(e.absolute_path), _ORDER.get(e.validator, 3) if "propertyNames" not in
               e.schema_path else 0, *_message(e)) for e in errors]
    _, _, field, problem = min(ranked, key=lambda r: (r[0], r[1], r[2]))
    raise InputError(field, problem)
