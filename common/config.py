"""Validated configuration files (YAML or TOML) for every DPS process.

A process config may name the site's shared file (``site_file: site.yaml``, :mod:`common.site_file`): its site,
router endpoints, NTP servers and PKI fill what the process config does not say itself.

Each process has one pydantic model (``extra="forbid"``, units in field names, bounds). A broken file fails at
start with :class:`ConfigError` naming the file, the field and the reason.
"""

from __future__ import annotations

import tomllib
from pathlib import Path
from typing import Any, TypeVar

import yaml
from pydantic import BaseModel, ValidationError

from common.site_file import SITE_FILE_KEY, SiteFileError, apply_site_file

M = TypeVar("M", bound=BaseModel)


class ConfigError(Exception):
    """A configuration file that cannot be used. The message names file, field and reason."""

    def __init__(self, path: str, problems: list[tuple[str, str]]):
        self.path = path
        self.problems = problems
        lines = [f"{path}: field '{f}': {why}" if f else f"{path}: {why}" for f, why in problems]
        super().__init__("invalid config\n  " + "\n  ".join(lines))


def read_mapping(path: str | Path) -> dict[str, Any]:
    """Parse a YAML (.yaml/.yml/.json) or TOML (.toml) file into a dict; errors name the file."""
    p = Path(path)
    try:
        text = p.read_text(encoding="utf-8")
    except OSError as e:
        raise ConfigError(str(p), [("", f"cannot read file ({e.strerror})")]) from None
    try:
        data = tomllib.loads(text) if p.suffix == ".toml" else yaml.safe_load(text)
    except (yaml.YAMLError, tomllib.TOMLDecodeError) as e:
        raise ConfigError(str(p), [("", f"not valid {'TOML' if p.suffix == '.toml' else 'YAML'}: {e}")]) from None
    if data is None:
        data = {}
    if not isinstance(data, dict):
        raise ConfigError(str(p), [("", f"top level must be a mapping, got {type(data).__name__}")])
    if SITE_FILE_KEY in data:  # the site's shared part (common/site_file.py), under this file's own keys
        try:
            data = apply_site_file(data, p, read_mapping)
        except SiteFileError as e:
            raise ConfigError(str(p), [(e.field, e.why)]) from None
    return data


def validate(data: dict[str, Any], model: type[M], source: str = "<config>") -> M:
    """Build ``model`` from ``data``; pydantic errors become a :class:`ConfigError` naming each field."""
    try:
        return model.model_validate(data)
    except ValidationError as e:
        problems = [(".".join(str(x) for x in err["loc"]), err["msg"]) for err in e.errors()]
        raise ConfigError(source, problems) from None


def load_config(path: str | Path | None, model: type[M], overrides: dict[str, Any] | None = None) -> M:
    """Load and validate a config file (``None``: defaults only), with optional top-level overrides."""
    data = read_mapping(path) if path is not None else {}
    if overrides:
        data = {**data, **overrides}
    return validate(data, model, str(path) if path is not None else "<defaults>")


def dump_config(cfg: BaseModel, path: str | Path) -> None:
    """Write a config model as YAML (round-trips through :func:`load_config`)."""
    Path(path).write_text(yaml.safe_dump(cfg.model_dump(mode="json"), sort_keys=False), encoding="utf-8")
