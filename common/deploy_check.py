"""Validate the sample configs in ``deploy/`` against the model of the process they are for.

The model is chosen by the file name's first word (``vision.yaml``, ``vision-cam2.yaml`` -> the vision agent).
"""

from __future__ import annotations

import importlib
from pathlib import Path

from common.config import ConfigError, load_config

#: file-name prefix -> "module:ConfigClass"
MODELS = {
    "router": "common.router:RouterConfig",
    "fusion": "fusion_server.service:FusionConfig",
    "monitor": "fusion_server.monitor.server:MonitorConfig",
    "vision": "agents.vision.main:VisionAgentConfig",
    "acoustic": "agents.acoustic.main:AcousticAgentConfig",
    "robot": "agents.robot.main:RobotConfig",
    "node": "common.node:NodeConfig",
}


def model_for(path: Path) -> type:
    prefix = path.stem.split("-")[0].split("_")[0]
    if prefix not in MODELS:
        raise ConfigError(str(path), [("", f"no config model for '{prefix}' (known: {sorted(MODELS)})")])
    module, cls = MODELS[prefix].split(":")
    return getattr(importlib.import_module(module), cls)


def validate_sample(path: Path) -> object:
    """Load ``path`` with its process's model; raises :class:`ConfigError`."""
    return load_config(path, model_for(path))
