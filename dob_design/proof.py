"""The proof file of a certificate: every branch and bound's partition, for ``dob-design verify``.

A certificate (``tune --json c.json``) names a sidecar ``c.proof.npz`` (numpy's compressed
archive, no pickles) with, for every constant found by branch and bound (kappa1,
||M^-1 M_bar||, kappa3, kappa2, kappa2_w, K(rho)), the split tree of its search in the compact
form of :func:`dob_design.bounds.branch_and_bound.partition_record`: per sub-domain the node
cut by each split and the dimension (4 + 1 bytes per split), the leaves (4 bytes each) and the
bound each leaf was given (float32 rounded up, 4 bytes).  The starting boxes are not stored:
they are the grid ``grid`` of the root box ``[lo, hi]`` (columns ``cols`` of it per
sub-domain), which the checker rebuilds and replays the splits on, so the leaf boxes and their
covering of the root box follow from the tree itself.  The JSON's ``proof`` entry holds the
rest (objective, root box, grid, labels of the variables, level set, sub-domains) and the
file's SHA-256.
"""

from __future__ import annotations

import hashlib
import io
from pathlib import Path

import numpy as np

from .errors import InputError

__all__ = ["write_proof", "read_proof", "PROOF_FORMAT", "ARRAYS"]

PROOF_FORMAT = "dob-design partitions 1"
#: the arrays of one sub-domain kept in the file (the rest of a partition goes into the JSON)
ARRAYS = ("parents", "dims", "leaves", "claims")


def _plain(v):
    if isinstance(v, np.ndarray):
        return v.tolist()
    if isinstance(v, (np.integer,)):
        return int(v)
    if isinstance(v, (np.floating,)):
        return float(v)
    if isinstance(v, (list, tuple)):
        return [_plain(x) for x in v]
    if isinstance(v, dict):
        return {k: _plain(x) for k, x in v.items()}
    return v


def proof_path(json_path: Path) -> Path:
    """The sidecar of ``c.json``: ``c.proof.npz`` in the same directory."""
    json_path = Path(json_path)
    stem = json_path.name[:-5] if json_path.name.endswith(".json") else json_path.name
    return json_path.with_name(stem + ".proof.npz")


def write_proof(partitions: dict, json_path: Path) -> dict:
    """Write the partitions ``{constant: partition}`` next to the certificate ``json_path``;
    returns the certificate's ``proof`` entry (JSON-ready)."""
    arrays, meta = {}, {}
    for name, part in sorted(partitions.items()):
        m = {k: _plain(v) for k, v in part.items() if k not in ("parts", "domain")}
        if "domain" in part:
            m["domain"] = _plain(list(part["domain"]))
        m["parts"] = []
        for i, sub in enumerate(part["parts"]):
            for key in ARRAYS:
                arrays[f"{name}/{i}/{key}"] = np.asarray(sub[key])
            m["parts"].append({"cols": _plain(sub["cols"]), "roots": int(sub["roots"]),
                               "splits": int(len(sub["parents"])),
                               "leaves": int(len(sub["leaves"]))})
        meta[name] = m
    buf = io.BytesIO()
    np.savez_compressed(buf, **arrays)
    raw = buf.getvalue()
    path = proof_path(json_path)
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_bytes(raw)
    tmp.replace(path)
    return {"format": PROOF_FORMAT, "file": path.name, "sha256": hashlib.sha256(raw).hexdigest(),
            "bytes": len(raw), "constants": meta}


def read_proof(data: dict, json_path: Path) -> dict:
    """The partitions of a certificate (its ``proof`` entry and the sidecar next to it):
    ``{constant: meta with parts[i] holding the arrays}``.

    Raises
    ------
    InputError
        No proof entry, a missing or unreadable sidecar, or one whose SHA-256 differs.
    """
    entry = data.get("proof")
    if not isinstance(entry, dict) or entry.get("format") != PROOF_FORMAT:
        raise InputError("proof", "the certificate has no proof entry of format "
                         f"{PROOF_FORMAT!r} (write it with tune --json)")
    path = Path(json_path).with_name(Path(entry["file"]).name)
    try:
        raw = path.read_bytes()
    except OSError as exc:
        raise InputError("proof", f"cannot read the proof file {path} ({exc.strerror})") from None
    if hashlib.sha256(raw).hexdigest() != entry["sha256"]:
        raise InputError("proof", f"{path} does not match the certificate (SHA-256 differs)")
    try:
        with np.load(io.BytesIO(raw), allow_pickle=False) as z:
            arrays = {k: z[k] for k in z.files}
    except (ValueError, OSError) as exc:
        raise InputError("proof", f"{path} is not a numpy archive ({exc})") from None
    out = {}
    for name, m in entry["constants"].items():
        m = dict(m)
        parts = []
        for i, sub in enumerate(m["parts"]):
            sub = dict(sub)
            for key in ARRAYS:
                k = f"{name}/{i}/{key}"
                if k not in arrays:
                    raise InputError("proof", f"{path} lacks the array {k}")
                sub[key] = arrays[k]
            parts.append(sub)
        m["parts"] = parts
        out[name] = m
    return out
