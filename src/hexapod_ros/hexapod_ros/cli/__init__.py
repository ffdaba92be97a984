"""`hexapod-ros` subcommands: one module each, discovered by `hexapod_ros.cli.main`."""
