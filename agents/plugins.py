"""The one registry of pluggable sources: which implementation serves ``source: {type: X}`` of an agent.

An agent owns the interface of its source (``FrameSource`` of the vision agent, ``AudioSource`` of the acoustic
agent, the robot's ``RobotIO``: drive base and senses) and its own built-in types (a video file, a camera, a sound
card, ...). Any other ``type`` is looked up here and imported only when a config asks for it, so that an agent
module never imports the simulator: ``import agents.robot.main`` loads no part of ``agents.sim``, and a real
deployment never carries the simulator's world model in its main loop::

    source:            # in an agent's config file
      type: sim        # -> PLUGINS[("vision", "sim")] -> agents.sim.vision_source:PLUGIN
      scenario: one_intruder
      ...

A plugin is an object with ``config_model`` (a pydantic model validating the whole ``source:`` mapping,
``type`` included) and the agent-specific factory methods that the agent's interface module documents.
"""

from __future__ import annotations

import importlib
from typing import Any

from pydantic import BaseModel, ConfigDict, ValidationError

#: (agent kind, source type) -> "module:attribute" of the plugin object, imported on first use.
PLUGINS: dict[tuple[str, str], str] = {
    ("vision", "sim"): "agents.sim.vision_source:PLUGIN",
    ("acoustic", "sim"): "agents.sim.audio_source:PLUGIN",
    ("robot", "sim"): "agents.sim.robot_io:PLUGIN",
}


class PluginError(ValueError):
    """A ``source:`` section no plugin serves, or that its plugin refuses; the message names the field."""


class PluginSourceConfig(BaseModel):
    """The ``source:`` section of a type the agent does not know itself: validated by its plugin
    (:func:`resolve`); here only ``type`` is checked, every other field is kept for the plugin."""

    model_config = ConfigDict(extra="allow")

    type: str

    def fields(self) -> dict[str, Any]:
        """The whole section as a plain mapping (``type`` included)."""
        return {"type": self.type, **(self.model_extra or {})}


def resolve(kind: str, source: PluginSourceConfig) -> tuple[Any, BaseModel]:
    """The plugin serving ``source.type`` for agent ``kind`` and the section validated by its ``config_model``.

    Raises :class:`PluginError` naming the field: ``source.type`` when no plugin serves it (the known types
    are listed), ``source.<field>`` when the plugin's model refuses a field."""
    target = PLUGINS.get((kind, source.type))
    if target is None:
        known = sorted(t for k, t in PLUGINS if k == kind)
        raise PluginError(f"source.type: {kind} agents have no source {source.type!r} (plugins: {', '.join(known)})")
    module, _, attr = target.partition(":")
    try:
        plugin = getattr(importlib.import_module(module), attr)
    except (ImportError, AttributeError) as exc:
        raise PluginError(f"source.type: {source.type!r}: its plugin {target} cannot be loaded: {exc}") from exc
    try:
        cfg = plugin.config_model.model_validate(source.fields())
    except ValidationError as exc:
        err = exc.errors()[0]
        where = ".".join(str(p) for p in ("source", *err["loc"]))
        raise PluginError(f"{where}: {err['msg']}") from exc
    return plugin, cfg
