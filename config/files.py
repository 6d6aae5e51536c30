"""Reading YAML files and locating the configs shipped with the package."""
from __future__ import annotations

import os
import re
import stat
from pathlib import Path
from typing import Any

from config.schema import ConfigError

#: The folder of the shipped YAML files (``config/`` of the source tree or of the install).
SHIPPED_DIR = Path(__file__).resolve().parent

#: Largest config or trajectory file read [bytes]: the biggest shipped one is a few kB, and a cap
#: keeps a wrong path (a log, /dev/zero) from filling the daemon's memory.
MAX_FILE_BYTES = 1 << 20
#: Most values (scalars, lists, mappings) a file may stand for once YAML aliases are expanded.  A
#: few nested aliases ("billion laughs") stand for billions of values: tiny in memory as parsed,
#: but everything that walks the data (the schema, JSON encoding in scorbotctl) expands them.
#: The biggest legal trajectory (10000 steps) is well under this.
MAX_YAML_VALUES = 200_000


def shipped(relative: str) -> Path:
    """Path of a shipped config file, e.g. ``shipped("arm/scorbot-er4pc.yaml")``."""
    return SHIPPED_DIR / relative


def _not_regular(mode: int) -> str | None:
    """What the file is when it is not a regular file (None when it is)."""
    if stat.S_ISREG(mode):
        return None
    kinds = ((stat.S_ISDIR, "a directory"), (stat.S_ISFIFO, "a FIFO"), (stat.S_ISCHR, "a character device"),
             (stat.S_ISBLK, "a block device"), (stat.S_ISSOCK, "a socket"))
    return next((name for test, name in kinds if test(mode)), "not a regular file")


def _check_file(p: Path, st: os.stat_result) -> None:
    kind = _not_regular(st.st_mode)
    if kind is not None:
        raise ConfigError(str(p), "", None, f"{kind}, not a regular file: name a YAML file")
    if st.st_size > MAX_FILE_BYTES:
        raise ConfigError(str(p), "", None, f"{st.st_size} bytes is more than the limit of {MAX_FILE_BYTES} "
                          "bytes for a config or trajectory file")


def read_file_bytes(path: str | Path) -> bytes:
    """The content of a regular file of at most :data:`MAX_FILE_BYTES` bytes.

    The file is checked before it is opened (opening a device can have effects) and again on the
    open descriptor (it may have been swapped); the open never blocks (a FIFO), and the read stops
    past the cap (the file may grow).

    Raises:
        ConfigError: naming the file: missing or unreadable, not a regular file (FIFO, device,
            directory, socket), or larger than the cap.
    """
    p = Path(path)
    try:
        _check_file(p, os.stat(p))
        fd = os.open(p, os.O_RDONLY | os.O_NONBLOCK | os.O_CLOEXEC)
    except OSError as exc:
        raise ConfigError(str(p), "", None, f"cannot read the file: {exc.strerror or exc}") from exc
    with os.fdopen(fd, "rb") as fh:
        _check_file(p, os.fstat(fh.fileno()))
        try:
            data = fh.read(MAX_FILE_BYTES + 1)
        except OSError as exc:
            raise ConfigError(str(p), "", None, f"cannot read the file: {exc.strerror or exc}") from exc
    if len(data) > MAX_FILE_BYTES:
        raise ConfigError(str(p), "", None, f"more than the limit of {MAX_FILE_BYTES} bytes for a config or "
                          "trajectory file (it grew while read)")
    return data


def _read_text(p: Path) -> str:
    try:
        return read_file_bytes(p).decode("utf-8")
    except UnicodeDecodeError as exc:
        raise ConfigError(str(p), "", None, f"not UTF-8 text: {exc}") from exc


def _strict_loader() -> type:
    """yaml.SafeLoader that refuses a key given twice in one mapping (YAML says keys are unique;
    PyYAML would silently keep the last one: a second ``loop:`` replaced the first)."""
    import yaml

    class StrictLoader(yaml.SafeLoader):
        def construct_mapping(self, node: Any, deep: bool = False) -> dict[Any, Any]:
            if isinstance(node, yaml.MappingNode):
                seen: dict[Any, Any] = {}
                for key_node, _ in node.value:
                    if key_node.tag == "tag:yaml.org,2002:merge":
                        continue              # "<<: *base": keys given here override the merged ones
                    key = self.construct_object(key_node, deep=True)
                    try:
                        first = seen.setdefault(key, key_node)
                    except TypeError:         # an unhashable key: the base class says so
                        continue
                    if first is not key_node:
                        raise yaml.constructor.ConstructorError(
                            None, None, f"duplicate key {key!r} (first given at line {first.start_mark.line + 1}"
                            "; YAML keys must be unique)", key_node.start_mark)
            return super().construct_mapping(node, deep)

    return StrictLoader


