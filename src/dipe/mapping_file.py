"""Reading a small file that must hold a mapping of keys (a YAML config, a JSON metrics file), with one
set of errors naming the file: missing, unparsable, or not a mapping. Nothing in it is executed (YAML is
read with a ``SafeLoader``); a key given twice is an error, not the last one silently."""

from __future__ import annotations

import functools
import json
import os
from collections.abc import Hashable
from pathlib import Path
from typing import Any

__all__ = ["read_mapping"]


class _DuplicateKey(ValueError):
    pass


def _unique_pairs(pairs: list[tuple[str, Any]]) -> dict[str, Any]:
    """JSON objects without a key given twice (``json`` would keep the last one without a word)."""
    seen: dict[str, Any] = {}
    for key, value in pairs:
        if key in seen:
            raise _DuplicateKey(f"key {key!r} given twice in one object")
        seen[key] = value
    return seen


@functools.cache
def _unique_key_loader() -> type:
    """``yaml.SafeLoader`` that refuses a key given twice in one mapping, which ``safe_load`` resolves silently
    to the last one: a config with ``height: 96`` and, further down, ``height: 128`` is a mistake to name."""
    import yaml

    class UniqueKeyLoader(yaml.SafeLoader):
        def construct_mapping(self, node, deep=False):
            keys = set()
            for key_node, _ in node.value:
                if key_node.tag == "tag:yaml.org,2002:merge":  # `<<:` merges; an own key may override those
                    continue
                key = self.construct_object(key_node, deep=deep)
                if not isinstance(key, Hashable):  # SafeLoader's own error names an unhashable key
                    break
                if key in keys:
                    raise yaml.constructor.ConstructorError(
                        None, None, f"key {key!r} given twice in one mapping", key_node.start_mark
                    )
                keys.add(key)
            return super().construct_mapping(node, deep=deep)

    return UniqueKeyLoader


def read_mapping(path: str | os.PathLike, what: str, allow_empty: bool = False) -> dict[str, Any]:
    """``path`` (``.json``: JSON, anything else: YAML) -> its top-level mapping.

    Errors: ``FileNotFoundError("<what> not found: <path>")``; ``ValueError("<path>: not valid YAML|JSON:
    <reason>")``; ``ValueError("<path>: <what> must be a mapping of keys, got <type>")``. With
    ``allow_empty`` an empty YAML file reads as ``{}``.
    """
    import yaml

    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"{what} not found: {path}")
    is_json = path.suffix.lower() == ".json"
    try:
        text = path.read_text()
        tree = json.loads(text, object_pairs_hook=_unique_pairs) if is_json else yaml.load(text, _unique_key_loader())
    except (json.JSONDecodeError, yaml.YAMLError, UnicodeDecodeError, _DuplicateKey) as exc:
        reason = " ".join(str(exc).split())
        raise ValueError(f"{path}: not valid {'JSON' if is_json else 'YAML'}: {reason}") from None
    if tree is None and allow_empty and not is_json:
        return {}
    if not isinstance(tree, dict):
        raise ValueError(f"{path}: {what} must be a mapping of keys, got {type(tree).__name__}")
    return tree
