"""The documentation against the code: the configuration reference lists exactly the schema's keys with
their defaults, the README's snippets are the example files, and the pages link what exists."""

from __future__ import annotations

import dataclasses
import re
import typing
from pathlib import Path

import pytest
import yaml

from kmfdq import config
from kmfdq.studies import grids

ROOT = Path(__file__).resolve().parents[1]
REFERENCE = ROOT / "docs" / "configuration.md"
ROW = re.compile(r"^\| `([^`]+)` \| ([^|]*) \|")


def documented() -> dict[str, str]:
    """{dotted key: default cell} of the reference's table rows."""
    rows = {}
    for line in REFERENCE.read_text().splitlines():
        m = ROW.match(line)
        if m:
            assert m.group(1) not in rows, f"{m.group(1)} is listed twice"
            rows[m.group(1)] = m.group(2).strip()
    return rows


def _section(tp):
    """The dataclass a field holds (directly or as an optional), or None."""
    return next((a for a in (tp, *typing.get_args(tp)) if dataclasses.is_dataclass(a)), None)


def _items(tp):
    """The dataclass of a field's list items (``tuple[X, ...]``, possibly optional), or None."""
    for a in (tp, *typing.get_args(tp)):
        if typing.get_origin(a) is tuple and dataclasses.is_dataclass(typing.get_args(a)[0]):
            return typing.get_args(a)[0]
    return None


def schema_keys(cls, prefix: str = "", in_list: bool = False) -> dict[str, dataclasses.Field]:
    """Every leaf key of a config class: sections recursed with ``.``, lists of sections with ``[].``; inside
    a list item, fields are keys of their own (the reference lists list items one level deep)."""
    out = {}
    hints = typing.get_type_hints(cls)
    for f in dataclasses.fields(cls):
        key, tp = f"{prefix}{f.name}", hints[f.name]
        if not in_list and _section(tp) is not None and _items(tp) is None:
            out.update(schema_keys(_section(tp), key + "."))
        elif not in_list and _items(tp) is not None:
            if f.default is None:  # an optional list (arm.dh): the list itself and its items' keys
                out[key] = f
            out.update(schema_keys(_items(tp), key + "[].", in_list=True))
        else:
            out[key] = f
    return out


def expected() -> dict[str, dataclasses.Field | None]:
    keys = {**schema_keys(config.SweepConfig), **schema_keys(config.CompareConfig),
            **schema_keys(config.AdaptationConfig), **schema_keys(config.PolygonConfig)}
    keys.update({f"grid.{k}": None for k in grids.GRID_KEYS})
    return keys


def plain(v):
    if dataclasses.is_dataclass(v):
        return {f.name: plain(getattr(v, f.name)) for f in dataclasses.fields(v)}
    return [plain(x) for x in v] if isinstance(v, (tuple, list)) else v


def test_the_reference_lists_every_key_and_no_other():
    doc, want = documented(), expected()
    assert sorted(set(want) - set(doc)) == [], "keys missing from docs/configuration.md"
    assert sorted(set(doc) - set(want)) == [], "docs/configuration.md names keys that do not exist"


def test_the_reference_gives_each_default():
    doc = documented()
    wrong = []
    for key, f in expected().items():
        if f is None:
            continue
        if f.default is dataclasses.MISSING and f.default_factory is dataclasses.MISSING:
            ok = doc[key] == "required"
        else:
            ok = yaml.safe_load(doc[key]) == plain(f.default)
        if not ok:
            wrong.append(f"{key}: page {doc[key]!r}, schema {plain(f.default)!r}")
    assert not wrong, wrong


def test_the_reference_says_which_settings_are_traced():
    traced = {m.group(1) for line in REFERENCE.read_text().splitlines() if (m := ROW.match(line))
              and "**Traced" in line}
    assert traced == set(config.TRACED)


EXAMPLE = re.compile(r"<!-- example: (\S+) -->\n```python\n(.*?)```", re.S)


def test_the_readme_snippets_are_the_example_files():
    found = EXAMPLE.findall((ROOT / "README.md").read_text())
    assert len(found) >= 2
    for path, code in found:
        assert (ROOT / path).read_text() == code, f"README's snippet differs from {path}"


PAGES = sorted((ROOT / "docs").glob("*.md"))


@pytest.mark.parametrize("page", [ROOT / "README.md", *PAGES], ids=lambda p: p.name)
def test_pages_link_files_that_exist_and_tell_no_history(page):
    text = page.read_text()
    for target in re.findall(r"\]\(([^)#:]+)(?:#[^)]*)?\)", text):
        assert (page.parent / target).exists(), f"{page.name} links {target}, which does not exist"
    for cited in re.findall(r"`((?:benchmarks|scripts|examples|configs|experiments)/[\w./-]+\.(?:py|yaml|json))", text):
        assert (ROOT / cited).exists(), f"{page.name} cites {cited}, which does not exist"
    assert not re.search(r"\bsessions?\b|this host|earlier run|runs/s\d+|\bissue \d+", text, re.I), page.name


def test_every_page_is_linked_from_the_readme():
    readme = (ROOT / "README.md").read_text()
    assert [p.name for p in PAGES if f"docs/{p.name}" not in readme] == []
