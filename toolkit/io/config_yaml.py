"""The one YAML loader of every config (stage configs, calibration, mapping, planar features).

Safe (PyYAML's SafeLoader: no Python objects), bounded (a document whose anchors and aliases
would expand to more than `MAX_EXPANDED_NODES` nodes, or that nests deeper than `MAX_DEPTH`, is
refused before anything walks it: a 600-byte alias bomb otherwise costs gigabytes once a
validator copies it), and with one error format:

- ``FILE: line N: <problem>`` for YAML that does not parse or is refused,
- ``FILE: field.sub[2]: <message>`` for a value a pydantic model rejects (`validation_error`).

PyYAML shares an anchored object between its aliases instead of copying it, so the bound is
computed on the composed node graph (each node's expanded size memoised by identity), which
costs time proportional to the document, not to its expansion.
"""

from __future__ import annotations

import os
from pathlib import Path

import yaml
from pydantic import ValidationError

from toolkit.errors import InputError

#: Largest number of nodes a document may expand to (aliases counted as copies).
MAX_EXPANDED_NODES = 200_000
#: Deepest nesting of sequences and mappings accepted.
MAX_DEPTH = 64
#: Largest config file read (bytes); configs are small, a bigger file is not a config.
MAX_BYTES = 16 << 20


def _expanded_size(root: yaml.Node, where: str) -> int:
    """Nodes `root` expands to, aliases counted as full copies; InputError past the bounds."""
    sizes: dict[int, int] = {}
    # Iterative post-order walk (a deep document must not hit Python's recursion limit first).
    stack: list[tuple[yaml.Node, int, bool]] = [(root, 1, False)]
    while stack:
        node, depth, done = stack.pop()
        if id(node) in sizes and not done:
            continue
        if depth > MAX_DEPTH:
            raise InputError(f"{where}: line {node.start_mark.line + 1}: nested deeper than {MAX_DEPTH} levels")
        if isinstance(node, yaml.ScalarNode):
            sizes[id(node)] = 1
            continue
        children = [c for pair in node.value for c in pair] if isinstance(node, yaml.MappingNode) else node.value
        if not done:
            stack.append((node, depth, True))
            stack.extend((c, depth + 1, False) for c in children if id(c) not in sizes)
            continue
        total = 1 + sum(sizes.get(id(c), 1) for c in children)
        if total > MAX_EXPANDED_NODES:
            raise InputError(f"{where}: line {node.start_mark.line + 1}: anchors and aliases expand to more "
                             f"than {MAX_EXPANDED_NODES} values (refused)")
        sizes[id(node)] = total
    return sizes[id(root)]


def parse_yaml(text: str, where: str) -> object:
    """Parse YAML text under the bounds above; `where` names the source in errors."""
    loader = yaml.SafeLoader(text)
    try:
        node = loader.get_single_node()
        if node is None:
            return None
        _expanded_size(node, where)
        return loader.construct_document(node)
    except yaml.YAMLError as exc:
        mark = getattr(exc, "problem_mark", None) or getattr(exc, "context_mark", None)
        line = f"line {mark.line + 1}: " if mark is not None else ""
        problem = getattr(exc, "problem", None) or str(exc).splitlines()[0]
        raise InputError(f"{where}: {line}not valid YAML ({problem})") from None
    except RecursionError:
        raise InputError(f"{where}: nested too deeply") from None
    finally:
        loader.dispose()


def load_yaml(path: str | os.PathLike, what: str = "config") -> object:
    """Read and parse a YAML file (a regular file below `MAX_BYTES`); one-line InputError on any problem."""
    p = Path(path)
    try:
        st = p.stat()
    except FileNotFoundError:
        raise InputError(f"{p}: {what} file not found") from None
    except OSError as exc:
        raise InputError(f"{p}: cannot read the {what} file ({exc.strerror})") from None
    if not p.is_file():
        raise InputError(f"{p}: the {what} file is not a regular file")
    if st.st_size > MAX_BYTES:
        raise InputError(f"{p}: {st.st_size} bytes is too large for a {what} file (limit {MAX_BYTES})")
    try:
        text = p.read_text(encoding="utf-8")
    except UnicodeDecodeError as exc:
        raise InputError(f"{p}: not UTF-8 text (byte {exc.start})") from None
    except OSError as exc:
        raise InputError(f"{p}: cannot read the {what} file ({exc.strerror})") from None
    return parse_yaml(text, str(p))


def load_yaml_mapping(path: str | os.PathLike, what: str = "config") -> dict:
    """`load_yaml` for a file whose top level must be a mapping (an empty file is `{}`)."""
    data = load_yaml(path, what)
    if data is None:
        return {}
    if not isinstance(data, dict):
        raise InputError(f"{path}: expected a mapping of fields at the top level, got {type(data).__name__}")
    return data


def field_path(loc: tuple) -> str:
    """pydantic's error location as ``a.b[2].c``."""
    parts: list[str] = []
    for item in loc:
        if isinstance(item, int) and parts:
            parts[-1] += f"[{item}]"
        elif isinstance(item, int):
            parts.append(f"[{item}]")
        else:
            parts.append(str(item))
    return ".".join(parts) or "(top level)"


def validation_error(exc: ValidationError, source: str, names: dict[str, str] | None = None) -> InputError:
    """The first error of a pydantic ValidationError as ``SOURCE: field.sub: msg`` (one line).

    `names` maps a top-level field to how the user spelled it (e.g. ``{"max_gap_s": "--max-gap-ms"}``
    for a command-line option), so the message names what the user typed.
    """
    err = exc.errors()[0]
    loc = tuple(err.get("loc", ()))
    where = field_path(loc)
    if names:  # the longest dotted prefix the caller has a spelling for
        parts = where.split(".")
        for k in range(len(parts), 0, -1):
            head = ".".join(parts[:k])
            bare, bracket, index = head.partition("[")  # pose[4] -> the option --pose, element 4
            if head in names or bare in names:
                spelled = names[head] if head in names else names[bare] + bracket + index
                where = ".".join([spelled, *parts[k:]])
                break
    msg = str(err.get("msg", "invalid")).removeprefix("Value error, ").splitlines()[0]
    value = err.get("input")
    if not loc:  # a check across fields: its message names them
        return InputError(f"{source}: {msg}")
    if isinstance(value, (int, float, str)) and not isinstance(value, bool) and len(repr(value)) <= 40:
        msg += f" (got {value!r})"
    return InputError(f"{source}: {where}: {msg}")
