"""Configuration: pydantic models with working defaults, loaded from YAML.

Each subsystem defines its own ``BaseConfig`` subclass next to its code. A
YAML file in ``configs/`` may override any subset of fields; CLI ``--set
key.sub=value`` overrides win over the file. Every run writes the config it
used next to its outputs (:func:`save_config`). Errors name the file, the
line and the field.
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any, TypeVar

import pydantic
import yaml

from minequad.errors import UserError

C = TypeVar("C", bound="BaseConfig")


class BaseConfig(pydantic.BaseModel):
    """Base of every config: unknown keys are errors, values are validated on assignment."""

    model_config = pydantic.ConfigDict(extra="forbid", validate_assignment=True, frozen=False)


def yaml_line(text: str, loc: tuple[Any, ...]) -> int | None:
    """1-based line of the YAML node at key/index path ``loc``, or None."""
    try:
        node = yaml.compose(text)
    except yaml.YAMLError:
        return None
    line = None
    for key in loc:
        if isinstance(node, yaml.MappingNode):
            for k, v in node.value:
                if k.value == str(key):
                    line, node = k.start_mark.line + 1, v
                    break
            else:
                return line
        elif isinstance(node, yaml.SequenceNode) and isinstance(key, int) and key < len(node.value):
            node = node.value[key]
            line = node.start_mark.line + 1
        else:
            return line
    return line


def read_yaml(path: Path) -> tuple[Any, str]:
    """Parse a YAML file; a syntax error becomes a UserError with its line."""
    path = Path(path)
    try:
        data = path.read_bytes()
    except OSError as e:
        raise UserError(f"{path}: cannot read: {e.strerror}") from None
    try:
        text = data.decode("utf-8-sig")  # YAML is UTF-8; an editor's byte-order mark is harmless
    except UnicodeDecodeError as e:
        line = data[:e.start].count(b"\n") + 1
        raise UserError(f"{path}:{line}: not UTF-8 text (byte 0x{data[e.start]:02x}); save it as UTF-8") \
            from None
    try:
        return yaml.safe_load(text), text
    except yaml.YAMLError as e:
        mark = getattr(e, "problem_mark", None)
        line = f":{mark.line + 1}" if mark is not None else ""
        problem = getattr(e, "problem", None) or str(e)
        raise UserError(f"{path}{line}: invalid YAML: {problem}") from None


def validation_error(path: Path | str, text: str | None, err: pydantic.ValidationError) -> UserError:
    """Turn the first pydantic error into one line naming file, line and field."""
    first = err.errors()[0]
    loc = tuple(first["loc"])
    field = ".".join(str(p) for p in loc) or "(top level)"
    line = yaml_line(text, loc) if text else None
    where = f"{path}:{line}" if line else f"{path}"
    return UserError(f"{where}: {field}: {first['msg']}")


def parse_override(item: str) -> tuple[list[str], Any]:
    if "=" not in item:
        raise UserError(f"--set {item!r}: expected key.path=value")
    key, raw = item.split("=", 1)
    if not key.strip():
        raise UserError(f"--set {item!r}: empty key")
    try:
        value = yaml.safe_load(raw)
    except yaml.YAMLError:
        value = raw
    return key.strip().split("."), value


def parse_floats(text: str, n: int, flag: str, names: str = "") -> tuple[float, ...]:
    """A CLI vector such as ``--twist 0.5,0,0``: ``n`` finite comma-separated numbers, or a UserError."""
    try:
        vals = tuple(float(p) for p in text.split(","))
    except ValueError:
        vals = ()
    if len(vals) != n or not all(math.isfinite(v) for v in vals):
        hint = f" ({names})" if names else ""
        raise UserError(f"{flag} {text!r}: expected {n} comma-separated numbers{hint}")
    return vals


def _merge(base: dict[str, Any], top: dict[str, Any]) -> dict[str, Any]:
    """``top`` laid over ``base``: mappings merge key by key, anything else is replaced."""
    out = dict(base)
    for k, v in top.items():
        out[k] = _merge(out[k], v) if isinstance(v, dict) and isinstance(out.get(k), dict) else v
    return out


def _section_model(cls: type[pydantic.BaseModel], section: tuple[str, ...]) -> type[pydantic.BaseModel]:
    for key in section:
        cls = cls.model_fields[key].annotation  # type: ignore[assignment]
    return cls


def load_layers(cls: type[C], layers: list[tuple[Path, tuple[str, ...]]],
                overrides: list[str] | None = None) -> C:
    """Defaults, then each YAML file of ``layers`` laid into its section (``()``: the whole tree),
    then ``key=value`` overrides.

    An error is blamed on what caused it: the file (with its line) or the ``--set`` item.
    """
    data: dict[str, Any] = {}
    for path, section in layers:
        raw, text = read_yaml(Path(path))
        if raw is None:
            raw = {}
        if not isinstance(raw, dict):
            raise UserError(f"{path}: expected a mapping of settings at top level")
        try:
            _section_model(cls, section).model_validate(raw)
        except pydantic.ValidationError as e:
            raise validation_error(path, text, e) from None
        for key in reversed(section):
            raw = {key: raw}
        data = _merge(data, raw)
    items = list(overrides or [])
    for item in items:
        keys, value = parse_override(item)
        d = data
        for k in keys[:-1]:
            d = d.setdefault(k, {})
            if not isinstance(d, dict):
                raise UserError(f"--set {item!r}: {k} is not a section")
        d[keys[-1]] = value
    try:
        return cls.model_validate(data)
    except pydantic.ValidationError as e:
        loc = ".".join(str(p) for p in e.errors()[0]["loc"])
        culprit = next((it for it in items if loc.startswith(it.split("=", 1)[0].strip())), None)
        err = validation_error("--set", None, e)
        raise UserError(f"--set {culprit!r}: {str(err).removeprefix('--set: ')}" if culprit else str(err)) \
            from None


def load_config(cls: type[C], path: Path | None = None, overrides: list[str] | None = None) -> C:
    """Defaults, then the YAML file (if any), then ``key=value`` overrides (see :func:`load_layers`)."""
    return load_layers(cls, [] if path is None else [(Path(path), ())], overrides)


def save_config(cfg: pydantic.BaseModel, out_dir: Path, name: str = "config.yaml",
                extra: dict[str, pydantic.BaseModel] | None = None) -> Path:
    """Write the config a run used next to its outputs, every field; ``extra`` sections (e.g. the
    hardware backend's device config beside a run config) are added at the end."""
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    data = cfg.model_dump(mode="json")
    data.update({k: v.model_dump(mode="json") for k, v in (extra or {}).items()})
    p = out_dir / name
    p.write_text(yaml.safe_dump(data, sort_keys=False))
    return p
