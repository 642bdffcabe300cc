"""Array geometry/config, facing-microphone selection and 002 Table 1 pairings."""

import numpy as np
import pytest
from pydantic import ValidationError

from agents.acoustic.array import (ArrayConfig, load_array_yaml, mic_positions_site, mic_positions_sensor,
                                   save_array_yaml, site_to_sensor)
from agents.acoustic.localization.selection import PAIR_CONFIGS, pair_indices, select_facing_energy


def test_default_array_is_paper_geometry():
    cfg = ArrayConfig()
    p = mic_positions_sensor(cfg)
    assert p.shape == (32, 2)
    assert np.allclose(np.linalg.norm(p, axis=1), 0.15)
    assert np.allclose(np.linalg.norm(p[1] - p[0]), 2 * 0.15 * np.sin(np.pi / 32))


def test_pose_round_trip_and_yaml(tmp_path):
    cfg = ArrayConfig(array_id="a2", x_m=3.0, y_m=-1.0, heading_rad=0.7, channel_map=list(range(31, -1, -1)))
    q = mic_positions_site(cfg)
    assert np.allclose(site_to_sensor(q, cfg), mic_positions_sensor(cfg))
    save_array_yaml(cfg, tmp_path / "a.yaml")
    assert load_array_yaml(tmp_path / "a.yaml") == cfg


@pytest.mark.parametrize("kw,field", [
    (dict(n_mics=32, positions_m=[(0.0, 0.0)] * 3), "positions_m"),
    (dict(channel_map=[0] * 32), "channel_map"),
    (dict(channel_map=list(range(1, 33))), "channel_map"),
    (dict(sample_rate_hz=10), "sample_rate_hz"),
])
def test_invalid_configs_name_the_field(kw, field):
    with pytest.raises(ValidationError, match=field):
        ArrayConfig(**kw)


def test_energy_selection_picks_the_loud_half_in_order():
    ang = 2 * np.pi * np.arange(32) / 32
    energy = 1.0 + np.cos(ang - ang[20])  # loudest at mic 20
    sel = select_facing_energy(energy, 16)
    assert list(sel) == [(12 + k) % 32 for k in range(16)] or list(sel) == [(13 + k) % 32 for k in range(16)]


def test_table1_config5():
    sel = np.arange(10, 26) % 32
    pr = pair_indices(sel, 5)
    assert pr.tolist() == [[10, 14], [11, 15], [12, 16], [13, 17], [18, 22], [19, 23], [20, 24], [21, 25]]
    for k, pairs in PAIR_CONFIGS.items():
        flat = [m for p in pairs for m in p]
        assert len(pairs) == 8 and len(set(flat)) == 16, k  # 8 disjoint pairs over the 16 mics
    with pytest.raises(ValueError, match="pair_config"):
        pair_indices(sel, 9)
