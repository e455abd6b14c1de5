"""The one YAML loader of every file the project reads (no ROS import).

`load_yaml` is PyYAML's safe loader with three guards:

- a key given twice in one mapping is refused, the key and its line named (PyYAML
  would keep the last one silently);
- the document is composed first and its size counted with every alias expanded
  (an alias of a mapping counts all the mapping's nodes again); more than
  ``MAX_NODES`` nodes, or an alias inside the node it names, is refused before any
  Python object is built, so a "billion laughs" document is refused in milliseconds;
- its errors (`YamlFileError`, a ValueError) name the file, the problem and the line,
  never the file's text (PyYAML's messages quote a snippet of it).

Readers then take the keys they know and drop the rest (a record never keeps and
writes back a mapping it has not checked).
"""

from __future__ import annotations

from typing import Any

import yaml
from yaml.constructor import SafeConstructor
from yaml.nodes import MappingNode, Node, ScalarNode, SequenceNode

from xyt_core.records.text import bounded, bounded_path

__all__ = ["MAX_NODES", "YamlFileError", "load_yaml"]

#: Most nodes (scalars, sequences, mappings; aliases expanded) in one document read.
MAX_NODES = 200_000
_MERGE = "tag:yaml.org,2002:merge"


class YamlFileError(ValueError):
    """A YAML file is refused: not YAML, a duplicate key, too many nodes (names the file)."""


def _key_text(value: Any) -> str:
    return bounded(repr(value), 40)


class _Loader(yaml.SafeLoader):
    """SafeLoader that refuses a duplicate key in a mapping."""

    def construct_mapping(self, node: MappingNode, deep: bool = False) -> dict[Any, Any]:
        if isinstance(node, MappingNode):
            seen: set[Any] = set()
            for key_node, _ in node.value:
                if key_node.tag == _MERGE:
                    continue
                key = self.construct_object(key_node, deep=True)
                try:
                    duplicate = key in seen
                    seen.add(key)
                except TypeError:
                    continue  # unhashable: the constructor below refuses it
                if duplicate:
                    raise _Duplicate(key, key_node)
        return SafeConstructor.construct_mapping(self, node, deep=deep)


class _Duplicate(Exception):  # noqa: N818 - internal signal, turned into YamlFileError
    def __init__(self, key: Any, node: Node) -> None:
        super().__init__(key)
        self.key, self.node = key, node


def _expanded_size(root: Node, limit: int) -> int:
    """Nodes of the document with aliases expanded (stops counting past `limit`)."""
    sizes: dict[int, int] = {}
    active: set[int] = set()

    def size(node: Node) -> int:
        key = id(node)
        if key in sizes:
            return sizes[key]
        if key in active:
            raise _Recursive(node)
        active.add(key)
        total = 1
        if isinstance(node, SequenceNode):
            for child in node.value:
                total += size(child)
                if total > limit:
                    break
        elif isinstance(node, MappingNode):
            for k, v in node.value:
                total += size(k) + size(v)
                if total > limit:
                    break
        elif not isinstance(node, ScalarNode):  # pragma: no cover - PyYAML has three kinds
            raise TypeError(type(node).__name__)
        active.discard(key)
        sizes[key] = min(total, limit + 1)
        return sizes[key]

    return size(root)


class _Recursive(Exception):  # noqa: N818 - internal signal
    def __init__(self, node: Node) -> None:
        super().__init__()
        self.node = node


def _line(node: Node | None) -> str:
    mark = getattr(node, "start_mark", None)
    return f" at line {mark.line + 1}" if mark is not None else ""


def load_yaml(text: str | bytes, where: object, *, max_nodes: int = MAX_NODES) -> Any:
    """The document of `text` (read from `where`, named in errors); see the module doc.

    Raises YamlFileError only. An empty document is None.
    """
    name = bounded_path(where)
    try:
        loader = _Loader(text)
    except yaml.YAMLError as exc:  # the reader: a character YAML does not allow
        at = f" at position {exc.position}" if isinstance(exc, yaml.reader.ReaderError) else ""
        raise YamlFileError(
            bounded(f"{name}: not valid YAML (a disallowed character{at})")
        ) from None
    try:
        try:
            node = loader.get_single_node()
        except yaml.MarkedYAMLError as exc:
            mark = exc.problem_mark
            at = f" at line {mark.line + 1}, column {mark.column + 1}" if mark is not None else ""
            raise YamlFileError(bounded(f"{name}: not valid YAML{at}")) from None
        if node is None:
            return None
        try:
            count = _expanded_size(node, max_nodes)
        except _Recursive as exc:
            raise YamlFileError(
                bounded(f"{name}: an alias{_line(exc.node)} refers to itself: refused")
            ) from None
        except RecursionError:
            raise YamlFileError(bounded(f"{name}: nested too deeply")) from None
        if count > max_nodes:
            raise YamlFileError(
                bounded(
                    f"{name}: more than {max_nodes} nodes with its aliases expanded "
                    f"(MAX_NODES): refused"
                )
            )
        try:
            return loader.construct_document(node)
        except _Duplicate as exc:
            raise YamlFileError(
                bounded(f"{name}: key {_key_text(exc.key)} given twice{_line(exc.node)}: refused")
            ) from None
        except yaml.MarkedYAMLError as exc:
            mark = exc.problem_mark
            at = f" at line {mark.line + 1}" if mark is not None else ""
            raise YamlFileError(
                bounded(f"{name}: not valid YAML{at} (a key, value or tag cannot be built)")
            ) from None
        except RecursionError:
            raise YamlFileError(bounded(f"{name}: nested too deeply")) from None
    except YamlFileError:
        raise
    except yaml.reader.ReaderError as exc:
        raise YamlFileError(
            bounded(f"{name}: not valid YAML (a disallowed character at position {exc.position})")
        ) from None
    except yaml.YAMLError:
        raise YamlFileError(bounded(f"{name}: not valid YAML")) from None
    except (ValueError, TypeError, OverflowError):  # the constructors' own (dates, numbers)
        raise YamlFileError(bounded(f"{name}: a value cannot be read as YAML")) from None
    finally:
        loader.dispose()
