"""``lbds import``: others' recordings (ROS 1 and ROS 2 bags, ASL / EuRoC folders) as lbds
recordings, with the topics and metadata ``lbds record`` writes (``source: imported``).

By stage: :mod:`.codecs` turns messages into samples (pure), :mod:`.topics` picks a source's
streams, :mod:`.bags` and :mod:`.asl` read the sources, :mod:`.output` writes the recording and
:mod:`.run` is the one loop between them.
"""

from lbds.dataset.importers.output import IMU_TOPIC
from lbds.dataset.importers.run import ImportSummary, import_recording, open_source
from lbds.dataset.importers.sources import TopicChoice

__all__ = ["IMU_TOPIC", "ImportSummary", "TopicChoice", "import_recording", "open_source"]
