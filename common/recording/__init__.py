"""Recording a site to MCAP and playing it back (``dps record``, ``dps play``, the simulator's ``--record``).

- :mod:`common.recording.schemas`: one JSON schema per message type, generated from the dataclasses of
  :mod:`common.messages`, and the Foxglove views (``foxglove.CompressedImage``, ``foxglove.SceneUpdate``);
- :mod:`common.recording.mcap_writer`: the rolling, bounded MCAP writer (size/duration split, retention);
- :mod:`common.recording.mcap_reader`: the DPS messages of an MCAP file back, validated;
- :mod:`common.recording.record_cli`, :mod:`common.recording.play_cli`: the two commands.
"""
