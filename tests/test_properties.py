"""Sweep files generated on purpose (hypothesis: a fixed seed, a bounded number of examples):
drawn from ``omnijax schema`` itself, then broken (a key dropped, a key misspelt, a value of
another type) or replaced by arbitrary text. ``omnijax validate`` (no flight) answers each one with
exit 0, or exit 1 and one line that names the file; never a traceback (OMNIJAX_DEBUG=1 lets any
unexpected exception through, and it fails the test)."""
import contextlib
import io as textio
import json
import string

import pytest
import yaml

hypothesis = pytest.importorskip("hypothesis")
from hypothesis import HealthCheck, example, given, settings, strategies as st  # noqa: E402

from omnijax import cli  # noqa: E402
from omnijax.sweep import json_schema  # noqa: E402

SETTINGS = settings(derandomize=True, max_examples=40, deadline=None, database=None,
                    suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large])
TEXT = st.text(st.characters(blacklist_categories=("Cs",)), max_size=8)  # YAML cannot hold lone surrogates
JSON = st.recursive(st.none() | st.booleans() | st.integers(-10, 10) | st.floats(allow_nan=True) | TEXT,
                    lambda inner: st.lists(inner, max_size=2) | st.dictionaries(TEXT, inner, max_size=2), max_leaves=4)
# `plugins` names modules to import: a generator must not import arbitrary ones (some act at import)
PLUGINS = st.sampled_from([[], ["json"], ["no_such_module_xyz"], ["json", 3]])


def from_schema(node, key=None):
    """A strategy for the instances of one node of the JSON Schema (the keywords ``omnijax schema`` uses)."""
    if key == "plugins":
        return PLUGINS
    if "const" in node:
        return st.just(node["const"])
    if "enum" in node:
        return st.sampled_from(node["enum"])
    if "anyOf" in node:
        return st.one_of([from_schema(n) for n in node["anyOf"]])
    kind = node.get("type")
    if isinstance(kind, list):
        return st.one_of([from_schema({**node, "type": k}) for k in kind])
    default = node.get("default")
    if kind == "object":
        props, required = node.get("properties", {}), set(node.get("required", ()))
        extra = node.get("additionalProperties", True)
        if not props:
            return st.dictionaries(TEXT, JSON if extra is True else from_schema(extra), max_size=2)
        return st.fixed_dictionaries({k: from_schema(v, k) for k, v in props.items() if k in required},
                                     optional={k: from_schema(v, k) for k, v in props.items() if k not in required})
    if kind == "array":
        lo = node.get("minItems", 0)
        hi = max(lo, min(node.get("maxItems", 2), 2))
        return st.lists(from_schema(node.get("items", {})), min_size=lo, max_size=hi)
    if kind in ("number", "integer"):
        lo = node.get("minimum", node.get("exclusiveMinimum"))
        if kind == "integer":
            return st.integers(lo, (lo or 0) + 64)
        floats = st.floats(lo, 1e3, exclude_min="exclusiveMinimum" in node, allow_nan=False)
        return floats if default is None else st.just(default) | floats
    if kind == "string":
        return st.from_regex(node["pattern"], fullmatch=True) if "pattern" in node else TEXT
    if kind == "boolean":
        return st.booleans()
    if kind == "null":
        return st.none()
    return JSON


def paths(doc, prefix=()):
    """Every key path of a nested mapping (lists by index)."""
    items = doc.items() if isinstance(doc, dict) else enumerate(doc) if isinstance(doc, list) else ()
    for k, v in items:
        yield (*prefix, k)
        yield from paths(v, (*prefix, k))


def broken(data, doc):
    """``doc`` with one key dropped, misspelt or given a value of any type."""
    where = list(paths(doc))
    if not where:
        return doc
    *head, last = data.draw(st.sampled_from(where))
    doc = json.loads(json.dumps(doc))
    parent = doc
    for k in head:
        parent = parent[k]
    how = data.draw(st.sampled_from(["drop", "misspell", "retype"]))
    if how == "drop":
        parent.pop(last)
    elif how == "misspell" and isinstance(parent, dict):
        i = data.draw(st.integers(0, len(last)))
        parent[last[:i] + data.draw(st.sampled_from(string.ascii_lowercase)) + last[i:]] = parent.pop(last)
    else:
        parent[last] = data.draw(JSON)
    return doc


def validate(path, text: str | bytes) -> tuple[int, str]:
    path.write_bytes(text if isinstance(text, bytes) else text.encode())
    out, err = textio.StringIO(), textio.StringIO()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        code = cli.main(["validate", str(path)])
    err = err.getvalue()
    assert code in (0, 1), (code, err)
    if code == 1:
        lines = err.strip().splitlines()
        assert len(lines) == 1 and lines[0].startswith(f"omnijax: error: {path}: "), err
    return code, err


@pytest.fixture
def debug(monkeypatch):
    monkeypatch.setenv("OMNIJAX_DEBUG", "1")  # cli.main re-raises what it does not expect


def dump(doc) -> str:
    return yaml.safe_dump(doc, allow_unicode=True)


def test_sweeps_drawn_from_the_schema_validate_or_say_why(tmp_path, debug):
    codes = []

    @SETTINGS
    @given(from_schema(json_schema.schema()))
    def check(doc):
        codes.append(validate(tmp_path / "drawn.yaml", dump(doc))[0])

    check()
    assert set(codes) == {0, 1}, codes  # the schema describes valid files, and not every check is a shape


def test_broken_sweeps_fail_with_a_message(tmp_path, debug):
    codes = []

    @SETTINGS
    @given(st.data())
    def check(data):
        doc = data.draw(from_schema(json_schema.schema()))
        codes.append(validate(tmp_path / "broken.yaml", dump(broken(data, doc)))[0])

    check()
    assert 1 in codes


def test_arbitrary_bytes_fail_with_a_message(tmp_path, debug):
    codes = []

    @settings(SETTINGS, max_examples=30)
    @given(st.binary(max_size=60) | TEXT.map(str.encode) | JSON.map(lambda v: dump(v).encode()))
    @example(b"name: x\x00")  # found by this test: PyYAML's reader error spanned two lines
    def check(raw):
        codes.append(validate(tmp_path / "text.yaml", raw)[0])

    check()
    assert set(codes) == {1}
