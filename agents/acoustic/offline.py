"""The acoustic agent's processing for tools that bring their own audio: the interface the simulator's
offline tools use (agents/sim/acoustic_tools.py) instead of the agent's internals.

- :func:`localize_source`: the live agent's path without the bus, the pacing and the NTP correction: blocks
  of any :class:`~agents.acoustic.interface.AudioSource` -> ``Localizer`` -> the same Measurements
  (``fix_to_measurement``), so that recorded-measurement tests exercise the live code path;
- the localization network's training from recordings at known positions (002 Fig. 9): the grid
  (:func:`grid_points`), the virtual positions (:func:`virtual_offsets`), the samples of one recording
  (:func:`recording_samples`) and the fit (:func:`fit_model`); the recordings come from the caller.
"""

from __future__ import annotations

from agents.acoustic.localization.nn import NNModel, fit_model
from agents.acoustic.localization.training import grid_points, recording_samples, virtual_offsets
from agents.acoustic.settings import LocalizerConfig
from agents.acoustic.interface import AudioSource

__all__ = ["LocalizerConfig", "NNModel", "fit_model", "grid_points", "localize_source", "recording_samples",
           "virtual_offsets"]


def localize_source(source: AudioSource, cfg: LocalizerConfig | dict, agent: str, t_source0: float = 0.0,
                    t0_unix: float = 0.0) -> list:
    """Measurements (``common.messages.Measurement``, seq from 1) of every block of ``source``, in capture order.

    cfg: the localizer (a LocalizerConfig or its fields); agent: the agent id. A block stamped ``t`` is
    localized at ``t - t_source0 + t0_unix`` (UNIX s): source time ``t_source0`` becomes ``t0_unix`` (e.g. a
    simulated run restamped at another start time; both 0: the source's own stamps)."""
    from agents.acoustic.localization.localize import Localizer
    from agents.acoustic.measurements import fix_to_measurement

    loc = Localizer(source.array, cfg if isinstance(cfg, LocalizerConfig) else LocalizerConfig(**cfg))
    fixes = []
    while True:
        x, t = source.read_block()
        if x is None:
            break
        fixes += loc.process(x, t - t_source0 + t0_unix)
    fixes += loc.finish()
    return [fix_to_measurement(f, source.array, agent, k + 1) for k, f in enumerate(fixes)]
