"""Validated configuration of the tracker (pydantic v2, units in names)."""

from __future__ import annotations

from typing import Literal

from pydantic import BaseModel, ConfigDict, Field, model_validator


class TrackerConfig(BaseModel):
    """Tracker parameters. Defaults suit people walking indoors (~1.3 m/s)."""

    model_config = ConfigDict(extra="forbid")

    q_m2ps3: float = Field(0.5, gt=0, description="CV continuous white-noise acceleration PSD per axis, m^2/s^3")
    motion: Literal["cv", "imm"] = Field(
        "cv", description="cv: constant velocity; imm: IMM of constant velocity + near-constant position"
    )
    imm_cv_sojourn_s: float = Field(10.0, gt=0, description="IMM: mean time walking before stopping, s")
    imm_stop_sojourn_s: float = Field(5.0, gt=0, description="IMM: mean time stopped before walking, s")
    imm_stop_mu0: float = Field(0.5, gt=0, lt=1, description="IMM: initial probability of the stopped model")
    imm_q_pos_m2ps: float = Field(0.01, gt=0, description="IMM stopped model: position random walk, m^2/s")
    imm_tau_s: float = Field(0.5, gt=0, description="IMM stopped model: velocity decay time constant, s")
    gate_probability: float = Field(0.99, gt=0, lt=1, description="chi-square gate probability")
    init_exclusion_probability: float = Field(
        0.99, gt=0, lt=1,
        description="no new track from a detection inside this chi-square gate of a track (as wide as the "
        "association gate: a detection that no track may take starts one, so a person who turned round is "
        "picked up at once, and the track continuation gives her the old id)",
    )
    confirm_m: int = Field(3, ge=1, description="M of M-of-N confirmation (hits)")
    confirm_n: int = Field(5, ge=1, description="N of M-of-N confirmation (scans with a candidate in the gate)")
    quality_min_updates: int = Field(
        4, ge=0, description="delete an established track with fewer updates than this (0 = off) ..."
    )
    quality_window_s: float = Field(1.5, gt=0, description="... in the last quality_window_s seconds (clutter-fed tracks)")
    coast_after_s: float = Field(1.0, gt=0, description="confirmed -> coasting after this long without update, s")
    delete_after_s: float = Field(3.0, gt=0, description="delete a confirmed track after this long without update, s")
    tentative_delete_after_s: float = Field(1.0, gt=0, description="delete a tentative track after this, s")
    entity_delete_after_s: float = Field(10.0, gt=0, description="delete a known-entity track after this, s")
    merge_probability: float = Field(
        0.5, gt=0, lt=1, description="two established tracks closer than this chi-square gate (4 dof) are merged"
    )
    merge_period_s: float = Field(0.5, gt=0, description="duplicate-track check period on the measurement clock, s")
    init_speed_sigma_mps: float = Field(1.5, gt=0, description="prior std of each velocity component, m/s")
    reacquire_window_s: float = Field(
        5.0, ge=0,
        description="track continuation: a new intruder track confirmed within this long after an established one was "
        "lost (deleted without merge) takes the lost track's id when reachable and of compatible colours, s (0 = off)",
    )
    reacquire_max_speed_mps: float = Field(
        2.0, gt=0, description="track continuation: fastest plausible target speed over the gap, m/s"
    )
    reacquire_margin_m: float = Field(
        1.0, ge=0, description="track continuation: distance allowed on top of speed x gap (estimation error), m"
    )
    reacquire_max_colour_distance: float = Field(
        60.0, gt=0,
        description="track continuation: colours contradict beyond this mean RGB distance of the best slot pairing "
        "(0..255 per channel)",
    )
    max_position_var_m2: float = Field(8.0, gt=0, description="delete a track whose var(x)+var(y) exceeds this")
    max_tracks: int = Field(1000, ge=1, description="cap on live tracks (initiation stops beyond it)")
    max_tentative_per_agent: int = Field(
        32, ge=1, description="tentative tracks one agent's detections may have started at once (more are not started)")
    bearing_update_iterations: int = Field(
        3, ge=1, le=20,
        description="linearisations of the bearing EKF update (1 = plain EKF; > 1 = iterated EKF, re-linearised at the updated state)",
    )
    bearing_initiation: bool = Field(True, description="start tracks from two bearings of different sensors")
    bearing_pair_window_s: float = Field(0.5, gt=0, description="max time between paired bearings, s")
    min_baseline_m: float = Field(0.5, gt=0, description="min distance between paired bearing sensors, m")
    min_crossing_deg: float = Field(10.0, gt=0, lt=90, description="min angle between paired rays, deg")
    max_bearing_range_m: float = Field(50.0, gt=0, description="max range of a triangulated start, m")
    max_pool: int = Field(64, ge=1, description="max bearings waiting for a partner")
    identify_score: float = Field(0.8, description="speaker score at which an 'identified' event fires")
    site_polygon_m: list[tuple[float, float]] | None = Field(
        None, min_length=3,
        description="the site's floor polygon, site frame, m (None: no check): a position detection farther outside "
        "it than site_margin_m + 3 sigma is refused as outside_site (fusion_server/site_area.py)",
    )
    site_margin_m: float = Field(0.5, ge=0, description="tolerance outside site_polygon_m (walls, calibration), m")
    window_s: float = Field(3.0, gt=0, description="out-of-sequence history window, s (older = too late)")
    checkpoint_period_s: float = Field(
        0.02, gt=0, description="state checkpoint period inside the window, s (a late scan re-runs from the last one before it)"
    )

    @model_validator(mode="after")
    def _m_le_n(self) -> "TrackerConfig":
        if self.confirm_m > self.confirm_n:
            raise ValueError("confirm_m must be <= confirm_n")
        return self
