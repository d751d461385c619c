"""The applications built on the library: the online loop, the demo and the CLI's commands."""
