"""The one bounded YAML loader of the package (design and C-arm files).

``yaml.safe_load`` builds any object graph a file describes: 315 bytes of nested aliases
describe 387 million nodes (``test/data/fuzz/design_alias_bomb.yaml``), a deep nesting
overflows the parser's recursion, and a repeated key silently replaces the first. This
loader first walks the file's event stream (the parser builds nothing), counting the
nesting depth and the node count *with every alias expanded*, and stops at the limits of
:data:`~stent_instantiation.io.limits.LIMITS` (``yaml.depth``, ``yaml.nodes``); only then
is the document built, refusing duplicate mapping keys (key and both lines named) and
integer literals of more than ``yaml.integer_digits`` digits. The file is read with
:func:`~stent_instantiation.io.text_file.read_text` (``yaml.file_bytes``, UTF-8).

Every error is the caller's error type (``DesignError``, ``CArmError``), one line,
starting with the file name; limit errors are also
:class:`~stent_instantiation.errors.LimitError`.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import yaml

from stent_instantiation.errors import StentInstantiationError
from stent_instantiation.io.limits import LIMITS, limit_error
from stent_instantiation.io.messages import one_line, quote, source_name
from stent_instantiation.io.text_file import read_text

#: The libyaml loader where PyYAML was built with it (fast), else the pure-Python one.
_BaseLoader: type = getattr(yaml, "CSafeLoader", yaml.SafeLoader)

_MAX_DEPTH = int(LIMITS["yaml.depth"].high)
_MAX_NODES = int(LIMITS["yaml.nodes"].high)
_MAX_INT_DIGITS = int(LIMITS["yaml.integer_digits"].high)
_MERGE_TAG = "tag:yaml.org,2002:merge"


class _RefusedError(Exception):
    """A document this loader refuses (internal; turned into the caller's error type).

    Attributes:
        message: what is wrong, one line, without the file name.
        limit: whether a limit was exceeded (the error is then also a LimitError).
    """

    def __init__(self, message: str, limit: bool = False) -> None:
        super().__init__(message)
        self.message = message
        self.limit = limit


def _line(mark: Any) -> str:
    return f"line {mark.line + 1}" if mark is not None else "somewhere"


class _BoundedLoader(_BaseLoader):  # type: ignore[misc, valid-type]
    """The safe loader, refusing duplicate keys and overlong integer literals."""

    def construct_mapping(self, node: yaml.MappingNode, deep: bool = False) -> dict:
        """The mapping of ``node``; a key given twice (merges aside) is refused."""
        if isinstance(node, yaml.MappingNode):
            seen: dict[Any, Any] = {}
            for key_node, _ in node.value:
                if key_node.tag == _MERGE_TAG:
                    continue
                key = self.construct_object(key_node, deep=True)
                try:
                    first = seen.setdefault(key, key_node.start_mark)
                except TypeError:
                    continue  # unhashable: the base class says so
                if first is not key_node.start_mark:
                    raise _RefusedError(
                        f"{_line(key_node.start_mark)}: duplicate key {quote(key)} "
                        f"(first given on {_line(first)})"
                    )
        return super().construct_mapping(node, deep=deep)

    def construct_yaml_int(self, node: yaml.ScalarNode) -> int:
        """An integer scalar; refused before conversion when its literal is too long."""
        value = self.construct_scalar(node)
        if sum(c.isalnum() for c in value) > _MAX_INT_DIGITS:
            raise _RefusedError(
                f"{_line(node.start_mark)}: integer literal of {len(value)} characters is "
                f"longer than the limit of {_MAX_INT_DIGITS} digits",
                limit=True,
            )
        return super().construct_yaml_int(node)


_BoundedLoader.add_constructor("tag:yaml.org,2002:int", _BoundedLoader.construct_yaml_int)


def _check_structure(text: str) -> None:
    """Walk the event stream: nesting depth and expanded node count within the limits.

    An alias counts as many nodes as its anchor's whole subtree, so the count is what a
    consumer walking the built document would visit. Nothing is built.

    Raises:
        _RefusedError: too deep or too many nodes (limit), or a YAML syntax error (raised by
            the parser as ``yaml.YAMLError``, left to the caller).
    """
    loader = _BaseLoader(text)
    try:
        total = 0
        stack: list[tuple[int, str | None, Any]] = []  # (total at start, anchor, mark)
        sizes: dict[str, int] = {}
        while loader.check_event():
            event = loader.get_event()
            if isinstance(event, yaml.AliasEvent):
                total += sizes.get(event.anchor, 1)
            elif isinstance(event, yaml.ScalarEvent):
                total += 1
                if event.anchor is not None:
                    sizes[event.anchor] = 1
            elif isinstance(event, (yaml.SequenceStartEvent, yaml.MappingStartEvent)):
                stack.append((total, event.anchor, event.start_mark))
                total += 1
                if len(stack) > _MAX_DEPTH:
                    raise _RefusedError(
                        f"{_line(event.start_mark)}: nested deeper than the limit of "
                        f"{_MAX_DEPTH} levels",
                        limit=True,
                    )
            elif isinstance(event, (yaml.SequenceEndEvent, yaml.MappingEndEvent)):
                start, anchor, _ = stack.pop()
                if anchor is not None:
                    sizes[anchor] = total - start
            else:
                continue
            if total > _MAX_NODES:
                outer = stack[1:2] or stack[:1]  # the top-level value being read
                inside = f" (in the collection from {_line(outer[0][2])})" if outer else ""
                raise _RefusedError(
                    f"{_line(event.start_mark)}{inside}: more than the limit of {_MAX_NODES} "
                    "nodes, aliases expanded (too long a list, or an alias bomb)",
                    limit=True,
                )
    finally:
        loader.dispose()


def _yaml_problem(exc: yaml.YAMLError) -> str:
    """A PyYAML error as one line: ``line L, column C: problem (context)``."""
    if isinstance(exc, yaml.MarkedYAMLError):
        mark = exc.problem_mark or exc.context_mark
        where = f"line {mark.line + 1}, column {mark.column + 1}: " if mark is not None else ""
        problem = exc.problem or "invalid"
        context = f" ({exc.context})" if exc.context else ""
        return one_line(f"{where}{problem}{context}", 200)
    if isinstance(exc, yaml.reader.ReaderError):
        return f"character {exc.position + 1}: unacceptable character #x{exc.character:04x}"
    return one_line(str(exc), 200)


def loads_yaml(text: str, source: str, error: type[StentInstantiationError]) -> Any:
    """The YAML document of ``text``, bounded as the module docstring says.

    Args:
        text: the YAML text (one document).
        source: what to call it in messages (its file name).
        error: the error type to raise.

    Returns:
        The document (None for an empty one).

    Raises:
        error: not valid YAML, or a duplicate key; a LimitError (also ``error``) when
            nested too deep, too many nodes, or an overlong integer.
    """
    name = source_name(source)
    try:
        _check_structure(text)
        loader = _BoundedLoader(text)
        try:
            return loader.get_single_data()
        finally:
            loader.dispose()
    except _RefusedError as exc:
        kind = limit_error(error) if exc.limit else error
        raise kind(f"{name}: {exc.message}") from None
    except yaml.YAMLError as exc:
        problem = _yaml_problem(exc)
        if "maximum nesting depth" in problem:  # libyaml's own bound (1000), met first
            raise limit_error(error)(
                f"{name}: nested deeper than the limit of {_MAX_DEPTH} levels ({problem})"
            ) from None
        raise error(f"{name}: not valid YAML: {problem}") from None
    except (ValueError, TypeError, OverflowError) as exc:  # a constructor's (2001-13-45)
        raise error(f"{name}: not valid YAML: {one_line(str(exc), 200)}") from None


def read_yaml(path: str | Path, error: type[StentInstantiationError], what: str) -> Any:
    """The parsed YAML document of ``path`` (:func:`loads_yaml` of its bounded text).

    Raises:
        error: the file cannot be read, is not UTF-8 text, not valid YAML, or empty; the
            message starts with the path and says which kind of file (``what``) it is;
            a LimitError (also ``error``) over a limit (size, depth, nodes).
    """
    text = read_text(path, error, what, int(LIMITS["yaml.file_bytes"].high))
    data = loads_yaml(text, str(path), error)
    if data is None:
        raise error(f"{source_name(path)}: the {what} file is empty")
    return data
