"""PAPER_NOTES.md names the code that implements each step of the paper; every such
name must exist, so that a rename cannot leave the map pointing at nothing."""

import importlib
import inspect
import pkgutil
import re
from pathlib import Path

import pytest

import refdop
import sims
from refdop import config as cfg
from refdop.algorithms.base import COUNTERS
from refdop.search.search import RULES

NOTES = Path(__file__).resolve().parents[1] / "PAPER_NOTES.md"
TOKEN = re.compile(r"`([A-Za-z_][\w.]*)(?:\(\))?`")


def _modules():
    mods = {}
    for pkg in (refdop, sims):
        mods[pkg.__name__] = pkg
        for info in pkgutil.walk_packages(pkg.__path__, pkg.__name__ + "."):
            if info.name.endswith("__main__"):
                continue
            mods[info.name] = importlib.import_module(info.name)
    return mods


@pytest.fixture(scope="module")
def index():
    mods = _modules()
    names: dict[str, list] = {}
    for m in mods.values():
        for k, v in vars(m).items():
            names.setdefault(k, []).append(v)
    return mods, names


def _resolve_dotted(mods, token):
    parts = token.split(".")
    for cut in range(len(parts), 0, -1):
        mod = mods.get(".".join(parts[:cut]))
        if mod is None:
            continue
        obj = mod
        for p in parts[cut:]:
            if not hasattr(obj, p):
                return False
            obj = getattr(obj, p)
        return True
    return False


def _resolves(token, mods, names) -> bool:
    head, _, rest = token.partition(".")
    if head in ("refdop", "sims"):
        return _resolve_dotted(mods, token)
    if head == "Config" and rest:
        return rest in cfg.Config.__dataclass_fields__
    if not rest and (head in cfg.Config.__dataclass_fields__ or head in RULES
                     or head in COUNTERS):
        return True
    if head not in names:
        return False
    if not rest:
        return True
    return any(_has_path(obj, rest.split(".")) for obj in names[head])


def _has_path(obj, parts):
    for p in parts:
        fields = getattr(obj, "__dataclass_fields__", {}) or getattr(obj, "_fields", ())
        if hasattr(obj, p) or p in fields or _sets_attribute(obj, p):
            obj = getattr(obj, p, None)
            continue
        return False
    return True


def _sets_attribute(cls, name) -> bool:
    """An instance attribute the class's own code assigns (`self.name = ...`)."""
    if not inspect.isclass(cls):
        return False
    try:
        return re.search(rf"self\.{name}\b[^=\n]*=", inspect.getsource(cls)) is not None
    except (OSError, TypeError):
        return False


def _code_tokens() -> list[str]:
    """The names in the map's 'code' column: Section 1's tables."""
    text = NOTES.read_text(encoding="utf-8")
    section = text.split("## 1. Map", 1)[1].split("\n## 2.", 1)[0]
    out = []
    for line in section.splitlines():
        cells = line.split("|")
        if len(cells) < 4 or set(cells[2].strip()) <= {"-"} or cells[2].strip() == "code":
            continue
        out += [t for t in TOKEN.findall(cells[2]) if "." in t or t[0].islower()]
    return out


def test_the_map_names_code():
    assert len(_code_tokens()) > 100


def test_every_name_in_the_map_exists(index):
    mods, names = index
    missing = sorted({t for t in _code_tokens() if not _resolves(t, mods, names)})
    assert not missing, f"PAPER_NOTES.md names code that does not exist: {missing}"


def test_a_stale_name_is_caught(index):
    mods, names = index
    assert not _resolves("refdop.search.fastplan", mods, names)
    assert not _resolves("Search.no_such_method", mods, names)
    assert not _resolves("Config.no_such_field", mods, names)
    assert _resolves("refdop.search.search.Search.run", mods, names)
    assert _resolves("Config.eval_descents", mods, names)
