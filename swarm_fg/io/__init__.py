"""Edges: log files, serial transport, exporters."""
