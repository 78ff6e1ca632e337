"""The recording format's code, side by side: its writer, reader and recovery (like rosbags).

A recording is one MCAP file (ROS 2 profile, CDR messages, embedded ``ros2msg`` schemas,
zstd-compressed chunks; ``docs/architecture.md``, "Recordings"):

* :mod:`.writer`: :class:`~lbds.schemas.recording.writer.RecordingWriter`, the one writer of
  recordings (recorder, virtual rig, importers);
* :mod:`.reader`: :class:`~lbds.schemas.recording.reader.Recording`, how every stage reads one
  (a file, or the parts of one read as one), with damage reported in one line;
* :mod:`.parts_writer` (:class:`~lbds.schemas.recording.parts_writer.PartsWriter`: a long
  session in numbered parts; the recorder's free-space guard) and :mod:`.parts` (the parts'
  manifest);
* :mod:`.records` (MCAP records parsed from bytes) and :mod:`.scan` (the walk over a damaged
  file), which :mod:`.recover` (``lbds recover``) builds on.
"""
