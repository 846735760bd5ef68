"""Versioned JSON Schemas of the files dob-design writes, checked whenever such a file is read.

``certificate-2.json`` describes the certificate of
:meth:`dob_design.certificate.Certificate.to_json` (``"schema": "dob-design certificate 2"``).
:func:`check_certificate` refuses anything else with one line that names the first offending
key, so a certificate of another version, or one that has drifted from the schema, is never
rendered with guessed values.
"""

from __future__ import annotations

import functools
import json
import numbers
from pathlib import Path

from ..errors import InputError

__all__ = ["CERTIFICATE_SCHEMA", "certificate_schema", "certificate_problem",
           "check_certificate"]

#: The certificate schema this version writes and reads.
CERTIFICATE_SCHEMA = "dob-design certificate 2"
SCHEMA_PREFIX = "dob-design certificate"
_FILES = {CERTIFICATE_SCHEMA: "certificate-2.json"}


@functools.lru_cache(maxsize=None)
def certificate_schema(version: str = CERTIFICATE_SCHEMA) -> dict:
    """The JSON Schema (a dict) of certificate ``version``."""
    if version not in _FILES:
        raise InputError("schema", f"no JSON Schema for {version!r}")
    return json.loads(Path(__file__).with_name(_FILES[version]).read_text(encoding="utf-8"))


@functools.lru_cache(maxsize=None)
def _validator(version: str):
    import jsonschema

    schema = certificate_schema(version)
    cls = jsonschema.validators.validator_for(schema)
    cls.check_schema(schema)
    # numpy scalars count as JSON numbers (a certificate dict straight from to_json)
    checker = cls.TYPE_CHECKER.redefine_many({
        "integer": lambda _, x: isinstance(x, numbers.Integral) and not isinstance(x, bool),
        "number": lambda _, x: isinstance(x, numbers.Real) and not isinstance(x, bool),
    })
    return jsonschema.validators.extend(cls, type_checker=checker)(schema)


def _key_path(path) -> str:
    out = ""
    for part in path:
        out += f"[{part}]" if isinstance(part, int) else (f".{part}" if out else str(part))
    return out


def _describe(error) -> tuple[str, str]:
    """(key path, what is wrong) of a jsonschema ValidationError."""
    path = list(error.absolute_path)
    if error.validator == "required":
        missing = [k for k in error.validator_value if k not in error.instance]
        return _key_path(path + missing[:1]), "missing"
    if error.validator == "additionalProperties":
        extra = sorted(k for k in error.instance if k not in error.schema.get("properties", {})
                       and not k.startswith("_"))
        return _key_path(path + extra[:1]), "not a key of this schema"
    return _key_path(path) or "(top level)", error.message


def certificate_problem(data) -> str | None:
    """Why ``data`` is not a valid certificate of the current schema (one line: the first
    offending key and what is wrong with it), or None when it is one."""
    if not isinstance(data, dict):
        return f"expected a JSON object, got {type(data).__name__}"
    schema = data.get("schema")
    if schema != CERTIFICATE_SCHEMA:
        if isinstance(schema, str) and schema.startswith(SCHEMA_PREFIX):
            return (f"schema: {schema!r} is an older or newer format; this version reads "
                    f"{CERTIFICATE_SCHEMA!r} (certify again with dob-design tune --json)")
        return f"schema: {schema!r} is not {CERTIFICATE_SCHEMA!r}"
    validator = _validator(CERTIFICATE_SCHEMA)
    errors = list(validator.iter_errors(data))
    if not errors:
        return None
    # the first offending key in the certificate's order (the schema lists the keys in the
    # order to_json writes them), the shallowest error within it
    rank = {k: i for i, k in enumerate(certificate_schema(CERTIFICATE_SCHEMA)["required"])}

    def key(err):
        path, _ = _describe(err)
        top = path.split(".")[0].split("[")[0]
        return (rank.get(top, len(rank)), len(err.absolute_path), path)

    path, what = _describe(min(errors, key=key))
    return f"{path}: {what}"


def check_certificate(data, field: str = "certificate", name: str | None = None) -> None:
    """Raise :class:`~dob_design.errors.InputError` (``field``) unless ``data`` follows the
    current certificate schema; ``name`` (a file name) prefixes the message."""
    problem = certificate_problem(data)
    if problem is not None:
        prefix = f"{name} is not a valid {CERTIFICATE_SCHEMA!r} file: " if name else (
            f"not a valid {CERTIFICATE_SCHEMA!r}: ")
        raise InputError(field, prefix + " ".join(problem.split()))
