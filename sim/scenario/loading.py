"""Reading scenario files: YAML within limits, ``--set`` overrides, validation errors as
one-line `InputError`s, derived specs (`updated`) and `load_scenario`."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import yaml
from pydantic import BaseModel, ValidationError

from sim.errors import InputError
from sim.scenario.files import check_files
from sim.scenario.spec import ScenarioSpec

# A scenario is a few hundred lines. These bound what a broken or hostile file can ask of
# the YAML parser before anything is built: a "billion laughs" of nested aliases is a few
# hundred bytes that expand to billions of nodes (which the overrides' copy and the
# validation would walk), and libyaml's composer recurses (100000 nested brackets crash
# the interpreter). Checked on the parser's event stream, before any node is built.
MAX_SCENARIO_BYTES = 4 * 2**20  # 10000 placed rocks plus 10000 placed craters: about 1 MB
MAX_YAML_ALIASES = 100
MAX_YAML_NODES = 250_000  # after alias expansion; both placed lists full: about 160000
MAX_YAML_DEPTH = 32  # the schema nests 4 deep
_LOADER = getattr(yaml, "CSafeLoader", yaml.SafeLoader)  # libyaml when there is one


def _check_yaml_size(text: str, source: str) -> None:
    """Refuse YAML past the limits above, counting on the event stream (iterative)."""
    anchors: dict[str, int] = {}  # anchor -> expanded node count
    open_at: list[tuple[str | None, int]] = []  # open collections: (anchor, count at start)
    total = aliases = 0
    for event in yaml.parse(text, Loader=_LOADER):
        line = event.start_mark.line + 1
        if isinstance(event, yaml.AliasEvent):
            aliases += 1
            if aliases > MAX_YAML_ALIASES:
                raise InputError(source, "", f"more than {MAX_YAML_ALIASES} YAML aliases", line)
            total += anchors.get(event.anchor, 1)
        elif isinstance(event, yaml.ScalarEvent):
            total += 1
            if event.anchor:
                anchors[event.anchor] = 1
        elif isinstance(event, yaml.CollectionStartEvent):
            open_at.append((event.anchor, total))
            total += 1
            if len(open_at) > MAX_YAML_DEPTH:
                raise InputError(source, "", f"YAML nested deeper than {MAX_YAML_DEPTH}", line)
        elif isinstance(event, yaml.CollectionEndEvent):
            anchor, start = open_at.pop()
            if anchor:
                anchors[anchor] = total - start
        if total > MAX_YAML_NODES:
            raise InputError(
                source, "", f"YAML expands to more than {MAX_YAML_NODES} nodes (aliases)", line
            )


def _parse_yaml(text: str, source: str) -> tuple[Any, yaml.Node | None]:
    """The data and the node tree of one YAML document, within the limits above.

    Raises:
        InputError: a syntax error (with its line) or a document past the limits.
    """
    try:
        _check_yaml_size(text, source)
        loader = _LOADER(text)
        try:
            node = loader.get_single_node()
            data = None if node is None else loader.construct_document(node)
        finally:
            loader.dispose()
    except yaml.YAMLError as e:
        mark = getattr(e, "problem_mark", None)
        line = mark.line + 1 if mark is not None else None
        problem = getattr(e, "problem", None) or str(e)
        raise InputError(source, "", f"YAML syntax error: {problem}", line) from None
    return data, node


def _line_index(root: yaml.Node | None) -> dict[tuple, int]:
    """Map key paths to 1-based line numbers, from the YAML node tree."""
    index: dict[tuple, int] = {}

    def walk(node, path):
        if isinstance(node, yaml.MappingNode):
            for k, v in node.value:
                p = (*path, k.value)
                index[p] = k.start_mark.line + 1
                walk(v, p)
        elif isinstance(node, yaml.SequenceNode):
            for i, v in enumerate(node.value):
                p = (*path, i)
                index[p] = v.start_mark.line + 1
                walk(v, p)

    walk(root, ())
    return index


def _copy(data: Any) -> Any:
    """A deep copy of plain YAML data that shares nothing (aliases become copies)."""
    if isinstance(data, dict):
        return {k: _copy(v) for k, v in data.items()}
    if isinstance(data, list):
        return [_copy(v) for v in data]
    return data


def _parse_override(item: str) -> tuple[list[str], Any]:
    if "=" not in item:
        raise InputError("--set", item, "expected dotted.key=value")
    key, raw = item.split("=", 1)
    parts = key.strip().split(".")
    if not all(parts):
        raise InputError("--set", key, "empty key")
    try:
        value = _parse_yaml(raw, "--set")[0] if raw.strip() else raw
    except InputError as e:
        raise InputError("--set", key, f"bad value: {e.message}") from None
    return parts, value


def apply_overrides(data: dict, overrides: list[str] | tuple[str, ...]) -> tuple[dict, dict]:
    """Apply ``dotted.key=value`` overrides to a raw scenario mapping (values parsed as YAML).

    Returns the new mapping and a map from key path to the override string, so that a
    validation error on an overridden key can name ``--set`` as its source.
    """
    data = _copy(data)
    sources = {}
    for item in overrides:
        parts, value = _parse_override(item)
        node = data
        for i, p in enumerate(parts[:-1]):
            nxt = node.get(p) if isinstance(node, dict) else None
            if nxt is None:
                nxt = {}
                node[p] = nxt
            elif not isinstance(nxt, dict):
                raise InputError("--set", ".".join(parts[: i + 1]), "is not a section")
            node = nxt
        node[parts[-1]] = value
        sources[tuple(parts)] = item
    return data, sources


def _validation_error(e: ValidationError, file: str, lines: dict, sources: dict) -> InputError:
    """The first validation error as an InputError.

    ``sources`` maps key paths to the pseudo-source that set them (``--set``, ``--seed``):
    an error on such a key names that source instead of ``file``.
    """
    err = e.errors()[0]
    loc = tuple(x for x in err["loc"] if not (isinstance(x, str) and x.startswith("function-")))
    key = ".".join(str(x) for x in loc)
    msg = err["msg"].removeprefix("Value error, ")
    if err["type"] == "extra_forbidden":
        msg = "unknown key"
    for n in range(len(loc), 0, -1):
        if loc[:n] in sources:
            return InputError(sources[loc[:n]], key, msg)
    line = None
    for n in range(len(loc), 0, -1):
        if loc[:n] in lines:
            line = lines[loc[:n]]
            break
    return InputError(file, key, msg, line)


def _merge(base: Any, updates: Any) -> Any:
    """``updates`` deep-merged into ``base`` (mappings merge key by key; anything else,
    lists included, replaces). Neither argument is modified."""
    if isinstance(updates, BaseModel):
        updates = updates.model_dump()
    if not isinstance(updates, dict):
        return updates
    out = dict(base) if isinstance(base, dict) else {}
    for k, v in updates.items():
        out[k] = _merge(out.get(k), v)
    return out


def updated(spec: ScenarioSpec, updates: dict, source: str) -> ScenarioSpec:
    """A new, validated spec: ``updates`` (a nested mapping, like a scenario file's)
    deep-merged into ``spec``.

    Unlike ``spec.model_copy(update=...)``, the result is validated, so a derived spec
    obeys the same bounds as a loaded one. ``updated(spec, {"lighting":
    {"sun_azimuth_deg": 90.0}}, "--set")`` changes one key and keeps the rest.

    Args:
        spec: the spec to start from.
        updates: nested mapping of new values (sections as mappings; a list or tuple
            replaces the old one whole; a section set to a mapping where it was null
            starts from that section's defaults).
        source: what the values came from, named in the error (``--seed``, a campaign).

    Raises:
        InputError: (source, dotted key, message) when the result is not a valid spec.
    """
    data = _merge(spec.model_dump(), updates)
    try:
        return ScenarioSpec.model_validate(data)
    except ValidationError as e:
        raise _validation_error(e, source, {}, {}) from None


def load_scenario(path: str | Path | None, overrides=(), seed: int | None = None) -> ScenarioSpec:
    """Load, override, validate and pre-flight check a scenario file.

    Relative paths in the file (``terrain.dem.path``, ``hda.model_path``) are relative
    to the file's folder; given with ``--set`` (or without a file), to the working
    directory. `check_files` runs on the result: the budgets, the DEM and the model.

    Args:
        path: the YAML file, or None for the embedded defaults.
        overrides: ``dotted.key=value`` strings (values parsed as YAML scalars/lists).
        seed: replaces the file's (and any override's) ``seed`` (``lander run --seed``);
            validated like the rest, a bad one reported with ``--seed`` as its source.

    Raises:
        InputError: with file, key path and line, for any bad input.
    """
    file = str(path) if path is not None else "<defaults>"
    data, root = {}, None
    if path is not None:
        p = Path(path)
        if not p.is_file():
            raise InputError(file, "", "no such file")
        try:
            size_bytes = p.stat().st_size
            if size_bytes > MAX_SCENARIO_BYTES:
                raise InputError(
                    file, "", f"{size_bytes} bytes: a scenario is at most {MAX_SCENARIO_BYTES}"
                )
            text = p.read_text(encoding="utf-8")
        except (OSError, UnicodeDecodeError) as e:
            raise InputError(file, "", f"cannot read: {e}") from None
        data, root = _parse_yaml(text, file)
        if data is None:
            data = {}
        if not isinstance(data, dict):
            raise InputError(file, "", "the scenario must be a YAML mapping")
    lines = _line_index(root)
    data, overridden = apply_overrides(data, list(overrides))
    sources = dict.fromkeys(overridden, "--set")
    if seed is not None:
        data["seed"] = seed
        sources[("seed",)] = "--seed"
    try:
        spec = ScenarioSpec.model_validate(data)
    except ValidationError as e:
        raise _validation_error(e, file, lines, sources) from None
    if path is not None:
        spec = _resolve_paths(spec, Path(path).parent, sources, file)
    # Lines of the keys whose value is the file's (not an override's).
    lines = {
        k: v for k, v in lines.items() if not any(k[: n + 1] in sources for n in range(len(k)))
    }
    check_files(spec, file, lines)
    return spec


# Keys that hold file paths (resolved by `load_scenario`).
PATH_KEYS = (("terrain", "dem", "path"), ("hda", "model_path"))


def _resolve_paths(spec: ScenarioSpec, folder: Path, sources: dict, file: str) -> ScenarioSpec:
    """Relative paths written in the scenario file joined to its folder (those given with
    ``--set`` stay relative to the working directory)."""
    updates: dict = {}
    for key in PATH_KEYS:
        if any(key[:n] in sources for n in range(1, len(key) + 1)):
            continue
        value: Any = spec
        for part in key:
            value = getattr(value, part, None)
        if value is None or Path(value).is_absolute():
            continue
        node = updates
        for part in key[:-1]:
            node = node.setdefault(part, {})
        node[key[-1]] = str(folder / value)
    return updated(spec, updates, file) if updates else spec
