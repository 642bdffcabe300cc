"""The robot agent's processing for tools that bring their own world: the interface the simulator's offline
tools use (``agents/sim/robot_cli.py``: ``dps robot plan``, ``dps robot sim``) instead of the agent's internals.

- path planning on a :class:`~agents.robot.interface.SiteMap`: :class:`PlannerConfig`, :func:`build_grid`,
  :func:`plan_path`, :func:`path_length`;
- the closed loop of the robot's own behaviours, pose estimation and drive model against given tracks and a
  site (:class:`ClosedLoop`, fed :class:`TrackView` s), with its drive settings (:class:`DriveConfig`).
"""

from __future__ import annotations

from agents.robot.behaviours import TrackView
from agents.robot.drive import DriveConfig
from agents.robot.planner import PlannerConfig, build_grid, path_length, plan_path
from agents.robot.simloop import ClosedLoop

__all__ = ["ClosedLoop", "DriveConfig", "PlannerConfig", "TrackView", "build_grid", "path_length", "plan_path"]
