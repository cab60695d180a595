"""Readers and writers: every file format of the project lives in this package."""