def _expanded_size(root: Any) -> int:
    """How many values the node tree stands for with every alias expanded (shared nodes are
    counted once per use; each distinct node is visited once)."""
    import yaml

    sizes: dict[int, int] = {}
    order, stack = [], [root]
    while stack:                              # iterative: a deeply nested file cannot recurse too far
        node = stack.pop()
        if id(node) in sizes:
            continue
        sizes[id(node)] = 0
        order.append(node)
        if isinstance(node, yaml.MappingNode):
            stack.extend(n for pair in node.value for n in pair)
        elif isinstance(node, yaml.SequenceNode):
            stack.extend(node.value)
    for node in reversed(order):              # children before parents (DFS pre-order, reversed)
        children = ([n for pair in node.value for n in pair] if isinstance(node, yaml.MappingNode)
                    else node.value if isinstance(node, yaml.SequenceNode) else [])
        sizes[id(node)] = min(1 + sum(sizes[id(c)] for c in children), MAX_YAML_VALUES + 1)
    return sizes[id(root)]


def parse_yaml(text: str) -> Any:
    """Parse one YAML document strictly: duplicate keys and alias bombs are refused.

    Raises:
        yaml.YAMLError: invalid YAML, a duplicate key (with its line), or more than
            :data:`MAX_YAML_VALUES` values once aliases are expanded.
        ValueError: a scalar the YAML constructors reject (e.g. the date 2024-13-45).
    """
    import yaml

    loader = _strict_loader()(text)
    try:
        node = loader.get_single_node()
        if node is None:
            return None
        if _expanded_size(node) > MAX_YAML_VALUES:
            raise yaml.constructor.ConstructorError(
                None, None, f"the file stands for more than {MAX_YAML_VALUES} values once its aliases "
                "(*name) are expanded: write the values out, or use fewer nested aliases", node.start_mark)
        return loader.construct_document(node)
    finally:
        loader.dispose()


def read_yaml(path: str | Path) -> dict[str, Any]:
    """Parse a YAML file that must hold a mapping at the top (read by :func:`read_file_bytes`,
    parsed by :func:`parse_yaml`).

    Raises:
        ConfigError: the file is missing, unreadable, not a regular file, too large, not valid
            YAML (with the line), has a duplicate key, expands to too many values, or is not a mapping.
    """
    import yaml  # local import: importing config must stay cheap

    p = Path(path)
    text = _read_text(p)
    try:
        data = parse_yaml(text)
    except yaml.YAMLError as exc:
        mark = getattr(exc, "problem_mark", None)
        where = f" at line {mark.line + 1}, column {mark.column + 1}" if mark else ""
        raise ConfigError(str(p), "", None, f"invalid YAML{where}: {getattr(exc, 'problem', exc)}",
                          line=mark.line + 1 if mark else None) from exc
    except ValueError as exc:  # a scalar the YAML constructors reject, e.g. the date 2024-13-45
        raise ConfigError(str(p), "", None, f"invalid YAML value: {exc}") from exc
    if data is None:
        data = {}
    if not isinstance(data, dict):
        raise ConfigError(str(p), "", data, "the file must hold a mapping of keys at the top")
    return data


# --------------------------------------------------------------------------- key -> line

def _key_parts(dotted: str) -> list[str | int]:
    """``"cycle[1].duration_s"`` -> ``["cycle", 1, "duration_s"]``."""
    parts: list[str | int] = []
    for name, index in re.findall(r"([^.\[\]]+)|\[(\d+)\]", dotted):
        parts.append(int(index) if index else name)
    return parts


def key_line(text: str, dotted: str) -> int | None:
    """The 1-based line of key path ``dotted`` in YAML ``text`` (of its deepest part found), or
    None (no such key, or text that does not parse)."""
    import yaml

    try:
        node = yaml.compose(text, Loader=yaml.SafeLoader)
    except yaml.YAMLError:
        return None
    line = None
    for part in _key_parts(dotted):
        if isinstance(node, yaml.MappingNode):
            match = [(k, v) for k, v in node.value if isinstance(k, yaml.ScalarNode) and k.value == str(part)]
            if not match:
                break
            line, node = match[0][0].start_mark.line + 1, match[0][1]
        elif isinstance(node, yaml.SequenceNode) and isinstance(part, int) and part < len(node.value):
            node = node.value[part]
            line = node.start_mark.line + 1
        else:
            break
    return line


def located(exc: ConfigError, source: str | Path | None = None, text: str | None = None) -> ConfigError:
    """``exc`` with the line of its key in the YAML file it names (or in ``source``/``text``,
    when the error came from a copy of the file's content, e.g. a trajectory sent to the
    daemon).  Unchanged when the line is already known or cannot be found."""
    if exc.line is not None and source is None:
        return exc
    path = str(source if source is not None else exc.source)
    if text is None:
        try:
            text = _read_text(Path(path))
        except (ConfigError, OSError, ValueError):
            return exc
    line = key_line(text, exc.key) if exc.key else None
    if line is None and source is None:
        return exc
    return exc.with_source(path, line=line)
