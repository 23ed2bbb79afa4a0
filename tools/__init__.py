"""The `agv` command line, and latency and timing profiling tools."""
