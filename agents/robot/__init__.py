"""Mobile robot agent: holonomic drive, pose, planner, behaviours, commands, recognition, voice (002 Sec. 6)."""
