"""ROS-free rosbag2 writing and crash recovery (MCAP storage, Jazzy metadata version 9).

:class:`BagWriter` wraps :class:`rosbags.rosbag2.Writer` (the well-kept ``rosbags`` library
writes the MCAP records, the schemas with the full message definitions and the RIHS01 type
hashes) and adds what ``ros2 bag record`` does on top of it:

* **Splitting** by duration and by size, rosbag2-style: one bag directory ``<bag>/`` with
  successive storage files ``<bag>_0.mcap``, ``<bag>_1.mcap``, ... and ONE ``metadata.yaml``
  that lists them all in ``relative_file_paths`` and ``files``, so ``ros2 bag info`` shows one
  bag of several files and ``ros2 bag play`` / the rosbags reader play them in order. Each file
  is a complete MCAP (own schemas, channels, chunk index and summary). rosbags' Writer writes
  exactly one file per bag directory, so each split is one rosbags Writer whose storage file
  is renamed from ``<bag>/<bag>.mcap`` to ``<bag>/<bag>_<n>.mcap`` right after it is opened
  (an open file keeps its descriptor across a rename on POSIX); the combined metadata.yaml is
  rewritten (atomically) each time a file is closed, so after a crash it already lists every
  completed file.
* **Compression**: ``file`` (each closed file becomes ``<bag>_<n>.mcap.zstd``), ``message``
  (each message payload zstd-compressed) — both the rosbag2 modes, recorded in metadata.yaml —
  or MCAP chunk compression (``storage_compression=True``, rosbag2's ``zstd_fast`` preset:
  readable by every MCAP reader and Foxglove without rosbag2's compression plugin).
* **Crash safety**: the pending MCAP chunk is closed and the file flushed every
  ``chunk_interval_ns`` of message time (default 1 s), so a killed recorder loses at most
  about one interval (plus what was still queued in its memory). Such a file has no
  summary/footer and the bag may have no metadata.yaml; :func:`recover_bag` (command line:
  ``python -m spine_control.recording recover BAG``) rewrites each unfinished file from its
  complete chunks into a valid MCAP and writes metadata.yaml. Alternatives on a full ROS/MCAP
  install: ``mcap recover in.mcap -o out.mcap`` (the MCAP CLI) followed by
  ``ros2 bag reindex BAG`` (rebuilds metadata.yaml).

Timestamps are ``int`` nanoseconds; payloads are the serialized CDR bytes as the middleware
delivered them (no re-serialization).
"""
