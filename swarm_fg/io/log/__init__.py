"""Recorded runs as MCAP files with JSON-schema'd JSON channels.

Channels (topic -> schema):

* ``/config`` -> ``swarm_fg.RunConfig`` (one message at the start)
* ``/raw_serial`` -> ``swarm_fg.RawSerial`` (bytes base64-encoded, before decoding)
* ``/odometry`` -> ``swarm_fg.Odometry``
* ``/scans`` -> ``swarm_fg.Scan`` (detections nested, each with its own time)
* ``/ground_truth`` -> ``swarm_fg.GroundTruth``
* ``/commands`` -> ``swarm_fg.Command``
* ``/estimates/<method>`` -> ``swarm_fg.PoseEstimate``
* ``/odometry_blocks`` -> ``swarm_fg.OdometryBlock`` and ``/ground_truth_blocks`` ->
  ``swarm_fg.GroundTruthBlock`` (only from a writer made with ``blocks=True``): many events of
  one robot per message, each field a column of little-endian float64 values, base64-encoded
  (``seq`` is int64: the writer's running event number, which orders events with equal times
  exactly as a per-event log would). This keeps high-rate streams (MRCLAM: ~600k events) fast
  to write and read; :func:`read_log` returns the same events either way.

Channels whose schema name starts with ``foxglove.`` or ``swarm_fg.viz.`` (visualisation:
``/scene``, ``/status``) are skipped by the reader; any other unknown schema is an error. A
file whose writer died (no summary, a partial last chunk) is read up to its last complete
record; a damaged chunk is skipped whole and reading goes on at the next intact one;
:class:`~swarm_fg.core.run.Recovery` says what was lost and where.
A block writer that is killed also loses its open blocks (at most ``block_span_s`` of odometry
and ground truth per robot).

Every message carries the writer's running event number in the MCAP ``sequence`` field; the
reader sorts each stream by (time, sequence), so ties keep the order they were written in.

The package's modules, one job each: :mod:`.schema` (magic, topics, JSON schemas, payload codec),
:mod:`.writer` (:class:`LogWriter`, :func:`write_log`), :mod:`.run_writer` (:func:`write_run`),
:mod:`.reader` (:func:`read_log`) with :mod:`.streams` (a stream's events from messages and
blocks). The run read or written is a :class:`swarm_fg.core.run.RunLog`.
"""

from .reader import read_log
from .run_writer import write_run
from .schema import MCAP_MAGIC
from .writer import LogWriter, write_log

__all__ = ["LogWriter", "MCAP_MAGIC", "read_log", "write_log", "write_run"]
