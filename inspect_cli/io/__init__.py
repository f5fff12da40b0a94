"""Readers and writers of the documented on-disk formats (docs/formats.md)."""
