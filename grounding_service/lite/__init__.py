"""Embedded CPU backend: classical proposals plus a small learned crop model."""
