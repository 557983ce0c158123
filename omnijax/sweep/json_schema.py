"""The JSON Schema of sweep files (``omnijax schema``), generated from the sweep file's model
(``model.Sweep.model_json_schema()``): its references inlined, pydantic's titles dropped, and the
defaults of whole sections (each key states its own) or null. The names the core registers
(plug-ins' too) are read when it is generated.

Editors that speak the YAML language server complete and check a sweep file with it:

    omnijax schema > sweep.schema.json
    # first line of the sweep file:
    # yaml-language-server: $schema=sweep.schema.json

The schema checks shapes (keys, types, choices); the full checks (cell by cell, with the
core's own messages) stay with ``omnijax validate``.
"""
from __future__ import annotations

from .model import Sweep


def _inline(node, defs):
    """``node`` with every ``$ref`` replaced by its definition, without titles or null defaults."""
    if isinstance(node, list):
        return [_inline(n, defs) for n in node]
    if not isinstance(node, dict):
        return node
    if "$ref" in node:
        node = {**defs[node["$ref"].rsplit("/", 1)[1]], **{k: v for k, v in node.items() if k != "$ref"}}
    out = {}
    for k, v in node.items():
        if k == "properties":
            out[k] = {name: _inline(sub, defs) for name, sub in v.items()}
        elif not (k == "title" or (k == "default" and (v is None or isinstance(v, dict)))):
            out[k] = _inline(v, defs)
    return out


def schema() -> dict:
    """The JSON Schema (draft 2020-12) of a sweep file."""
    raw = Sweep.model_json_schema(by_alias=True)
    body = _inline({k: v for k, v in raw.items() if k != "$defs"}, raw.get("$defs", {}))
    return {"$schema": "https://json-schema.org/draft/2020-12/schema", "title": "omnijax sweep file", **body}
