"""Choose a binaural localizer by name: ``binaural.method: bob | sig`` (the registry :data:`LOCALIZERS`)."""

from __future__ import annotations

from agents.robot.head.binaural import BinauralConfig, Localizer
from agents.robot.head.binaural_bob import BobLocalizer
from agents.robot.head.binaural_sig import SigLocalizer

#: method name -> localizer class (seed 000: Bob et al., seed 001: SIG)
LOCALIZERS: dict[str, type] = {"bob": BobLocalizer, "sig": SigLocalizer}


def make_localizer(cfg: BinauralConfig) -> Localizer:
    """The localizer named by ``cfg.method`` (:data:`LOCALIZERS`), built from ``cfg``."""
    try:
        factory = LOCALIZERS[cfg.method]
    except KeyError:
        raise ValueError(f"binaural.method: unknown {cfg.method!r}, expected one of {sorted(LOCALIZERS)}") from None
    return factory(cfg)
