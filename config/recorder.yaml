# The recorder (hexapod-ros record, and the recording that bringup and the surface manager run by
# default). Sizes in bytes, times in seconds.
recorder:
  root: bags                 # bags go to <root>/<name>_<YYYYmmdd_HHMMSS>/ (relative to the working directory)
  compression: zstd          # chunk compression: zstd, lz4 or none
  chunk_size: 1048576        # [bytes] uncompressed records per chunk before it is written
  flush_period: 0.5          # [s] the open chunk is written at least this often (what a SIGKILL can lose)
  max_file_size: 0           # [bytes] split to a new .mcap past this size (0: never)
  max_file_duration: 0.0     # [s] split to a new .mcap past this span of receive time (0: never)
  scan_period: 0.5           # [s] how often the ROS graph is scanned for topics that appeared later
  exclude_regex: ""          # topics never recorded unless named (empty: none)
