"""Recording and replay: every session and scenario as an MCAP file (docs/protocol.md "Recordings").

- :mod:`backend.recording.channels`: the recording's topics, their schemas (JSON Schema from the msgspec
  definitions of :mod:`backend.wire.messages`, Foxglove's own for its well-known types) and the records
  that exist only in recordings (commands with their outcome, replies, the flat stability plot);
- :mod:`backend.recording.foxglove`: Foxglove well-known messages made from ours (frame transforms, point
  clouds, the robot as a scene);
- :mod:`backend.recording.writer`: :class:`~backend.recording.writer.Recorder`, a writer thread behind a
  bounded queue (a full queue drops and counts, never blocks the tick), chunked, flushed every second,
  rotated by size or duration;
- :mod:`backend.recording.reader`: reading a recording back, a truncated one up to its last complete chunk;
- :mod:`backend.recording.replay`: ``hexapod replay``, the recording served over Zenoh as a backend would,
  read-only;
- :mod:`backend.recording.scenario`: the state messages of a headless scenario, for ``--record``.
"""
